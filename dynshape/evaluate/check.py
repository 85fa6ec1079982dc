"""The post-check: every plan re-evaluated with Pinocchio numerics, independent of CasADi.

On a dense time grid (1 ms) the executed trajectory (SciPy's piecewise polynomials) is sampled
and checked with Pinocchio alone: the tool's distance from the path (``pin`` forward kinematics),
joint torques from ``pin.rnea`` against the torque limits, joint position and velocity limits
(:func:`dynshape.model.limits.motion_violations`, the same limits every planner uses). At the path
points the deviation angle and the condition number are recomputed from ``numpy.linalg.svd`` of
``N`` and must agree with what the planner reported.

:func:`attach_check` runs the check on a plan and demotes a plan that fails it (status
``CHECK_FAILED``): a plan that fails the check is never reported as a success.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.clearance import clearance
from dynshape.evaluate.monte_carlo import noise_free_run
from dynshape.evaluate.stability import sampled_spectral_radius
from dynshape.evaluate.tracking_error import tracking_errors
from dynshape.measure.numeric import sensitivity
from dynshape.model.limits import motion_violations
from dynshape.planners.result import PlanResult, Status
from dynshape.task.problem import Problem
from dynshape.trajectory import DEFAULT_DT, Samples

__all__ = ["CheckReport", "post_check", "attach_check", "trajectory_figures", "PATH_TOL_M"]

PATH_TOL_M = 1e-4  # 0.1 mm
TRACK_TOL_M = 1e-3  # 1 mm: the noise-free run under the problem's controller, across the path
ORIENTATION_TOL_DEG = 1e-3  # a held tool axis (equality); a cone is held to its own half-angle
LIMIT_RTOL = 1e-6  # relative slack on torque and velocity limits
LIMIT_TOL = 1e-6  # rad, rad/s
DEVIATION_TOL_DEG = 1e-3  # for alignment="constraint"
SAMPLED_DT = 5e-3  # s, spacing of the sampled-loop stability check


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
        The randomized planner's figures on the same task, side by side
        (:func:`dynshape.evaluate.baseline.baseline_figures`).
    """

    passed: bool
    failures: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    _baseline: object = field(default=None, repr=False, compare=False)

    @property
    def baseline(self) -> dict | None:
        """The baseline's record; one still running (a callable, :func:`attach_check`) is
        collected here, on first access, not on the plan's critical path."""
        if callable(self._baseline):
            self._baseline = self._baseline()
        return self._baseline

    @baseline.setter
    def baseline(self, value) -> None:
        self._baseline = value

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_baseline"] = self.baseline  # a pending collection does not pickle
        return state

    @property
    def summary(self) -> str:
        return "passed" if self.passed else "; ".join(self.failures)

    def to_dict(self) -> dict:
        return {"passed": self.passed, "failures": list(self.failures), "figures": self.figures,
                "baseline": self.baseline}


def trajectory_figures(problem: Problem, result: PlanResult, dt: float = DEFAULT_DT) -> dict:
    """Pinocchio-only figures of a plan's trajectory and path points (see module docstring)."""
    return _figures(problem, result, dt)[0]


def _figures(problem: Problem, result: PlanResult, dt: float) -> tuple[dict, Samples]:
    robot = problem.robot
    traj = result.trajectory
    s = traj.sample(traj.grid(dt))
    _, dist = problem.path.project(s.tool)
    desired = problem.time_law.position(s.t)
    lo, hi = robot.position_limits.T
    pos_excess = np.maximum(s.q - hi, 0.0).max(axis=0) + np.maximum(lo - s.q, 0.0).max(axis=0)
    tangents = problem.path.tangent(problem.path.point_s())
    devs, conds = [], []
    for knot, tan in zip(result.knots, tangents):
        sens = sensitivity(robot, knot.q)
        devs.append(float(np.rad2deg(sens.deviation_angle(tan))))
        conds.append(sens.condition_number)
    point_error = [float(np.linalg.norm(robot.position(k.q) - k.point)) for k in result.knots]
    orientation = {}
    if problem.orientation is not None:
        orient = problem.orientation
        held = problem.time_law.held_frames(s.t, orient.follow)[0] if orient.follow else None  # turning normals
        err = orient.error_deg(np.array([robot.tool_rotation(q) for q in s.q]), held)
        orientation = {"orientation_error_max_deg": float(np.max(err))}
    return {**orientation,
        "dt_s": float(s.t[1] - s.t[0]),
        "samples": int(s.t.size),
        "nominal_path_error_m": float(dist.max()),
        "nominal_time_error_m": float(np.linalg.norm(s.tool - desired, axis=1).max()),
        "max_torque_nm": np.abs(s.tau).max(axis=0).tolist(),
        "max_torque_ratio": (np.abs(s.tau).max(axis=0) / robot.torque_limits).tolist(),
        "max_velocity_ratio": (np.abs(s.qd).max(axis=0) / robot.velocity_limits).tolist(),
        "position_limit_excess_rad": pos_excess.tolist(),
        "start_velocity": float(np.abs(s.qd[0]).max()),
        "end_velocity": float(np.abs(s.qd[-1]).max()),
        "deviation_deg": devs,
        "condition_number": conds,
        "max_deviation_deg": max(devs, default=float("nan")),
        "min_condition_number": min(conds, default=float("nan")),
        "point_error_m": point_error,
    }, s


def post_check(problem: Problem, result: PlanResult, dt: float = DEFAULT_DT,
               path_tol: float | None = None) -> CheckReport:
    """Check ``result`` against ``problem`` with Pinocchio numerics.

    Parameters
    ----------
    dt : float
        Sampling step of the check, s.
    path_tol : float, optional
        Largest allowed distance of the tool from the path, m; default 0.1 mm for plans that
        claim to keep the tool on the path (``result.claims_path``: nlp, quintic), not checked
        otherwise (the randomized planner's spline through isolated postures leaves the path by
        design: reported only).
    """
    if result.trajectory is None:
        return CheckReport(False, ["no trajectory to check"])
    fig, s = _figures(problem, result, dt)
    failures = []
    if not (np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.tau))):
        return CheckReport(False, ["numerical failure: the trajectory has NaN or infinite values"], figures=fig)
    if path_tol is None and result.claims_path:
        path_tol = PATH_TOL_M
    if path_tol is not None and fig["nominal_path_error_m"] > path_tol:
        failures.append(f"tool leaves the path by {fig['nominal_path_error_m'] * 1e3:.3g} mm "
                        f"(> {path_tol * 1e3:.3g} mm)")
    failures.extend(motion_violations(problem.robot, s.t, s.q, s.qd, s.tau, rtol=LIMIT_RTOL, position_tol=LIMIT_TOL))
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
    if problem.orientation is not None:
        limit = problem.orientation.tolerance_deg + (ORIENTATION_TOL_DEG if problem.orientation.equality else 1e-6)
        if not fig["orientation_error_max_deg"] <= limit:
            failures.append(f"the tool axis leaves its direction by {fig['orientation_error_max_deg']:.3g} deg "
                            f"(> {limit:.3g} deg)")
    if problem.cell is not None:
        near = clearance(problem.robot, problem.cell, s.t, s.q)
        fig["clearance"] = near.to_dict()
        if not near.ok:
            failures.append(f"the motion {near.message}")
    failures.extend(_sampled_failures(problem, result, fig))
    failures.extend(_tracking_failures(problem, result, fig))
    if result.alignment == "constraint" and fig["deviation_deg"]:
        bad = [i for i, d in enumerate(fig["deviation_deg"]) if d > DEVIATION_TOL_DEG]
        if bad:
            failures.append(f"u_max misaligned by more than {DEVIATION_TOL_DEG} deg at path points "
                            f"{', '.join(map(str, bad))}")
    return CheckReport(passed=not failures, failures=failures, figures=fig)


def _sampled_failures(problem: Problem, result: PlanResult, fig: dict) -> list[str]:
    """With a digital controller, the sampled closed loop must be stable all along the plan.

    Sets ``fig["sampled_spectral_radius_max"]`` and ``fig["sampled_spectral_radius_t_s"]``
    (where it is largest). Checked every ``SAMPLED_DT`` and at the path points.
    """
    tracking = problem.tracking
    if not (tracking.digital and tracking.closed_loop):
        return []
    traj = result.trajectory
    points = problem.point_times()
    times = np.union1d(np.linspace(0.0, traj.duration, max(2, int(np.ceil(traj.duration / SAMPLED_DT)) + 1)),
                       points)
    rho = sampled_spectral_radius(problem.robot, tracking.law(problem.robot), traj, tracking.rate_hz,
                                  tracking.delay, times)
    worst = int(np.argmax(rho))
    fig["sampled_spectral_radius_max"] = float(rho[worst])
    fig["sampled_spectral_radius_t_s"] = float(times[worst])
    if not np.all(np.isfinite(rho)):
        return ["numerical failure: the sampled closed loop's spectral radius is NaN"]
    if rho[worst] < 1.0:
        return []
    first = int(np.flatnonzero(rho >= 1.0)[0])
    point = int(np.argmin(np.abs(points - times[first])))
    return [f"closed loop unstable at rate_hz = {tracking.rate_hz:g} (delay {tracking.delay}) from t = "
            f"{times[first]:.3g} s, nearest path point {point}: spectral radius of the sampled loop "
            f"{rho[first]:.4g} (largest {rho[worst]:.4g} at t = {times[worst]:.3g} s)"]


def _tracking_failures(problem: Problem, result: PlanResult, fig: dict) -> list[str]:
    """The plan run without noise under the problem's controller must stay on the path.

    Sets ``fig["tracked_path_error_m"]`` (the largest across-path error of that run).
    """
    try:
        t, tool = noise_free_run(problem, result.trajectory)
    except DynshapeError as exc:
        fig["tracked_path_error_m"] = float("nan")
        return [f"numerical failure: the noise-free run under the controller diverges ({exc})"]
    across = float(np.max(tracking_errors(problem, t, tool).across))
    fig["tracked_path_error_m"] = across
    # The reference's own departure from the path is not the controller's fault.
    allowed = TRACK_TOL_M + fig["nominal_path_error_m"]
    if not across <= allowed:
        loop = problem.tracking.controller
        hint = "; open loop the plan is not trackable: add a [tracking] controller" if loop == "none" else ""
        return [f"run without noise under the controller ({loop}), the tool leaves the path by "
                f"{across * 1e3:.3g} mm (> {allowed * 1e3:.3g} mm){hint}"]
    return []


def attach_check(problem: Problem, result: PlanResult, baseline=None) -> PlanResult:
    """Post-check ``result`` in place (when it has a trajectory) and demote it if the check fails.

    ``baseline`` (the randomized planner's figures, or a callable returning them: collected when
    :attr:`CheckReport.baseline` is first read) is attached to the report for comparison.
    """
    if result.trajectory is None:
        return result
    result.check = post_check(problem, result)
    result.check.baseline = baseline
    if result.success and not result.check.passed:
        result.fail(Status.CHECK_FAILED, f"post-check failed: {result.check.summary}")
    return result
