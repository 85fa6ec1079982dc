"""Obstacles of a work cell: boxes, half-spaces, balls and capsules in the world frame.

Each obstacle gives its signed distance (negative inside) to points and to segments in closed
form, vectorized (:meth:`Box.segment_distance` ...: what the clearance check evaluates on every
sample of a motion), as a CasADi expression of a point (:meth:`Box.casadi_distance` ...:
differentiable wherever the point is outside, for an optimizer), and its coal shape
(:meth:`Box.shape`, for the exact reference :func:`dynshape.model.geometry.capsule_distance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import coal
import numpy as np

from dynshape.model.geometry import (Capsule, coal_capsule, coal_transform, segment_point_distance,
                                     segment_segment_distance)

__all__ = ["Box", "Plane", "Sphere", "CapsuleObstacle", "Obstacle"]


def _smooth_norm(v, eps: float = 1e-9):
    # Differentiable at 0 (sqrt's derivative is infinite there); off by at most eps elsewhere.
    return ca.sqrt(ca.sumsqr(v) + eps * eps) - eps


def _golden_min(f, a: np.ndarray, b: np.ndarray, iterations: int = 48) -> np.ndarray:
    """min over s in [0, 1] of the convex ``f(a + s (b - a))``, vectorized over the segments."""
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    lo, hi = np.zeros(a.shape[:-1]), np.ones(a.shape[:-1])
    d = b - a
    x1, x2 = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    f1, f2 = f(a + x1[..., None] * d), f(a + x2[..., None] * d)
    for _ in range(iterations):
        left = f1 <= f2  # the minimum lies in [lo, x2]
        hi, lo = np.where(left, x2, hi), np.where(left, lo, x1)
        x2n, x1n = np.where(left, x1, lo + ratio * (hi - lo)), np.where(left, hi - ratio * (hi - lo), x2)
        moved = np.where(left, x1n, x2n)
        fm = f(a + moved[..., None] * d)
        f1, f2 = np.where(left, fm, f2), np.where(left, f1, fm)
        x1, x2 = x1n, x2n
    ends = np.minimum(f(a), f(b))
    return np.minimum(np.minimum(f1, f2), ends)


@dataclass(frozen=True)
class Box:
    """A box obstacle: ``center`` (3,) m, edge lengths ``size`` (3,) m, orientation ``rotation`` (3, 3)."""

    name: str
    center: np.ndarray
    size: np.ndarray
    rotation: np.ndarray

    def shape(self):
        return coal.Box(*map(float, self.size)), coal_transform(self.rotation, self.center)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point (k, 3) to the box, m (k,): negative inside."""
        local = (np.atleast_2d(points) - self.center) @ self.rotation
        q = np.abs(local) - self.size / 2
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def segment_distance(self, a: np.ndarray, b: np.ndarray, iterations: int = 48) -> np.ndarray:
        """Least signed distance of the segments ``a``-``b`` (..., 3) to the box, m (...).

        The box's signed distance is convex, so along a segment it has one minimum: golden-section
        search on the segment parameter, vectorized (``iterations`` steps: the default finds it to
        1e-9 of the segment's length, and the distance closer still).
        """
        return _golden_min(self.signed_distance_nd, a, b, iterations)

    def segment_bounds(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cheap bounds ``(lower, upper)`` of :meth:`segment_distance`, m (...) each.

        The signed distance is 1-Lipschitz, so no point of a segment is closer than the midpoint's
        distance less half the length, and the segment is no farther than its closest sample
        (ends, midpoint).
        """
        mid = 0.5 * (a + b)
        at = self.signed_distance_nd(np.stack([a, mid, b]))
        return at[1] - 0.5 * np.linalg.norm(b - a, axis=-1), at.min(axis=0)

    def signed_distance_nd(self, points: np.ndarray) -> np.ndarray:
        """:meth:`signed_distance` of points (..., 3), m (...)."""
        local = (points - self.center) @ self.rotation
        q = np.abs(local) - self.size / 2
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    def casadi_distance(self, p):
        """:meth:`signed_distance` of a CasADi point ``p`` (3,): C1 outside the box."""
        local = ca.mtimes(self.rotation.T, p - self.center)
        q = ca.fabs(local) - self.size / 2
        return _smooth_norm(ca.fmax(q, 0.0)) + ca.fmin(ca.mmax(q), 0.0)


@dataclass(frozen=True)
class Plane:
    """A half-space obstacle bounded by the plane through ``point`` with unit ``normal``.

    The free side is where the normal points; the obstacle fills the other side.
    """

    name: str
    point: np.ndarray
    normal: np.ndarray

    def shape(self):
        return coal.Halfspace(self.normal, float(self.normal @ self.point)), coal_transform(np.eye(3), np.zeros(3))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point (k, 3) to the plane, m (k,): negative on the obstacle's side."""
        return (np.atleast_2d(points) - self.point) @ self.normal

    def segment_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Least signed distance of the segments ``a``-``b`` (..., 3) to the plane, m (...)."""
        return np.minimum((a - self.point) @ self.normal, (b - self.point) @ self.normal)

    def casadi_distance(self, p):
        """:meth:`signed_distance` of a CasADi point ``p`` (3,)."""
        return ca.dot(self.normal, p - self.point)


@dataclass(frozen=True)
class Sphere:
    """A ball obstacle: ``center`` (3,) m, ``radius`` m."""

    name: str
    center: np.ndarray
    radius: float

    def shape(self):
        return coal.Sphere(float(self.radius)), coal_transform(np.eye(3), self.center)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point (k, 3) to the ball, m (k,): negative inside."""
        return np.linalg.norm(np.atleast_2d(points) - self.center, axis=1) - self.radius

    def segment_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Least signed distance of the segments ``a``-``b`` (..., 3) to the ball, m (...)."""
        return segment_segment_distance(a, b, self.center, self.center) - self.radius

    def casadi_distance(self, p):
        """:meth:`signed_distance` of a CasADi point ``p`` (3,)."""
        return _smooth_norm(p - self.center) - self.radius


@dataclass(frozen=True)
class CapsuleObstacle:
    """A capsule obstacle (a pipe, a clamp bar): segment ``a``-``b`` m, ``radius`` m."""

    name: str
    a: np.ndarray
    b: np.ndarray
    radius: float

    def shape(self):
        return coal_capsule(Capsule(self.a, self.b, self.radius))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point (k, 3) to the capsule, m (k,): negative inside."""
        return segment_point_distance(self.a, self.b, points) - self.radius

    def segment_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Least signed distance of the segments ``a``-``b`` (..., 3) to the capsule, m (...)."""
        return segment_segment_distance(a, b, self.a, self.b) - self.radius

    def casadi_distance(self, p):
        """:meth:`signed_distance` of a CasADi point ``p`` (3,): C1 off the segment."""
        d = self.b - self.a
        dd = float(d @ d)
        t = 0.0 if dd == 0.0 else ca.fmin(ca.fmax(ca.dot(p - self.a, d) / dd, 0.0), 1.0)
        return _smooth_norm(p - self.a - t * d) - self.radius


Obstacle = Box | Plane | Sphere | CapsuleObstacle
