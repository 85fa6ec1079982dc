"""The time law ``s(t)`` along a path, rest to rest.

A rest-to-rest quintic ``s = L (10 r^3 - 15 r^4 + 6 r^5)``, ``r = t / t_f``, over the whole curve
for lines and arcs (zero speed and acceleration at both ends, smooth in between). A polyline's
tangent jumps at its corners, so the tool must stop there: the law is one quintic per segment,
each segment's duration proportional to the square root of its length (equal peak acceleration
on every segment).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from dynshape.errors import ProblemError
from dynshape.task.path import Path

__all__ = ["TimeLaw", "quintic_blend"]


def quintic_blend(r: np.ndarray, order: int = 0) -> np.ndarray:
    """The rest-to-rest quintic ``10 r^3 - 15 r^4 + 6 r^5`` on [0, 1] and its derivatives."""
    r = np.clip(r, 0.0, 1.0)
    if order == 0:
        return r ** 3 * (10 - 15 * r + 6 * r ** 2)
    if order == 1:
        return 30 * r ** 2 * (1 - r) ** 2
    if order == 2:
        return 60 * r * (1 - r) * (1 - 2 * r)
    raise ValueError("order must be 0, 1 or 2")



@dataclass(frozen=True, eq=False)
class TimeLaw:
    """Prescribed arc length ``s(t)`` along ``path`` over ``duration`` seconds, rest to rest."""

    path: Path
    duration: float

    def __post_init__(self):
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ProblemError(f"timing.duration must be a positive number of seconds, got {self.duration!r}")

    @property
    def segment_times(self) -> np.ndarray:
        """Time at each corner, s (V,); one segment for lines and arcs."""
        if self.path.kind == "polyline":
            w = np.sqrt(self.path.segment_lengths)
            return np.concatenate([[0.0], np.cumsum(w) / w.sum() * self.duration])
        return np.array([0.0, self.duration])

    def s(self, t, order: int = 0) -> np.ndarray:
        """Arc length (order 0, m), speed (1, m/s) or acceleration (2, m/s^2) at times ``t``."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration)
        ts = self.segment_times
        cum = self.path.corners
        idx = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2)
        T = ts[idx + 1] - ts[idx]
        L = cum[idx + 1] - cum[idx]
        r = (t - ts[idx]) / T
        if order == 0:
            return cum[idx] + L * quintic_blend(r, 0)
        return L * quintic_blend(r, order) / T ** order

    def position(self, t) -> np.ndarray:
        """Desired tool position at times ``t`` (T,), m, shape (T, m)."""
        return self.path.point(self.s(np.atleast_1d(t)))

    def velocity(self, t) -> np.ndarray:
        """Desired tool velocity, m/s, shape (T, m)."""
        t = np.atleast_1d(t)
        return self.path.tangent(self.s(t)) * self.s(t, 1)[:, None]

    def acceleration(self, t) -> np.ndarray:
        """Desired tool acceleration, m/s^2, shape (T, m)."""
        t = np.atleast_1d(t)
        s = self.s(t)
        sd = self.s(t, 1)
        return (self.path.tangent(s) * self.s(t, 2)[:, None]
                + self.path.curvature_vector(s) * (sd ** 2)[:, None])

    def time_at(self, s) -> np.ndarray:
        """Times at which the tool reaches arc lengths ``s`` (S,), s."""
        s = np.atleast_1d(np.asarray(s, float))
        out = np.empty_like(s)
        L = self.path.length
        for i, si in enumerate(s):
            if si <= 0:
                out[i] = 0.0
            elif si >= L:
                out[i] = self.duration
            else:
                out[i] = brentq(lambda tt: float(self.s(tt)) - si, 0.0, self.duration, xtol=1e-14)
        return out
