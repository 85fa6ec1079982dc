"""Redundancy: free joints, IK branches and the distinct postures that reach a point.

The planners split the joints of a redundant arm (n joints, task dimension m < n) into *free*
joints, the r = n - m redundancy coordinates that a search sets, and *solved* joints, the m joints
that IK computes so that the tool reaches a point. With exactly m solved joints the Jacobian is
square and IK is plain Newton; the seed decides the branch (e.g. elbow up or down of a planar 2R
remainder), which is how the planners keep joint angles continuous from one path point to the
next.

Branches are told apart by the sign of ``det J_s`` (the square Jacobian of the solved joints):
it can only change through a singularity, so it is the elbow sign of a 2R remainder.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.model.ik import solve_ik, solved_joints
from dynshape.model.limits import POSITION_TOL, limit_violation
from dynshape.model.robot import Robot

__all__ = ["default_free_joints", "branch_sign", "ik_branches", "same_posture", "wrap_into_limits"]

_TWO_PI = 2.0 * np.pi


def default_free_joints(robot: Robot) -> list[int]:
    """The first ``r = n - m`` joints: the planners' default redundancy coordinates."""
    return list(range(robot.n - robot.m))


def branch_sign(robot: Robot, q: np.ndarray, free: Sequence[int] | None = None) -> int:
    """Sign of ``det J_s`` at ``q`` (+1, -1, 0 at a singularity); ``free`` defaults to the first n - m.

    ``J_s`` (m, m) is the Jacobian of the solved joints; its sign labels the IK branch.
    """
    free = default_free_joints(robot) if free is None else free
    solved = solved_joints(robot, free)
    if len(solved) != robot.m:
        raise DynshapeError("branch_sign needs exactly m solved joints")
    return int(np.sign(np.linalg.det(robot.jacobian(q)[:, solved])))


def wrap_into_limits(robot: Robot, q: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """Shift revolute angles outside their limits by multiples of 2 pi into them, when possible.

    Only for seed-independent solves (branch enumeration, reachability): the shifted posture is
    physically the same, but it is not continuous with a seed.
    """
    q = q.copy()
    lo, hi = robot.position_limits.T
    for j in joints:
        if robot.kinds[j] != "R" or lo[j] - POSITION_TOL <= q[j] <= hi[j] + POSITION_TOL:
            continue
        k = np.ceil((lo[j] - q[j]) / _TWO_PI - 1e-12)
        shifted = q[j] + k * _TWO_PI
        if shifted <= hi[j] + POSITION_TOL:
            q[j] = shifted
    return q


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
            q = wrap_into_limits(robot, q, solved)
            if limit_violation(robot, q, solved):
                continue
        if not any(same_posture(robot, q, f, 1e-6) for f in found):
            found.append(q)
    signs = [branch_sign(robot, q, free) for q in found]
    order = sorted(range(len(found)), key=lambda i: (-signs[i], tuple(found[i][solved])))
    return [found[i] for i in order]
