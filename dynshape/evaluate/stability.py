"""Step sizes the fixed-step RK4 can take: stiff closed loops need substeps.

A PD loop with inertia-scaled gains damps every joint as hard as its heaviest posture needs; where
the arm's smallest inertia mode is light, ``M^-1 Kd`` has eigenvalues of thousands per second
(5,600/s for a Panda at 20 rad/s), and RK4 at the noise period of 1 ms is unstable beyond
``h |lambda| = 2.78``. :func:`stable_substeps` picks the RK4 substeps per noise period from the
closed loop's fastest eigenvalue along the plan, so that the simulation and the prediction (which
use the same steps) stay stable and accurate; the noise stays held per period.

A digital controller (``rate_hz``) brings a stability question of its own: the sampled loop can
be unstable where the continuous one is not. :func:`sampled_spectral_radius` measures it along a
plan: the spectral radius of one controller period of the loop linearized about the reference
(:func:`dynshape.measure.closed_loop.sampled_transition`), with Pinocchio's ABA derivatives.
"""

from __future__ import annotations

import math

import numpy as np

import pinocchio as pin

from dynshape.measure.closed_loop import feedback_gain, rest_matrices, sampled_transition
from dynshape.model.control import ControlLaw
from dynshape.model.robot import Robot
from dynshape.trajectory import Trajectory

__all__ = ["fastest_eigenvalue", "stable_substeps", "sampled_spectral_radius"]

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


def sampled_spectral_radius(robot: Robot, law: ControlLaw, trajectory: Trajectory, rate_hz: float,
                            delay: int, times: np.ndarray) -> np.ndarray:
    """Spectral radius of the sampled closed loop at ``times`` (T,) along the plan, (T,).

    At each time the plant is linearized about the reference with the feedforward torque held
    (``pin.computeABADerivatives`` at ``(q_ref, qd_ref, rnea(q_ref, qd_ref, qdd_ref))``), the
    controller's feedback gain taken at the reference, and one period ``1 / rate_hz`` of the
    zero-order-hold loop (with ``delay`` periods of delay) formed. Below 1: the frozen loop is
    stable at that time; at or above 1 it diverges from the plan.
    """
    model, data = robot.model, robot.model.createData()
    n = robot.n
    period = 1.0 / float(rate_hz)
    q, qd, qdd = trajectory(times, 0), trajectory(times, 1), trajectory(times, 2)
    out = np.empty(len(times))
    for i in range(len(times)):
        tau = pin.rnea(model, data, q[i], qd[i], qdd[i])
        dq, dv, minv = pin.computeABADerivatives(model, data, q[i], qd[i], tau)
        minv = np.array(minv)
        minv = np.triu(minv) + np.triu(minv, 1).T
        A_p = np.block([[np.zeros((n, n)), np.eye(n)], [np.array(dq), np.array(dv)]])
        B_p = np.vstack([np.zeros((n, n)), minv])
        F, _ = sampled_transition(A_p, B_p, feedback_gain(robot, q[i], qd[i], qdd[i], law), period, delay)
        out[i] = np.max(np.abs(np.linalg.eigvals(F)))
    return out
