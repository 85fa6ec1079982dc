"""Revolute joint angles modulo a turn: the principal value, and the representative inside the limits.

Two different ideas, one implementation each. :func:`wrap_angle` gives the principal value in
(-pi, pi] (angle differences the shortest way round, closed-form IK output). :func:`shift_into_limits`
moves an angle by whole turns into its joint's limits where that is possible: the posture is
physically the same, but no longer continuous with a seed, so it is only for seed-independent
solves (branch enumeration, aligned postures, sampled self-motions).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynshape.model.limits import POSITION_TOL
from dynshape.model.robot import Robot

__all__ = ["TWO_PI", "wrap_angle", "shift_into_limits"]

TWO_PI = 2.0 * np.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angles ``a`` (any shape, or a scalar), rad, wrapped into (-pi, pi].

    Subtracts the nearest whole number of turns, which leaves an angle already in range exactly
    as it is (``np.round`` is also several times faster than ``np.mod`` on large arrays).
    """
    w = a - TWO_PI * np.round(a / TWO_PI)
    return np.where(w <= -np.pi, w + TWO_PI, w)[()]  # [()]: a scalar for a scalar


def shift_into_limits(robot: Robot, Q: np.ndarray, joints: Sequence[int] | None = None) -> np.ndarray:
    """``Q`` (..., n) with revolute angles outside their limits shifted by whole turns into them.

    Each angle of ``joints`` (default all; prismatic joints are skipped) outside its limits (with
    :data:`~dynshape.model.limits.POSITION_TOL` slack) moves to its lowest representative above
    the lower limit, when that is below the upper limit; otherwise it is left as it is (the
    caller's limit check then rejects the posture). NaN stays NaN.
    """
    Q = np.array(Q, dtype=float)
    lo, hi = robot.position_limits.T
    for j in range(robot.n) if joints is None else joints:
        if robot.kinds[j] != "R":
            continue
        x = Q[..., j]
        outside = (x < lo[j] - POSITION_TOL) | (x > hi[j] + POSITION_TOL)
        if not np.any(outside):
            continue
        shifted = x + np.ceil((lo[j] - x) / TWO_PI - 1e-12) * TWO_PI
        Q[..., j] = np.where(outside & (shifted <= hi[j] + POSITION_TOL), shifted, x)
    return Q
