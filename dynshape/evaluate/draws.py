"""Per-trial draws of the arm's unknowns: joint friction coefficients and model errors.

Trial ``i`` of a Monte Carlo run meets white noise from the stream ``SeedSequence(seed)`` child
``(i,)`` (:func:`dynshape.evaluate.noise.noise_samples`); its friction coefficients come from the
stream with spawn key ``(i, 0)`` and its model errors from ``(i, 1)``: independent of the noise and
of each other, and, like the noise, independent of how many trials run. So trial ``i`` meets the
same arm in every consumer (simulation, prediction, another engine) for the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from dynshape.evaluate.noise import check_trials, seed_sequence
from dynshape.model.robot import Robot
from dynshape.task.problem import Problem

__all__ = ["TrialDraws", "trial_draws", "plant_parameters", "MASS_SCALE_MIN"]

# A normal relative mass error is cut here: no link loses (or inverts) most of its mass.
MASS_SCALE_MIN = 0.1

_FRICTION_STREAM, _MODEL_STREAM = 0, 1


@dataclass(frozen=True)
class TrialDraws:
    """The arm each Monte Carlo trial meets.

    Attributes
    ----------
    viscous : ndarray (trials, n)
        Viscous friction coefficient per joint, N m s/rad (zeros without friction).
    coulomb : ndarray (trials, n)
        Dry-friction level per joint, N m (zeros without friction).
    mass_scale : ndarray (trials, n_links)
        Factor on every moving link's mass, first moment and rotational inertia (ones without
        model error); link ``l`` is the body of Pinocchio joint ``l + 1``.
    payload : ndarray (trials,)
        Extra point mass at the tool centre point, kg (zeros without).
    """

    viscous: np.ndarray
    coulomb: np.ndarray
    mass_scale: np.ndarray
    payload: np.ndarray

    @property
    def trials(self) -> int:
        return int(self.payload.shape[0])

    @property
    def has_friction(self) -> bool:
        return bool(np.any(self.viscous) or np.any(self.coulomb))

    @property
    def has_model_error(self) -> bool:
        return bool(np.any(self.mass_scale != 1.0) or np.any(self.payload))

    def nominal(self) -> "TrialDraws":
        """One trial of the planning arm (no friction, no model error)."""
        n, links = self.viscous.shape[1], self.mass_scale.shape[1]
        return TrialDraws(np.zeros((1, n)), np.zeros((1, n)), np.ones((1, links)), np.zeros(1))

    def stacked(self, other: "TrialDraws") -> "TrialDraws":
        """These trials followed by ``other``'s."""
        return TrialDraws(*(np.concatenate([a, b], axis=0) for a, b in
                            ((self.viscous, other.viscous), (self.coulomb, other.coulomb),
                             (self.mass_scale, other.mass_scale), (self.payload, other.payload))))


def _stream(root: np.random.SeedSequence, trial: int, kind: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, trial, kind),
                                                        pool_size=root.pool_size))


def trial_draws(problem: Problem, trials: int, seed=0) -> TrialDraws:
    """Friction coefficients and model errors of ``trials`` trials of ``problem``.

    Viscous and dry-friction coefficients uniform in the ranges of ``[disturbance.friction]``;
    link mass factors ``max(1 + mass * z, MASS_SCALE_MIN)`` with ``z`` standard normal; payload
    uniform in ``[0, payload]`` (``[disturbance.model]``). Absent sections draw nothing (zeros,
    ones). ``seed`` as for the noise (an int, a SeedSequence, or a Generator: pass a Generator's
    :func:`~dynshape.evaluate.noise.seed_sequence` to share one root with the noise).
    """
    trials = check_trials(trials)
    n = problem.robot.n
    links = problem.robot.model.njoints - 1
    dist = problem.disturbance
    viscous, coulomb = np.zeros((trials, n)), np.zeros((trials, n))
    mass_scale, payload = np.ones((trials, links)), np.zeros(trials)
    if dist.friction is None and dist.model is None:
        return TrialDraws(viscous, coulomb, mass_scale, payload)
    root = seed_sequence(seed)
    fr, me = dist.friction, dist.model
    # Every trial's samples from its own streams, then the same arithmetic for all trials at once.
    if fr is not None:
        u = np.empty((trials, 2, n))
        for i in range(trials):
            _stream(root, i, _FRICTION_STREAM).random(out=u[i])
        viscous = fr.viscous[:, 0] + u[:, 0] * (fr.viscous[:, 1] - fr.viscous[:, 0])
        coulomb = fr.coulomb[:, 0] + u[:, 1] * (fr.coulomb[:, 1] - fr.coulomb[:, 0])
    if me is not None:
        z, w = np.empty((trials, links)), np.empty(trials)
        for i in range(trials):
            g = _stream(root, i, _MODEL_STREAM)
            g.standard_normal(out=z[i])
            w[i] = g.random()
        mass_scale = np.maximum(1.0 + me.mass * z, MASS_SCALE_MIN)
        payload = me.payload * w
    return TrialDraws(viscous, coulomb, mass_scale, payload)


def plant_parameters(robot: Robot, draws: TrialDraws) -> np.ndarray:
    """Every trial's plant dynamic parameters, (trials, 10 n_links), kg, kg m, kg m^2.

    The planning model's link parameters scaled by ``mass_scale`` (mass, first moment and
    inertia alike), plus the payload as a point mass at the tool frame on its parent body.
    Dynamic parameters are linear in both, so this is exact.
    """
    base = robot.link_parameters()  # (L, 10)
    out = draws.mass_scale[:, :, None] * base[None]
    frame = robot.model.frames[robot.frame_id]
    point = pin.Inertia(1.0, np.asarray(frame.placement.translation), np.zeros((3, 3))).toDynamicParameters()
    out[:, frame.parentJoint - 1, :] += draws.payload[:, None] * point[None, :]
    return out.reshape(draws.trials, -1)
