"""The paper's comparison trajectory (Sec. IV-A): the same path and time law, no sensitivity measure.

The paper only says the comparison motion has "the same end-effector path" and is "expressed by a
fifth order polynomial about a time". The reading taken here is the one a robotics engineer would
program without the measure:

* the tool follows the problem's path under the problem's time law (``problem.time_law``, a
  rest-to-rest quintic in time for ``s``), exactly as the randomized planner's path points do;
* the start posture is the IK solution closest to a neutral reference posture (option
  ``q0_deg``; default ``robot.mid_configuration()``), found by :func:`closest_ik`;
* the joint motion is resolved-rate minimum-norm IK, ``qd = J^+ v_des`` (for a non-redundant
  arm ``J^+ = J^-1``), integrated with RK4 on a fine grid (option ``dt``, default 2 ms) with a
  Newton correction (minimum-norm steps ``J^+ (p_des - f(q))``) after every step, so the tool is
  on the path to ~1e-12 m at every grid point;
* the joint accelerations are the exact time derivative of that velocity law::

      qdd = J^+ (a_des - Jdot qd) + (I - J^+ J) Jdot^T (J J^T)^-1 v_des

  (the first term is the minimum-norm acceleration; the second, zero for a square ``J``, is the
  null-space part that keeps ``qdd`` consistent with the velocity law on a redundant arm);
* a held tool axis adds two task rows (:mod:`dynshape.model.task_space`); an axis following a
  seam's turning normals (``orientation.follow``) holds the normal at each grid time, the rows'
  rate and acceleration being the normal's (:class:`_TurningAxis`);
* the motion is the quintic Hermite interpolant (:meth:`Trajectory.hermite`) of ``q, qd, qdd``
  on that grid; it starts and ends at rest because ``v_des`` and ``a_des`` vanish there.

The knots at the path points carry the deviation angle and condition number of
:func:`dynshape.measure.numeric` for information only.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dynshape.errors import ProblemError
from dynshape.measure.numeric import sensitivity
from dynshape.model.ik import closest_ik, solve_ik
from dynshape.model.orientation import Orientation
from dynshape.model.task_space import (pseudo_inverse_rates, task_acceleration_rhs, task_jacobian,
                                      task_jacobian_derivative, task_rows)
from dynshape.model.limits import limit_violation, motion_violations
from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.model.robot import Robot
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.task.options import check_options, default_options
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["plan_resolved_rate"]

_PATH_TOL = 1e-6        # m: largest allowed distance of the tool from the path on the 1 ms grid
_NEWTON_TOL = 1e-12     # m: Newton correction tolerance at the grid points
_SINGULAR_SIGMA = 1e-6  # m/rad: smallest singular value of J accepted along the motion


def _resolve_options(robot: Robot, options: dict) -> dict:
    opts = {**default_options("quintic"), **{k: v for k, v in check_options("quintic", options).items()
                                             if v is not None}}
    dt = opts["dt"]
    q0 = opts["q0_deg"]
    if q0 is None:
        q_ref = robot.mid_configuration()
    else:
        if (not isinstance(q0, (list, tuple)) or len(q0) != robot.n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in q0)):
            raise ProblemError(f"planner.quintic.q0_deg must be a list of {robot.n} numbers (deg), got {q0!r}")
        q_ref = np.deg2rad(np.asarray(q0, dtype=float))
    return {"dt": float(dt), "q_ref": q_ref}


class _FixedAxis:
    """No held axis, or one held along a fixed direction: the task rows' rates are the tool's."""

    def __init__(self, orientation: Orientation | None):
        self.orientation = orientation

    def at(self, k: int) -> Orientation | None:
        return self.orientation

    def rates(self, robot: Robot, k: int, q: np.ndarray, v: np.ndarray, a: np.ndarray | None = None):
        return pseudo_inverse_rates(robot, q, v, a, orientation=self.orientation)

    def task_velocity(self, k: int, v: np.ndarray, extra: int) -> np.ndarray:
        return np.concatenate([v, np.zeros(extra)])


class _TurningAxis:
    """A tool axis held along the path's workpiece normals as they turn, on a time grid ``t`` (T,).

    At grid time ``k`` the axis rows are those of the direction ``d_k`` there
    (:meth:`~dynshape.task.timelaw.TimeLaw.held_orientations`, basis ``Nd``); holding ``a = d(t)``
    asks for the axis rate ``Nd^T a' = Nd^T d'`` and acceleration ``Nd^T a'' = Nd^T d''``
    (:meth:`~dynshape.task.timelaw.TimeLaw.held_directions`), the rows' right-hand sides in
    place of zeros. Differentiating ``qd = J^+ v`` with the basis turning adds ``Nd'^T`` terms to
    ``Jdot``: the one along ``d`` is multiplied by ``d^T [a]_x = 0`` on the task (``a = d``), the
    one turning within the plane by rows of ``J`` itself, which the null-space projector removes,
    so the minimum-norm and null-space formulas hold unchanged on the task.
    """

    def __init__(self, law, orientation: Orientation, t: np.ndarray):
        self.orients = law.held_orientations(t, orientation)
        _, self.d_rate, self.d_acc = law.held_directions(t, orientation.follow)

    def at(self, k: int) -> Orientation:
        return self.orients[k]

    def task_velocity(self, k: int, v: np.ndarray, extra: int) -> np.ndarray:
        return np.concatenate([v, self.orients[k].normals().T @ self.d_rate[k]])

    def rates(self, robot: Robot, k: int, q: np.ndarray, v: np.ndarray, a: np.ndarray | None = None):
        """``(qd, qdd or None, J^+, sigma_min)`` as :func:`pseudo_inverse_rates`, the axis turning."""
        o = self.orients[k]
        J = task_jacobian(robot, q, o)
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        Jp = (Vt.T / s) @ U.T
        Nt = o.normals().T
        qd = Jp @ np.concatenate([v, Nt @ self.d_rate[k]])
        qdd = None if a is None else Jp @ (task_acceleration_rhs(robot, q, qd, a, o)
                                            + np.concatenate([np.zeros(robot.m), Nt @ self.d_acc[k]]))
        return qd, qdd, Jp, float(s[-1])


def plan_resolved_rate(problem: Problem, seed: int = 0, **options) -> PlanResult:
    """The comparison trajectory: min-norm resolved-rate IK along the path (module docstring).

    Parameters
    ----------
    problem : Problem
    seed : int
        Seeds the extra starts of the start-posture IK (the result is otherwise deterministic).
    **options
        ``q0_deg`` (reference posture for the start IK, deg; default the mid configuration),
        ``dt`` (grid step, s; default 0.002).

    Returns
    -------
    PlanResult
        ``success`` when the tool stays within 1e-6 m of the path on the 1 ms grid and the torque,
        velocity and position limits hold; ``status`` names the time and joint otherwise.
    """
    robot = problem.robot
    opts = _resolve_options(robot, options)
    t_start = time.perf_counter()
    law = problem.time_law
    path = problem.path
    points = path.points
    record = dict(planner="quintic", claims_path=True)
    info: dict = {"options": {"dt": opts["dt"], "q0_deg": np.rad2deg(opts["q_ref"]).tolist()}}

    orient = problem.orientation
    follow = orient is not None and bool(orient.follow)
    # A turning held axis: the orientation at each path point (one orientation otherwise).
    reach_orient = law.held_orientations(problem.point_times(), orient) if follow else orient
    bad = check_reachable(robot, points, seed=int(seed), orientation=reach_orient)
    if bad:
        return PlanResult(**record, status=Status.UNREACHABLE, message=unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info)
    start = closest_ik(robot, points[0], opts["q_ref"], tol=_NEWTON_TOL, seed=int(seed),
                       orientation=reach_orient[0] if follow else orient)
    if not start.success:
        return PlanResult(**record, status=Status.UNREACHABLE,
                          message=f"no start posture reaches path point 0: {start.message}",
                          solve_time_s=time.perf_counter() - t_start, info=info)

    T = problem.duration
    steps = max(2, int(math.ceil(T / opts["dt"] - 1e-9)))
    t = np.linspace(0.0, T, steps + 1)
    h = t[1] - t[0]
    t_half = t[:-1] + 0.5 * h
    P, V, A = law.position(t), law.velocity(t), law.acceleration(t)
    V_half = law.velocity(t_half)
    if follow:
        turning = _TurningAxis(law, orient, t)
        turning_half = _TurningAxis(law, orient, t_half)
    else:
        turning = turning_half = _FixedAxis(orient)

    n = robot.n
    Q = np.empty((steps + 1, n))
    QD = np.empty_like(Q)
    QDD = np.empty_like(Q)
    q = start.q.copy()
    corrections = 0
    failure, failure_code = "", Status.LIMIT_VIOLATED
    for k in range(steps + 1):
        if k > 0:
            # RK4 on qd = J^+(q) v(t), then Newton back onto the path point p_des(t_k).
            k1 = turning.rates(robot, k - 1, q, V[k - 1])[0]
            k2 = turning_half.rates(robot, k - 1, q + 0.5 * h * k1, V_half[k - 1])[0]
            k3 = turning_half.rates(robot, k - 1, q + 0.5 * h * k2, V_half[k - 1])[0]
            k4 = turning.rates(robot, k, q + h * k3, V[k])[0]
            q = q + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        # Minimum-norm Newton steps back onto the path point (undamped: J has full rank here).
        ik = solve_ik(robot, P[k], q, tol=_NEWTON_TOL, max_iter=20, limits=False, damping=0.0,
                      orientation=turning.at(k))
        q, corrections = ik.q, corrections + ik.iterations
        qd, qdd, Jp, smin = turning.rates(robot, k, q, V[k], A[k])
        if smin < _SINGULAR_SIGMA:
            failure = f"the arm reaches a singular posture at t = {t[k]:.3f} s (sigma_min(J) = {smin:.2g})"
            failure_code = Status.INFEASIBLE
            break
        if task_rows(robot, orient) < n:
            # The null-space part of d/dt (J^+) v: qdd is then the exact derivative of the law
            # (a turning axis adds terms that vanish on the task: see _TurningAxis).
            o = turning.at(k)
            J, dJ = task_jacobian(robot, q, o), task_jacobian_derivative(robot, q, qd, o)
            v_task = turning.task_velocity(k, V[k], J.shape[0] - robot.m)
            qdd += (np.eye(n) - Jp @ J) @ (dJ.T @ np.linalg.solve(J @ J.T, v_task))
        Q[k], QD[k], QDD[k] = q, qd, qdd
        msg = limit_violation(robot, q)
        if msg:
            failure = f"position limit exceeded at t = {t[k]:.3f} s: {msg}"
            break
    info["newton_corrections"] = corrections
    info["start_q_deg"] = np.rad2deg(start.q).tolist()
    iterations = {"grid_steps": steps, "newton_corrections": corrections}
    if failure:
        return PlanResult(**record, status=failure_code, message=failure,
                          solve_time_s=time.perf_counter() - t_start,
                          iterations=iterations, info=info)
    # v_des and a_des vanish at the ends; pin the rounding to exact rest.
    QD[0] = QD[-1] = 0.0
    QDD[0] = QDD[-1] = 0.0
    traj = Trajectory.hermite(robot, t, Q, QD, QDD)

    t_pts = problem.point_times()
    knots = []
    for k, (tk, pk, uk) in enumerate(zip(t_pts, points, path.tangent(path.point_s()))):
        qk = traj(float(tk))
        sens = sensitivity(robot, qk)
        knots.append(Knot(index=k, t=float(tk), point=pk.copy(), q=qk, converged=True,
                          deviation_deg=float(np.rad2deg(sens.deviation_angle(uk))),
                          condition_number=float(sens.condition_number)))
    _, dist = path.project(traj.tool_positions())
    info["path_error_max_m"] = float(dist.max())
    info["max_abs_torque"] = np.abs(traj.tau).max(axis=0).tolist()
    info["max_abs_velocity"] = np.abs(traj.qd).max(axis=0).tolist()
    info["torque_limits"] = robot.torque_limits.tolist()
    parts = []
    if dist.max() > _PATH_TOL:
        k = int(np.argmax(dist))
        parts.append(f"tool leaves the path by {dist[k]:.3g} m at t = {traj.t[k]:.3f} s")
    parts.extend(motion_violations(robot, traj.t, traj.q, traj.qd, traj.tau))
    code = Status.LIMIT_VIOLATED if parts else Status.SOLVED
    status = "; ".join(parts) or f"tool on the path (within {dist.max():.2g} m); limits respected"
    return PlanResult(**record, status=code, message=status, knots=knots, trajectory=traj,
                      solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
