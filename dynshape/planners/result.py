"""Planner results: a return code with a message, one record per path point, the whole motion.

As toppra's return codes do, :class:`Status` says *what kind* of outcome a plan is, and the message
(``PlanResult.status``) says what happened in words, naming the path point, constraint or joint.
Planning failures are results, never exceptions and never ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.planners.export import export_trajectory
from dynshape.trajectory import Samples, Trajectory

__all__ = ["Status", "Knot", "GlobalStart", "PlanResult"]


class Status(str, Enum):
    """The kind of outcome of a plan."""

    SOLVED = "solved"
    """The planner met its criteria (and the post-check passed, when one ran)."""
    NOT_CONVERGED = "not converged"
    """A search or solver ran out of iterations before meeting its criterion."""
    INFEASIBLE = "infeasible"
    """The constraints cannot all be met; the message names the binding one."""
    UNREACHABLE = "unreachable"
    """A path point is out of reach: no motion at all."""
    LIMIT_VIOLATED = "limit violated"
    """A motion was produced but it breaks a torque, velocity or position limit."""
    CHECK_FAILED = "check failed"
    """The planner claimed success but the independent post-check failed."""
    NUMERICAL_FAILURE = "numerical failure"
    """A NaN or infinite number: a numerical failure, not a binding limit."""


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
class GlobalStart:
    """How a planner's initial guesses were found (the NLP's global start, issue 11).

    Attributes
    ----------
    method : str
        ``"aligned chain (scan r=1)"``, ``"aligned chain (scan r=2)"``, ``"aligned chain
        (multistart)"``, ``"roadmap"``, ``"initial plan"`` or ``"warm start"``; IK tracks follow
        when more starts were asked for.
    chains : int
        Velocity-feasible chains of aligned postures the dynamic programme compared (0 without
        an aligned chain).
    postures : int
        Aligned postures the chain was chosen from.
    starts : int
        Initial guesses handed to the solver.
    best_objective : float
        ``sum_j log cond_j`` of the best chain (the paper objective's conditioning term, to be
        maximized); NaN without an aligned chain.
    time_s : float
        Wall time of the search (enumeration and chain; 0 when it was cached), s.
    note : str
        Why the aligned chain was not used (empty when it was, or when it does not apply).
    """

    method: str = ""
    chains: int = 0
    postures: int = 0
    starts: int = 0
    best_objective: float = float("nan")
    time_s: float = 0.0
    note: str = ""

    def to_dict(self) -> dict:
        return {"method": self.method, "chains": self.chains, "postures": self.postures, "starts": self.starts,
                "best_objective": self.best_objective, "time_s": self.time_s, "note": self.note}


@dataclass
class PlanResult:
    """What a planner returns; planning failures are reported here, never raised.

    Attributes
    ----------
    planner : str
    code : Status
        The kind of outcome; ``success`` is ``code is Status.SOLVED``.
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
    claims_path : bool
        The planner promises the tool stays on the path between the path points (the
        post-check then holds it to that).
    alignment : str
        ``"constraint"`` when the plan promises ``u_max`` exactly along the path at the path
        points, ``"penalty"`` when it trades it, ``""`` when it does not say.
    objective : float
        The planner's own objective value at the result (NaN when it has none).
    solver_iterations : int
        Iterations of the numerical solver (Ipopt), summed over starts (0 if none).
    starts : int
        Initial guesses tried (NLP) or independent searches run.
    search_history : ndarray (S, n) or None
        Postures visited by the planner's initial search, rad (the randomized planner's phase 1,
        paper Fig. 6a).
    iterations : dict
        Planner-specific counts (phase trials, posture evaluations...), reported as they are.
    check : Any
        The post-check report, or None.
    info : dict
        Further planner-specific figures for the report (settings used...); nothing outside
        the planner reads them.
    global_start : GlobalStart or None
        How the initial guesses were found (the NLP), or None.
    """

    planner: str
    code: Status
    status: str
    knots: list[Knot] = field(default_factory=list)
    trajectory: Trajectory | None = None
    solve_time_s: float = 0.0
    build_time_s: float = 0.0
    claims_path: bool = False
    alignment: str = ""
    objective: float = float("nan")
    solver_iterations: int = 0
    starts: int = 0
    search_history: np.ndarray | None = None
    iterations: dict = field(default_factory=dict)
    check: Any = None
    info: dict = field(default_factory=dict)
    global_start: GlobalStart | None = None

    def __post_init__(self):
        self.code = Status(self.code)

    @property
    def success(self) -> bool:
        """Whether the plan met every criterion (``code is Status.SOLVED``)."""
        return self.code is Status.SOLVED

    def fail(self, code: Status, message: str) -> None:
        """Mark the plan as failed (e.g. by the post-check) with a new code and message."""
        self.code = Status(code)
        self.status = message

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

    def sample(self, t) -> Samples:
        """The motion at times ``t`` (T,), s: q, qd, qdd, tau (Pinocchio RNEA) and tool position.

        Raises
        ------
        ValueError
            When the plan has no trajectory (see ``status``).
        """
        if self.trajectory is None:
            raise ValueError(f"plan '{self.planner}' has no trajectory to sample ({self.status})")
        return self.trajectory.sample(t)

    def export(self, path, format: str = "csv", rate: float = 500.0):
        """Write the plan's motion for a robot controller (:mod:`dynshape.planners.export`):
        ``format`` ``"csv"``, ``"jointtrajectory"`` or ``"urscript"``, sampled at ``rate`` Hz."""
        if self.trajectory is None:
            raise DynshapeError(f"plan '{self.planner}' has no trajectory to export ({self.status})")
        return export_trajectory(self.trajectory, path, format, rate)

    def to_dict(self, trajectory_dt: float | None = 0.01) -> dict:
        """The result as plain data (trajectory sampled every ``trajectory_dt`` s).

        Numpy arrays are left as they are: :func:`dynshape.output.files.to_jsonable` turns any
        nesting of them into JSON.
        """
        check = self.check.to_dict() if hasattr(self.check, "to_dict") else self.check
        return {
            "planner": self.planner,
            "success": self.success,
            "code": self.code.value,
            "status": self.status,
            "solve_time_s": self.solve_time_s,
            "build_time_s": self.build_time_s,
            "max_deviation_deg": self.max_deviation_deg,
            "min_condition_number": self.min_condition_number,
            "alignment": self.alignment,
            "objective": self.objective,
            "solver_iterations": self.solver_iterations,
            "starts": self.starts,
            "iterations": self.iterations,
            "knots": [k.to_dict() for k in self.knots],
            "check": check,
            "info": self.info,
            "global_start": None if self.global_start is None else self.global_start.to_dict(),
            "trajectory": None if self.trajectory is None else self.trajectory.to_dict(trajectory_dt),
        }
