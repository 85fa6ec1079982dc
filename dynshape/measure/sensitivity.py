"""The sensitivity measure (paper Sec. II): output controllability matrix, singular directions.

Linearizing ``M(q) qdd + h + g = tau + d`` at rest gives (eq. 5)::

    A = [[0, I], [-M^-1 G, 0]],   B = [[0], [M^-1]],   C = [J, 0]

and the output controllability matrix (eq. 6) ``N = C [B, AB, ..., A^(2n-1) B]`` (m, 2n^2).
With ``K = -M^-1 G`` the powers of ``A`` have a closed block form, ``A^(2j) B = [0; K^j M^-1]`` and
``A^(2j+1) B = [K^j M^-1; 0]``, so::

    N = [0, J M^-1, 0, J K M^-1, 0, J K^2 M^-1, ..., 0, J K^(n-1) M^-1].

:func:`sensitivity` builds ``N`` block by block from that form, each block from the previous one by
one ``n x n`` solve with ``M``. Forming ``A^k`` as ``2n x 2n`` matrix powers would mix the
structurally zero blocks with rounding error of the size of the largest block (``|K|^(n-1)``
grows fast for 7 joints); the block form keeps those zeros exact and each block accurate to
working precision relative to its own size.

The symbolic counterparts (:class:`SymbolicMeasure`) work on the ``m x m`` Gram matrix
``W = N N^T`` (its eigenvalues are the squared singular values, its eigenvectors the left singular
vectors) in closed form, so they are smooth for the optimizer:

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

from dataclasses import dataclass, field
import weakref

import casadi as ca
import numpy as np
from scipy.linalg import expm

from dynshape.model.robot import Robot
from dynshape.model.symbolic import cholesky_solve

__all__ = [
    "Sensitivity",
    "SymbolicMeasure",
    "sensitivity",
    "deviation_angle",
    "normal_basis",
    "output_gramian",
    "gravity_acts",
    "symbolic_measure",
    "gram_eigenvalues",
    "sin2_deviation",
    "alignment_residual",
    "alignment_margin",
    "log_condition",
]


def deviation_angle(u: np.ndarray, u_t: np.ndarray) -> float:
    """Angle between the lines spanned by ``u`` and ``u_t``, rad in [0, pi/2].

    Sign-invariant (``u`` and ``-u`` are the same direction). Computed with ``atan2`` of the
    orthogonal and parallel parts, which stays accurate for tiny angles where ``arccos`` of a
    dot product near 1 loses half the digits.
    """
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    t = np.asarray(u_t, dtype=float) / np.linalg.norm(u_t)
    c = abs(float(u @ t))
    s = float(np.linalg.norm(u - (u @ t) * t))
    return float(np.arctan2(s, c))


def normal_basis(t: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the space orthogonal to ``t`` (m,), shape (m, m - 1).

    For m = 2 it is ``t`` rotated by +90 deg; for m = 3 a deterministic right-handed pair.
    """
    t = np.asarray(t, dtype=float)
    t = t / np.linalg.norm(t)
    if t.size == 2:
        return np.array([[-t[1]], [t[0]]])
    # Householder-free: pick the world axis least aligned with t.
    e = np.eye(t.size)[int(np.argmin(np.abs(t)))]
    n1 = e - (e @ t) * t
    n1 /= np.linalg.norm(n1)
    n2 = np.cross(t, n1)
    return np.column_stack([n1, n2])


def gravity_acts(robot: Robot, samples: int = 8, seed: int = 0) -> bool:
    """Whether ``G = dg/dq`` is non-zero somewhere (False for arms in a horizontal plane).

    Checked numerically at ``samples`` postures inside the joint limits.
    """
    rng = np.random.default_rng(seed)
    lo, hi = robot.position_limits.T
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    scale = 1.0
    for _ in range(samples):
        q = rng.uniform(lo, hi)
        G = robot.gravity_derivative(q)
        scale = max(scale, float(np.abs(robot.mass_matrix(q)).max()))
        if np.abs(G).max() > 1e-12 * scale:
            return True
    return False


@dataclass(frozen=True)
class Sensitivity:
    """The sensitivity measure of a posture.

    Attributes
    ----------
    q : ndarray (n,)
        Posture, rad.
    A, B, C : ndarray
        Linearized state-space model (eq. 5), shapes (2n, 2n), (2n, n), (m, 2n).
    N : ndarray (m, 2 n^2)
        Output controllability matrix (eq. 6).
    singular_values : ndarray (m,)
        Descending.
    U : ndarray (m, m)
        Left singular vectors as columns, matching ``singular_values``.
    """

    q: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    N: np.ndarray
    singular_values: np.ndarray
    U: np.ndarray = field(repr=False)

    @property
    def u_max(self) -> np.ndarray:
        """Left singular vector of the largest singular value, (m,)."""
        return self.U[:, 0]

    @property
    def u_min(self) -> np.ndarray:
        """Left singular vector of the smallest singular value, (m,)."""
        return self.U[:, -1]

    @property
    def condition_number(self) -> float:
        """``sigma_max / sigma_min`` (eq. 8); ``inf`` at a singular posture."""
        s = self.singular_values
        return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")

    def deviation_angle(self, u_t: np.ndarray) -> float:
        """Angle between ``u_max`` and the path direction ``u_t``, rad in [0, pi/2]."""
        return deviation_angle(self.u_max, u_t)

    def gain(self, u: np.ndarray) -> float:
        """``|u^T N|`` for a unit direction ``u`` (m,): how strongly torques move the tool along u."""
        u = np.asarray(u, dtype=float)
        return float(np.linalg.norm((u / np.linalg.norm(u)) @ self.N))


def _n_blocks(M: np.ndarray, J: np.ndarray, G: np.ndarray) -> list[np.ndarray]:
    """The non-zero blocks ``J K^j M^-1`` (j = 0..n-1) of N, each (m, n)."""
    n = M.shape[0]
    Y = np.linalg.solve(M, np.eye(n))  # K^0 M^-1
    blocks = [J @ Y]
    for _ in range(1, n):
        Y = np.linalg.solve(M, -G @ Y)  # K^j M^-1 = -M^-1 G K^(j-1) M^-1
        blocks.append(J @ Y)
    return blocks


def sensitivity(robot: Robot, q: np.ndarray) -> Sensitivity:
    """The sensitivity measure of ``robot`` at posture ``q`` (n,), rad.

    Returns
    -------
    Sensitivity
        ``A, B, C`` (eq. 5), ``N`` (eq. 6) and its SVD.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    n, m = robot.n, robot.m
    M = robot.mass_matrix(q)
    J = robot.jacobian(q)
    G = robot.gravity_derivative(q)
    Minv = np.linalg.solve(M, np.eye(n))
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -Minv @ G
    B = np.vstack([np.zeros((n, n)), Minv])
    C = np.hstack([J, np.zeros((m, n))])
    N = np.zeros((m, 2 * n * n))
    for j, block in enumerate(_n_blocks(M, J, G)):
        N[:, (2 * j + 1) * n:(2 * j + 2) * n] = block
    U, s, _ = np.linalg.svd(N, full_matrices=False)
    return Sensitivity(q=q, A=A, B=B, C=C, N=N, singular_values=s, U=U)


def output_gramian(robot: Robot, q: np.ndarray, horizon: float) -> np.ndarray:
    """Finite-horizon output controllability Gramian ``C W(T) C^T``, (m, m), m^2 / (N m)^2 / s.

    ``W(T) = int_0^T e^(A s) B B^T e^(A^T s) ds``, computed exactly with Van Loan's block-matrix
    exponential. For white-noise torques of intensity ``s^2`` (N^2 m^2 s) acting for ``T`` seconds
    on the arm at rest, the tool's position error covariance of the linearized model is
    ``s^2 C W(T) C^T``.
    """
    sens = sensitivity(robot, q)
    A, B, C = sens.A, sens.B, sens.C
    k = A.shape[0]
    H = np.zeros((2 * k, 2 * k))
    H[:k, :k] = -A
    H[:k, k:] = B @ B.T
    H[k:, k:] = A.T
    E = expm(H * horizon)
    Phi_T = E[k:, k:].T  # e^(A T)
    W = Phi_T @ E[:k, k:]
    W = 0.5 * (W + W.T)
    return C @ W @ C.T


# --- symbolic (closed-form) measures on the Gram matrix W = N N^T ------------------------------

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


@dataclass(frozen=True)
class SymbolicMeasure:
    """CasADi functions of the posture for the sensitivity measure.

    Attributes
    ----------
    jminv : casadi.Function
        ``q -> J M^-1`` (m, n).
    gram : casadi.Function
        ``q -> W = N N^T`` (m, m).
    log_condition : casadi.Function
        ``q -> log c``.
    sin2_deviation : casadi.Function
        ``(q, t) -> sin^2(deviation)``, t (m,) the path direction.
    alignment : casadi.Function
        ``(q, t, normals) -> (residual (m-1,), margin)``, see :func:`alignment_residual`.
    gravity_acts : bool
        False when ``G = 0`` (then ``N`` has the single block ``J M^-1``).
    """

    jminv: ca.Function
    gram: ca.Function
    log_condition: ca.Function
    sin2_deviation: ca.Function
    alignment: ca.Function
    gravity_acts: bool


_MEASURES: "weakref.WeakKeyDictionary[Robot, SymbolicMeasure]" = weakref.WeakKeyDictionary()


def symbolic_measure(robot: Robot) -> SymbolicMeasure:
    """The closed-form symbolic measure for ``robot`` (m = 2 or 3), built once per robot."""
    cached = _MEASURES.get(robot)
    if cached is not None:
        return cached
    sym = robot.symbolic
    n, m = robot.n, robot.m
    q = ca.SX.sym("q", n)
    t = ca.SX.sym("t", m)
    normals = ca.SX.sym("normals", m, m - 1)
    M = sym.mass_matrix(q)
    J = sym.jacobian(q)
    Y = cholesky_solve(M, ca.SX.eye(n))  # M^-1, symmetric
    JY = J @ Y
    W = JY @ JY.T
    acts = gravity_acts(robot)
    if acts:
        G = sym.gravity_derivative(q)
        Yj = Y
        for _ in range(1, n):
            Yj = cholesky_solve(M, -G @ Yj)
            B = J @ Yj
            W = W + B @ B.T
    opts = {"cse": True}
    res = SymbolicMeasure(
        jminv=ca.Function("jminv", [q], [JY], ["q"], ["JMinv"], opts),
        gram=ca.Function("gram", [q], [W], ["q"], ["W"], opts),
        log_condition=ca.Function("log_condition", [q], [log_condition(W)], ["q"], ["logc"], opts),
        sin2_deviation=ca.Function("sin2_deviation", [q, t], [sin2_deviation(W, t)], ["q", "t"],
                                   ["s2"], opts),
        alignment=ca.Function("alignment", [q, t, normals],
                              [alignment_residual(W, t, normals), alignment_margin(W, t, normals)],
                              ["q", "t", "normals"], ["residual", "margin"], opts),
        gravity_acts=acts,
    )
    _MEASURES[robot] = res
    return res
