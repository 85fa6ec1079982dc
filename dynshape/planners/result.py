"""Planner results: one record per path point and the whole motion."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dynshape.trajectory import Trajectory

__all__ = ["Knot", "PlanResult"]


@dataclass
class Knot:
    """A planned posture at one of the problem's path points.

    Attributes
    ----------
    index : int
        Path point index (0-based).
    t : float
        Time at which the plan passes the point, s.
    point : ndarray (m,)
        The path point, m.
    q : ndarray (n,)
        Posture, rad.
    deviation_deg : float
        Angle between ``u_max`` and the path tangent, deg in [0, 90].
    condition_number : float
        ``sigma_max / sigma_min`` of N.
    converged : bool
        Whether the planner met its criterion at this point.
    """

    index: int
    t: float
    point: np.ndarray
    q: np.ndarray
    deviation_deg: float
    condition_number: float
    converged: bool = True

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "t": self.t,
            "point": np.asarray(self.point).tolist(),
            "q_rad": np.asarray(self.q).tolist(),
            "q_deg": np.rad2deg(self.q).tolist(),
            "deviation_deg": self.deviation_deg,
            "condition_number": self.condition_number,
            "converged": bool(self.converged),
        }


@dataclass
class PlanResult:
    """What a planner returns; planning failures are reported here, never raised.

    Attributes
    ----------
    planner : str
    success : bool
        True only when the planner met its criteria (and, for the NLP, passed the post-check).
    status : str
        One line: what happened, naming the path points / constraint / joint that failed.
    knots : list of Knot
        One per path point (empty when planning could not start).
    trajectory : Trajectory or None
        The motion; None only when no motion could be produced at all (e.g. unreachable point).
    solve_time_s : float
        Wall time of the solve (for the NLP: excluding building the program), s.
    build_time_s : float
        Wall time spent building the program (0 for planners that build nothing), s.
    iterations : dict
        Planner-specific counts (phase trials, posture evaluations, Ipopt iterations...).
    check : Any
        The post-check report (NLP results), or None.
    info : dict
        Further planner-specific figures (settings used, objective values...).
    """

    planner: str
    success: bool
    status: str
    knots: list[Knot] = field(default_factory=list)
    trajectory: Trajectory | None = None
    solve_time_s: float = 0.0
    build_time_s: float = 0.0
    iterations: dict = field(default_factory=dict)
    check: Any = None
    info: dict = field(default_factory=dict)

    @property
    def max_deviation_deg(self) -> float:
        """Largest deviation angle over the path points, deg (nan without knots)."""
        return max((k.deviation_deg for k in self.knots), default=float("nan"))

    @property
    def min_condition_number(self) -> float:
        """Smallest condition number over the path points (nan without knots)."""
        return min((k.condition_number for k in self.knots), default=float("nan"))

    @property
    def knot_q(self) -> np.ndarray:
        """Postures at the path points, rad (K, n)."""
        return np.array([k.q for k in self.knots])

    def to_dict(self, trajectory_dt: float | None = 0.01) -> dict:
        """The result as JSON-ready data (trajectory sampled every ``trajectory_dt`` s)."""
        check = self.check.to_dict() if hasattr(self.check, "to_dict") else self.check
        return {
            "planner": self.planner,
            "success": bool(self.success),
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "build_time_s": self.build_time_s,
            "max_deviation_deg": self.max_deviation_deg,
            "min_condition_number": self.min_condition_number,
            "iterations": _jsonable(self.iterations),
            "knots": [k.to_dict() for k in self.knots],
            "check": _jsonable(check),
            "info": _jsonable(self.info),
            "trajectory": None if self.trajectory is None else self.trajectory.to_dict(trajectory_dt),
        }


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x
