"""The time law ``s(t)`` along a path, rest to rest.

Without a travel speed: a rest-to-rest quintic ``s = L (10 r^3 - 15 r^4 + 6 r^5)``,
``r = t / t_f``, over the whole curve for lines, arcs, sampled seams and blended polylines (zero
speed and acceleration at both ends, smooth in between). A polyline whose corners are not blended
has a tangent that jumps at its corners, so the tool must stop there: the law is one quintic per
segment, each segment's duration proportional to the square root of its length (equal peak
acceleration on every segment).

With a travel speed ``v`` (:class:`ConstantSpeed`): the tool starts at rest at the start of the
lead-in, accelerates over ``accel_time`` ``T_a`` with the speed ``v B(t / T_a)``
(``B(r) = 10 r^3 - 15 r^4 + 6 r^5``: zero acceleration at both ends of the ramp, so the
acceleration is continuous and the jerk bounded, at most ``5.77 v / T_a^2``; the peak acceleration
is ``1.875 v / T_a``), covering ``v T_a / 2`` of the lead-in, then runs at exactly ``v`` until it
ramps down symmetrically on the lead-out. Each lead must be at least ``v T_a / 2`` long, and the
whole seam (between the leads) is then travelled at ``v``. The motion lasts ``T_a + L / v``
(``L`` the path's length, leads included). The law is C2 in time and the path's point, tangent and
normal are C2 in arc length across the joins of a seam from a file and its leads
(:class:`~dynshape.task.curves.LeadPiece`), so the tool's acceleration and a held axis' rate and
acceleration (:meth:`TimeLaw.held_directions`) are continuous there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from dynshape.errors import ProblemError
from dynshape.model.orientation import Orientation
from dynshape.task.path import Path

__all__ = ["TimeLaw", "ConstantSpeed", "quintic_blend"]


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


def _ramp_distance(r: np.ndarray) -> np.ndarray:
    """``int_0^r B(x) dx = 2.5 r^4 - 3 r^5 + r^6`` on [0, 1] (1/2 at ``r = 1``)."""
    r = np.clip(r, 0.0, 1.0)
    return r ** 4 * (2.5 - 3 * r + r ** 2)


@dataclass(frozen=True)
class ConstantSpeed:
    """Travel at a constant tool speed, ramped up and down on the path's leads (module docstring).

    Attributes
    ----------
    speed : float
        Travel speed, m/s.
    accel_time : float
        Duration of each speed ramp, s.
    maximize : bool
        ``timing.speed = "max"``: ``speed`` is a first guess, the largest speed the arm's limits
        allow is to be found (:func:`dynshape.studies.max_speed.max_speed`).
    """

    speed: float
    accel_time: float
    maximize: bool = False

    def __post_init__(self):
        if isinstance(self.speed, bool) or not (np.isfinite(self.speed) and self.speed > 0):
            raise ProblemError(f"timing.speed must be a positive number of m/s, got {self.speed!r}")
        if isinstance(self.accel_time, bool) or not (np.isfinite(self.accel_time) and self.accel_time > 0):
            raise ProblemError(f"timing.accel_time must be a positive number of seconds, got {self.accel_time!r}")

    @property
    def ramp_length(self) -> float:
        """Distance covered during one ramp, m (each lead must be at least this long)."""
        return self.speed * self.accel_time / 2

    def duration(self, length: float) -> float:
        """Motion time along a path of ``length`` m (leads included), s."""
        return self.accel_time + length / self.speed

    def to_dict(self) -> dict:
        return {"speed_m_s": self.speed, "accel_time_s": self.accel_time,
                "peak_acceleration_m_s2": 1.875 * self.speed / self.accel_time,
                **({"maximize": True} if self.maximize else {})}


@dataclass(frozen=True, eq=False)
class TimeLaw:
    """Prescribed arc length ``s(t)`` along ``path`` over ``duration`` seconds, rest to rest.

    ``constant_speed``: travel at that speed between ramps on the path's leads (the module
    docstring); ``duration`` must then be ``constant_speed.duration(path.length)``.
    """

    path: Path
    duration: float
    constant_speed: ConstantSpeed | None = None

    def __post_init__(self):
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise ProblemError(f"timing.duration must be a positive number of seconds, got {self.duration!r}")
        cs = self.constant_speed
        if cs is not None:
            ramp = cs.ramp_length
            for key, lead in (("lead_in", self.path.lead_in), ("lead_out", self.path.lead_out)):
                if lead < ramp * (1 - 1e-12):
                    raise ProblemError(f"timing.{key} = {lead:g} m is shorter than the {ramp:g} m the tool needs to "
                                       f"ramp between rest and {cs.speed:g} m/s in accel_time = {cs.accel_time:g} s")
            if abs(self.duration - cs.duration(self.path.length)) > 1e-9 * self.duration:
                raise ProblemError(f"a constant-speed motion along {self.path.length:g} m lasts "
                                   f"{cs.duration(self.path.length):g} s, not {self.duration:g} s")

    @property
    def segment_times(self) -> np.ndarray:
        """Time at each corner, s (V,); one segment unless the tool stops at the corners."""
        if self.path.stops_at_corners:
            w = np.sqrt(self.path.segment_lengths)
            return np.concatenate([[0.0], np.cumsum(w) / w.sum() * self.duration])
        return np.array([0.0, self.duration])

    def _constant_speed_s(self, t: np.ndarray, order: int) -> np.ndarray:
        v, Ta, T, L = self.constant_speed.speed, self.constant_speed.accel_time, self.duration, self.path.length
        up, down = t < Ta, t > T - Ta
        r_up, r_down = t / Ta, (T - t) / Ta
        if order == 0:
            cruise = v * Ta / 2 + v * (t - Ta)
            return np.where(up, v * Ta * _ramp_distance(r_up),
                            np.where(down, L - v * Ta * _ramp_distance(r_down), cruise))
        if order == 1:
            return np.where(up, v * quintic_blend(r_up, 0),
                            np.where(down, v * quintic_blend(r_down, 0), v))
        if order == 2:
            return np.where(up, v / Ta * quintic_blend(r_up, 1),
                            np.where(down, -v / Ta * quintic_blend(r_down, 1), 0.0))
        raise ValueError("order must be 0, 1 or 2")

    def s(self, t, order: int = 0) -> np.ndarray:
        """Arc length (order 0, m), speed (1, m/s) or acceleration (2, m/s^2) at times ``t``."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration)
        if self.constant_speed is not None:
            return self._constant_speed_s(t, order)
        ts = self.segment_times
        cum = self.path.corners if self.path.stops_at_corners else np.array([0.0, self.path.length])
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

    def held_frames(self, t, sign: float, h: float = 1e-5) -> tuple[np.ndarray, ...]:
        """A tool axis along ``sign`` times the path's workpiece normal, at times ``t`` (T,).

        Returns ``d`` (T, 3), the unit direction, and ``N, N', N''`` (T, 3, 2): the basis
        ``[tangent, d x tangent]`` of the plane orthogonal to ``d`` and its first and second time
        derivatives along the law (central differences in arc length, step ``h`` m, carried by
        ``s'`` and ``s''``). The axis ``a`` holds the direction when ``N^T a = 0`` and ``d^T a > 0``.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        path = self.path
        s, sd, sdd = self.s(t), self.s(t, 1), self.s(t, 2)

        def frame(x):
            x = np.clip(x, 0.0, path.length)
            d = sign * path.normal_at(x)
            tan = path.tangent(x)
            return d, np.stack([tan, np.cross(d, tan)], axis=2)

        d, N = frame(s)
        # The stencil's centre kept h inside the path (a shift of at most h at its ends).
        c = np.clip(s, h, path.length - h)
        (_, N_lo), (_, N_c), (_, N_hi) = frame(c - h), frame(c), frame(c + h)
        N_s = (N_hi - N_lo) / (2 * h)
        N_ss = (N_hi - 2 * N_c + N_lo) / h ** 2
        return d, N, N_s * sd[:, None, None], N_ss * (sd ** 2)[:, None, None] + N_s * sdd[:, None, None]

    def held_directions(self, t, sign: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The direction ``d`` a tool axis follows (``sign`` times the workpiece normal) at times
        ``t`` (T,) and its first and second time derivatives along the law, each (T, 3).

        From :meth:`held_frames`: ``d = N_1 x N_2`` (the basis' two columns), so ``d' = N_1' x N_2
        + N_1 x N_2'`` and ``d'' = N_1'' x N_2 + 2 N_1' x N_2' + N_1 x N_2''``.
        """
        _, N, N1, N2 = self.held_frames(t, sign)
        a, b = N[:, :, 0], N[:, :, 1]
        a1, b1, a2, b2 = N1[:, :, 0], N1[:, :, 1], N2[:, :, 0], N2[:, :, 1]
        d = np.cross(a, b)
        return d, np.cross(a1, b) + np.cross(a, b1), np.cross(a2, b) + 2 * np.cross(a1, b1) + np.cross(a, b2)

    def held_orientations(self, t, orientation: Orientation) -> list[Orientation]:
        """The orientation held at times ``t`` (T,): ``orientation`` itself at every time, or for
        an axis that follows the workpiece normals (``orientation.follow``) one
        :class:`~dynshape.model.orientation.Orientation` per time along the normal there."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if not orientation.follow:
            return [orientation] * t.size
        d = self.held_frames(t, orientation.follow)[0]
        return [Orientation(axis=orientation.axis, direction=dk, tolerance_deg=orientation.tolerance_deg)
                for dk in d]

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
