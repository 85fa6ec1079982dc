"""Redundancy: free joints, IK branches and the distinct postures that reach a point.

The planners split the joints of a redundant arm (n joints, task dimension m < n) into *free*
joints, the r = n - m redundancy coordinates that a search sets, and *solved* joints, the m joints
that IK computes so that the tool reaches a point. With exactly m solved joints the Jacobian is
square and IK is plain Newton; the seed decides the branch (e.g. elbow up or down of a planar 2R
remainder), which is how the planners keep joint angles continuous from one path point to the
next.

**Which joints are free**: :func:`dynshape.model.free_joints.choose_free_joints` (the paper's
first n - m where they work, a well-conditioned subset otherwise); :func:`default_free_joints`
is the paper's convention.

**Branches** (:func:`branch_key`). The solutions of the solved joints for fixed free joints are
told apart by a key of signs: the sign of ``det J_s`` (the square Jacobian of the solved joints),
which changes only through a singularity (for a 2R remainder it is the elbow sign, the paper's
two branches), and, for a remainder of three or more joints on a 3-D position task, the sign of
the *elbow factor* ``(p - o_b) . J_c`` of the second and third solved joints ``b < c``: whether
joint ``c`` moves the tool away from joint ``b``'s origin (``d |p - o_b|^2 / d q_c / 2``). For an
anthropomorphic remainder (``b``'s and ``c``'s axes parallel, or ``o_b`` on ``a``'s axis: a
spherical shoulder, as on UR and Panda-like arms; :func:`elbow_is_exact`) it vanishes only at the
elbow singularity, so the two signs separate the four shoulder x elbow solutions. On other
geometries it is a chart label that can flip along a continuous motion.

**Wide joints** (:func:`wide_joints`, :func:`nearest_turn`). A revolute joint whose limits span
more than one turn (UR arms: +-2 pi) reaches every angle twice. Angles of such joints are chosen
modulo 2 pi nearest a reference posture (the previous one on a path, the mid configuration for a
fresh start), so that consecutive postures never differ by a turn and the spline through them
stays inside the limits.

**The self-motion** (:func:`nearest_on_task`, :func:`held_motion`): moves that keep a task
(``task(q, p) -> (residual, J)``, e.g. the tool position and a held axis) met by minimum-norm
Newton, with no joint singled out as free, so that a free joint's fold (where it turns back along
the self-motion) is no boundary.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from dynshape.errors import DynshapeError
from dynshape.model.angles import TWO_PI, shift_into_limits, wrap_angle
from dynshape.model.ik import newton_ik, solved_joints
from dynshape.model.limits import limit_violation
from dynshape.model.newton import MinNormStep, Safeguards, Task, newton, solve_square
from dynshape.model.robot import Robot


__all__ = ["default_free_joints", "branch_sign", "branch_key", "det_sign", "elbow_pair", "elbow_sign", "elbow_is_exact",
           "ik_branches", "branch_solutions", "same_posture", "wide_joints", "nearest_turn",
           "one_turn_range", "nearest_on_task", "self_motion_descent", "held_motion"]

# A joint range counts as more than one turn only beyond this slack: URDFs spell pi with ten
# digits (3.141592654 > pi), and such a +-pi joint must keep its exact paper behaviour.
_TURN_SLACK = 1e-6
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_PSEUDO_INVERSE = MinNormStep(0.0)
_EVERY_STEP = Safeguards(max_step=None, halvings=None, stalls=None)


# --- free joints: the paper's default -----------------------------------------------------------

def default_free_joints(robot: Robot) -> list[int]:
    """The first ``r = n - m`` joints: the paper's redundancy coordinates (planar arms)."""
    return list(range(robot.n - robot.m))


# --- wide joints ---------------------------------------------------------------------------------

def wide_joints(robot: Robot) -> list[int]:
    """Revolute joints whose limits span more than one turn (every angle is reached twice)."""
    lo, hi = robot.position_limits.T
    return [j for j in range(robot.n) if robot.kinds[j] == "R" and hi[j] - lo[j] > TWO_PI + _TURN_SLACK]


def nearest_turn(q: np.ndarray, ref: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """``q`` (n,) with the angles of ``joints`` shifted by multiples of 2 pi nearest ``ref`` (n,).

    The physical posture is unchanged; only the representative of each angle is chosen. The
    caller checks the limits: a nearest representative outside them is a genuine limit problem
    (reaching the other representative would take a turn of the joint).
    """
    if not joints:
        return q
    q = q.copy()
    j = list(joints)
    q[j] += TWO_PI * np.round((ref[j] - q[j]) / TWO_PI)
    return q


def one_turn_range(robot: Robot, joints: Sequence[int]) -> np.ndarray:
    """Sampling range of ``joints``, (len, 2): the limits, at most one turn about their midpoint.

    Drawing a wide joint over both of its turns would draw every posture twice and start
    searches a turn away from the mid configuration, from where the spline can leave the limits.
    """
    lo, hi = robot.sampling_range()
    out = np.column_stack([lo, hi])[list(joints)].copy()
    for i, j in enumerate(joints):
        if robot.kinds[j] == "R" and out[i, 1] - out[i, 0] > TWO_PI + _TURN_SLACK:
            mid = 0.5 * (out[i, 0] + out[i, 1])
            out[i] = [mid - np.pi, mid + np.pi]
    return out


# --- branches ------------------------------------------------------------------------------------

def branch_sign(robot: Robot, q: np.ndarray, free: Sequence[int] | None = None) -> int:
    """Sign of ``det J_s`` at ``q`` (+1, -1, 0 at a singularity); ``free`` defaults to the first n - m.

    ``J_s`` (m, m) is the Jacobian of the solved joints; its sign labels the IK branch of a 2R
    remainder. :func:`branch_key` is the full label.
    """
    free = default_free_joints(robot) if free is None else free
    solved = solved_joints(robot, free)
    if len(solved) != robot.m:
        raise DynshapeError("branch_sign needs exactly m solved joints")
    return int(np.sign(np.linalg.det(robot.jacobian(q)[:, solved])))


def elbow_pair(robot: Robot, solved: Sequence[int]) -> tuple[int, int] | None:
    """The joints ``(b, c)`` of the elbow factor of :func:`branch_key`, or None (no elbow sign).

    The second and third solved joints (chain order) when the task has a 3-D position and at
    least three joints are solved, both revolute: the shoulder-pitch / elbow pair of an
    anthropomorphic remainder. None for planar tasks, whose 2R remainders ``det J_s`` labels alone.
    """
    s = sorted(solved)
    if robot.m != 3 or len(s) < 3 or robot.kinds[s[1]] != "R" or robot.kinds[s[2]] != "R":
        return None
    return s[1], s[2]


def _sign(x: float, scale: float) -> int:
    # Zero within rounding of the terms' size: a singular posture has no branch.
    return 0 if abs(x) <= 1e-12 * scale else (1 if x > 0 else -1)


def det_sign(A: np.ndarray) -> int:
    """Sign of ``det A`` (+1, -1, 0) for a small square ``A``; Cramer's rule for 2 x 2 (inner loops)."""
    if A.shape == (2, 2):
        d = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    else:
        d = np.linalg.det(A)
    return 1 if d > 0 else (-1 if d < 0 else 0)


def branch_key(robot: Robot, q: np.ndarray, solved: Sequence[int], J: np.ndarray | None = None,
               pair: tuple[int, int] | None | str = "auto") -> tuple[int, ...]:
    """The IK branch of posture ``q`` (n,) for the ``solved`` joints, a tuple of signs (+1, -1, 0).

    Parameters
    ----------
    solved : sequence of int
        The solved joints; ``J[:, solved]`` must be square.
    J : ndarray (m_eff, n), optional
        The task Jacobian at ``q`` (rows = task equations, the first m the tool position's;
        default the tool position Jacobian). A position + held-axis task passes its augmented
        Jacobian here: ``det J_s`` is then that of the m + 2 solved joints.
    pair : (b, c), None or "auto"
        Joints of the elbow factor (module docstring); ``"auto"``: :func:`elbow_pair`; None:
        the key is ``det J_s``'s sign alone.

    Returns
    -------
    tuple of int
        ``(sign det J_s,)`` or ``(sign det J_s, sign (p - o_b) . J_c)``. A zero entry means a
        singular posture (no branch).
    """
    q = np.asarray(q, dtype=float)
    solved = list(solved)
    if J is None:
        J = robot.jacobian(q)
    key = (det_sign(J[:, solved]),)
    if pair == "auto":
        pair = elbow_pair(robot, solved)
    if pair is None:
        return key
    # The elbow factor needs the 3-D position rows only: the first three of any task Jacobian.
    return key + (elbow_sign(robot, q, pair, J[:3] if robot.m == 3 else None),)


def elbow_sign(robot: Robot, q: np.ndarray, pair: tuple[int, int], Jp: np.ndarray | None = None) -> int:
    """Sign of the elbow factor ``(p - o_b) . J_c`` at ``q`` (module docstring); 0 when singular.

    ``Jp`` (3, n), the tool's position Jacobian at ``q``, saves a Pinocchio call when known.
    """
    b, c = pair
    model, data, fid = robot.model, robot.data, robot.frame_id
    if Jp is None:
        Jp = pin.computeFrameJacobian(model, data, q, fid, _LWA)[:3]  # also places the joints
    else:
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)
    r = data.oMf[fid].translation - data.oMi[b + 1].translation
    jc = Jp[:, c]
    return _sign(float(r @ jc), float(np.linalg.norm(r) * np.linalg.norm(jc)) + 1e-300)


def elbow_is_exact(robot: Robot, q: np.ndarray, solved: Sequence[int], tol: float = 1e-9) -> bool:
    """Whether the elbow factor of :func:`branch_key` is a true branch invariant at ``q`` (n,).

    With solved joints ``a < b < c`` (``(b, c)`` = :func:`elbow_pair`) it is when ``b``'s origin
    lies on ``a``'s axis (a spherical shoulder: ``|p - o_b|`` then depends on ``q_c`` and the free
    joints alone, so its slope in ``q_c`` changes sign only where ``J_s`` is singular) or when
    ``b``'s and ``c``'s axes are parallel (a planar elbow, UR-like). True without an elbow factor
    (``det J_s`` alone is always exact).
    """
    pair = elbow_pair(robot, solved)
    if pair is None:
        return True
    a, (b, c) = sorted(solved)[0], pair
    model, data = robot.model, robot.data
    J6 = pin.computeJointJacobians(model, data, np.asarray(q, dtype=float))  # world frame, origins in oMi
    z = J6[3:]  # revolute joints: the world axis of each
    za, zb, zc = (z[:, j] / max(np.linalg.norm(z[:, j]), 1e-300) for j in (a, b, c))
    ob_oa = data.oMi[b + 1].translation - data.oMi[a + 1].translation
    return bool(np.linalg.norm(np.cross(ob_oa, za)) <= tol or np.linalg.norm(np.cross(zb, zc)) <= tol)


def _seed_values(robot: Robot, j: int, count: int) -> np.ndarray:
    lo, hi = robot.sampling_range()
    lo, hi = lo[j], hi[j]
    if robot.kinds[j] == "R":
        lo, hi = max(lo, -np.pi), min(hi, np.pi)
    return lo + (hi - lo) * (np.arange(count) + 0.5) / count


def same_posture(robot: Robot, a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    """Whether two postures agree within ``tol`` (max-abs, revolute angles modulo 2 pi)."""
    d = a - b
    rev = np.array(robot.kinds) == "R"
    d[rev] = wrap_angle(d[rev])
    return bool(np.abs(d).max() <= tol)


def branch_solutions(robot: Robot, p: np.ndarray, base: np.ndarray, solved: list[int], tol: float = 1e-10,
                     seeds_per_joint: int = 3, max_iter: int = 50):
    """Generator of the IK solutions (with repeats) from :func:`ik_branches`' seed grid, in order.

    ``base`` (n,) holds the free joints. Each solution is inside the limits, wide joints at the
    turn nearest ``base``. A caller that needs one solution on a given branch stops early.
    """
    wide = [j for j in wide_joints(robot) if j in set(solved)]
    grids = np.meshgrid(*[_seed_values(robot, j, seeds_per_joint) for j in solved], indexing="ij")
    seeds = np.column_stack([g.ravel() for g in grids])
    for s in seeds:
        q0 = base.copy()
        q0[solved] = s
        # The square rule of solve_ik, without its argument checks (the planners' inner loop).
        q, err, _, _, _ = newton_ik(robot, p, q0, solved, tol=tol, max_iter=max_iter)
        if err > tol:
            continue
        # A wide joint's turn nearest the mid configuration is inside its limits (they span
        # more than a turn about the mid): fresh postures start there.
        q = nearest_turn(q, base, wide)
        if limit_violation(robot, q, solved):
            q = shift_into_limits(robot, q, solved)
            if limit_violation(robot, q, solved):
                continue
        yield q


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
        solved joints' ranges, at most [-pi, pi]). The 3^3 grid finds all four solutions of the
        UR5's and the 7-joint arms' 3-joint remainders as often as a 7^3 grid does
        (``tests/test_redundancy.py``).

    Returns
    -------
    list of ndarray (n,)
        Solutions inside the joint limits, duplicates removed, sorted by :func:`branch_key`
        (descending: ``(+1, +1)`` first) then joint values. Revolute angles are shifted by 2 pi
        into the limits where possible, and wide joints (:func:`wide_joints`) to the turn nearest
        the mid configuration. Empty when the point cannot be reached with these free joints.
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
    p = np.asarray(p, dtype=float).reshape(-1)
    if p.shape != (robot.m,):
        raise DynshapeError(f"IK target has {p.size} coordinates, robot '{robot.name}' has a {robot.m}-D task")
    found: list[np.ndarray] = []
    for q in branch_solutions(robot, p, base, solved, tol=tol, seeds_per_joint=seeds_per_joint, max_iter=max_iter):
        if not any(same_posture(robot, q, f, 1e-6) for f in found):
            found.append(q)
    keys = [branch_key(robot, q, solved) for q in found]
    order = sorted(range(len(found)), key=lambda i: (tuple(-k for k in keys[i]), tuple(found[i][solved])))
    return [found[i] for i in order]


# --- the self-motion -----------------------------------------------------------------------------

def nearest_on_task(task: Task, q: np.ndarray, tol: float = 1e-10, max_iter: int = 20
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """The posture meeting ``task(q) -> (residual, J)`` nearest ``q`` (n,): ``(q, J)``, or None.

    Minimum-norm Newton steps ``J^T (J J^T)^-1 e`` (to first order the nearest point of the
    task's solutions, :class:`~dynshape.model.newton.MinNormStep`), until the residual norm is at
    most ``tol``; None when it is not within ``max_iter`` evaluations of the task (or ``J J^T`` is
    singular). Joint limits are not checked.
    """
    if max_iter < 1:
        return None
    r = newton(task, q, _PSEUDO_INVERSE, tol=tol, max_iter=max_iter - 1, guard=_EVERY_STEP)
    return (r.q, r.J) if r.converged else None


def self_motion_descent(task: Task, step: Callable[[np.ndarray], Any], start: Any, h: float,
                        min_step: float = 1e-7, max_step: float = 0.05, max_evals: int = 600,
                        gain: float = 1e-11) -> tuple[Any, bool, int, list[np.ndarray]]:
    """Compass descent along the self-motion from ``start`` to a local minimum of its ``value``.

    Steps ``+-h v`` along an orthonormal basis ``v`` of the self-motion's tangent at the current
    posture (the null space of ``task(q)[1]``, the task Jacobian), each mapped back onto the task
    by ``step(q) -> candidate or None`` (candidates have ``.q`` and ``.dev``, the value to
    lower). A step better by more than ``gain (1 + value)`` (the value's rounding would otherwise
    be "descended" for the whole budget) is taken, ``h`` doubling (at most ``max_step``) only
    while one direction keeps winning (doubling after every success zigzags about the minimum);
    otherwise ``h`` is halved. Deterministic.

    Returns
    -------
    best, at_min, evaluations, moves
        The best candidate, whether no step of ``min_step`` improves it (a local minimum; False
        when ``max_evals`` ran out first), the ``step`` calls and the postures moved to.
    """
    b, used, last, moves = start, 0, None, []
    n = len(start.q)
    while h >= min_step and used < max_evals:
        J = task(b.q)[1]
        basis = np.linalg.svd(J)[2][J.shape[0] - n:] if J.shape[0] < n else np.zeros((0, n))
        best, move = b, None
        for i, v in enumerate(basis):
            for sgn in (-1.0, 1.0):
                used += 1
                cand = step(b.q + sgn * h * v)
                if cand is not None and cand.dev < best.dev - gain * (1.0 + best.dev):
                    best, move = cand, (i, sgn)
        if best is b:
            h, last = 0.5 * h, None
        else:
            if move == last:
                h = min(2.0 * h, max_step)
            b, last = best, move
            moves.append(b.q)
    return b, h < min_step, used, moves


def held_motion(task: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]], t_knots: np.ndarray,
                Q_knots: np.ndarray, positions: Callable[[np.ndarray], np.ndarray], dt: float, tol: float = 1e-12,
                bounds: tuple = (-np.inf, np.inf)) -> tuple[np.ndarray, np.ndarray] | tuple[float, int]:
    """Postures that meet a task along a motion, nearest the clamped cubic through ``Q_knots``.

    On a grid of step at most ``dt`` (s) that contains every knot time ``t_knots`` (K,), sample
    ``i`` targets ``positions(t_i)`` and, from the posture of sample ``i - 1`` moved as the
    reference ``Q_ref`` (the clamped cubic spline through ``Q_knots`` (K, n), zero end rates)
    moves, takes steps ``dq = d + J^T (J J^T)^-1 (e - J d)`` with ``d = Q_ref_i - q`` (the smallest
    move towards the reference that meets the linearized task) until the residual is below
    ``tol`` and the step below 1e-10 rad. Seeded from the previous sample, the postures follow
    one branch continuously; where the reference meets the task (at the knots) it is returned.
    ``bounds`` ``(lo, hi)`` (n,) rad clip the reference (a cubic through knots at a limit overshoots
    it by up to degrees; the knots must be within them).

    Parameters
    ----------
    task : callable
        ``task(q, p) -> (residual, J)`` for the target position ``p``.
    positions : callable
        ``t (T,) -> target positions (T, m)``, m.

    Returns
    -------
    (t, Q) : ndarrays (T,) s and (T, n) rad, or (t_fail, k)
        The grid and postures; else the time at which no posture settled and the knot after it.
    """
    pieces = [np.linspace(a, b, max(1, int(np.ceil((b - a) / dt - 1e-9))) + 1)[:-1]
              for a, b in zip(t_knots[:-1], t_knots[1:])]
    t = np.concatenate(pieces + [t_knots[-1:]])
    P = positions(t)
    Q_ref = np.clip(CubicSpline(t_knots, Q_knots, axis=0, bc_type="clamped")(t), *bounds)
    Q = np.empty_like(Q_ref)
    q = Q_ref[0].copy()
    for i in range(len(t)):
        if i:
            q = Q[i - 1] + (Q_ref[i] - Q_ref[i - 1])
        for _ in range(30):
            e, J = task(q, P[i])
            d = Q_ref[i] - q
            try:
                y = solve_square(J @ J.T, e - J @ d, strict=True)
            except np.linalg.LinAlgError:
                return float(t[i]), int(np.searchsorted(t_knots, t[i]))
            dq = d + J.T @ y
            q = q + dq
            if float(e @ e) <= tol * tol and float(np.abs(dq).max()) <= 1e-10:
                break
        else:
            return float(t[i]), int(np.searchsorted(t_knots, t[i]))
        Q[i] = q
    return t, Q
