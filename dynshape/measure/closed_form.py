"""Closed-form, smooth measures of N's left singular structure (m = 2 or 3), for CasADi.

``W = N N^T`` has N's squared singular values as eigenvalues and its left singular vectors as
eigenvectors, so in closed form the measure is smooth for the optimizer:

* ``log_condition = log(sigma_max / sigma_min)``;
* ``sin2_deviation = 1 - t^T P t / |t|^2`` with ``P = adj(W - lambda_max I) / tr(adj(W - lambda_max
  I))``, which is exactly ``u_max u_max^T`` whenever ``lambda_max`` is simple. It is ``sin^2`` of
  the deviation angle: the same minimizers, smooth, and equal to ``dev^2`` up to fourth order;
* a regular form of the alignment condition for equality constraints: ``Nb^T W t = 0`` (``Nb``
  an orthonormal basis of the path normal plane, m - 1 equations) together with the margin
  ``t^T W t - lambda_max(Nb^T W Nb) >= 0`` that picks ``u_max`` rather than another eigenvector.

Accuracy: W squares N's conditioning
------------------------------------
Every eigenvalue computed from W carries an absolute error ``~ eps lambda_max``, so ``lambda_min``
from W (``det W / (lambda_max lambda_mid)``, or any root of its characteristic polynomial) is
accurate only to ``eps cond(N)^2`` relative: 1e-4 at ``cond(N) = 1e6``, and no digit at all once
``cond(N) > 1e8``. With gravity (``N = [0, J M^-1, 0, J K M^-1, ...]``, blocks growing by ~1e10 on a
7-joint arm) N is close to rank one, ``sigma_mid / sigma_max`` is often below 1e-4, and the
3x3 trigonometric formula then failed in three ways: ``det W`` came out negative (``log`` of a
negative ``lambda_min``: NaN), its ``acos`` argument ``r`` rounded to ``>= 1`` (clipped: the
derivative ``acos'(1) = -inf`` times the clip's zero is NaN), and ``lambda_mid`` from the same
formula has an unbounded derivative there.

So, when the rows of N are given (``rows``, m x k, with ``W = rows rows^T``), the small singular
values are not taken from W:

1. ``L = R^T`` (m x m, lower triangular, ``L L^T = W``) from the QR factorization ``rows^T = Q R``
   by modified Gram-Schmidt with one reorthogonalization ("twice is enough"): backward stable,
   ``L``'s singular values are N's to ``eps sigma_max`` absolute, and ``diag(L)`` multiplies to
   ``sigma_1 ... sigma_m``. All later steps work on the m x m ``L``, not on the long rows;
2. scale: ``Wh = W / tr W``, ``Lh = L / sqrt(tr W)`` (every quantity used is scale invariant),
   so no later product over- or underflows whatever the size of the blocks;
3. ``sigma_max^2 = lambda_max(Wh)``: the largest eigenvalue *is* accurate from W (absolute error
   ``eps lambda_max``). The trigonometric formula is evaluated without ``acos``: ``cos(acos(r)/3)``
   is analytic at ``r = 1`` (where W is close to rank one) and is taken from its Taylor series
   there, from ``atan2`` elsewhere;
4. (m = 3) ``sigma_max sigma_mid``: the largest singular value of the second compound ``C2(Lh)``
   (its 2x2 minors; ``C2(N) = C2(Lh) C2(Q^T)`` with ``C2(Q^T)`` orthonormal), whose singular values
   are ``sigma_i sigma_j``. The minors of the accurate ``Lh`` carry an error ``eps sigma_max^2``,
   i.e. ``eps sigma_max / sigma_mid`` relative to ``sigma_max sigma_mid``; its square is the largest
   eigenvalue of the 3x3 ``K = C2 C2^T``, again by the trigonometric formula;
5. ``sigma_min = (sigma_1 sigma_2 sigma_3) / (sigma_max sigma_mid)`` (m = 2: ``(sigma_1
   sigma_2) / sigma_max``).

The relative error of ``sigma_min`` is then ``~ eps cond(N)``, as LAPACK's SVD, instead of
``eps cond(N)^2``. Nothing needs ``u_max`` or a basis of its complement, so ``log c`` is smooth
wherever ``sigma_max`` and ``sigma_min`` are simple, exactly where the condition number itself is
smooth (two largest or two smallest singular values equal are its own kinks). Without ``rows``
the functions fall back to W alone (``det W`` and ``C2(W)``; accurate to ``eps cond^2``, still
NaN-free).

Smoothness and NaN
------------------
At the degenerate points, tiny floors keep values and derivatives finite (no 0/0): ``p > 0`` in
the trigonometric formula at an isotropic matrix, ``1 - r^2 > 0`` when its two largest eigenvalues
coincide, the discriminant of a 2x2 eigenproblem, and ``tr adj`` when ``u_max`` is undefined
(``sigma_max`` double). They change no value by more than a few ulps away from those points.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["gram_spectrum", "log_condition", "sin2_deviation", "alignment_residual",
           "alignment_margin", "row_factor"]

#: Taylor coefficients of ``1 - cos(acos(1 - h) / 3)`` in ``h`` (k = 1..7), by series reversion of
#: ``h = 9 e - 12 e^2 + 4 e^3`` (``c = 1 - e`` solves ``4 c^3 - 3 c = 1 - h``). They decay like
#: ``0.4^k``, so for ``|h| < 1e-2`` the truncation error is below 1e-20.
_COS_THIRD_SERIES = (1 / 9, 4 / 243, 28 / 6561, 80 / 59049, 2288 / 4782969, 23296 / 129140163,
                     82688 / 1162261467)
_SERIES_RADIUS = 1e-2
#: Regularizations on trace-normalized matrices (entries <= 1); see the module docstring.
_P2_FLOOR = 1e-32          # p^2 of the trigonometric formula (isotropic W)
_DISC2_FLOOR = 1e-32       # squared half-gap of a 2x2 eigenproblem (equal eigenvalues)
_SQRT_FLOOR = 1e-20        # 1 - r^2 under the square root (r = -1: two largest eigenvalues equal)
_ADJ_FLOOR = 1e-30         # tr adj(W - lambda_max I) = (l1 - l2)(l1 - l3) (u_max undefined)
_DET_FLOOR = 1e-300        # det W in the W-only fallback (rounding can make it <= 0)
_NORM_FLOOR = 1e-300       # squared Gram-Schmidt residual, unscaled rows (exact rank deficiency)
_TRACE_FLOOR = 1e-300      # trace of C2 C2^T (W of rank one)


def _cos_third_acos(r):
    """``cos(acos(r) / 3)`` for ``r`` in [-1, 1] (slightly beyond by rounding), smooth at r = 1.

    The function is analytic at ``r = 1`` but ``acos`` is not: near 1 (N close to rank one) the
    Taylor series in ``h = 1 - r`` is used, which also continues correctly to ``r > 1`` reached
    by rounding. Elsewhere ``atan2(sqrt(1 - r^2), r)``, whose derivative stays finite; only at
    ``r = -1`` (two largest eigenvalues equal, where ``lambda_max`` has a genuine kink) the
    square root needs its floor.
    """
    h = 1 - r
    acc = _COS_THIRD_SERIES[-1]
    for c in reversed(_COS_THIRD_SERIES[:-1]):
        acc = c + h * acc
    series = 1 - h * acc
    s = ca.sqrt(ca.fmax(h * (1 + r), 0) + _SQRT_FLOOR)
    generic = ca.cos(ca.atan2(s, r) / 3)
    return ca.if_else(h < _SERIES_RADIUS, series, generic)


def _lambda_max_unit(Wh):
    """Largest eigenvalue of a symmetric 2x2 or 3x3 ``Wh`` (trace ~ 1), accurate and smooth."""
    m = Wh.shape[0]
    if m == 2:
        a, b, c = Wh[0, 0], Wh[0, 1], Wh[1, 1]
        return 0.5 * (a + c) + ca.sqrt(0.25 * (a - c) ** 2 + b ** 2 + _DISC2_FLOOR)
    qm = (Wh[0, 0] + Wh[1, 1] + Wh[2, 2]) / 3
    A = Wh - qm * ca.DM.eye(3)
    p2 = (A[0, 0] ** 2 + A[1, 1] ** 2 + A[2, 2] ** 2 + 2 * (A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2)) / 6
    p = ca.sqrt(p2 + _P2_FLOOR)
    r = ca.det(A / p) / 2
    return qm + 2 * p * _cos_third_acos(r)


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


def _projector_unit(Wh, lmax):
    """``u_max u_max^T`` from the adjugate of ``Wh - lambda_max I`` (m = 2 or 3)."""
    m = Wh.shape[0]
    adj = _adjugate(Wh - lmax * ca.DM.eye(m))
    tr = ca.trace(adj)  # prod_{j > 1} (l_j - l_1): negative for m = 2, positive for m = 3
    den = -ca.fmax(-tr, _ADJ_FLOOR) if m == 2 else ca.fmax(tr, _ADJ_FLOOR)
    return adj / den


def row_factor(rows):
    """Lower-triangular ``L`` (m, m) with ``L L^T = rows rows^T``, computed from ``rows`` (m x k, m <= 3).

    ``L = R^T`` for the QR factorization ``rows^T = Q R``, by modified Gram-Schmidt on the rows
    with one reorthogonalization pass ("twice is enough", Kahan-Parlett: the second pass removes
    what rounding left of the earlier directions, so ``Q`` is orthonormal to working precision).
    It is backward stable: ``L``'s singular values are those of ``rows`` to ``eps |rows|``
    absolute, and ``diag(L)`` multiplies to ``sigma_1 ... sigma_m``, whereas a Cholesky
    factorization of ``W`` would square the conditioning. All later steps then work on the m x m
    ``L`` instead of the long rows. Smooth wherever ``rows`` has full rank (the product of the
    diagonal does not depend on the order of the rows; the factor itself does, smoothly).
    """
    m = rows.shape[0]
    basis, L = [], [[0] * m for _ in range(m)]
    for i in range(m):
        v = rows[i, :].T
        for _ in range(2):  # twice is enough
            for k, e in enumerate(basis):
                c = ca.dot(e, v)
                v = v - c * e
                L[i][k] = L[i][k] + c
        r = ca.sqrt(ca.sumsqr(v) + _NORM_FLOOR)  # the floor only matters at exact rank deficiency
        L[i][i] = r
        basis.append(v / r)
    return ca.vertcat(*[ca.horzcat(*row) for row in L])


def _compound2(A):
    """Second compound of a 3x3 matrix: its 2x2 minors, rows and columns in pair order (01, 02, 12)."""
    pairs = ((0, 1), (0, 2), (1, 2))
    return ca.vertcat(*[ca.horzcat(*[A[i, k] * A[j, l] - A[i, l] * A[j, k] for k, l in pairs])
                        for i, j in pairs])


def _lambda_max_psd(K):
    """``lambda_max`` of a symmetric positive semi-definite 3x3 ``K``, normalized by its trace first.

    The floors of :func:`_lambda_max_unit` are absolute, so ``K`` (whose trace can be ~1e-12 when
    W is ill conditioned) is brought to trace one before.
    """
    tr = ca.fmax(ca.trace(K), _TRACE_FLOOR)
    return tr * _lambda_max_unit(K / tr)


def _spectrum_unit(Wh, Lh=None):
    """``(lambda_max, lambda_max lambda_mid or None, log(sigma_1 ... sigma_m))`` of trace-one ``Wh``.

    ``Lh`` (m x m lower triangular, ``Wh = Lh Lh^T``, from :func:`row_factor`) gives the accurate
    small eigenvalues; without it they come from ``Wh`` (module docstring).
    """
    m = Wh.shape[0]
    lmax = _lambda_max_unit(Wh)
    if Lh is not None:
        log_vol = sum(ca.log(Lh[i, i]) for i in range(m))
    else:
        log_vol = 0.5 * ca.log(ca.fmax(ca.det(Wh), _DET_FLOOR))
    if m == 2:
        return lmax, None, log_vol
    if Lh is not None:
        C = _compound2(Lh)  # formed from the accurate factor before its Gram matrix
        top2 = _lambda_max_psd(C @ C.T)
    else:
        top2 = _lambda_max_psd(_compound2(Wh))  # C2(W) = C2(L) C2(L)^T
    # l_mid >= l_min, i.e. (l_max l_mid)^2 >= l_max vol^2: a true bound, active only where rounding
    # (or an exactly rank-deficient input) would break it, so that log c stays finite and >= 0.
    top2 = ca.fmax(top2, ca.sqrt(lmax) * ca.exp(log_vol))
    return lmax, top2, log_vol


def _unit(W, rows=None):
    """``W / tr W``, the factor of ``rows`` (:func:`row_factor`) over ``sqrt(tr W)``, and ``tr W``.

    The rows are factored before scaling (the factor's entries are no larger than W's square
    roots) and only the m x m factor is scaled: cheaper than scaling the long rows.
    """
    tr = ca.trace(W)
    Lh = None if rows is None else row_factor(rows) / ca.sqrt(tr)
    return W / tr, Lh, tr


def gram_spectrum(W, rows=None) -> tuple:
    """Eigenvalues of ``W`` (m = 2 or 3), descending: ``(lambda_max, [lambda_mid,] lambda_min)``.

    Parameters
    ----------
    W : casadi SX/MX (m, m)
        Symmetric positive semi-definite Gram matrix ``N N^T``.
    rows : casadi SX/MX (m, k), optional
        N itself (or any ``R`` with ``R R^T = W``, e.g. only N's non-zero blocks): then the
        small eigenvalues are accurate to ``eps cond(N)`` relative instead of ``eps cond(N)^2``.
    """
    m = W.shape[0]
    if m not in (2, 3):
        raise ValueError(f"closed-form eigenvalues need m = 2 or 3, got {m}")
    Wh, Lh, tr = _unit(W, rows)
    lmax, top2, log_vol = _spectrum_unit(Wh, Lh)
    vol2 = ca.exp(2 * log_vol)
    if m == 2:
        return tr * lmax, tr * vol2 / lmax
    return tr * lmax, tr * top2 / lmax, tr * vol2 / top2


def log_condition(W, rows=None):
    """``log(sigma_max / sigma_min)`` of N from ``W = N N^T`` (m x m), optionally N's ``rows``.

    Computed from logarithms of the factors on the trace-normalized problem, so nothing over- or
    underflows: ``log c = log l_max - log(sigma_1 sigma_2)`` (m = 2) and ``log c = (log l_max +
    log(l_max l_mid)) / 2 - log(sigma_1 sigma_2 sigma_3)`` (m = 3).
    """
    m = W.shape[0]
    if m not in (2, 3):
        raise ValueError(f"closed-form eigenvalues need m = 2 or 3, got {m}")
    Wh, Lh, _ = _unit(W, rows)
    lmax, top2, log_vol = _spectrum_unit(Wh, Lh)
    if m == 2:  # sigma_min^2 = vol^2 / lambda_max
        return ca.log(lmax) - log_vol
    return 0.5 * (ca.log(lmax) + ca.log(top2)) - log_vol


def sin2_deviation(W, t):
    """``sin^2`` of the angle between ``u_max`` of ``W`` and the direction ``t`` (m,).

    Needs only ``lambda_max`` and its eigenvector, which are accurate from W itself.
    """
    Wh, _, _ = _unit(W)
    P = _projector_unit(Wh, _lambda_max_unit(Wh))
    return 1 - ca.bilin(P, t, t) / ca.sumsqr(t)


def alignment_residual(W, t, normals):
    """``Nb^T W t`` (m - 1,): zero iff ``t`` is an eigenvector of ``W`` (``normals`` (m, m-1))."""
    return ca.mtimes(normals.T, ca.mtimes(W, t))


def alignment_margin(W, t, normals):
    """``t^T W t / |t|^2 - lambda_max(Nb^T W Nb)``: >= 0 picks ``u_max`` along t.

    Evaluated on ``W / tr W`` and scaled back (the largest eigenvalues only: accurate from W).
    """
    Wh, _, tr = _unit(W)
    Wn = ca.mtimes(normals.T, ca.mtimes(Wh, normals))
    top = Wn[0, 0] if Wn.shape[0] == 1 else _lambda_max_unit(Wn)
    return tr * (ca.bilin(Wh, t, t) / ca.sumsqr(t) - top)
