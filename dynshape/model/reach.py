"""Reachability: which path points no posture inside the joint limits reaches."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from dynshape.errors import InfeasibleError
from dynshape.model.ik import solve_ik
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot

__all__ = ["check_reachable", "require_reachable", "unreachable_message"]


def _reach_bound(robot: Robot) -> tuple[np.ndarray, float]:
    """Joint 1's origin (task coordinates) and an upper bound of the tool's distance from it, m.

    For an all-revolute chain the distances between consecutive joint origins (and from the last
    joint to the tool) do not depend on q, so their sum bounds the reach; a point beyond it needs
    no IK to be declared out of reach. Infinite with prismatic joints.
    """
    if any(k != "R" for k in robot.kinds):
        return np.zeros(robot.m), math.inf
    data = robot.data
    pin.forwardKinematics(robot.model, data, np.zeros(robot.n))
    pin.updateFramePlacement(robot.model, data, robot.frame_id)
    origins = [data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
    origins.append(data.oMf[robot.frame_id].translation.copy())
    reach = float(sum(np.linalg.norm(b - a) for a, b in zip(origins[:-1], origins[1:])))
    return origins[0][robot.rows], reach * (1 + 1e-9) + 1e-12


def check_reachable(robot: Robot, points: np.ndarray, seed: int = 0, starts: int = 8,
                    tol: float = 1e-9, orientation: Orientation | Sequence[Orientation] | None = None) -> list[int]:
    """Indices of the points (P, m) that no posture inside the joint limits reaches
    (with the tool axis held, given ``orientation``: one for every point, or one per point).

    Points beyond the chain's total length are rejected at once; the others get multi-start full
    IK (damped least squares projected onto the joint limits): the previous point's solution
    first (points along a path are close), then the mid configuration, then seeded uniform random
    postures, ``starts`` in all.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    rng = np.random.default_rng(seed)
    lo, hi = robot.sampling_range()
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
            res = solve_ik(robot, p, q0, tol=tol, max_iter=100,
                           orientation=orientation[i] if isinstance(orientation, Sequence) else orientation)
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
