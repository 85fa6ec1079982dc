"""Joint limits: one place that says whether postures and motions respect them.

Every planner and the post-check use these functions, so a limit means the same everywhere:
positions within ``[lower, upper]`` up to a rounding slack, velocities and torques within
``+-limit`` up to a relative tolerance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynshape.model.robot import Robot

__all__ = ["POSITION_TOL", "limit_violation", "within_position_limits", "motion_violations"]

POSITION_TOL = 1e-12  # rad (m): rounding slack when testing one posture against its limits


def _unit(robot: Robot, j: int) -> tuple[str, float]:
    return ("deg", 180.0 / np.pi) if robot.kinds[j] == "R" else ("m", 1.0)


def limit_violation(robot: Robot, q: np.ndarray, joints: Sequence[int] | None = None,
                    tol: float = POSITION_TOL) -> str:
    """A one-line description of the first joint of ``q`` (n,) outside its limits, or ``""``."""
    lo, hi = robot.position_limits.T
    for j in range(robot.n) if joints is None else joints:
        if q[j] < lo[j] - tol or q[j] > hi[j] + tol:
            unit, scale = _unit(robot, j)
            return (f"joint '{robot.joint_names[j]}' at {q[j] * scale:.2f} {unit} is outside its limits "
                    f"[{lo[j] * scale:.2f}, {hi[j] * scale:.2f}] {unit}")
    return ""


def within_position_limits(robot: Robot, Q: np.ndarray, tol: float = POSITION_TOL) -> np.ndarray:
    """Whether each posture of ``Q`` (S, n) is inside the joint limits, (S,) bool."""
    lo, hi = robot.position_limits.T
    return np.all((Q >= lo - tol) & (Q <= hi + tol), axis=-1)


def motion_violations(robot: Robot, t: np.ndarray, q: np.ndarray, qd: np.ndarray | None = None,
                      tau: np.ndarray | None = None, rtol: float = 1e-9,
                      position_tol: float = 1e-9) -> list[str]:
    """One line per kind of limit a sampled motion violates (torque, velocity, position).

    Parameters
    ----------
    t : ndarray (T,)
        Sample times, s.
    q, qd, tau : ndarray (T, n)
        Joint positions (rad), velocities (rad/s) and torques (N m); ``None`` skips a check.
    rtol : float
        Relative slack on the velocity and torque limits.
    position_tol : float
        Absolute slack on the position limits, rad (m).

    Each line names the joint, the worst value, its time and the limit.
    """
    problems = []
    for what, values, limits, unit in (("torque", tau, robot.torque_limits, "N m"),
                                       ("velocity", qd, robot.velocity_limits, "rad/s")):
        if values is None:
            continue
        ratio = np.abs(values) / limits
        if np.any(ratio > 1 + rtol):
            k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            problems.append(f"{what} limit exceeded: joint '{robot.joint_names[j]}' reaches "
                            f"{abs(values[k, j]):.4g} {unit} at t = {t[k]:.3f} s (limit {limits[j]:.4g} {unit})")
    lo, hi = robot.position_limits.T
    over = np.maximum(q - hi, lo - q)
    if np.any(over > position_tol):
        k, j = np.unravel_index(int(np.argmax(over)), over.shape)
        unit, scale = _unit(robot, j)
        problems.append(f"position limit exceeded: joint '{robot.joint_names[j]}' at "
                        f"{q[k, j] * scale:.2f} {unit} at t = {t[k]:.3f} s "
                        f"(limits [{lo[j] * scale:.1f}, {hi[j] * scale:.1f}] {unit})")
    return problems
