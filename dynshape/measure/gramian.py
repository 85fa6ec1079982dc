"""Controllability Gramians: the linearized tool-error covariance under white-noise torques.

For white-noise joint torques of intensity ``S`` (N^2 m^2 s, diagonal) acting for ``T`` seconds on
the arm at rest, the tool's position error covariance of the linearized model (paper eq. 5) is
``C W_S(T) C^T`` with the finite-horizon Gramian ``W_S(T) = int_0^T e^(A s) B S B^T e^(A^T s) ds``.
With ``G = 0`` it is ``(T^3/3) J M^-1 S M^-T J^T``: its principal axis is ``u_max`` of N and the
ratio of its principal standard deviations the condition number (for ``S`` proportional to I).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot
from dynshape.measure.numeric import sensitivity

__all__ = ["output_gramian", "predicted_covariance", "principal_axes"]


def output_gramian(robot: Robot, q: np.ndarray, horizon: float, intensity=None) -> np.ndarray:
    """Finite-horizon output controllability Gramian ``C W_S(T) C^T``, (m, m).

    Parameters
    ----------
    q : ndarray (n,)
        Posture, rad.
    horizon : float
        ``T``, s.
    intensity : float or ndarray (n,), optional
        Noise intensity per joint, the diagonal of ``S`` (N^2 m^2 s); default 1 (``S = I``, the
        Gramian of eq. 6's N: m^2 / (N m)^2 / s).

    Computed exactly with Van Loan's block-matrix exponential.
    """
    sens = sensitivity(robot, q)
    A, B, C = sens.A, sens.B, sens.C
    S = np.ones(robot.n) if intensity is None else np.broadcast_to(np.asarray(intensity, float), (robot.n,))
    k = A.shape[0]
    H = np.zeros((2 * k, 2 * k))
    H[:k, :k] = -A
    H[:k, k:] = (B * S) @ B.T
    H[k:, k:] = A.T
    E = expm(H * horizon)
    W = E[k:, k:].T @ E[:k, k:]
    W = 0.5 * (W + W.T)
    return C @ W @ C.T


def predicted_covariance(robot: Robot, q, duration: float = 0.2, variance=4.0,
                         period: float = 0.001) -> np.ndarray:
    """Linearized covariance of the tool displacement after ``duration`` s at rest, m^2 (m, m).

    Held samples of variance ``s^2`` (N^2 m^2) and period ``h`` (s) approximate continuous white
    noise of intensity ``s^2 h`` (N^2 m^2 s), so the prediction is :func:`output_gramian` with
    ``S = diag(s^2 h)``; the held-sample discretization changes it by O((h / T)^2) only.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"q must have {robot.n} joint values, got {q.size}")
    for name, value in (("duration", duration), ("period", period)):
        if not (np.isfinite(value) and value > 0):
            raise DynshapeError(f"{name} must be a positive number, got {value!r}")
    var = np.asarray(variance, dtype=float)
    var = np.full(robot.n, float(var)) if var.ndim == 0 else var
    if var.shape != (robot.n,) or not np.all(np.isfinite(var)) or np.any(var < 0):
        raise DynshapeError(f"variance must be a number >= 0 or {robot.n} such values, got {variance!r}")
    return output_gramian(robot, q, duration, var * period)


def principal_axes(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal directions and standard deviations of a covariance (m, m), descending.

    Returns
    -------
    directions : ndarray (m, m)
        Unit eigenvectors as columns, each signed so that its largest-magnitude entry is positive.
    std : ndarray (m,)
        Square roots of the eigenvalues (m for a position covariance in m^2), descending.
    """
    cov = np.asarray(cov, dtype=float)
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    signs = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(V.shape[1])])
    return V * signs, np.sqrt(np.clip(w, 0.0, None))
