"""Quintic Hermite algebra of the transcription: knot times, interior samples, smoothness.

Between knots ``t_k < t_{k+1}`` (``h = t_{k+1} - t_k``) the motion of every joint is the unique
quintic matching position, velocity and acceleration at both ends. On the unit interval
``r = (t - t_k) / h`` its monomial coefficients are ``H @ [p0, v0 h, a0 h^2, p1, v1 h, a1 h^2]``,
so any quantity at a fixed fraction of every segment (position, velocity, acceleration) is a fixed
linear combination of the two knots' data: a constant sparse matrix acting on the decision vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from dynshape.errors import ProblemError

__all__ = ["DEFAULT_SUBDIVISIONS", "QUINTIC_BASIS", "Layout", "hermite_rows", "knot_times", "interior_maps", "segment_maps",
           "smoothness_gram", "sparse_dm"]

DEFAULT_SUBDIVISIONS = 4  # knots per path interval: K = 4 (P - 1) + 1 (37 for the paper's 10 points)


def _quintic_basis() -> np.ndarray:
    """``H`` (6, 6): monomial coefficients on [0, 1] from ``[p0, v0 h, a0 h^2, p1, v1 h, a1 h^2]``."""
    A = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, 1, 1, 1, 1, 1],
        [0, 1, 2, 3, 4, 5],
        [0, 0, 2, 6, 12, 20],
    ], dtype=float)
    return np.linalg.inv(A)


#: ``H`` (6, 6): monomial coefficients on [0, 1] of the quintic piece from its scaled knot data.
QUINTIC_BASIS = _quintic_basis()
_I = np.arange(6)
# int_0^1 p''(r)^2 dr = c^T Q2 c for the monomial coefficients c.
_Q2 = np.array([[i * (i - 1) * j * (j - 1) / (i + j - 3) if i >= 2 and j >= 2 else 0.0 for j in range(6)]
                for i in range(6)])
_ACC_GRAM = QUINTIC_BASIS.T @ _Q2 @ QUINTIC_BASIS  # in terms of the scaled data vector


def hermite_rows(r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights on the scaled data giving value, d/dr and d^2/dr^2 of a quintic piece at ``r``."""
    val = r ** _I
    d1 = np.where(_I >= 1, _I * r ** np.maximum(_I - 1, 0), 0.0)
    d2 = np.where(_I >= 2, _I * (_I - 1) * r ** np.maximum(_I - 2, 0), 0.0)
    return val @ QUINTIC_BASIS, d1 @ QUINTIC_BASIS, d2 @ QUINTIC_BASIS


def knot_times(point_times: np.ndarray, knots: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Knot times including every path-point time.

    Parameters
    ----------
    point_times : ndarray (P,)
        Times of the path points, s (increasing, first 0, last t_f).
    knots : int or None
        Total number of knots ``K >= P``; ``None`` gives ``DEFAULT_SUBDIVISIONS`` per interval.

    Returns
    -------
    t : ndarray (K,)
        Knot times, s.
    point_index : ndarray (P,)
        Index of each path point among the knots.
    """
    P = len(point_times)
    if knots is None:
        knots = DEFAULT_SUBDIVISIONS * (P - 1) + 1
    if isinstance(knots, bool) or not isinstance(knots, (int, np.integer)) or knots < P:
        raise ProblemError(f"planner.nlp.knots must be an integer >= the {P} path points, got {knots!r}")
    durations = np.diff(point_times)
    extra = knots - P
    # Largest-remainder allocation of the extra knots, proportional to interval durations.
    share = extra * durations / durations.sum()
    alloc = np.floor(share).astype(int)
    for i in np.argsort(-(share - alloc))[: extra - alloc.sum()]:
        alloc[i] += 1
    t, idx = [point_times[0]], [0]
    for i in range(P - 1):
        pieces = alloc[i] + 1
        t.extend(point_times[i] + durations[i] * np.arange(1, pieces + 1) / pieces)
        idx.append(len(t) - 1)
    return np.array(t), np.array(idx)


def sparse_dm(rows, cols, vals, nrows: int, ncols: int) -> ca.DM:
    """A sparse casadi matrix from triplets (duplicates summed)."""
    mat = sp.coo_matrix((vals, (rows, cols)), shape=(nrows, ncols)).tocsc()
    mat.sum_duplicates()
    return ca.DM(ca.Sparsity(nrows, ncols, mat.indptr.tolist(), mat.indices.tolist()), mat.data.tolist())


@dataclass(frozen=True)
class Layout:
    """Decision vector ``x = [q_0, qd_0, qdd_0, q_1, ...]`` of ``n`` joints at ``K`` knots."""

    n: int
    K: int

    def slices(self, k: int) -> tuple[slice, slice, slice]:
        """Slices of ``q_k``, ``qd_k``, ``qdd_k`` in ``x``."""
        base = 3 * self.n * k
        n = self.n
        return slice(base, base + n), slice(base + n, base + 2 * n), slice(base + 2 * n, base + 3 * n)

    @property
    def size(self) -> int:
        return 3 * self.n * self.K

    def pack(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """``(q, qd, qdd)`` each (K, n) -> the decision vector (3 n K,)."""
        return np.stack([q, qd, qdd], axis=1).reshape(-1)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decision vector -> ``(q, qd, qdd)`` each (K, n)."""
        X = np.asarray(x, dtype=float).reshape(self.K, 3, self.n)
        return X[:, 0], X[:, 1], X[:, 2]


def interior_maps(t: np.ndarray, n: int, frac: float) -> tuple[ca.DM, ca.DM, ca.DM]:
    """Sparse matrices mapping the decision vector to q, qd, qdd at fraction ``frac`` of every
    segment, each (n (K-1), 3 n K), rows segment-major (:func:`segment_maps`' blocks placed)."""
    K = len(t)
    layout = Layout(n, K)
    blocks = segment_maps(t, n, np.array([frac]))[:, 0]
    mats = []
    for order in range(3):
        r, c, v = [], [], []
        for k in range(K - 1):
            for i in range(6):
                knot, part = k + (i >= 3), i % 3  # part 0: q, 1: qd, 2: qdd
                for j in range(n):
                    r.append(k * n + j)
                    c.append(3 * n * knot + part * n + j)
                    v.append(blocks[k, order * n + j, i * n + j])
        mats.append(sparse_dm(r, c, v, n * (K - 1), layout.size))
    return tuple(mats)


def segment_maps(t: np.ndarray, n: int, fractions: np.ndarray) -> np.ndarray:
    """Dense maps from a segment's two knot blocks to ``[q; qd; qdd]`` at ``fractions`` of it.

    Returns ``(K - 1, F, 3 n, 6 n)``: entry ``[k, i]`` applied to ``[x_k; x_{k+1}]`` (the knots'
    ``[q; qd; qdd]`` blocks of the decision vector, :class:`Layout`) gives the quintic piece's
    value, rate and acceleration at ``t_k + fractions[i] (t_{k+1} - t_k)``.
    """
    K, fr = len(t), np.asarray(fractions, float)
    out = np.zeros((K - 1, len(fr), 3 * n, 6 * n))
    eye = np.eye(n)
    for k in range(K - 1):
        h = t[k + 1] - t[k]
        scale = (1.0, h, h ** 2, 1.0, h, h ** 2)
        for i, r in enumerate(fr):
            for order, row in enumerate(hermite_rows(float(r))):
                for c in range(6):
                    out[k, i, order * n:(order + 1) * n, c * n:(c + 1) * n] = row[c] * scale[c] / h ** order * eye
    return out


def smoothness_gram(t: np.ndarray, n: int) -> ca.DM:
    """Sparse ``Qs`` with ``x^T Qs x = int |qdd|^2 dt`` exactly for the quintic pieces."""
    K = len(t)
    size = Layout(n, K).size
    r, c, v = [], [], []
    for k in range(K - 1):
        h = t[k + 1] - t[k]
        scale = np.array([1.0, h, h ** 2, 1.0, h, h ** 2])
        G = _ACC_GRAM * np.outer(scale, scale) / h ** 3
        for j in range(n):
            idx = [3 * n * (k + (i >= 3)) + (i % 3) * n + j for i in range(6)]
            for a in range(6):
                for b in range(6):
                    r.append(idx[a])
                    c.append(idx[b])
                    v.append(G[a, b])
    return sparse_dm(r, c, v, size, size)
