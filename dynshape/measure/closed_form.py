"""Closed-form, smooth measures on the Gram matrix ``W = N N^T`` (m = 2 or 3), for CasADi.

``W``'s eigenvalues are the squared singular values of N and its eigenvectors the left singular
vectors, so in closed form the measure is smooth for the optimizer:

* ``log_condition = (log lambda_max - log lambda_min) / 2``; the eigenvalues of a symmetric
  2x2 (quadratic formula) or 3x3 (trigonometric / Smith formula) matrix;
* ``sin2_deviation = 1 - t^T P t / |t|^2`` with ``P = adj(W - lambda_max I) / tr(adj(W - lambda_max
  I))``, which is exactly ``u_max u_max^T`` whenever ``lambda_max`` is simple. It is
  ``sin^2`` of the deviation angle: the same minimizers, smooth, and equal to ``dev^2`` up to
  fourth order;
* a regular form of the alignment condition for equality constraints: ``Nb^T W t = 0`` (``Nb``
  an orthonormal basis of the path normal plane, m - 1 equations) together with the margin
  ``t^T W t - lambda_max(Nb^T W Nb) >= 0`` that picks ``u_max`` rather than another eigenvector.

Both closed forms are smooth where the eigenvalues they use are simple, i.e. away from
isotropic postures (condition number 1), which the optimizer avoids by rewarding the condition
number anyway.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["gram_eigenvalues", "log_condition", "sin2_deviation", "alignment_residual", "alignment_margin"]


def gram_eigenvalues(W) -> tuple:
    """Eigenvalues ``(lambda_max, lambda_min)`` of a symmetric 2x2 or 3x3 casadi matrix ``W``."""
    m = W.shape[0]
    if m == 2:
        a, b, c = W[0, 0], W[0, 1], W[1, 1]
        mean = 0.5 * (a + c)
        rad = ca.sqrt(0.25 * (a - c) ** 2 + b ** 2)
        lmax = mean + rad
        # det / lambda_max avoids the cancellation in mean - rad for ill-conditioned W.
        return lmax, (a * c - b ** 2) / lmax
    if m == 3:
        qm = (W[0, 0] + W[1, 1] + W[2, 2]) / 3
        p1 = W[0, 1] ** 2 + W[0, 2] ** 2 + W[1, 2] ** 2
        p2 = (W[0, 0] - qm) ** 2 + (W[1, 1] - qm) ** 2 + (W[2, 2] - qm) ** 2 + 2 * p1
        p = ca.sqrt(p2 / 6)
        Bm = (W - qm * ca.DM.eye(3)) / p
        r = ca.det(Bm) / 2
        r = ca.fmin(ca.fmax(r, -1), 1)
        phi = ca.acos(r) / 3
        lmax = qm + 2 * p * ca.cos(phi)
        lmid = qm + 2 * p * ca.cos(phi - 2 * np.pi / 3)
        # det / (lambda_max lambda_mid) avoids the cancellation of the third trigonometric root.
        return lmax, ca.det(W) / (lmax * lmid)
    raise ValueError(f"closed-form eigenvalues need m = 2 or 3, got {m}")


def _adjugate(A):
    m = A.shape[0]
    if m == 2:
        return ca.vertcat(ca.horzcat(A[1, 1], -A[0, 1]), ca.horzcat(-A[1, 0], A[0, 0]))
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            r = [k for k in range(3) if k != j]
            c = [k for k in range(3) if k != i]
            minor = A[r[0], c[0]] * A[r[1], c[1]] - A[r[0], c[1]] * A[r[1], c[0]]
            row.append((-1) ** (i + j) * minor)
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows)


def log_condition(W):
    """``log(sigma_max / sigma_min)`` from the Gram matrix ``W = N N^T`` (m x m)."""
    lmax, lmin = gram_eigenvalues(W)
    return 0.5 * (ca.log(lmax) - ca.log(lmin))


def sin2_deviation(W, t):
    """``sin^2`` of the angle between ``u_max`` of ``W`` and the direction ``t`` (m,)."""
    m = W.shape[0]
    lmax, _ = gram_eigenvalues(W)
    adj = _adjugate(W - lmax * ca.DM.eye(m))
    cos2 = ca.bilin(adj, t, t) / (ca.trace(adj) * ca.sumsqr(t))
    return 1 - cos2


def alignment_residual(W, t, normals):
    """``Nb^T W t`` (m - 1,): zero iff ``t`` is an eigenvector of ``W`` (``normals`` (m, m-1))."""
    return ca.mtimes(normals.T, ca.mtimes(W, t))


def alignment_margin(W, t, normals):
    """``t^T W t - lambda_max(Nb^T W Nb)`` scaled by ``|t|^2``: >= 0 picks ``u_max`` along t."""
    Wn = ca.mtimes(normals.T, ca.mtimes(W, normals))
    top = Wn[0, 0] if Wn.shape[0] == 1 else gram_eigenvalues(Wn)[0]
    return ca.bilin(W, t, t) / ca.sumsqr(t) - top


