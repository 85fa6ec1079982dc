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

The symbolic counterparts are in :mod:`dynshape.measure.casadi_measure`, the Gramians in
:mod:`dynshape.measure.gramian`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from dynshape.model.robot import Robot

__all__ = ["Sensitivity", "PostureMeasure", "sensitivity", "deviation_angle", "normal_basis", "gravity_acts"]


def deviation_angle(u: np.ndarray, u_t: np.ndarray) -> float:
    """Angle between the lines spanned by ``u`` and ``u_t``, rad in [0, pi/2].

    Sign-invariant (``u`` and ``-u`` are the same direction). Computed with ``atan2`` of the
    orthogonal and parallel parts, which stays accurate for tiny angles where ``arccos`` of a
    dot product near 1 loses half the digits.
    """
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    t = np.asarray(u_t, dtype=float) / np.linalg.norm(u_t)
    return _unit_line_angle(u, t)


def _unit_line_angle(u: np.ndarray, t: np.ndarray) -> float:
    """:func:`deviation_angle` for unit vectors (no normalization: the planners' inner loop)."""
    c = float(u @ t)
    d = u - c * t
    return math.atan2(math.sqrt(float(d @ d)), abs(c))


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

    Checked numerically at ``samples`` postures inside the joint limits (seeded), once per robot.
    """
    def check() -> bool:
        rng = np.random.default_rng(seed)
        lo, hi = robot.sampling_range()
        scale = 1.0
        for _ in range(samples):
            q = rng.uniform(lo, hi)
            G = robot.gravity_derivative(q)
            scale = max(scale, float(np.abs(robot.mass_matrix(q)).max()))
            if np.abs(G).max() > 1e-12 * scale:
                return True
        return False

    return robot.cached(("gravity_acts", samples, seed), check)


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




class PostureMeasure:
    """Deviation angle and condition number of many postures of one robot, fast.

    Equal to :func:`sensitivity` (``u_max``, ``condition_number``) to rounding, for the planners'
    inner loops: whether gravity acts is decided once, not per posture, and LAPACK is called
    directly (the NumPy wrappers' overhead is larger than the work at these sizes).

    * ``G = 0``: the SVD of ``J M^-1`` (m, n), which has the singular values and left singular
      vectors of N (its other blocks are zero).
    * With gravity: one Cholesky factorization of ``M`` gives ``M^-1`` and ``K = -M^-1 G``, the
      blocks ``J K^j M^-1`` of N (module docstring) follow by matrix products (``J K^j`` updated
      by one product with ``K``), and one SVD of their row (m, n^2). :func:`sensitivity` instead
      solves with ``M`` for every block and builds the whole state-space model: 2.4 times the
      time. The two agree to about 1e-12 relative in the condition number and 1e-12 rad in the
      deviation (tests/test_randomized.py); :func:`sensitivity` remains the fallback when ``M``
      is not numerically positive definite.
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.gravity = gravity_acts(robot)
        self._eye = np.eye(robot.n)

    def __call__(self, q: np.ndarray, u_t: np.ndarray, J: np.ndarray | None = None) -> tuple[float, float]:
        """``(deviation angle rad, condition number)`` at ``q`` (n,) for the unit tangent ``u_t`` (m,).

        ``J`` (m, n), the tool position Jacobian at ``q``, may be passed when already known.
        """
        return self.with_direction(q, u_t, J)[:2]

    def with_direction(self, q: np.ndarray, u_t: np.ndarray, J: np.ndarray | None = None
                       ) -> tuple[float, float, np.ndarray]:
        """``(deviation angle rad, condition number, u_max (m,))``: :meth:`__call__` and the direction
        it measured (sign arbitrary)."""
        s, u = self.singular(q, J)
        cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
        return _unit_line_angle(u, u_t), cond, u

    def singular(self, q: np.ndarray, J: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(singular values (m,), u_max (m,))`` of N at ``q`` (n,); ``u_max``'s sign is arbitrary."""
        robot = self.robot
        if J is None:
            J = robot.jacobian(q)
        # CRBA fills the upper triangle only, and that is all LAPACK's Cholesky routines below read
        # (lower=0; they copy M, so Pinocchio's buffer is not overwritten).
        M = pin.crba(robot.model, robot.data, q)
        if self.gravity:
            s_u = self._with_gravity(q, M, J)
        else:
            _, XT, info = lapack.dposv(M, J.T)  # M^-1 J^T = (J M^-1)^T
            s_u = None
            if info == 0:
                U, s, _, info = lapack.dgesdd(XT.T, compute_uv=1, full_matrices=0)
                if info != 0:
                    U, s, _ = np.linalg.svd(XT.T, full_matrices=False)
                s_u = s, U[:, 0]
        if s_u is None:
            sens = sensitivity(robot, q)
            s_u = sens.singular_values, sens.u_max
        return s_u

    def _with_gravity(self, q: np.ndarray, M: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Singular values and ``u_max`` of N from one Cholesky of ``M``; None if it fails."""
        robot, n = self.robot, self.robot.n
        G = pin.computeGeneralizedGravityDerivatives(robot.model, robot.data, q)
        c, info = lapack.dpotrf(M, lower=0)
        if info != 0:
            return None
        Minv, info1 = lapack.dpotrs(c, self._eye, lower=0)
        K, info2 = lapack.dpotrs(c, -G, lower=0)  # K = -M^-1 G
        if info1 != 0 or info2 != 0:
            return None
        m = J.shape[0]
        W = np.empty((n, m, n))  # J K^j, j = 0..n-1
        W[0] = J
        for j in range(1, n):
            W[j] = W[j - 1] @ K
        # All blocks J K^j M^-1 in one product, laid side by side: N's non-zero columns, in order.
        N = (W.reshape(n * m, n) @ Minv).reshape(n, m, n).transpose(1, 0, 2).reshape(m, n * n)
        U, s, _, info = lapack.dgesdd(N, compute_uv=1, full_matrices=0)
        if info != 0 or not np.all(np.isfinite(s)):
            return None
        return s, U[:, 0]
