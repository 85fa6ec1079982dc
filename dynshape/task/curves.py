"""Pieces of composite tool paths: straight pieces, circular arcs and splines through samples.

A composite :class:`~dynshape.task.path.Path` is a sequence of pieces, each parametrized by its
own arc length ``s in [0, length]``, giving its point, unit tangent and ``d^2 p / ds^2`` there,
the workpiece normal where it carries one, and the closest point to a tool position near a first
guess.

Sampled seams are a not-a-knot cubic spline through the samples in their cumulative chord length
``u``, re-parametrized by its exact arc length: ``S(u)`` by 16-point Gauss-Legendre quadrature of
``|c'(u)|`` on each sample interval and ``u(s)`` by Newton's method to round-off, so the tangent
is unit and ``d^2 p / ds^2`` is the curve's curvature vector to machine precision. The curve is C2
(cubic spline, smooth re-parametrization); the not-a-knot end conditions (one cubic over the first
two and over the last two sample intervals) impose nothing at the ends, so the curve and its
curvature follow the samples up to the seam's ends. The file's normals are a not-a-knot cubic
spline in the same parameter, made orthogonal to the tangent and unit: they follow the file's
normals up to the ends, and where those still turn at an end, the interpolated ones do too.

A seam's leads (:class:`LeadPiece`) continue it: the raw vectors whose unit (and, for the normal,
tangent-orthogonal) parts are the seam's tangent and normal are continued past each end by their
second-order Taylor expansion in arc length. The lead's position is the integral of its unit
tangent, so the lead is parametrized by its arc length and exactly as long as asked; position is
C3 across the join (tangent, curvature vector and its derivative continuous) and the normal C2, so
a held axis keeps turning at the seam's rate and acceleration there. The lead therefore curves
with the seam's end curvature and leaves the straight line along the end tangent by about
``kappa L^2 / 2`` (``kappa`` the end curvature, ``L`` the lead's length;
:attr:`LeadPiece.offset`). Its far end needs no rest condition: the tool is at rest there, so the
path's derivatives in arc length do not reach the motion.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from dynshape.errors import ProblemError

__all__ = ["LinePiece", "ArcPiece", "SplinePiece", "LeadPiece", "Corner", "PieceChain", "spline_through", "blend_pieces"]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)


@dataclass(frozen=True, eq=False)
class LinePiece:
    """A straight piece from ``a`` along the unit direction ``d`` for ``length`` m.

    ``nrm``: the workpiece normal held along it (3-D), or None for the path's normal.
    """

    a: np.ndarray
    d: np.ndarray
    length: float
    nrm: np.ndarray | None = None

    def eval(self, s: np.ndarray, order: int) -> np.ndarray:
        """Point (order 0), unit tangent (1) or ``d^2 p / ds^2`` (2) at local arc lengths ``s`` (S,)."""
        if order == 0:
            return self.a + s[:, None] * self.d
        if order == 1:
            return np.tile(self.d, (s.size, 1))
        return np.zeros((s.size, self.d.size))

    def normal(self, s: np.ndarray) -> np.ndarray | None:
        return None if self.nrm is None else np.tile(self.nrm, (s.size, 1))

    def refine(self, p: np.ndarray, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local arc length (P,) and the closest point (P, m) of this piece for positions ``p``
        (P, m), from first guesses ``s0`` (P,)."""
        s = np.clip((p - self.a) @ self.d, 0.0, self.length)
        return s, self.eval(s, 0)


@dataclass(frozen=True, eq=False)
class ArcPiece:
    """A circular arc ``c + r (cos(s/r) e1 + sin(s/r) e2)``, ``s in [0, r sweep]`` (sweep > 0)."""

    center: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    radius: float
    sweep: float

    @property
    def length(self) -> float:
        return self.radius * self.sweep

    def eval(self, s: np.ndarray, order: int) -> np.ndarray:
        phi = s / self.radius
        c, sn = np.cos(phi)[:, None], np.sin(phi)[:, None]
        if order == 0:
            return self.center + self.radius * (c * self.e1 + sn * self.e2)
        if order == 1:
            return -sn * self.e1 + c * self.e2
        return -(c * self.e1 + sn * self.e2) / self.radius

    def normal(self, s: np.ndarray) -> None:
        return None

    def refine(self, p: np.ndarray, s0: np.ndarray) -> np.ndarray:
        rel = p - self.center
        phi = np.mod(np.arctan2(rel @ self.e2, rel @ self.e1), 2 * np.pi)
        outside = phi > self.sweep
        # Outside the sweep the closest point is whichever end is nearer on the circle.
        phi = np.where(outside, np.where(phi - self.sweep < 2 * np.pi - phi, self.sweep, 0.0), phi)
        s = phi * self.radius
        return s, self.eval(s, 0)


class SplinePiece:
    """A not-a-knot cubic spline through samples, re-parametrized by its exact arc length.

    Parameters
    ----------
    samples : ndarray (N, m)
        Points, m, N >= 4, no two consecutive ones equal.
    normals : ndarray (N, 3) or None
        Unit workpiece normals at the samples (3-D).
    """

    def __init__(self, samples: np.ndarray, normals: np.ndarray | None = None):
        self.samples = samples
        self.u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(samples, axis=0), axis=1))])
        # Not-a-knot, for the curve and the normals: end conditions that force the curvature or
        # the normal's slope to zero bend them within the first and last sample interval
        # (d^2 n / ds^2 ~ 3 (dn/ds) / spacing there where the normals still turn), which a plan's
        # knots cannot follow; the leads (LeadPiece) continue whatever the seam does at its ends.
        self.c = CubicSpline(self.u, samples, axis=0, bc_type="not-a-knot")
        self.c1 = self.c.derivative(1)
        self.c2 = self.c.derivative(2)
        self.c3 = self.c.derivative(3)
        self.n_spline = None if normals is None else CubicSpline(self.u, normals, axis=0, bc_type="not-a-knot")
        a, b = self.u[:-1], self.u[1:]
        nodes = (a + b)[:, None] / 2 + (b - a)[:, None] / 2 * _GL_X
        seg = (b - a) / 2 * (self._speed(nodes) @ _GL_W)
        self.S = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self.S[-1])
        self._u_table = np.linspace(0.0, self.u[-1], 32 * self.u.size)
        self._s_table = self.arc_length(self._u_table)

    def _speed(self, u: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.c1(u), axis=-1)

    def _interval(self, u: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.u, u, side="right") - 1, 0, self.u.size - 2)

    def arc_length(self, u: np.ndarray) -> np.ndarray:
        """Arc length ``S(u)`` at chord parameters ``u`` (S,), m."""
        i = self._interval(u)
        a = self.u[i]
        half = (u - a) / 2
        nodes = a[:, None] + half[:, None] * (_GL_X + 1)
        return self.S[i] + half * (self._speed(nodes) @ _GL_W)

    def parameter(self, s: np.ndarray) -> np.ndarray:
        """Chord parameter ``u(s)`` at arc lengths ``s`` (S,) by Newton's method (to round-off)."""
        s = np.clip(s, 0.0, self.length)
        i = np.clip(np.searchsorted(self.S, s, side="right") - 1, 0, self.S.size - 2)
        lo, hi = self.u[i], self.u[i + 1]
        u = lo + (s - self.S[i]) / (self.S[i + 1] - self.S[i]) * (hi - lo)
        for _ in range(12):
            # Integral from the interval's own start, so that Newton stays on one cubic piece.
            half = (u - lo) / 2
            nodes = lo[:, None] + half[:, None] * (_GL_X + 1)
            f = self.S[i] + half * (self._speed(nodes) @ _GL_W) - s
            u = np.clip(u - f / self._speed(u), lo, hi)
            if np.max(np.abs(f), initial=0.0) <= 1e-15 * max(1.0, self.length):
                break
        return u

    def eval(self, s: np.ndarray, order: int) -> np.ndarray:
        u = self.parameter(s)
        if order == 0:
            return self.c(u)
        d1 = self.c1(u)
        sp = np.linalg.norm(d1, axis=1, keepdims=True)
        t = d1 / sp
        if order == 1:
            return t
        d2 = self.c2(u)
        return (d2 - np.sum(d2 * t, axis=1, keepdims=True) * t) / sp ** 2

    def normal(self, s: np.ndarray) -> np.ndarray | None:
        if self.n_spline is None:
            return None
        u = self.parameter(s)
        t = self.c1(u)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        n = self.n_spline(u)
        n = n - np.sum(n * t, axis=1, keepdims=True) * t
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def end_jets(self, end: int) -> tuple[np.ndarray, tuple, tuple | None]:
        """The seam's end point and the raw vectors a lead continues, at its start (``end = 0``)
        or its end (``end = 1``), as functions of the distance ``sigma`` from the seam outwards.

        Returns the point (m,), the jet ``(r, dr/dsigma, d^2r/dsigma^2)`` of the outward raw
        tangent (``+-c'(u)``, whose unit vector is the outward tangent) and the jet of the raw
        normal ``n_spline(u)`` (None without normals), each entry (m,) or (3,).
        """
        u = np.array([0.0 if end == 0 else self.u[-1]])
        d1, d2, d3 = self.c1(u)[0], self.c2(u)[0], self.c3(u)[0]
        sp = float(np.linalg.norm(d1))
        us, uss = 1 / sp, -float(d1 @ d2) / sp ** 4  # du/ds, d^2u/ds^2
        g = 1.0 if end == 1 else -1.0  # d/dsigma = g d/ds
        # Outward tangent: +t at the end, -t before the start (sigma = -s there).
        r = (g * d1, d2 * us, g * (d3 * us ** 2 + d2 * uss))
        q = None
        if self.n_spline is not None:
            m0, m1, m2 = (self.n_spline.derivative(k)(u)[0] if k else self.n_spline(u)[0] for k in range(3))
            q = (m0, g * m1 * us, m2 * us ** 2 + m1 * uss)
        return self.c(u)[0], r, q

    def to_dict(self) -> dict:
        """The sample count and a digest of the samples (and normals), for reports and caches."""
        digest = hashlib.sha256(self.samples.tobytes())
        if self.n_spline is not None:
            digest.update(np.ascontiguousarray(self.n_spline(self.u)).tobytes())
        return {"samples": int(self.samples.shape[0]), "samples_sha256": digest.hexdigest(),
                "normals": self.n_spline is not None, "interpolant": "not-a-knot cubic spline, arc-length parametrized"}

    def refine(self, p: np.ndarray, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Newton on |c(u) - p|^2 / 2 in the chord parameter, from the guess's u (a table is
        # close enough to start from).
        u = np.interp(s0, self._s_table, self._u_table)
        for _ in range(6):
            r = self.c(u) - p
            d1, d2 = self.c1(u), self.c2(u)
            g = np.sum(r * d1, axis=1)
            h = np.sum(d1 * d1, axis=1) + np.sum(r * d2, axis=1)
            u = np.clip(u - np.where(h > 0, g / np.where(h > 0, h, 1.0), 0.0), 0.0, self.u[-1])
        return self.arc_length(u), self.c(u)


def _continued(v: tuple, sigma: np.ndarray, order: int) -> np.ndarray:
    """The second-order Taylor continuation ``v0 + v1 sigma + v2 sigma^2 / 2`` of a jet
    ``(v0, v1, v2)`` of (k,) vectors (order 0) or its derivative (order 1) at ``sigma`` (S,): (S, k)."""
    v0, v1, v2 = v
    x = sigma[:, None]
    return v0 + x * (v1 + x * v2 / 2) if order == 0 else v1 + x * v2


class LeadPiece:
    """A lead-in or lead-out continuing a seam's end (C3 in position, C2 in its normal; module
    docstring).

    Parameters
    ----------
    seam : SplinePiece
        The seam it continues.
    end : int
        0: a lead-in before the seam's start; 1: a lead-out after its end.
    length : float
        Arc length of the lead, m (> 0).
    """

    def __init__(self, seam: SplinePiece, end: int, length: float):
        self.end, self.length = int(end), float(length)
        self.join, self._r, self._q = seam.end_jets(self.end)
        # Refused where the lead would turn far from the seam's end tangent or bring the continued
        # normal within 60 deg of its tangent (as on the seam): a lead long for the end curvature.
        sigma = np.linspace(0.0, self.length, 65)
        D = self._outward(sigma, 0)
        key = f"timing.lead_{'in' if self.end == 0 else 'out'} = {self.length:g} m"
        turn = float(np.degrees(np.arccos(np.clip(D @ D[0], -1.0, 1.0))).max())
        if turn > 60.0:
            raise ProblemError(f"{key} is too long for the seam's end curvature (the lead would turn {turn:.3g} deg)")
        if self._q is not None:
            q = _continued(self._q, sigma, 0)
            if (np.abs(np.sum(q * D, axis=1)) / np.linalg.norm(q, axis=1)).max() > 0.5:
                raise ProblemError(f"{key} is too long: the seam's normal continued along it comes within 60 deg "
                                   f"of its tangent")

    def _sigma(self, s: np.ndarray) -> np.ndarray:
        """Distance from the seam at local arc lengths ``s``."""
        return np.clip(s if self.end == 1 else self.length - s, 0.0, self.length)

    def _outward(self, sigma: np.ndarray, order: int) -> np.ndarray:
        """Unit outward tangent ``D`` (order 0) or ``dD/dsigma`` (order 1) at ``sigma`` (S,)."""
        v = _continued(self._r, sigma, 0)
        nv = np.linalg.norm(v, axis=1, keepdims=True)
        D = v / nv
        if order == 0:
            return D
        v1 = _continued(self._r, sigma, 1)
        return (v1 - np.sum(D * v1, axis=1, keepdims=True) * D) / nv

    def _position(self, sigma: np.ndarray) -> np.ndarray:
        # The integral of a smooth unit vector over at most one lead: Gauss-Legendre to round-off.
        nodes = (sigma / 2)[:, None] * (_GL_X + 1)
        D = self._outward(nodes.ravel(), 0).reshape(sigma.size, _GL_X.size, -1)
        return self.join + (sigma / 2)[:, None] * np.einsum("k,skm->sm", _GL_W, D)

    def eval(self, s: np.ndarray, order: int) -> np.ndarray:
        """Point (order 0), unit tangent (1) or ``d^2 p / ds^2`` (2) at local arc lengths ``s`` (S,)."""
        sigma = self._sigma(s)
        if order == 0:
            return self._position(sigma)
        if order == 1:
            return self._outward(sigma, 0) * (1.0 if self.end == 1 else -1.0)
        return self._outward(sigma, 1)

    def normal(self, s: np.ndarray) -> np.ndarray | None:
        if self._q is None:
            return None
        sigma = self._sigma(s)
        D = self._outward(sigma, 0)
        n = _continued(self._q, sigma, 0)
        n = n - np.sum(n * D, axis=1, keepdims=True) * D
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @property
    def offset(self) -> float:
        """Distance of the lead's far end from the straight line along the seam's end tangent, m."""
        far = self._position(np.array([self.length]))[0] - self.join
        t = self._r[0] / np.linalg.norm(self._r[0])
        return float(np.linalg.norm(far - (far @ t) * t))

    def refine(self, p: np.ndarray, s0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local arc length (P,) and the closest point (P, m) for positions ``p`` (P, m), by
        Newton's method on the distance from first guesses ``s0`` (P,)."""
        s = np.clip(s0, 0.0, self.length)
        for _ in range(8):
            r = self.eval(s, 0) - p
            g = np.sum(r * self.eval(s, 1), axis=1)
            h = 1.0 + np.sum(r * self.eval(s, 2), axis=1)
            s = np.clip(s - np.where(h > 0, g / np.where(h > 0, h, 1.0), 0.0), 0.0, self.length)
        return s, self.eval(s, 0)


@dataclass(frozen=True)
class Corner:
    """A blended polyline corner: where the tool leaves the polyline and by how much.

    Attributes
    ----------
    vertex : int
        Index of the polyline vertex.
    s_start, s_end : float
        Arc lengths where the blend arc begins and ends on the path, m.
    deviation : float
        Distance from the vertex to the arc (the largest distance from the polyline), m.
    """

    vertex: int
    s_start: float
    s_end: float
    deviation: float

    def to_dict(self) -> dict:
        return {"vertex": self.vertex, "s_start_m": self.s_start, "s_end_m": self.s_end,
                "deviation_m": self.deviation}


class PieceChain:
    """Pieces one after the other: evaluation by arc length, closest points (a k-d tree of dense
    samples, then each piece's own refinement)."""

    def __init__(self, pieces: tuple):
        self.pieces = pieces
        self.cum = np.concatenate([[0.0], np.cumsum([p.length for p in pieces])])
        self._tree = None

    def each(self, s: np.ndarray, what) -> np.ndarray | None:
        """``what(piece, local s)`` for arc lengths ``s`` (S,), stacked (S, k); None if a piece gives None."""
        cum = self.cum
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(self.pieces) - 1)
        out = None
        for k in np.unique(idx):
            sel = idx == k
            val = what(self.pieces[k], s[sel] - cum[k])
            if val is None:
                return None
            if out is None:
                out = np.empty((s.size, val.shape[1]))
            out[sel] = val
        return out

    def point(self, s: np.ndarray) -> np.ndarray:
        return self.each(s, lambda piece, ls: piece.eval(ls, 0))

    def _dense(self) -> tuple:
        """Dense samples (a k-d tree, their arc lengths), made on the first projection."""
        if self._tree is None:
            L = self.cum[-1]
            s = np.concatenate([c + np.linspace(0.0, p.length, max(8, int(np.ceil(4000 * p.length / L))))
                                for c, p in zip(self.cum[:-1], self.pieces)])
            self._tree = (cKDTree(self.point(s)), s)
        return self._tree

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length of the closest point (P,), the distance (P,) and the closest point (P, m)
        for positions ``p`` (P, m)."""
        tree, s_dense = self._dense()
        _, j = tree.query(p)
        s0 = s_dense[j]
        cum = self.cum
        idx = np.clip(np.searchsorted(cum, s0, side="right") - 1, 0, len(self.pieces) - 1)
        s = np.empty(p.shape[0])
        dist = np.empty(p.shape[0])
        feet = np.empty_like(p)
        for k in np.unique(idx):
            sel = idx == k
            ls, feet[sel] = self.pieces[k].refine(p[sel], s0[sel] - cum[k])
            s[sel], dist[sel] = cum[k] + ls, np.linalg.norm(p[sel] - feet[sel], axis=1)
        # A refinement stopped at its piece's end: the closest point may lie on the next piece.
        for step, end in ((-1, cum[idx]), (1, cum[idx + 1])):
            at_end = np.flatnonzero((np.abs(s - end) < 1e-12 * max(1.0, cum[-1]))
                                    & (idx + step >= 0) & (idx + step < len(self.pieces)))
            for k in np.unique(idx[at_end] + step):
                sel = at_end[idx[at_end] + step == k]
                piece = self.pieces[k]
                ls, foot = piece.refine(p[sel], np.full(sel.size, 0.0 if step > 0 else piece.length))
                s_new, d_new = cum[k] + ls, np.linalg.norm(p[sel] - foot, axis=1)
                better = d_new < dist[sel]
                s[sel[better]], dist[sel[better]], feet[sel[better]] = s_new[better], d_new[better], foot[better]
        return s, dist, feet


def spline_through(samples, normals=None, labels=None) -> tuple[SplinePiece, np.ndarray | None]:
    """The checked :class:`SplinePiece` through ``samples`` (N, m) with optional unit ``normals``
    (N, 3), and the mean normal (None without normals); errors name sample ``i`` as ``labels[i]``.
    """
    X = np.asarray(samples, dtype=float)
    name = (lambda i: labels[i]) if labels is not None else (lambda i: f"sample {i}")
    if X.ndim != 2 or X.shape[1] not in (2, 3):
        raise ProblemError(f"seam samples must be rows of 2 or 3 coordinates, got shape {X.shape}")
    if X.shape[0] < 4:
        raise ProblemError(f"a seam needs at least 4 samples, got {X.shape[0]}")
    bad = np.argwhere(~np.isfinite(X))
    if bad.size:
        raise ProblemError(f"{name(int(bad[0, 0]))}: coordinate {'xyz'[int(bad[0, 1])]} is not a finite number")
    step = np.linalg.norm(np.diff(X, axis=0), axis=1)
    rep = np.flatnonzero(step < 1e-9)
    if rep.size:
        i = int(rep[0])
        raise ProblemError(f"{name(i + 1)} repeats the point of {name(i)}")
    N = None
    if normals is not None:
        N = np.asarray(normals, dtype=float)
        if X.shape[1] != 3 or N.shape != X.shape:
            raise ProblemError(f"seam normals must be one 3-vector per sample of a 3-D seam, got shape {N.shape}")
        bad = np.argwhere(~np.isfinite(N))
        if bad.size:
            raise ProblemError(f"{name(int(bad[0, 0]))}: normal n{'xyz'[int(bad[0, 1])]} is not a finite number")
        norm = np.linalg.norm(N, axis=1)
        off = np.flatnonzero(np.abs(norm - 1.0) > 1e-3)
        if off.size:
            i = int(off[0])
            raise ProblemError(f"{name(i)}: normal ({', '.join(f'{x:g}' for x in N[i])}) is not a unit vector "
                               f"(norm {norm[i]:.6g})")
        N = N / norm[:, None]
    piece = SplinePiece(X, N)
    if N is not None:
        t = piece.c1(piece.u)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        cos = np.abs(np.sum(t * N, axis=1))
        tang = np.flatnonzero(cos > 0.5)
        if tang.size:
            i = int(tang[0])
            raise ProblemError(f"{name(i)}: normal is {np.degrees(np.arccos(cos[i])):.3g} deg from the seam's "
                               f"tangent (it must be at least 60 deg away, ideally 90)")
        mean = N.sum(axis=0)
        return piece, (mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 1e-9 else N[0])
    return piece, None


def blend_pieces(v: np.ndarray, seg: np.ndarray, radius: float) -> tuple[tuple, tuple]:
    """Lines and tangent arcs of ``radius`` m for the polyline through ``v`` (V, m) with segment
    lengths ``seg`` (V - 1,): the pieces and the :class:`Corner` of every blended vertex."""
    r = float(radius)
    if not (np.isfinite(r) and r > 0):
        raise ProblemError(f"path.blend_radius must be a positive number of metres, got {radius!r}")
    dirs = np.diff(v, axis=0) / seg[:, None]
    cut = np.zeros(len(v))  # tangent length of the blend at each vertex
    turn = np.zeros(len(v))
    for i in range(1, len(v) - 1):
        c = float(np.clip(dirs[i - 1] @ dirs[i], -1.0, 1.0))
        turn[i] = np.arccos(c)
        if turn[i] > np.pi - 1e-6:
            raise ProblemError(f"path.vertices[{i}]: the path turns back on itself there (cannot blend a 180 deg corner)")
        cut[i] = r * np.tan(turn[i] / 2)
    for k in range(len(seg)):
        if cut[k] + cut[k + 1] > seg[k] * (1 + 1e-12):
            raise ProblemError(f"path.blend_radius {r:g} m is too large for segment {k} ({seg[k]:.4g} m long): "
                               f"its corner blends need {cut[k] + cut[k + 1]:.4g} m")
    pieces, corners, s = [], [], 0.0
    start = v[0]
    for k in range(len(seg)):
        end = v[k + 1] - cut[k + 1] * dirs[k]
        L = float(np.linalg.norm(end - start))
        if L > 1e-12:
            pieces.append(LinePiece(start, dirs[k], L))
            s += L
        i = k + 1
        if i < len(v) - 1 and turn[i] > 1e-9:
            a, b = dirs[i - 1], dirs[i]
            w = b - (b @ a) * a
            w /= np.linalg.norm(w)
            arc = ArcPiece(center=end + r * w, e1=-w, e2=a, radius=r, sweep=float(turn[i]))
            pieces.append(arc)
            corners.append(Corner(vertex=i, s_start=s, s_end=s + arc.length,
                                  deviation=float(r / np.cos(turn[i] / 2) - r)))
            s += arc.length
        start = v[k + 1] + cut[k + 1] * dirs[k + 1] if k + 1 < len(seg) else end
    return tuple(pieces), tuple(corners)
