"""The sensitivity measure of many postures at once (initial guesses, sweeps over postures).

The CasADi mirror's ``W = N N^T`` and ``J M^-1`` mapped over a batch (one call for all postures),
then numpy's batched symmetric eigen-decomposition: the same measure as
:func:`dynshape.measure.numeric` (``W``'s eigenvectors are N's left singular vectors, its
eigenvalues the squared singular values).
"""

from __future__ import annotations

import numpy as np

from dynshape.measure.closed_loop import stationary_covariance_function
from dynshape.measure.numeric import normal_basis
from dynshape.model.control import ControlLaw
from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.model.robot import Robot

__all__ = ["batch_gram", "batch_jminv", "deviation_and_condition", "across_variance",
           "closed_loop_across_variance", "batch_jacobian"]


def _bucket(k: int) -> int:
    """Round batch sizes up to a power of two so that few mapped functions are built."""
    return 1 << max(0, int(np.ceil(np.log2(max(k, 1)))))


def _mapped(robot: Robot, name: str, Q: np.ndarray, rows: int, cols: int) -> np.ndarray:
    k = Q.shape[0]
    size = _bucket(k)
    fn = robot.cached(("measure", name, size), lambda: getattr(symbolic_measure(robot), name).map(size))
    pad = np.vstack([Q, np.repeat(Q[-1:], size - k, axis=0)]) if k < size else Q
    out = np.asarray(fn(pad.T))  # (rows, cols * size)
    return out.reshape(rows, size, cols).transpose(1, 0, 2)[:k]


def batch_gram(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """``W = N N^T`` at postures ``Q`` (S, n), shape (S, m, m)."""
    return _mapped(robot, "gram", Q, robot.m, robot.m)


def batch_jminv(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """``J M^-1`` at postures ``Q`` (S, n), shape (S, m, n)."""
    return _mapped(robot, "jminv", Q, robot.m, robot.n)


def deviation_and_condition(robot: Robot, Q: np.ndarray, tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin^2`` of the deviation of ``u_max`` from ``tangent`` (m,) and ``log c``, each (S,).

    ``u_max`` from W's top eigenvector (accurate: the largest eigenvalue is well separated from
    rounding); the condition number from the row-factor closed form
    (:mod:`dynshape.measure.closed_form`), which does not square the conditioning.
    """
    _, vec = np.linalg.eigh(batch_gram(robot, Q))  # ascending
    t = tangent / np.linalg.norm(tangent)
    cos2 = (vec[:, :, -1] @ t) ** 2
    sigma = _mapped(robot, "singular_values", Q, robot.m, 1)[:, :, 0]
    logc = np.log(np.maximum(sigma.max(axis=1), 1e-300)) - np.log(np.maximum(sigma.min(axis=1), 1e-300))
    return 1.0 - cos2, logc


def across_variance(robot: Robot, Q: np.ndarray, tangent: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """``sum over the path normals n of n^T J M^-1 S M^-T J^T n``, S = diag(variance), (S,)."""
    G = normal_basis(tangent).T @ batch_jminv(robot, Q)  # (S, m-1, n)
    return np.einsum("sij,j,sij->s", G, variance, G)


def closed_loop_across_variance(robot: Robot, Q: np.ndarray, tangent: np.ndarray, law: ControlLaw,
                                intensity: np.ndarray) -> np.ndarray:
    """Stationary closed-loop across-path variance at postures ``Q`` (S, n), m^2 (S,).

    ``tr(Nb^T J X J^T Nb)`` with ``X`` the position block of the stationary covariance
    (:func:`dynshape.measure.closed_loop.stationary_covariance_function`); ``inf`` where the closed
    loop is not stable (no stationary covariance, or a covariance that is not positive).
    """
    S, n = Q.shape
    if S == 0:
        return np.zeros(0)
    size = _bucket(S)
    fn = robot.cached(("stationary_map", law.kind, size),
                      lambda: stationary_covariance_function(robot, law.kind, "lapacklu").map(size))
    pad = np.vstack([Q, np.repeat(Q[-1:], size - S, axis=0)]) if S < size else Q
    X = np.asarray(fn(pad.T, law.kp, law.kd, np.asarray(intensity, float))[1]).reshape(n, size, n).transpose(1, 0, 2)[:S]
    Nb = normal_basis(tangent)
    G = Nb.T @ batch_jacobian(robot, Q)  # (S, m-1, n)
    out = np.einsum("sij,sjk,sik->s", G, X, G)
    ok = np.all(np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, 1, 2))) > -1e-15, axis=1) & np.isfinite(out)
    return np.where(ok, out, np.inf)


def batch_jacobian(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """Tool Jacobians at postures ``Q`` (S, n), (S, m, n), one mapped call."""
    S = Q.shape[0]
    size = _bucket(S)
    pad = np.vstack([Q, np.repeat(Q[-1:], size - S, axis=0)]) if S < size else Q
    J = np.asarray(robot.mapped("jacobian", size)(pad.T)).reshape(robot.m, size, robot.n).transpose(1, 0, 2)
    return J[:S]
