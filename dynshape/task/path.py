"""Tool paths: curves in the task space parametrized by arc length.

A :class:`Path` is a curve in the task space (m = 2 or 3) parametrized by arc length
``s in [0, length]``: a straight segment, a polyline, a circular arc, a seam sampled in a file
(:meth:`Path.from_samples`), or a polyline whose corners are blended with arcs
(:meth:`Path.blended`). Any of them may get lead-in and lead-out extensions (:meth:`Path.with_leads`),
where a constant-speed time law accelerates and decelerates.
The planners use its path points (equally spaced in arc length, both ends included), its unit
tangent ``u_t`` at those points, ``d^2 p / ds^2`` and the distance of any tool position from the
curve. The leads are straight along the end tangents, or for a sampled seam curves that continue it
smoothly. The time law along it is in :mod:`dynshape.task.timelaw`.

Sampled seams: :class:`~dynshape.task.curves.SplinePiece`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from dynshape.errors import ProblemError
from dynshape.task.curves import (ArcPiece, Corner, LeadPiece, LinePiece, PieceChain, SplinePiece,
                                  blend_pieces, spline_through)

__all__ = ["Path"]


@dataclass(frozen=True, eq=False)
class Path:
    """A tool path in task coordinates.

    Use :meth:`line`, :meth:`polyline`, :meth:`arc`, :meth:`from_samples` or :meth:`blended`,
    and :meth:`with_leads` for lead-in and lead-out extensions.

    Attributes
    ----------
    kind : str
        ``"line"``, ``"polyline"``, ``"arc"`` or ``"points"`` (a sampled seam).
    m : int
        Task dimension.
    n_points : int
        Number of path points for the planners (>= 2).
    vertices : ndarray (V, m)
        Line/polyline vertices (for an arc: start and end point).
    normal : ndarray (3,) or None
        For 3-D paths, the workpiece normal (unit; world z unless given): across-path errors are
        split into a part along it and a lateral part, and an orientation can refer to it. For a
        3-D arc it is also the axis the arc turns about. For a sampled seam with normals, their
        mean (the normal at ``s`` is :meth:`normal_at`). None in 2-D.
    pieces : tuple
        The pieces (:mod:`dynshape.task.curves`) of a composite path (a sampled seam, a blended
        polyline, an arc with leads); empty for the plain line, polyline and arc.
    lead_in, lead_out : float
        Straight extensions before and after the seam, m (the seam: :attr:`seam_range`).
    blend_radius : float
        A blended polyline's corner radius, m; ``blend_corners`` its :class:`Corner` records.
    source : dict or None
        A sampled seam's file.
    """

    kind: str
    m: int
    n_points: int
    vertices: np.ndarray
    center: np.ndarray | None = None
    radius: float = 0.0
    sweep: float = 0.0  # rad, signed
    e1: np.ndarray | None = None  # arc: unit vector center -> start
    e2: np.ndarray | None = None  # arc: in-plane unit vector, 90 deg ahead of e1 along the sweep
    normal: np.ndarray | None = None
    pieces: tuple = ()
    lead_in: float = 0.0
    lead_out: float = 0.0
    blend_radius: float = 0.0
    blend_corners: tuple = ()
    source: dict | None = None
    unextended: "Path | None" = None  # the path before with_leads

    # --- constructors ---------------------------------------------------------------------------
    @classmethod
    def line(cls, start, end, n_points: int = 10, normal=None) -> "Path":
        """Straight segment from ``start`` to ``end`` (m,); ``normal``: the workpiece normal (3-D)."""
        return cls.polyline([start, end], n_points, kind="line", normal=normal)

    @classmethod
    def polyline(cls, vertices, n_points: int = 10, kind: str = "polyline", normal=None) -> "Path":
        """Polyline through ``vertices`` (V, m), V >= 2, no zero-length segment.

        ``normal``: the workpiece normal of a 3-D path (default world z); no segment may run
        along it.
        """
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[0] < 2 or v.shape[1] not in (2, 3):
            raise ProblemError(f"path vertices must be a list of >= 2 points of 2 or 3 coordinates, got shape {v.shape}")
        seg = np.linalg.norm(np.diff(v, axis=0), axis=1)
        bad = np.flatnonzero(seg < 1e-9)
        if bad.size:
            raise ProblemError(f"path segment {int(bad[0])} has zero length (vertices {int(bad[0])} and {int(bad[0]) + 1} coincide)")
        if not np.all(np.isfinite(v)):
            raise ProblemError("path vertices must be finite numbers")
        nrm = _workpiece_normal(v.shape[1], normal)
        if nrm is not None:
            seg_dirs = np.diff(v, axis=0) / seg[:, None]
            along = np.flatnonzero(np.abs(seg_dirs @ nrm) > 1 - 1e-9)
            if along.size:
                raise ProblemError(f"path segment {int(along[0])} runs along the workpiece normal path.normal")
        return cls._checked(kind=kind, m=v.shape[1], n_points=n_points, vertices=v, normal=nrm)

    @classmethod
    def arc(cls, center, start, sweep_deg: float, n_points: int = 10, normal=None) -> "Path":
        """Circular arc about ``center`` from ``start`` through ``sweep_deg`` (signed, deg).

        In 2-D a positive sweep is counter-clockwise; in 3-D the arc turns about ``normal``
        (right-hand rule), which must be orthogonal to ``start - center``.
        """
        c = np.asarray(center, dtype=float)
        s0 = np.asarray(start, dtype=float)
        if c.shape != s0.shape or c.ndim != 1 or c.size not in (2, 3):
            raise ProblemError("arc center and start must be points of the same dimension (2 or 3)")
        radius = float(np.linalg.norm(s0 - c))
        if radius < 1e-9:
            raise ProblemError("arc start coincides with its center (zero radius)")
        sweep = np.deg2rad(float(sweep_deg))
        if abs(sweep) < 1e-9 or abs(sweep) > 2 * np.pi + 1e-12:
            raise ProblemError(f"arc sweep_deg must be non-zero and at most 360 in magnitude, got {sweep_deg}")
        e1 = (s0 - c) / radius
        if c.size == 2:
            e2 = np.sign(sweep) * np.array([-e1[1], e1[0]])
            nrm = None
        else:
            nrm = _workpiece_normal(3, normal)
            if abs(nrm @ e1) > 1e-6:
                raise ProblemError("arc normal must be orthogonal to start - center")
            e2 = np.sign(sweep) * np.cross(nrm, e1)
        end = c + radius * (np.cos(abs(sweep)) * e1 + np.sin(abs(sweep)) * e2)
        return cls._checked(kind="arc", m=c.size, n_points=n_points, vertices=np.vstack([s0, end]),
                            center=c, radius=radius, sweep=sweep, e1=e1, e2=e2, normal=nrm)

    @classmethod
    def from_samples(cls, samples, normals=None, n_points: int = 10, labels=None,
                     source: dict | None = None) -> "Path":
        """A seam through ``samples`` (N, m), N >= 4, with optional unit ``normals`` (N, 3), each
        at least 60 deg from the tangent (:func:`~dynshape.task.curves.spline_through`); errors
        name sample ``i`` as ``labels[i]``; ``source`` (the file) is kept in :meth:`to_dict`."""
        piece, nrm = spline_through(samples, normals, labels)
        if nrm is None:
            nrm = _workpiece_normal(piece.samples.shape[1], None)
        X = piece.samples
        return cls._checked(kind="points", m=X.shape[1], n_points=n_points, vertices=X, normal=nrm,
                            pieces=(piece,), source=source)

    @classmethod
    def blended(cls, vertices, radius: float, n_points: int = 10, normal=None) -> "Path":
        """A polyline through ``vertices`` (V, m) whose corners are circular arcs of ``radius`` m.

        Each arc is tangent to both segments of its corner, so the tangent is continuous and a
        constant speed is possible through it (the curvature jumps to ``1/radius``). Two blends on
        one segment must not overlap.
        """
        base = cls.polyline(vertices, n_points, normal=normal)
        v = base.vertices
        pieces, corners = blend_pieces(v, base.segment_lengths, radius)
        return cls._checked(kind="polyline", m=base.m, n_points=n_points, vertices=v, normal=base.normal,
                            pieces=pieces, blend_radius=float(radius), blend_corners=corners)

    def with_leads(self, lead_in: float, lead_out: float) -> "Path":
        """This path with extensions of ``lead_in`` / ``lead_out`` m (arc length) at its ends
        (not for a polyline that stops at its corners: nothing runs at a constant speed through
        them).

        For a line, arc or blended polyline they are straight along the end tangents. A sampled
        seam's leads continue it (:class:`~dynshape.task.curves.LeadPiece`): C3 in position and
        C2 in the normal across the joins, at rest at their far ends, a small distance
        (``lead_offsets``) off the straight line along the end tangent.
        """
        for key, val in (("lead_in", lead_in), ("lead_out", lead_out)):
            if not (np.isfinite(val) and val >= 0):
                raise ProblemError(f"timing.{key} must be a length >= 0 in metres, got {val!r}")
        if self.lead_in or self.lead_out:
            raise ProblemError("the path already has leads")
        if self.kind == "polyline" and not self.pieces:
            raise ProblemError("a polyline with corners = \"stop\" cannot run at a constant speed: "
                               "set path.blend_radius")
        L = self.length
        t0, t1 = self.tangent(0.0), self.tangent(L)
        if self.kind == "line":
            return replace(self, vertices=np.vstack([self.start - lead_in * t0, self.end + lead_out * t1]),
                           lead_in=float(lead_in), lead_out=float(lead_out), unextended=self)
        if self.kind == "points":
            seam = self.pieces[0]
            pieces = ((LeadPiece(seam, 0, lead_in),) if lead_in > 0 else ()) + self.pieces \
                + ((LeadPiece(seam, 1, lead_out),) if lead_out > 0 else ())
        else:
            n0, n1 = (self.normal_at(0.0), self.normal_at(L)) if self.m == 3 else (None, None)
            pieces = ((LinePiece(self.start - lead_in * t0, t0, float(lead_in), n0),) if lead_in > 0 else ()) \
                + (self.pieces or (ArcPiece(self.center, self.e1, self.e2, self.radius, abs(self.sweep)),)) \
                + ((LinePiece(self.end, t1, float(lead_out), n1),) if lead_out > 0 else ())
        corners = tuple(Corner(c.vertex, c.s_start + lead_in, c.s_end + lead_in, c.deviation)
                        for c in self.blend_corners)
        return replace(self, pieces=pieces, lead_in=float(lead_in), lead_out=float(lead_out),
                       blend_corners=corners, unextended=self)

    @classmethod
    def _checked(cls, **kw) -> "Path":
        n_points = kw["n_points"]
        if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 2:
            raise ProblemError(f"path points must be an integer >= 2, got {n_points!r}")
        return cls(**kw)

    # --- geometry -------------------------------------------------------------------------------
    @property
    def segment_lengths(self) -> np.ndarray:
        """Lengths of the straight segments (a single entry for an arc; of the pieces for a
        composite path), m."""
        if self.pieces:
            return np.array([p.length for p in self.pieces])
        if self.kind == "arc":
            return np.array([self.radius * abs(self.sweep)])
        return np.linalg.norm(np.diff(self.vertices, axis=0), axis=1)

    @property
    def length(self) -> float:
        """Arc length, m."""
        return float(self.segment_lengths.sum())

    @property
    def start(self) -> np.ndarray:
        if self.pieces:
            return self.pieces[0].eval(np.zeros(1), 0)[0]
        return self.vertices[0]

    @property
    def end(self) -> np.ndarray:
        if self.pieces:
            last = self.pieces[-1]
            return last.eval(np.array([last.length]), 0)[0]
        return self.vertices[-1]

    @property
    def seam_range(self) -> tuple[float, float]:
        """Arc lengths where the seam (the path without its leads) begins and ends, m."""
        return self.lead_in, self.length - self.lead_out

    @property
    def stops_at_corners(self) -> bool:
        """A polyline without blends: the tool must stop at every vertex."""
        return self.kind == "polyline" and not self.pieces

    @cached_property
    def _chain(self) -> PieceChain:
        return PieceChain(self.pieces)

    @property
    def corners(self) -> np.ndarray:
        """Arc length at each vertex, m (V,) (for an arc: its two ends)."""
        return np.concatenate([[0.0], np.cumsum(self.segment_lengths)])

    def _segment(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index and local arc length for ``s``; a vertex belongs to the segment ahead."""
        cum = self.corners
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        return idx, s - cum[idx]

    def point(self, s) -> np.ndarray:
        """Points at arc lengths ``s`` (S,), m, shape (S, m) (or (m,) for scalar ``s``)."""
        scalar = np.ndim(s) == 0
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length)
        if self.pieces:
            out = self._chain.each(s, lambda piece, ls: piece.eval(ls, 0))
        elif self.kind == "arc":
            phi = s / self.radius
            out = self.center + self.radius * (np.cos(phi)[:, None] * self.e1 + np.sin(phi)[:, None] * self.e2)
        else:
            idx, local = self._segment(s)
            d = np.diff(self.vertices, axis=0)
            u = d / np.linalg.norm(d, axis=1, keepdims=True)
            out = self.vertices[idx] + local[:, None] * u[idx]
        return out[0] if scalar else out

    def tangent(self, s) -> np.ndarray:
        """Unit tangents at ``s`` (S,), shape (S, m); at a polyline corner, the outgoing one."""
        scalar = np.ndim(s) == 0
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length)
        if self.pieces:
            out = self._chain.each(s, lambda piece, ls: piece.eval(ls, 1))
        elif self.kind == "arc":
            phi = s / self.radius
            out = -np.sin(phi)[:, None] * self.e1 + np.cos(phi)[:, None] * self.e2
        else:
            idx, _ = self._segment(s)
            d = np.diff(self.vertices, axis=0)
            out = (d / np.linalg.norm(d, axis=1, keepdims=True))[idx]
        return out[0] if scalar else out

    def curvature_vector(self, s) -> np.ndarray:
        """``d^2 p / ds^2`` at ``s`` (S,), 1/m, shape (S, m) (zero on straight pieces)."""
        scalar = np.ndim(s) == 0
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length)
        if self.pieces:
            out = self._chain.each(s, lambda piece, ls: piece.eval(ls, 2))
        elif self.kind == "arc":
            phi = s / self.radius
            out = -(np.cos(phi)[:, None] * self.e1 + np.sin(phi)[:, None] * self.e2) / self.radius
        else:
            out = np.zeros((s.size, self.m))
        return out[0] if scalar else out

    def point_s(self) -> np.ndarray:
        """Arc length of the planners' path points: ``n_points`` equally spaced, m (K,)."""
        return np.linspace(0.0, self.length, self.n_points)

    @property
    def points(self) -> np.ndarray:
        """The planners' path points, m, shape (n_points, m)."""
        return self.point(self.point_s())

    def project(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest point on the path for positions ``p`` (P, m).

        Returns
        -------
        s : ndarray (P,)
            Arc length of the closest point, m.
        distance : ndarray (P,)
            Euclidean distance from the path, m.
        """
        p = np.atleast_2d(np.asarray(p, float))
        if self.pieces:
            return self._chain.project(p)[:2]
        if self.kind == "arc":
            rel = p - self.center
            a = rel @ self.e1
            b = rel @ self.e2
            phi = np.mod(np.arctan2(b, a), 2 * np.pi)
            span = abs(self.sweep)
            # Outside the sweep the closest point is whichever end is nearer on the circle.
            outside = phi > span
            to_end = phi - span
            to_start = 2 * np.pi - phi
            phi = np.where(outside, np.where(to_end < to_start, span, 0.0), phi)
            s = phi * self.radius
            dist = np.linalg.norm(p - self.point(s), axis=1)
            return s, dist
        best_d = np.full(p.shape[0], np.inf)
        best_s = np.zeros(p.shape[0])
        cum = self.corners
        for k in range(len(self.vertices) - 1):
            a, b = self.vertices[k], self.vertices[k + 1]
            d = b - a
            L = float(np.linalg.norm(d))
            r = np.clip((p - a) @ d / L ** 2, 0.0, 1.0)
            dist = np.linalg.norm(p - (a + r[:, None] * d), axis=1)
            better = dist < best_d
            best_d = np.where(better, dist, best_d)
            best_s = np.where(better, cum[k] + r * L, best_s)
        return best_s, best_d

    def normal_at(self, s) -> np.ndarray:
        """Unit workpiece normal at arc lengths ``s`` (S,), (S, 3) (or (3,) for scalar ``s``):
        a sampled seam's interpolated normals, otherwise :attr:`normal`; orthogonal to the
        tangent."""
        if self.m != 3:
            raise ProblemError("workpiece normals are defined for 3-D paths")
        scalar = np.ndim(s) == 0
        s = np.clip(np.atleast_1d(np.asarray(s, float)), 0.0, self.length)
        t = np.atleast_2d(self.tangent(s))
        n = self._chain.each(s, lambda piece, ls: piece.normal(ls)) if self.pieces else None
        if n is None:
            n = self.normal - (t @ self.normal)[:, None] * t
            n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n[0] if scalar else n

    def project_extended(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest point on the path extended by its end tangents, for positions ``p`` (P, m).

        The across-path error of a tool that overshoots the end of a seam (or lags behind its
        start) is its distance from the seam's line continued past the end, not its distance
        from the end point: the part along the tangent is along-path error.

        Returns
        -------
        s : ndarray (P,)
            Arc length of the closest point, m; below 0 before the start, above ``length``
            beyond the end.
        offset : ndarray (P, m)
            ``p`` minus the closest point, m (orthogonal to the path's tangent there).
        """
        p = np.atleast_2d(np.asarray(p, float))
        L = self.length
        S, E = self.start, self.end
        T0, T1 = self.tangent(0.0), self.tangent(L)
        if self.kind == "line":  # the infinite line: one projection (the Monte Carlo's hot path)
            rel = p - S
            s = rel @ T0
            return s, rel - s[:, None] * T0
        u0 = (p - S) @ T0  # before the start: along the start tangent, negative
        u1 = (p - E) @ T1  # beyond the end: along the end tangent, positive
        cands_s, cands_x = [], []
        cands_s.append(np.where(u0 < 0, u0, np.inf))
        cands_x.append(S + np.minimum(u0, 0.0)[:, None] * T0)
        cands_s.append(np.where(u1 > 0, L + u1, np.inf))
        cands_x.append(E + np.maximum(u1, 0.0)[:, None] * T1)
        # On the path as drawn (ends included).
        s_in, _, foot = self._chain.project(p) if self.pieces else (*self.project(p), None)
        foot = self.point(s_in) if foot is None else foot
        cands_s.append(s_in)
        cands_x.append(foot)
        S_all = np.stack(cands_s)  # (3, P)
        X_all = np.stack(cands_x)  # (3, P, m)
        d = np.linalg.norm(p[None] - X_all, axis=2)
        d[~np.isfinite(S_all)] = np.inf
        best = np.argmin(d, axis=0)
        idx = np.arange(p.shape[0])
        return S_all[best, idx], p - X_all[best, idx]

    def across_axes(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Unit axes of the across-path plane at arc lengths ``s`` (S,), 3-D paths: (S, 3) each.

        ``normal``: the workpiece normal made orthogonal to the tangent; ``lateral``:
        ``tangent x normal`` (in the workpiece surface, across the seam).
        """
        if self.m != 3:
            raise ProblemError("across-path axes are defined for 3-D paths")
        t = np.atleast_2d(self.tangent(np.atleast_1d(s)))
        if self.pieces:
            n = np.atleast_2d(self.normal_at(np.atleast_1d(s)))
            return n, np.cross(t, n)
        n = self.normal - (t @ self.normal)[:, None] * t
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n, np.cross(t, n)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "points": self.n_points, "length_m": self.length,
             "vertices": self.vertices.tolist()}
        if self.normal is not None:
            d["normal"] = self.normal.tolist()
        if self.kind == "arc":
            d.update(center=self.center.tolist(), radius_m=self.radius, sweep_deg=float(np.rad2deg(self.sweep)))
        if self.kind == "points":
            del d["vertices"]
            d.update(next(p for p in self.pieces if isinstance(p, SplinePiece)).to_dict(), source=self.source)
        if self.blend_radius:
            d.update(blend_radius_m=self.blend_radius, corners=[c.to_dict() for c in self.blend_corners])
        if self.lead_in or self.lead_out:
            d.update(lead_in_m=self.lead_in, lead_out_m=self.lead_out)
            offsets = self.lead_offsets
            if offsets:
                d.update(lead_offsets_m=offsets)
        return d

    @property
    def lead_offsets(self) -> dict:
        """For a sampled seam's curved leads, how far each lead's far end is from the straight line
        along the seam's end tangent, m (``{"in": ..., "out": ...}``); empty for straight leads."""
        return {("in" if p.end == 0 else "out"): p.offset for p in self.pieces if isinstance(p, LeadPiece)}


def _workpiece_normal(m: int, normal) -> np.ndarray | None:
    """The unit workpiece normal of an m-D path (world z by default in 3-D; none in 2-D)."""
    if m != 3:
        if normal is not None:
            raise ProblemError("path.normal applies to 3-D (task 'xyz') paths only")
        return None
    nrm = np.asarray([0.0, 0.0, 1.0] if normal is None else normal, dtype=float)
    if nrm.shape != (3,) or not np.all(np.isfinite(nrm)) or np.linalg.norm(nrm) < 1e-12:
        raise ProblemError("path.normal must be a non-zero 3-vector")
    return nrm / np.linalg.norm(nrm)
