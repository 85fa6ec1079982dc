"""Step sizes the fixed-step RK4 can take: stiff closed loops need substeps.

A PD loop with inertia-scaled gains damps every joint as hard as its heaviest posture needs; where
the arm's smallest inertia mode is light, ``M^-1 Kd`` has eigenvalues of thousands per second
(5,600/s for a Panda at 20 rad/s), and RK4 at the noise period of 1 ms is unstable beyond
``h |lambda| = 2.78``. :func:`stable_substeps` picks the RK4 substeps per noise period from the
closed loop's fastest eigenvalue along the plan, so that the simulation and the prediction (which
use the same steps) stay stable and accurate; the noise stays held per period.
"""

from __future__ import annotations

import math

import numpy as np

from dynshape.measure.closed_loop import rest_matrices
from dynshape.model.control import ControlLaw
from dynshape.model.robot import Robot
from dynshape.trajectory import Trajectory

__all__ = ["fastest_eigenvalue", "stable_substeps"]

# RK4 is stable on the negative real axis up to h |lambda| = 2.785; staying at 1.5 keeps the
# step's error small too.
_H_LAMBDA = 1.5


def fastest_eigenvalue(robot: Robot, law: ControlLaw, trajectory: Trajectory, samples: int = 9) -> float:
    """Largest ``|lambda|`` of the closed loop at rest at ``samples`` postures of the plan, 1/s.

    The stiff modes come from the controller and the inertia (``M^-1 Kd``, ``M^-1 Kp``), not from
    the motion's velocities, so the rest linearization at the plan's postures measures them.
    Open loop it is zero (nothing stiff to resolve).
    """
    if not law.closed_loop:
        return 0.0
    t = np.linspace(0.0, trajectory.duration, samples)
    return float(max(np.abs(np.linalg.eigvals(rest_matrices(robot, q, law)[0])).max() for q in trajectory(t, 0)))


def stable_substeps(robot: Robot, law: ControlLaw, trajectory: Trajectory, period: float) -> int:
    """RK4 steps per noise period that keep ``h |lambda_max| <= 1.5`` along the plan (>= 1)."""
    lam = fastest_eigenvalue(robot, law, trajectory)
    return max(1, math.ceil(period * lam / _H_LAMBDA))
