"""Planner results: a status with a message, one record per path point, the whole motion.

As toppra's return codes do, :class:`Status` (``PlanResult.status``) says *what kind* of outcome a
plan is, and the message (``PlanResult.message``) says what happened in words, naming the path
point, constraint or joint.
Planning failures are results, never exceptions and never ``None``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol, TypedDict

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.trajectory.export import export_trajectory
from dynshape.trajectory import Samples, Trajectory

__all__ = ["Status", "Knot", "GlobalStart", "PlanResult", "PostCheck", "Iterations", "NLPIterations",
           "QuinticIterations", "RandomizedIterations", "PlanInfo", "NLPInfo", "QuinticInfo", "RandomizedInfo"]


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
    """How a planner's initial guesses were found (the NLP's global start).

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


class PostCheck(Protocol):
    """The report of the independent post-check attached to a plan once it is planned.

    Attributes
    ----------
    passed : bool
        Whether every check held.
    failures : list of str
        One line per failed check.
    figures : dict
        What was measured, by name (JSON-ready numbers and lists).
    summary : str
        ``"passed"`` or the failures joined in one line.
    """

    passed: bool
    failures: list[str]
    figures: dict[str, object]

    @property
    def summary(self) -> str: ...

    def to_dict(self) -> dict[str, object]: ...


class NLPIterations(TypedDict, total=False):
    """The NLP's counts: ``ipopt`` iterations summed over the starts, ``starts`` tried."""

    ipopt: int
    starts: int


class QuinticIterations(TypedDict, total=False):
    """The resolved-rate planner's counts: time-grid ``grid_steps`` and the Newton corrections
    (``newton_corrections``) that pulled the tool back onto the path."""

    grid_steps: int
    newton_corrections: int


class RandomizedIterations(TypedDict, total=False):
    """The randomized planner's counts.

    ``phase1_trials`` / ``phase1_iterations``: draws and descent iterations of the chosen phase-1
    search; ``phase1_trials_total``: draws over every branch searched; ``phase2_trials`` /
    ``phase2_iterations``: per later path point; ``posture_evaluations``, ``ik_failures``,
    ``branch_enumerations``: work of the whole search; ``unreachable_points``: the path points out
    of reach, when that stopped it.
    """

    phase1_trials: int
    phase1_iterations: int
    phase1_trials_total: int
    phase2_trials: list[int]
    phase2_iterations: list[int]
    posture_evaluations: int
    ik_failures: int
    branch_enumerations: int
    unreachable_points: list[int]


#: A planner's counts, reported as they are (empty when it counted nothing).
Iterations = NLPIterations | QuinticIterations | RandomizedIterations


class NLPInfo(TypedDict, total=False):
    """The NLP's figures: the settings of the solve and what Ipopt did.

    ``objective`` the objective's name, ``knots`` K, ``weights`` the cost weights used, ``cost``
    the objective value, ``limit_refinements`` the dense-grid tightening rounds, ``program``
    ``"cache"`` or ``"built"``, ``warm_start`` whether it started from a previous plan, ``scales``
    the cost terms' normalizations, ``terms`` each term's value at the result, ``ipopt_status``
    Ipopt's final status, ``runs`` one record per Ipopt run (status, success, cost, iterations...).
    """

    objective: str
    knots: int
    weights: dict[str, float]
    cost: float
    limit_refinements: int
    program: str
    warm_start: bool
    scales: dict[str, float]
    terms: dict[str, float]
    ipopt_status: str
    runs: list[dict[str, object]]


class QuinticInfo(TypedDict, total=False):
    """The resolved-rate planner's figures: ``options`` (``dt``, ``q0_deg``), ``start_q_deg``,
    ``newton_corrections``, and of the motion ``path_error_max_m``, ``max_abs_torque``,
    ``max_abs_velocity`` (per joint) beside ``torque_limits``."""

    options: dict[str, object]
    start_q_deg: list[float]
    newton_corrections: int
    path_error_max_m: float
    max_abs_torque: list[float]
    max_abs_velocity: list[float]
    torque_limits: list[float]


class RandomizedInfo(TypedDict, total=False):
    """The randomized planner's figures: the options and seed used, how the free joints and IK
    branches were chosen, each phase's searches and wall times (s), and of the motion
    ``path_error_max_m``, ``max_abs_torque``, ``max_abs_velocity`` (per joint) beside
    ``torque_limits``."""

    options: dict[str, object]
    seed: int
    global_range_deg: list[list[float]]
    orientation: dict[str, object]
    free_joints_s: float
    free_joint_choice: dict[str, object]
    alignment_dof: dict[str, object]
    branch_scan: dict[str, object]
    phase1_searches: list[dict[str, object]]
    least_starts: int
    chain_start_point: int
    dtheta_max_deg: float
    branch: int | list[int]
    phase1_s: float
    phase2_s: float
    phase3_s: float
    phase2_attempts: list[dict[str, object]]
    path_error_max_m: float
    max_abs_torque: list[float]
    max_abs_velocity: list[float]
    torque_limits: list[float]


#: Further planner-specific figures for the report (settings used...).
PlanInfo = NLPInfo | QuinticInfo | RandomizedInfo


@dataclass
class PlanResult:
    """What a planner returns; planning failures are reported here, never raised.

    Attributes
    ----------
    planner : str
    status : Status
        The kind of outcome; ``success`` is ``status is Status.SOLVED``.
    message : str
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
    iterations : Iterations
        Planner-specific counts (phase trials, posture evaluations...), reported as they are.
    check : PostCheck or None
        The post-check's report, None until one ran.
    info : PlanInfo
        Further planner-specific figures for the report (settings used...).
    global_start : GlobalStart or None
        How the initial guesses were found (the NLP), or None.
    """

    planner: str
    status: Status
    message: str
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
    iterations: Iterations = field(default_factory=dict)
    check: PostCheck | None = None
    info: PlanInfo = field(default_factory=dict)
    global_start: GlobalStart | None = None

    def __post_init__(self):
        self.status = Status(self.status)

    @property
    def success(self) -> bool:
        """Whether the plan met every criterion (``status is Status.SOLVED``)."""
        return self.status is Status.SOLVED

    def fail(self, status: Status, message: str) -> None:
        """Mark the plan as failed (e.g. by the post-check) with a new status and message."""
        self.status = Status(status)
        self.message = message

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
            When the plan has no trajectory (see ``message``).
        """
        if self.trajectory is None:
            raise ValueError(f"plan '{self.planner}' has no trajectory to sample ({self.message})")
        return self.trajectory.sample(t)

    def export(self, path, format: str = "csv", rate: float = 500.0):
        """Write the plan's motion for a robot controller (:mod:`dynshape.trajectory.export`):
        ``format`` ``"csv"``, ``"jointtrajectory"`` or ``"urscript"``, sampled at ``rate`` Hz."""
        if self.trajectory is None:
            raise DynshapeError(f"plan '{self.planner}' has no trajectory to export ({self.status})")
        return export_trajectory(self.trajectory, path, format, rate)

    def to_dict(self, trajectory_dt: float | None = 0.01) -> dict:
        """The result as plain data (trajectory sampled every ``trajectory_dt`` s).

        Numpy arrays are left as they are: :func:`dynshape.output.files.to_jsonable` turns any
        nesting of them into JSON. The keys are those of the files written so far: ``"code"`` holds
        :attr:`status`'s value and ``"status"`` the :attr:`message`.
        """
        return {
            "planner": self.planner,
            "success": self.success,
            "code": self.status.value,
            "status": self.message,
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
            "check": None if self.check is None else self.check.to_dict(),
            "info": self.info,
            "global_start": None if self.global_start is None else self.global_start.to_dict(),
            "trajectory": None if self.trajectory is None else self.trajectory.to_dict(trajectory_dt),
        }
