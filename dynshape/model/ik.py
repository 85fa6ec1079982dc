"""Position inverse kinematics and resolved rates, on Pinocchio numerics.

One solver, :func:`solve_ik`, with the three step rules its callers need, all run by the Newton
core (:func:`dynshape.model.newton.newton`, which holds the safeguards):

* **square Newton** when exactly m joints are solved (the others, the *free* joints, held at the
  seed): the seed decides the IK branch, no clipping or wrapping, so the result stays continuous
  with the seed (the randomized planner's inner loop uses the lean :func:`newton_ik` directly);
* **damped least squares projected onto the joint limits** (``limits=True``, the default, with
  more solved joints than m): full IK of a redundant arm that must stay inside its limits;
* **minimum-norm Newton** (``limits=False``): damped pseudo-inverse steps that move a redundant
  arm as little as possible along its self-motion (path tracking, initial guesses).

:func:`solve_ik_batch` is the minimum-norm rule for many postures at once
(:func:`dynshape.model.newton.newton_batch` on the CasADi mirror mapped over the batch). Every
solver takes an ``orientation`` (a tool axis held along a direction: two more task rows,
:mod:`dynshape.model.task_space`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.model.limits import limit_violation
from dynshape.model.newton import (CONVERGED, CRAWLING, MAX_ITER, NO_DESCENT, SINGULAR, STATIONARY, BatchMinNormStep,
                                   LevenbergMarquardt, MinNormStep, NewtonResult, Safeguards, SquareStep, as_index,
                                   newton, newton_batch)
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot
from dynshape.model.task_space import batch_task, task_at, task_jacobian, task_rows

__all__ = ["IKResult", "axis_along", "solve_ik", "newton_ik", "solve_ik_batch", "closest_ik", "solved_joints",
           "ik_message"]

# The safeguards of each step rule (dynshape.model.newton.Safeguards): square Newton halves a
# failing step up to 12 times and, on the position task, gives up on a crawl; the projected
# Levenberg-Marquardt halves up to 11 times and also stops at a stationary point; the
# minimum-norm rule takes every step as it comes (it is started near a solution).
_SQUARE_STEP = SquareStep()
_SQUARE = Safeguards()
_SQUARE_AXIS = Safeguards(stalls=None)
_LIMITED = Safeguards(halvings=11, stationary=True)
_EVERY_STEP = Safeguards(max_step=None, halvings=None, stalls=None)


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
    else:
        if limits:  # damped least squares projected onto the limits
            step, guard = LevenbergMarquardt(), replace(_LIMITED, max_step=max_step)
            box = robot.position_limits[solved].T
        else:
            step, guard, box = MinNormStep(damping), _EVERY_STEP, None
        r = newton(task_at(robot, p, orientation), q, step, solved, tol=tol, max_iter=max_iter, guard=guard,
                   limits=box)
        q, err, it, message = r.q, r.error, r.iterations, ik_message(r, max_iter, orientation)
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


def ik_message(result: NewtonResult, max_iter: int, orientation: Orientation | None = None) -> str:
    """Why an IK solve failed, one line (empty when it converged).

    The distance carries its unit (m) only for a position task; with a held tool axis the error
    mixes metres and radians.
    """
    status = result.status
    if status == CONVERGED:
        return ""
    where = f"{result.error:.3g}{' m' if orientation is None else ''} from the target"
    if status == MAX_ITER:
        return f"IK did not converge in {max_iter} steps ({where})"
    return {NO_DESCENT: f"IK stalled {where} (out of reach or at a singularity)",
            CRAWLING: f"IK stopped {where} making no progress (out of reach)",
            STATIONARY: f"IK stopped {where} at a closest posture (out of reach)",
            SINGULAR: f"IK stopped {where} at a singular task Jacobian"}[status]


def newton_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: Sequence[int], tol: float = 1e-10,
              max_iter: int = 50, max_step: float = 0.5, orientation: Orientation | None = None
              ) -> tuple[np.ndarray, float, int, np.ndarray, str]:
    """Square Newton solve for the ``solved`` joints (exactly m, or m + 2 with ``orientation``).

    The lean solve behind :func:`solve_ik` for the planners' inner loop
    (:func:`dynshape.model.newton.newton` with :class:`~dynshape.model.newton.SquareStep`): one
    Pinocchio call per iteration gives both the tool position and the Jacobian. A step that does
    not reduce the error is halved (up to 12 times); steps are scaled so that no joint moves more
    than ``max_step``; without an orientation the solve gives up on a crawl (less than 0.1 % per
    step five times running, above 1e-6 m). Joint limits are not checked here.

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
    guard = _SQUARE if orientation is None else _SQUARE_AXIS
    if max_step != guard.max_step:
        guard = replace(guard, max_step=max_step)
    cols = as_index(solved) if orientation is None else list(solved)
    r = newton(task_at(robot, p, orientation), q, _SQUARE_STEP, cols, tol=tol, max_iter=max_iter, guard=guard)
    return r.q, r.error, r.iterations, r.J, ik_message(r, max_iter, orientation)


def solve_ik_batch(robot: Robot, p: np.ndarray, Q: np.ndarray, iters: int = 30, damping: float = 1e-8,
                   tol: float = 1e-9, orientation: Orientation | None = None, freeze: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The minimum-norm rule of :func:`solve_ik` for many postures at once.

    :func:`dynshape.model.newton.newton_batch` on the CasADi mirror mapped over the batch
    (:func:`~dynshape.model.task_space.batch_task`), every step taken as it is.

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
    rows = task_rows(robot, orientation)
    target = np.concatenate([np.asarray(p, float), np.zeros(rows - robot.m)])

    def task(Qs: np.ndarray, _: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        value, J = batch_task(robot, Qs, orientation)
        return target - value, J

    Q, error, _ = newton_batch(task, Q, BatchMinNormStep(damping), stop_tol=1e-11, max_iter=iters, freeze=freeze)
    ok = error < tol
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


