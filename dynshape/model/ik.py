"""Position inverse kinematics and resolved rates, on Pinocchio numerics.

One solver, :func:`solve_ik`, with the three step rules its callers need:

* **square Newton** when exactly m joints are solved (the others, the *free* joints, held at the
  seed): the seed decides the IK branch, no clipping or wrapping, so the result stays continuous
  with the seed (the randomized planner's inner loop uses the lean :func:`newton_ik` directly);
* **damped least squares projected onto the joint limits** (``limits=True``, the default, with
  more solved joints than m): full IK of a redundant arm that must stay inside its limits;
* **minimum-norm Newton** (``limits=False``): damped pseudo-inverse steps that move a redundant
  arm as little as possible along its self-motion (path tracking, initial guesses).

:func:`solve_ik_batch` is the minimum-norm rule for many postures at once (CasADi mirror mapped
over the batch). Every solver takes an ``orientation`` (a tool axis held along a direction: two
more task rows, :mod:`dynshape.model.task_space`), whose resolved rates are there too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv as _gesv

from dynshape.errors import DynshapeError
from dynshape.model.limits import limit_violation
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot
from dynshape.model.task_space import batch_task, task_and_jacobian, task_error, task_jacobian, task_rows

__all__ = ["IKResult", "axis_along", "solve_ik", "newton_ik", "solve_ik_batch", "closest_ik", "solved_joints"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK solve.

    Attributes
    ----------
    q : ndarray (n,)
        Final posture, rad (m for prismatic joints); the best iterate when ``success`` is False.
    success : bool
        Tool within ``tol`` of the target, a held tool axis along (not against) its direction
        and (when limits are enforced) every solved joint inside its limits.
    error_m : float
        Distance from the tool to the target, m.
    iterations : int
        Steps taken.
    message : str
        Why it failed (empty on success), e.g. which joint left its limits.
    """

    q: np.ndarray
    success: bool
    error_m: float
    iterations: int
    message: str = ""


def solved_joints(robot: Robot, free: Sequence[int] | None) -> list[int]:
    """The joints IK solves for: all joints not in ``free`` (sorted).

    Raises
    ------
    DynshapeError
        A free joint that is not a joint index, or so many free joints that fewer than m remain.
    """
    if free is None:
        return list(range(robot.n))
    key = tuple(free)
    for j in key:
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < robot.n:
            raise DynshapeError(f"free joint index {j!r} is not a joint of robot '{robot.name}' (0..{robot.n - 1})")
    solved = [j for j in range(robot.n) if j not in set(key)]
    if len(solved) < robot.m:
        raise DynshapeError(f"{len(set(key))} free joints leave {len(solved)} joints to solve for a "
                            f"{robot.m}-D tool position; at most {robot.n - robot.m} joints can be free")
    return solved


def _solve_square(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small square ``A``; least squares when ``A`` is singular."""
    if A.shape == (2, 2):
        # Cramer's rule: LAPACK call overhead dominates for 2 x 2 in the planners' inner loop.
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if abs(det) > 1e-14 * max(float(np.abs(A).max()) ** 2, 1e-300):
            return np.array([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det
    else:
        # LAPACK's gesv called directly: the routine behind np.linalg.solve (the same bits up to
        # 5 x 5, tests/test_randomized.py), without the NumPy wrapper's overhead, which is five
        # times the work at these sizes (3 x 3 and 5 x 5 Newton steps of the planners' inner
        # loop). A closed-form 3 x 3 in Python is slower still (element access dominates).
        _, _, x, info = _gesv(A, b)
        if info == 0 and math.isfinite(float(x.sum())):  # sum: NaN or inf if any entry is
            return x
    return np.linalg.lstsq(A, b, rcond=None)[0]


def _as_slice(idx: list[int]) -> slice | list[int]:
    """A slice for contiguous indices (cheaper than fancy indexing in the inner loops)."""
    if idx and idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return idx


def solve_ik(robot: Robot, p: np.ndarray, q_seed: np.ndarray, free: Sequence[int] | None = None,
             tol: float = 1e-10, max_iter: int = 50, max_step: float = 0.5, limits: bool = True,
             damping: float = 1e-6, orientation: Orientation | None = None) -> IKResult:
    """Joint values that put the tool at ``p`` (m,), starting from ``q_seed`` (n,).

    Parameters
    ----------
    robot : Robot
    p : ndarray (m,)
        Target tool position, m.
    q_seed : ndarray (n,)
        Start posture, rad. The ``free`` joints keep their seed values; the seed decides the
        IK branch of the solved joints.
    free : sequence of int, optional
        Joints held at their seed values (the redundancy coordinates). None: all joints solved.
    tol : float
        Tool position tolerance, m.
    max_iter : int
        Maximum number of steps.
    max_step : float
        Largest change of any joint in one step, rad; longer steps are scaled down (square and
        limit-projected rules).
    limits : bool
        With more solved joints than m: project every step onto the joint limits (damped least
        squares), or take unconstrained minimum-norm steps (``False``, ``damping`` absolute).
        Either way ``success`` requires the solved joints inside their limits only when True.
    damping : float
        Levenberg-Marquardt damping of the minimum-norm rule (m^2).
    orientation : Orientation, optional
        Also hold the tool axis along its direction (two more task equations: the square rule
        then solves ``m + 2`` joints).

    Returns
    -------
    IKResult
        ``success`` is False (with a message) when the tolerance is not met or when the solution
        lies outside the joint limits.
    """
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape != (robot.m,):
        raise DynshapeError(f"IK target has {p.size} coordinates, robot '{robot.name}' has a {robot.m}-D task")
    q = np.array(q_seed, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"IK seed has {q.size} joint values, robot '{robot.name}' has {robot.n}")
    solved = solved_joints(robot, free)
    rows = task_rows(robot, orientation)
    if len(solved) < rows:
        raise DynshapeError(f"{len(solved)} solved joints cannot meet {rows} task equations (position"
                            f"{' and tool axis' if orientation is not None else ''}); free fewer joints")
    if len(solved) == rows:
        q, err, it, _, message = newton_ik(robot, p, q, solved, tol=tol, max_iter=max_iter, max_step=max_step,
                                           orientation=orientation)
    elif limits:
        q, err, it, message = _dls_ik(robot, p, q, solved, tol, max_iter, max_step, orientation)
    else:
        q, err, it, message = _min_norm_ik(robot, p, q, solved, tol, max_iter, damping, orientation)
    success = err <= tol
    if success and not axis_along(robot, q[None], orientation)[0]:
        success, message = False, f"the tool {orientation.axis} axis points against its direction"
    if success and limits:
        message = limit_violation(robot, q, solved)
        success = not message
    return IKResult(q=q, success=success, error_m=err, iterations=it, message=message)


def axis_along(robot: Robot, Q: np.ndarray, orientation: Orientation | None) -> np.ndarray:
    """Whether the held tool axis points along (not against) its direction at postures ``Q`` (S, n), (S,) bool.

    The task rows hold the axis parallel to the direction (``Nd^T a = 0``), which the reversed
    axis satisfies too: a torch pointing away from the workpiece. Every IK solution is screened
    with this; all True without an orientation.
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    if orientation is None:
        return np.ones(len(Q), dtype=bool)
    d = np.asarray(orientation.direction, float)
    return np.array([orientation.tool_axis(robot.tool_rotation(q)) @ d > 0.0 for q in Q], dtype=bool)


def newton_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: Sequence[int], tol: float = 1e-10,
              max_iter: int = 50, max_step: float = 0.5, orientation: Orientation | None = None
              ) -> tuple[np.ndarray, float, int, np.ndarray, str]:
    """Square Newton solve for the ``solved`` joints (exactly m, or m + 2 with ``orientation``).

    The lean loop behind :func:`solve_ik` for the planners' inner loop: one Pinocchio call per
    iteration gives both the tool position and the Jacobian. A step that increases the error is
    halved (up to 12 times); steps are scaled so that no joint moves more than ``max_step``.
    Joint limits are not checked here.

    Returns
    -------
    q : ndarray (n,)
    error_m : float
    iterations : int
    J : ndarray (m, n)
        The task Jacobian at the returned ``q`` (the tool position's; with ``orientation`` the
        m + 2 task rows).
    message : str
        Empty when ``error_m <= tol``.
    """
    if orientation is not None:
        return _newtontask_and_jacobian(robot, p, q, solved, tol, max_iter, max_step, orientation)
    model, data, fid = robot.model, robot.data, robot.frame_id
    rows = _as_slice(robot.rows)
    solved = _as_slice(list(solved))
    q = np.array(q, dtype=float)
    it = 0
    err_prev = math.inf
    q_prev = dq_prev = None
    alpha = 1.0
    stalls = 0
    while True:
        J = pin.computeFrameJacobian(model, data, q, fid, _LWA)[rows]
        e = p - data.oMf[fid].translation[rows]
        err = math.sqrt(float(e @ e))
        if err <= tol:
            return q, err, it, J, ""
        if err >= err_prev:
            # The last step made things worse: halve it.
            alpha *= 0.5
            if alpha < 2.0 ** -12:
                q = q_prev
                return q, err_prev, it, robot.jacobian(q), (
                    f"IK stalled {err_prev:.3g} m from the target (out of reach or at a singularity)")
            q = q_prev.copy()
            q[solved] += alpha * dq_prev
            continue
        if q_prev is not None:
            # Linear crawl towards a non-zero residual: the target is out of reach.
            stalls = stalls + 1 if err > 0.999 * err_prev else 0
            if stalls >= 5 and err > 1e-6:
                return q, err, it, J, f"IK stopped {err:.3g} m from the target making no progress (out of reach)"
        if it >= max_iter:
            return q, err, it, J, f"IK did not converge in {max_iter} steps ({err:.3g} m from the target)"
        it += 1
        dq = _solve_square(J[:, solved], e)
        biggest = max(abs(float(x)) for x in dq)
        if biggest > max_step:
            dq *= max_step / biggest
        q_prev, err_prev, dq_prev, alpha = q, err, dq, 1.0
        q = q_prev.copy()
        q[solved] += dq


def _newtontask_and_jacobian(robot: Robot, p: np.ndarray, q: np.ndarray, solved: Sequence[int], tol: float,
                 max_iter: int, max_step: float, orientation: Orientation):
    """:func:`newton_ik` on the augmented task (position and held tool axis), same safeguards."""
    solved = list(solved)
    q = np.array(q, dtype=float)
    e, J = task_and_jacobian(robot, q, p, orientation)
    err = math.sqrt(float(e @ e))
    it = 0
    while err > tol:
        if it >= max_iter:
            return q, err, it, J, f"IK did not converge in {max_iter} steps ({err:.3g} from the target)"
        it += 1
        dq = _solve_square(J[:, solved], e)
        biggest = float(np.abs(dq).max())
        if biggest > max_step:
            dq *= max_step / biggest
        alpha = 1.0
        while True:
            q_try = q.copy()
            q_try[solved] += alpha * dq
            e_try, J_try = task_and_jacobian(robot, q_try, p, orientation)
            err_try = math.sqrt(float(e_try @ e_try))
            if err_try < err:
                break
            alpha *= 0.5
            if alpha < 2.0 ** -12:
                return q, err, it, J, f"IK stalled {err:.3g} from the target (out of reach or at a singularity)"
        q, e, J, err = q_try, e_try, J_try, err_try
    return q, err, it, J, ""


def _dls_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: list[int], tol: float, max_iter: int,
            max_step: float, orientation: Orientation | None = None) -> tuple[np.ndarray, float, int, str]:
    """Levenberg-Marquardt for more solved joints than task rows, projected onto the joint limits."""
    lo, hi = robot.position_limits[solved].T
    q[solved] = np.clip(q[solved], lo, hi)
    e = task_error(robot, q, p, orientation)
    rows = e.size
    err = math.sqrt(float(e @ e))
    lam = 1e-6  # damping relative to |J|^2
    it = 0
    stalls = 0
    while err > tol and it < max_iter:
        it += 1
        Js = task_jacobian(robot, q, orientation)[:, solved]
        JJ = Js @ Js.T
        scale = max(float(np.trace(JJ)), 1e-300)
        dq = Js.T @ np.linalg.solve(JJ + lam * scale * np.eye(rows), e)
        biggest = float(np.abs(dq).max())
        if biggest > max_step:
            dq *= max_step / biggest
        alpha, accepted = 1.0, False
        for _ in range(12):
            q_try = q.copy()
            q_try[solved] = np.clip(q_try[solved] + alpha * dq, lo, hi)
            e_try = task_error(robot, q_try, p, orientation)
            err_try = math.sqrt(float(e_try @ e_try))
            if err_try < err:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            if lam < 1e3:
                lam *= 100.0
                continue
            return q, err, it, f"IK stalled {err:.3g} m from the target (out of reach or at a singularity)"
        slow = err_try > 0.999 * err
        q, e, err = q_try, e_try, err_try
        lam = max(lam / 10.0, 1e-12)
        stalls = stalls + 1 if slow else 0
        if stalls >= 5 and err > 1e-6:
            return q, err, it, f"IK stopped {err:.3g} m from the target making no progress (out of reach)"
        # A stationary point with a residual: the closest the arm gets (target out of reach).
        if err > tol and np.linalg.norm(Js.T @ e) < 1e-12 * max(np.linalg.norm(Js), 1e-12) * err:
            return q, err, it, f"IK stopped {err:.3g} m from the target at a closest posture (out of reach)"
    if err > tol:
        return q, err, it, f"IK did not converge in {max_iter} steps ({err:.3g} m from the target)"
    return q, err, it, ""


def _min_norm_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: list[int], tol: float,
                 max_iter: int, damping: float, orientation: Orientation | None = None
                 ) -> tuple[np.ndarray, float, int, str]:
    """Damped minimum-norm Newton steps, no limits: the least self-motion that reaches ``p``."""
    eye = np.eye(task_rows(robot, orientation))
    for it in range(max_iter + 1):
        e, J = task_and_jacobian(robot, q, p, orientation)
        err = math.sqrt(float(e @ e))
        if err <= tol or it == max_iter:
            break
        Js = J[:, solved]
        q[solved] += Js.T @ np.linalg.solve(Js @ Js.T + damping * eye, e)
    message = "" if err <= tol else f"IK did not converge in {max_iter} steps ({err:.3g} m from the target)"
    return q, err, it, message


def solve_ik_batch(robot: Robot, p: np.ndarray, Q: np.ndarray, iters: int = 30, damping: float = 1e-8,
                   tol: float = 1e-9, orientation: Orientation | None = None, freeze: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-norm rule of :func:`solve_ik` for many postures at once.

    Parameters
    ----------
    p : ndarray (m,)
        Target tool position, m (the same for every posture).
    Q : ndarray (S, n)
        Start postures, rad.
    orientation : Orientation, optional
        Also hold the tool axis along its direction.
    freeze : bool
        Stop stepping a posture once its task error is below 1e-11 (only the others are evaluated:
        far fewer evaluations when some starts converge slowly or never). False: every posture
        steps until all have converged (or ``iters``), as before, so results agree bit for bit.

    Returns
    -------
    Q : ndarray (S, n)
        Final postures (not checked against the joint limits).
    ok : ndarray (S,) bool
        Task error below ``tol`` (m; rad for the axis) and the held axis along, not against, its
        direction (:func:`axis_along`).
    """
    Q = np.array(Q, dtype=float)
    S = Q.shape[0]
    if S == 0:
        return Q, np.zeros(0, dtype=bool)
    rows = task_rows(robot, orientation)
    target = np.concatenate([np.asarray(p, float), np.zeros(rows - robot.m)])
    err, active = np.empty((S, rows)), np.arange(S)  # the postures still stepped
    for _ in range(iters):
        value, J = batch_task(robot, Q[active], orientation)
        err[active] = target - value
        done = np.linalg.norm(err[active], axis=1) < 1e-11
        keep = ~done if freeze else np.full(active.size, not done.all())
        active, J = active[keep], J[keep]
        if not active.size:
            break
        JJt = J @ J.transpose(0, 2, 1) + damping * np.eye(rows)
        Q[active] += (J.transpose(0, 2, 1) @ np.linalg.solve(JJt, err[active][:, :, None]))[:, :, 0]
    if active.size:  # the postures stepped last
        err[active] = target - batch_task(robot, Q[active], orientation)[0]
    ok = np.linalg.norm(err, axis=1) < tol
    ok[ok] = axis_along(robot, Q[ok], orientation)
    return Q, ok


def closest_ik(robot: Robot, p: np.ndarray, q_ref: np.ndarray, tol: float = 1e-10,
               max_iter: int = 200, seed: int = 0, starts: int = 8,
               orientation: Orientation | None = None) -> IKResult:
    """The posture reaching ``p`` (m,) closest to ``q_ref`` (n,) (a local minimum of ``|q - q_ref|``).

    Gauss-Newton on the tool constraint with a null-space step towards ``q_ref``: for a redundant
    arm this slides along the self-motion to the (locally) nearest posture; for a non-redundant
    arm it is plain IK from ``q_ref``. Starts from ``q_ref``, then from seeded random postures
    when that fails; among successful starts the closest result wins.
    """
    p = np.asarray(p, dtype=float).reshape(-1)
    q_ref = np.asarray(q_ref, dtype=float).reshape(-1)
    rng = np.random.default_rng(seed)
    lo, hi = robot.sampling_range()
    best: IKResult | None = None
    for k in range(starts):
        q0 = q_ref.copy() if k == 0 else rng.uniform(lo, hi)
        res = solve_ik(robot, p, q0, tol=tol, max_iter=max_iter, orientation=orientation)
        if not res.success:
            continue
        q = res.q
        for _ in range(max_iter):
            J = task_jacobian(robot, q, orientation)
            Jp = np.linalg.pinv(J)
            null = (np.eye(robot.n) - Jp @ J) @ (q_ref - q)
            if np.linalg.norm(null) < 1e-12:
                break
            q_new = np.clip(q + 0.5 * null, robot.position_limits[:, 0], robot.position_limits[:, 1])
            r = solve_ik(robot, p, q_new, tol=tol, max_iter=max_iter, orientation=orientation)
            if not r.success or np.linalg.norm(r.q - q_ref) >= np.linalg.norm(q - q_ref) - 1e-14:
                break
            q = r.q
        err = float(np.linalg.norm(p - robot.position(q)))
        cand = IKResult(q=q, success=True, error_m=err, iterations=res.iterations)
        if best is None or np.linalg.norm(q - q_ref) < np.linalg.norm(best.q - q_ref):
            best = cand
        if k == 0:
            break
    if best is None:
        return IKResult(q=q_ref.copy(), success=False, error_m=float(np.linalg.norm(p - robot.position(q_ref))),
                        iterations=max_iter, message=f"no IK solution found from {starts} starts")
    return best


