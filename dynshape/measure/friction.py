"""The plant's dry friction along a reference, statistically linearized: one formula, two backends.

The plant's dry friction (:class:`dynshape.model.control.Plant`, MuJoCo's friction loss) is the
torque ``-(a + beta qd) / G_jj`` that would hold the joint (``a`` its acceleration without it,
``G_jj = (M^-1)_jj + r_j``, ``r_j = (1 - d)/d (M^-1)_jj`` at the zero posture), clipped at
``+-c``: a joint slides against ``c`` and is held, heavily damped, below it. Following the
reference, the holding torque is ``-(beta / r_j) w`` with ``w = qd_ref + qdd_ref / beta``; with
the noise the joint velocity is ``qd_ref + v``, ``v ~ N(0, sigma^2)`` (the linearized
covariance), so the torque's mean is ``-c E[clip((beta / r_j) w / c, -1, 1)]`` (statistical
linearization, at the mean level ``c``) and its mean slope ``k P(|w| < c / k)``,
``k = beta / G_jj``, an extra damping. :func:`dry_friction` evaluates it on numpy arrays or on
CasADi expressions (the propagated measure, :mod:`.propagated`): the same arithmetic through a
small namespace of operations (:data:`NUMPY_OPS`, :data:`CASADI_OPS`); :func:`held_band` is the
clip's expectation both this and the prediction's linearization use.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np
from scipy.special import ndtr

from dynshape.model.control import FRICTION_IMPEDANCE, FRICTION_IMPEDANCE_MAX, FRICTION_TIMECONST

__all__ = ["FrictionOps", "NUMPY_OPS", "CASADI_OPS", "held_band", "dry_friction", "FRICTION_BETA"]

#: The held joint's velocity gain, 1/s: ``beta = 2 / (d_max tau)`` of the plant's friction law.
FRICTION_BETA = 2.0 / (FRICTION_IMPEDANCE_MAX * FRICTION_TIMECONST)


@dataclass(frozen=True)
class FrictionOps:
    """The operations :func:`dry_friction` needs, for one backend.

    Attributes
    ----------
    sqrt, exp : callable
    cdf : callable
        The standard normal distribution function.
    numeric : bool
        Arrays (levels may be zero: such joints get ``sign`` and no slope) rather than symbols
        (every level positive).
    """

    sqrt: Callable
    exp: Callable
    cdf: Callable
    numeric: bool


NUMPY_OPS = FrictionOps(np.sqrt, np.exp, ndtr, True)
CASADI_OPS = FrictionOps(ca.sqrt, ca.exp, lambda x: 0.5 * (1.0 + ca.erf(x / np.sqrt(2.0))), False)


def held_band(k, level, mu, sigma, smooth: float, ops: FrictionOps = NUMPY_OPS):
    """``(E[clip(k w / c, -1, 1)], P(|w| < c / k))`` for ``w ~ N(mu, sig^2)``, ``sig^2 = sigma^2 +
    (smooth c / k)^2``: the mean torque per unit level and the fraction of time a joint is held.

    The statistical linearization of a clip: ``k`` the holding gain (N m s/rad), ``c = level``
    (N m, positive), ``mu`` and ``sigma`` the mean and spread of ``w`` (rad/s). Both dry-friction
    linearizations use it: :func:`dry_friction` about the reference and the prediction's about
    each run's mean motion (:func:`dynshape.evaluate.coefficients.dry_friction`).
    """
    edge = level / k  # |w| below which the joint is held
    sig = ops.sqrt(sigma * sigma + (smooth * edge) ** 2)
    lo, hi = (-edge - mu) / sig, (edge - mu) / sig

    def pdf(z):
        return ops.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)

    inside = ops.cdf(hi) - ops.cdf(lo)
    w_in = mu * inside - sig * (pdf(hi) - pdf(lo))  # E[w; |w| < edge]
    return (k / level) * w_in + (1.0 - ops.cdf(hi)) - ops.cdf(lo), inside


def dry_friction(qd, qdd, sigma, minv, minv0, level, smooth: float = 1e-12, ops: FrictionOps = NUMPY_OPS):
    """The plant's dry friction along the reference, per unit level, and its mean slope.

    Parameters
    ----------
    qd, qdd : array or casadi
        Reference joint velocities and accelerations (rad/s, rad/s^2), any shape (``(T, n)``).
    sigma : array or casadi
        Standard deviation of the joint velocity about the reference, rad/s (it includes the
        held noise sample's acceleration over :data:`FRICTION_BETA`).
    minv : array or casadi
        ``(M^-1)_jj`` at the samples, 1/(kg m^2).
    minv0 : array or float
        ``(M^-1)_jj`` at the zero posture, 1/(kg m^2): the soft constraint's regularization
        ``R_jj = (1 - d)/d minv0`` is taken there, as the plant and MuJoCo take it
        (:func:`dynshape.model.control.reference_inverse_inertia`).
    level : array or float
        The mean dry-friction level ``c``, N m (numeric; broadcast against ``qd``).
    smooth : float
        Floor of the spread as a fraction of the held band ``c / k``: keeps the noise-free law
        (a clip) smooth (the propagated measure's optimizer), or only guards the division.
    ops : FrictionOps
        The backend.

    Returns
    -------
    shape, slope
        The expectation (torque per unit level, sign included) and the mean slope, N m s/rad
        (an extra damping), shaped as ``qd``.
    """
    d = FRICTION_IMPEDANCE
    r = (1.0 - d) / d * minv0
    # The holding torque f = -(a_u + beta qd) / G_jj (G_jj = minv + r) keeps the fraction r / G_jj
    # of the joint's other acceleration a_u; to follow the reference (qdd_ref = (r a_u - minv beta
    # qd_ref) / G_jj) the controller raises a_u so that f = -(beta / r) (qd_ref + qdd_ref / beta);
    # its fluctuations (the slope) see k = beta / G_jj.
    k = FRICTION_BETA / (minv + r)
    mu = qd + qdd / FRICTION_BETA
    if not ops.numeric:
        shape, _ = held_band(FRICTION_BETA / r, level, mu, sigma, smooth, ops)
        return shape, k * held_band(k, level, mu, sigma, smooth, ops)[1]
    level = np.broadcast_to(level, np.shape(mu))
    positive = level > 0
    safe = np.where(positive, level, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        shape, _ = held_band(FRICTION_BETA / r, safe, mu, sigma, smooth, ops)
        _, inside = held_band(k, safe, mu, sigma, smooth, ops)
    return np.where(positive, shape, np.sign(mu)), np.where(positive, k * inside, 0.0)
