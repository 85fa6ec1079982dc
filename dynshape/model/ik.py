"""Position inverse kinematics on Pinocchio numerics (``robot.position`` / ``robot.jacobian``).

The planners split the joints of a redundant arm (n joints, task dimension m < n) into *free*
joints, the r = n - m redundancy coordinates that a search sets, and *solved* joints, the m joints
that IK computes so that the tool reaches a point. With exactly m solved joints the Jacobian is
square and IK is plain Newton (with step control); the seed decides the branch (e.g. elbow up or
down of a planar 2R remainder), which is how the planners keep joint angles continuous from one
path point to the next. With more solved joints than m (full IK of a redundant arm) the step is
damped least squares and the joint limits are enforced by projection.

Branches are told apart by the sign of ``det J_s`` (the square Jacobian of the solved joints):
it can only change through a singularity, so it is the elbow sign of a 2R remainder.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
import math

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError, InfeasibleError
from dynshape.model.robot import Robot

__all__ = [
    "jacobian_derivative",
    "IKResult",
    "solve_ik",
    "ik_branches",
    "closest_ik",
    "branch_sign",
    "default_free_joints",
    "solved_joints",
    "check_reachable",
    "require_reachable",
    "limit_violation",
    "newton_ik",
    "unreachable_message",
]

_TWO_PI = 2.0 * np.pi
_LIMIT_TOL = 1e-12  # rad: rounding slack when testing joint limits
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK solve.

    Attributes
    ----------
    q : ndarray (n,)
        Final posture, rad (m for prismatic joints); the best iterate when ``success`` is False.
    success : bool
        Tool within ``tol`` of the target and every joint inside its limits.
    error_m : float
        Distance from the tool to the target, m.
    iterations : int
        Newton / damped least-squares steps taken.
    message : str
        Why it failed (empty on success), e.g. which joint left its limits.
    """

    q: np.ndarray
    success: bool
    error_m: float
    iterations: int
    message: str = ""


def default_free_joints(robot: Robot) -> list[int]:
    """The first ``r = n - m`` joints: the planners' default redundancy coordinates."""
    return list(range(robot.n - robot.m))


def solved_joints(robot: Robot, free: Sequence[int] | None) -> list[int]:
    """The joints IK solves for: all joints not in ``free`` (sorted)."""
    if free is None:
        return list(range(robot.n))
    key = tuple(free)
    try:
        return list(_solved_cached(robot.n, robot.m, key))
    except (TypeError, ValueError):
        pass
    for j in key:
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < robot.n:
            raise DynshapeError(f"free joint index {j!r} is not a joint of robot '{robot.name}' (0..{robot.n - 1})")
    raise DynshapeError(f"{len(set(key))} free joints leave {robot.n - len(set(key))} joints to solve for a "
                        f"{robot.m}-D tool position; at most {robot.n - robot.m} joints can be free")


@lru_cache(maxsize=256)
def _solved_cached(n: int, m: int, free: tuple) -> tuple[int, ...]:
    if any(isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < n for j in free):
        raise ValueError("bad joint index")
    solved = tuple(j for j in range(n) if j not in set(free))
    if len(solved) < m:
        raise ValueError("too many free joints")
    return solved


def limit_violation(robot: Robot, q: np.ndarray, joints: Sequence[int] | None = None) -> str:
    """A one-line description of the first joint outside its limits, or ``""``."""
    lo, hi = robot.position_limits.T
    for j in range(robot.n) if joints is None else joints:
        if q[j] < lo[j] - _LIMIT_TOL or q[j] > hi[j] + _LIMIT_TOL:
            unit, scale = ("deg", 180.0 / np.pi) if robot.kinds[j] == "R" else ("m", 1.0)
            return (f"joint '{robot.joint_names[j]}' at {q[j] * scale:.2f} {unit} is outside its limits "
                    f"[{lo[j] * scale:.2f}, {hi[j] * scale:.2f}] {unit}")
    return ""


def branch_sign(robot: Robot, q: np.ndarray, free: Sequence[int] | None = None) -> int:
    """Sign of ``det J_s`` at ``q`` (+1, -1, 0 at a singularity); ``free`` defaults to the first n - m.

    ``J_s`` (m, m) is the Jacobian of the solved joints; its sign labels the IK branch.
    """
    free = default_free_joints(robot) if free is None else free
    solved = solved_joints(robot, free)
    if len(solved) != robot.m:
        raise DynshapeError("branch_sign needs exactly m solved joints")
    return int(np.sign(np.linalg.det(robot.jacobian(q)[:, solved])))


def _wrap_into_limits(robot: Robot, q: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """Shift revolute angles outside their limits by multiples of 2 pi into them, when possible.

    Only for seed-independent solves (branch enumeration, reachability): the shifted posture is
    physically the same, but it is not continuous with a seed.
    """
    q = q.copy()
    lo, hi = robot.position_limits.T
    for j in joints:
        if robot.kinds[j] != "R" or lo[j] - _LIMIT_TOL <= q[j] <= hi[j] + _LIMIT_TOL:
            continue
        k = np.ceil((lo[j] - q[j]) / _TWO_PI - 1e-12)
        shifted = q[j] + k * _TWO_PI
        if shifted <= hi[j] + _LIMIT_TOL:
            q[j] = shifted
    return q


def _solve_square(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small square ``A``; least squares when ``A`` is singular."""
    if A.shape == (2, 2):
        # Cramer's rule: LAPACK call overhead dominates for 2 x 2 in the planners' inner loop.
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        if abs(det) > 1e-14 * max(float(np.abs(A).max()) ** 2, 1e-300):
            return np.array([A[1, 1] * b[0] - A[0, 1] * b[1], A[0, 0] * b[1] - A[1, 0] * b[0]]) / det
    else:
        try:
            x = np.linalg.solve(A, b)
            if np.all(np.isfinite(x)):
                return x
        except np.linalg.LinAlgError:
            pass
    return np.linalg.lstsq(A, b, rcond=None)[0]


def solve_ik(robot: Robot, p: np.ndarray, q_seed: np.ndarray, free: Sequence[int] | None = None,
             tol: float = 1e-10, max_iter: int = 50, max_step: float = 0.5) -> IKResult:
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
        Joints held at their seed values (the redundancy coordinates). None: all joints are solved
        (damped least squares, joint limits enforced by projection).
    tol : float
        Tool position tolerance, m.
    max_iter : int
        Maximum number of steps.
    max_step : float
        Largest change of any joint in one step, rad; longer Newton steps are scaled down.

    Returns
    -------
    IKResult
        ``success`` is False (with a message) when the tolerance is not met or when the solution
        lies outside the joint limits. Square solves (exactly m solved joints) are plain Newton
        and neither clip nor wrap joints, so the result stays on the seed's branch and
        continuous with the seed.
    """
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape != (robot.m,):
        raise DynshapeError(f"IK target has {p.size} coordinates, robot '{robot.name}' has a {robot.m}-D task")
    q = np.array(q_seed, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"IK seed has {q.size} joint values, robot '{robot.name}' has {robot.n}")
    solved = solved_joints(robot, free)
    if len(solved) == robot.m:
        q, err, it, _, message = newton_ik(robot, p, q, solved, tol=tol, max_iter=max_iter, max_step=max_step)
    else:
        q, err, it, message = _dls_ik(robot, p, q, solved, tol, max_iter, max_step)
    success = err <= tol
    if success:
        message = limit_violation(robot, q, solved)
        success = not message
    return IKResult(q=q, success=success, error_m=err, iterations=it, message=message)


def newton_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: Sequence[int], tol: float = 1e-10,
              max_iter: int = 50, max_step: float = 0.5) -> tuple[np.ndarray, float, int, np.ndarray, str]:
    """Square Newton solve for the ``solved`` joints (exactly m of them); no argument checks.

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
        The tool Jacobian at the returned ``q``.
    message : str
        Empty when ``error_m <= tol``.
    """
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
                return q, err_prev, it, _jac(robot, q), (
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


def _as_slice(idx: list[int]) -> slice | list[int]:
    """A slice for contiguous indices (cheaper than fancy indexing in the inner loops)."""
    if idx and idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return idx


def _jac(robot: Robot, q: np.ndarray) -> np.ndarray:
    return pin.computeFrameJacobian(robot.model, robot.data, q, robot.frame_id, _LWA)[robot.rows]


def _dls_ik(robot: Robot, p: np.ndarray, q: np.ndarray, solved: list[int], tol: float, max_iter: int,
            max_step: float) -> tuple[np.ndarray, float, int, str]:
    """Levenberg-Marquardt for more solved joints than m, projected onto the joint limits."""
    lo, hi = robot.position_limits[solved].T
    q[solved] = np.clip(q[solved], lo, hi)
    e = p - robot.position(q)
    err = math.sqrt(float(e @ e))
    lam = 1e-6  # damping relative to |J|^2
    it = 0
    stalls = 0
    while err > tol and it < max_iter:
        it += 1
        Js = robot.jacobian(q)[:, solved]
        JJ = Js @ Js.T
        scale = max(float(np.trace(JJ)), 1e-300)
        dq = Js.T @ np.linalg.solve(JJ + lam * scale * np.eye(robot.m), e)
        biggest = float(np.abs(dq).max())
        if biggest > max_step:
            dq *= max_step / biggest
        alpha, accepted = 1.0, False
        for _ in range(12):
            q_try = q.copy()
            q_try[solved] = np.clip(q_try[solved] + alpha * dq, lo, hi)
            e_try = p - robot.position(q_try)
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


def _seed_values(robot: Robot, j: int, count: int) -> np.ndarray:
    lo, hi = robot.position_limits[j]
    if robot.kinds[j] == "R":
        lo, hi = max(lo, -np.pi), min(hi, np.pi)
    elif not (np.isfinite(lo) and np.isfinite(hi)):
        lo, hi = max(lo, -1.0), min(hi, 1.0)
    return lo + (hi - lo) * (np.arange(count) + 0.5) / count


def _same_posture(robot: Robot, a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    d = a - b
    rev = np.array(robot.kinds) == "R"
    d[rev] = (d[rev] + np.pi) % _TWO_PI - np.pi
    return bool(np.abs(d).max() <= tol)


def ik_branches(robot: Robot, p: np.ndarray, q_free: np.ndarray, free: Sequence[int] | None = None,
                tol: float = 1e-10, seeds_per_joint: int = 3, max_iter: int = 50) -> list[np.ndarray]:
    """The distinct IK solutions of the solved joints for fixed free joints.

    Parameters
    ----------
    p : ndarray (m,)
        Target tool position, m.
    q_free : ndarray (r,) or (n,)
        Values of the free joints, rad (or a full posture whose free entries are used).
    free : sequence of int, optional
        The free joints; default the first ``r = n - m`` (exactly m joints are solved).
    seeds_per_joint : int
        Newton is started from ``seeds_per_joint ** m`` deterministic seeds (a grid over the
        solved joints' ranges, at most [-pi, pi]).

    Returns
    -------
    list of ndarray (n,)
        Solutions inside the joint limits (revolute angles shifted by 2 pi into the limits where
        possible), duplicates removed, sorted by branch sign (+1 first) then joint values.
        Empty when the point cannot be reached with these free joints.
    """
    free = default_free_joints(robot) if free is None else list(free)
    solved = solved_joints(robot, free)
    if len(solved) != robot.m:
        raise DynshapeError(f"ik_branches needs exactly {robot.m} solved joints, got {len(solved)}")
    q_free = np.asarray(q_free, dtype=float).reshape(-1)
    base = robot.mid_configuration()
    if q_free.size == robot.n:
        base[free] = q_free[free]
    elif q_free.size == len(free):
        base[free] = q_free
    else:
        raise DynshapeError(f"q_free must have {len(free)} (free) or {robot.n} joint values, got {q_free.size}")
    grids = np.meshgrid(*[_seed_values(robot, j, seeds_per_joint) for j in solved], indexing="ij")
    seeds = np.column_stack([g.ravel() for g in grids])
    found: list[np.ndarray] = []
    for s in seeds:
        q0 = base.copy()
        q0[solved] = s
        res = solve_ik(robot, p, q0, free=free, tol=tol, max_iter=max_iter)
        q = res.q
        if not res.success:
            if res.error_m > tol:
                continue
            q = _wrap_into_limits(robot, q, solved)
            if limit_violation(robot, q, solved):
                continue
        if not any(_same_posture(robot, q, f, 1e-6) for f in found):
            found.append(q)
    signs = [branch_sign(robot, q, free) for q in found]
    order = sorted(range(len(found)), key=lambda i: (-signs[i], tuple(found[i][solved])))
    return [found[i] for i in order]


def closest_ik(robot: Robot, p: np.ndarray, q_ref: np.ndarray, tol: float = 1e-10,
               max_iter: int = 200, seed: int = 0, starts: int = 8) -> IKResult:
    """The posture reaching ``p`` (m,) closest to ``q_ref`` (n,) (a local minimum of ``|q - q_ref|``).

    Gauss-Newton on the tool constraint with a null-space step towards ``q_ref``: for a redundant
    arm this slides along the self-motion to the (locally) nearest posture; for a non-redundant
    arm it is plain IK from ``q_ref``. Starts from ``q_ref``, then from seeded random postures
    when that fails; among successful starts the closest result wins.
    """
    p = np.asarray(p, dtype=float).reshape(-1)
    q_ref = np.asarray(q_ref, dtype=float).reshape(-1)
    rng = np.random.default_rng(seed)
    lo, hi = _finite_limits(robot)
    best: IKResult | None = None
    for k in range(starts):
        q0 = q_ref.copy() if k == 0 else rng.uniform(lo, hi)
        res = solve_ik(robot, p, q0, tol=tol, max_iter=max_iter)
        if not res.success:
            continue
        q = res.q
        for _ in range(max_iter):
            J = robot.jacobian(q)
            Jp = np.linalg.pinv(J)
            null = (np.eye(robot.n) - Jp @ J) @ (q_ref - q)
            if np.linalg.norm(null) < 1e-12:
                break
            q_new = np.clip(q + 0.5 * null, robot.position_limits[:, 0], robot.position_limits[:, 1])
            r = solve_ik(robot, p, q_new, tol=tol, max_iter=max_iter)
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


def _finite_limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = robot.position_limits.T
    return np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)


def _reach_bound(robot: Robot) -> tuple[np.ndarray, float]:
    """Joint 1's origin (task coordinates) and an upper bound of the tool's distance from it, m.

    For an all-revolute chain the distances between consecutive joint origins (and from the last
    joint to the tool) do not depend on q, so their sum bounds the reach; a point beyond it needs
    no IK to be declared out of reach. Infinite with prismatic joints.
    """
    if any(k != "R" for k in robot.kinds):
        return np.zeros(robot.m), math.inf
    q0 = np.zeros(robot.n)
    pin.forwardKinematics(robot.model, robot.data, q0)
    pin.updateFramePlacement(robot.model, robot.data, robot.frame_id)
    origins = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
    origins.append(robot.data.oMf[robot.frame_id].translation.copy())
    reach = float(sum(np.linalg.norm(b - a) for a, b in zip(origins[:-1], origins[1:])))
    return origins[0][robot.rows], reach * (1 + 1e-9) + 1e-12


def check_reachable(robot: Robot, points: np.ndarray, seed: int = 0, starts: int = 8,
                    tol: float = 1e-9) -> list[int]:
    """Indices of the points (P, m) that no posture inside the joint limits reaches.

    Points beyond the chain's total length are rejected at once; the others get multi-start full
    IK (damped least squares projected onto the joint limits): the previous point's solution
    first (points along a path are close), then the mid configuration, then seeded uniform random
    postures, ``starts`` in all.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    rng = np.random.default_rng(seed)
    lo, hi = _finite_limits(robot)
    base, reach = _reach_bound(robot)
    randoms = rng.uniform(lo, hi, size=(max(starts, 1), robot.n))
    last: np.ndarray | None = None
    bad: list[int] = []
    for i, p in enumerate(points):
        if np.linalg.norm(p - base) > reach:
            bad.append(i)
            continue
        seeds = ([] if last is None else [last]) + [robot.mid_configuration()] + list(randoms)
        for q0 in seeds[:starts]:
            res = solve_ik(robot, p, q0, tol=tol, max_iter=100)
            if res.success:
                last = res.q
                break
        else:
            bad.append(i)
    return bad


def require_reachable(robot: Robot, points: np.ndarray, seed: int = 0) -> None:
    """Raise :class:`InfeasibleError` naming the first path point (0-based) out of reach."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    bad = check_reachable(robot, points, seed=seed)
    if bad:
        raise InfeasibleError(unreachable_message(robot, points, bad))


def unreachable_message(robot: Robot, points: np.ndarray, bad: Sequence[int]) -> str:
    """``"path point 3 at (x, y) is out of reach of robot 'name' ..."`` for the first bad index."""
    i = bad[0]
    coords = ", ".join(f"{c:.4g}" for c in points[i])
    more = f" ({len(bad) - 1} more: {', '.join(str(b) for b in bad[1:])})" if len(bad) > 1 else ""
    return (f"path point {i} at ({coords}) m is out of reach of robot '{robot.name}' "
            f"(no IK solution inside the joint limits){more}")


def jacobian_derivative(robot: Robot, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Time derivative of the tool position Jacobian ``dJ/dt`` at ``(q, qd)``, shape (m, n).

    Pinocchio's ``getFrameJacobianTimeVariation`` in the LOCAL_WORLD_ALIGNED frame.
    """
    pin.computeJointJacobiansTimeVariation(robot.model, robot.data, q, qd)
    pin.updateFramePlacement(robot.model, robot.data, robot.frame_id)
    dJ = pin.getFrameJacobianTimeVariation(robot.model, robot.data, robot.frame_id,
                                           pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    return dJ[robot.rows, :].copy()
