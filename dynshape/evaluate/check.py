"""The post-check: every plan re-evaluated with Pinocchio numerics, independent of CasADi.

On a dense time grid (1 ms) the executed trajectory (SciPy's piecewise polynomials) is sampled
and checked with Pinocchio alone: the tool's distance from the path (``pin`` forward kinematics),
joint torques from ``pin.rnea`` against the torque limits, joint position and velocity limits. At
the path points the deviation angle and the condition number are recomputed from
``numpy.linalg.svd`` of ``N``. For the NLP the randomized planner is run on the same task and its
figures are put side by side.

:func:`plan` is the library's entry point: it plans with :func:`dynshape.planners.plan` and
attaches the check; an NLP result that fails the check is never reported as a success.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynshape.planners import PlanResult
from dynshape.planners import plan as _plan_raw
from dynshape.task.problem import Problem
from dynshape.measure.sensitivity import sensitivity
from dynshape.trajectory import DEFAULT_DT

__all__ = ["CheckReport", "post_check", "plan", "trajectory_figures"]

PATH_TOL_M = 1e-4  # 0.1 mm
TORQUE_TOL = 1e-6  # relative
LIMIT_TOL = 1e-6  # rad, rad/s
DEVIATION_TOL_DEG = 1e-3  # for alignment="constraint"
_CLAIMS_PATH = ("nlp", "quintic")  # planners that promise the tool stays on the path


@dataclass
class CheckReport:
    """Outcome of :func:`post_check`.

    Attributes
    ----------
    passed : bool
    failures : list of str
        One line per failed check.
    figures : dict
        What was measured (``nominal_path_error_m``, ``max_torque_ratio`` per joint, ...).
    baseline : dict or None
        The randomized planner's figures on the same task, side by side.
    """

    passed: bool
    failures: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    baseline: dict | None = None

    @property
    def summary(self) -> str:
        return "passed" if self.passed else "; ".join(self.failures)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "failures": list(self.failures), "figures": self.figures,
                "baseline": self.baseline}


def trajectory_figures(problem: Problem, result: PlanResult, dt: float = DEFAULT_DT) -> dict:
    """Pinocchio-only figures of a plan's trajectory and path points (see module docstring)."""
    robot = problem.robot
    traj = result.trajectory
    t = traj.grid(dt)
    q, qd = traj(t, 0), traj(t, 1)
    tau = traj.torques(t)
    tool = np.array([robot.position(qi) for qi in q])
    _, dist = problem.path.project(tool)
    desired = problem.time_law.position(t)
    lo, hi = robot.position_limits.T
    tau_ratio = np.abs(tau).max(axis=0) / robot.torque_limits
    vel_ratio = np.abs(qd).max(axis=0) / robot.velocity_limits
    pos_excess = np.maximum(q - hi, 0.0).max(axis=0) + np.maximum(lo - q, 0.0).max(axis=0)
    tangents = problem.path.tangent(problem.path.point_s())
    devs, conds = [], []
    for knot, tan in zip(result.knots, tangents):
        sens = sensitivity(robot, knot.q)
        devs.append(float(np.rad2deg(sens.deviation_angle(tan))))
        conds.append(sens.condition_number)
    point_error = [float(np.linalg.norm(robot.position(k.q) - k.point)) for k in result.knots]
    return {
        "dt_s": float(t[1] - t[0]),
        "samples": int(t.size),
        "nominal_path_error_m": float(dist.max()),
        "nominal_time_error_m": float(np.linalg.norm(tool - desired, axis=1).max()),
        "max_torque_nm": np.abs(tau).max(axis=0).tolist(),
        "max_torque_ratio": tau_ratio.tolist(),
        "max_velocity_ratio": vel_ratio.tolist(),
        "position_limit_excess_rad": pos_excess.tolist(),
        "start_velocity": float(np.abs(qd[0]).max()),
        "end_velocity": float(np.abs(qd[-1]).max()),
        "deviation_deg": devs,
        "condition_number": conds,
        "max_deviation_deg": max(devs, default=float("nan")),
        "min_condition_number": min(conds, default=float("nan")),
        "point_error_m": point_error,
    }


def post_check(problem: Problem, result: PlanResult, baseline: bool = True, seed: int = 0,
               dt: float = DEFAULT_DT, path_tol: float | None = None) -> CheckReport:
    """Check ``result`` against ``problem`` with Pinocchio numerics.

    Parameters
    ----------
    baseline : bool
        Also run the randomized planner on the same task and report its figures.
    path_tol : float, optional
        Largest allowed distance of the tool from the path, m; default 0.1 mm for planners that
        keep the tool on the path (nlp, quintic), not checked for the randomized planner (its
        spline through isolated postures leaves the path by design: reported only).
    """
    if result.trajectory is None:
        return CheckReport(False, ["no trajectory to check"])
    robot = problem.robot
    fig = trajectory_figures(problem, result, dt)
    failures = []
    if path_tol is None and result.planner in _CLAIMS_PATH:
        path_tol = PATH_TOL_M
    if path_tol is not None and fig["nominal_path_error_m"] > path_tol:
        failures.append(f"tool leaves the path by {fig['nominal_path_error_m'] * 1e3:.3g} mm "
                        f"(> {path_tol * 1e3:.3g} mm)")
    for j, name in enumerate(robot.joint_names):
        if fig["max_torque_ratio"][j] > 1 + TORQUE_TOL:
            failures.append(f"joint '{name}' torque {fig['max_torque_nm'][j]:.4g} N m exceeds its "
                            f"limit {robot.torque_limits[j]:.4g} N m")
        if fig["max_velocity_ratio"][j] > 1 + TORQUE_TOL:
            failures.append(f"joint '{name}' velocity exceeds its limit by "
                            f"{(fig['max_velocity_ratio'][j] - 1) * 100:.3g}%")
        if fig["position_limit_excess_rad"][j] > LIMIT_TOL:
            failures.append(f"joint '{name}' leaves its position limits by "
                            f"{fig['position_limit_excess_rad'][j]:.3g} rad")
    if max(fig["start_velocity"], fig["end_velocity"]) > LIMIT_TOL:
        failures.append("the motion does not start and end at rest")
    if fig["point_error_m"] and max(fig["point_error_m"]) > (path_tol or np.inf):
        worst = int(np.argmax(fig["point_error_m"]))
        failures.append(f"posture at path point {worst} misses the point by "
                        f"{fig['point_error_m'][worst] * 1e3:.3g} mm")
    for knot, dev, cond in zip(result.knots, fig["deviation_deg"], fig["condition_number"]):
        # The planner's own figures must agree with the independent SVD.
        if abs(dev - knot.deviation_deg) > 1e-6 or abs(cond - knot.condition_number) > 1e-6 * cond:
            failures.append(f"path point {knot.index}: reported deviation/condition "
                            f"({knot.deviation_deg:.6g} deg, {knot.condition_number:.6g}) disagree "
                            f"with the SVD ({dev:.6g} deg, {cond:.6g})")
    if result.info.get("alignment") == "constraint" and fig["deviation_deg"]:
        bad = [i for i, d in enumerate(fig["deviation_deg"]) if d > DEVIATION_TOL_DEG]
        if bad:
            failures.append(f"u_max misaligned by more than {DEVIATION_TOL_DEG} deg at path points "
                            f"{', '.join(map(str, bad))}")
    base = None
    if baseline:
        rnd = _plan_raw(problem, planner="randomized", seed=seed)
        base = {"planner": "randomized", "success": rnd.success, "status": rnd.status,
                "solve_time_s": rnd.solve_time_s}
        if rnd.trajectory is not None:
            base.update(trajectory_figures(problem, rnd, dt))
    return CheckReport(passed=not failures, failures=failures, figures=fig, baseline=base)


def plan(problem: Problem, planner: str = "randomized", seed: int = 0, check: bool = True,
         check_baseline: bool | None = None, **options) -> PlanResult:
    """Plan a motion for ``problem`` and post-check it.

    Parameters
    ----------
    problem : Problem
    planner : {"randomized", "quintic", "nlp"}
    seed : int
        Seeds every random choice (random search, multi-start).
    check : bool
        Attach :func:`post_check` (default True). An NLP result that fails it has
        ``success = False`` and the failure in ``status``.
    check_baseline : bool, optional
        Run the randomized baseline inside the check (default: only for the NLP).
    **options
        Planner options (override the problem file's ``[planner.NAME]``).
    """
    result = _plan_raw(problem, planner=planner, seed=seed, **options)
    if check and result.trajectory is not None:
        baseline = (planner == "nlp") if check_baseline is None else check_baseline
        result.check = post_check(problem, result, baseline=baseline, seed=seed)
        if result.success and not result.check.passed and planner in _CLAIMS_PATH:
            result.success = False
            result.status = f"post-check failed: {result.check.summary}"
    return result
