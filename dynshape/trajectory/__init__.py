"""Joint trajectories: a plain callable ``traj(t, order)`` plus sampled arrays.

Every planner returns its motion as a :class:`Trajectory`. The interpolant is any function
``f(t, order) -> (T, n)``; the constructors wrap SciPy's splines (a clamped cubic spline for the
paper's phase 3, quintic Hermite pieces for the NLP's knots, a polynomial time law for the
comparison trajectory). Sampled torques come from Pinocchio's RNEA, never from the planner's own
model, so they are an independent figure. :mod:`dynshape.trajectory.export` renders a trajectory
for a robot controller (CSV, ROS JointTrajectory, URScript).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import BPoly, CubicSpline

from dynshape.model.robot import Robot

__all__ = ["Trajectory", "Samples", "DEFAULT_DT"]

DEFAULT_DT = 1e-3  # s: the sampling grid of reports and post-checks (<= 1 ms).


@dataclass(frozen=True)
class Samples:
    """A motion sampled at times ``t``.

    Attributes
    ----------
    t : ndarray (T,)
        s.
    q, qd, qdd : ndarray (T, n)
        Joint positions (rad), velocities (rad/s), accelerations (rad/s^2).
    tau : ndarray (T, n)
        Inverse-dynamics torques (Pinocchio RNEA), N m.
    tool : ndarray (T, m)
        Tool positions in the task coordinates, m.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    tool: np.ndarray


class Trajectory:
    """A joint trajectory on ``[0, duration]``.

    Parameters
    ----------
    robot : Robot
    fn : callable
        ``fn(t, order)`` with ``t`` an array (T,) in seconds and ``order`` in {0, 1, 2}, returning
        joint positions (rad), velocities (rad/s) or accelerations (rad/s^2), shape (T, n).
    duration : float
        s.
    dt : float
        Sampling step of the ``t, q, qd, qdd, tau`` arrays, s.
    kind : str
        Short description of the interpolant (for reports).
    knots : dict, optional
        The knot data the interpolant is built from (``t`` and ``q``, and ``qd``, ``qdd`` for
        Hermite pieces) with its ``kind``: :meth:`from_knots` rebuilds the same motion from it.
    """

    def __init__(self, robot: Robot, fn: Callable[[np.ndarray, int], np.ndarray], duration: float,
                 dt: float = DEFAULT_DT, kind: str = "", knots: dict | None = None):
        self.robot = robot
        self._fn = fn
        self.duration = float(duration)
        self.dt = float(dt)
        self.kind = kind
        self.knots = knots

    @classmethod
    def from_knots(cls, robot: Robot, knots: dict, dt: float = DEFAULT_DT) -> "Trajectory":
        """The motion of :attr:`knots` data (as written in ``result.json``), without re-planning."""
        arr = {k: np.asarray(knots[k], dtype=float) for k in ("t", "q", "qd", "qdd") if knots.get(k) is not None}
        if knots.get("kind") == "cubic spline (clamped)":
            return cls.cubic_spline(robot, arr["t"], arr["q"], dt)
        if knots.get("kind") in ("quintic Hermite", "cubic Hermite"):
            return cls.hermite(robot, arr["t"], arr["q"], arr["qd"], arr.get("qdd"), dt)
        raise ValueError(f"unknown interpolant kind {knots.get('kind')!r}")

    # --- constructors ---------------------------------------------------------------------------
    @classmethod
    def cubic_spline(cls, robot: Robot, t_knots: np.ndarray, q_knots: np.ndarray,
                     dt: float = DEFAULT_DT) -> "Trajectory":
        """Clamped cubic spline through ``q_knots`` (K, n) at ``t_knots`` (K,), zero end velocity."""
        spline = CubicSpline(np.asarray(t_knots, float), np.asarray(q_knots, float), axis=0,
                             bc_type="clamped")

        def fn(t, order):
            return spline(t, order)

        return cls(robot, fn, float(t_knots[-1] - t_knots[0]), dt, kind="cubic spline (clamped)",
                   knots={"kind": "cubic spline (clamped)", "t": np.array(t_knots, float), "q": np.array(q_knots, float)})

    @classmethod
    def hermite(cls, robot: Robot, t_knots: np.ndarray, q: np.ndarray, qd: np.ndarray,
                qdd: np.ndarray | None = None, dt: float = DEFAULT_DT) -> "Trajectory":
        """Piecewise Hermite polynomial matching positions, velocities (and accelerations).

        With ``qdd`` given the pieces are quintic (C2), else cubic (C1). Arrays are (K, n).
        """
        t_knots = np.asarray(t_knots, float)
        derivs = [q, qd] if qdd is None else [q, qd, qdd]
        stacked = np.stack([np.asarray(d, float) for d in derivs], axis=1)  # (K, order, n)
        polys = [BPoly.from_derivatives(t_knots, stacked[:, :, j]) for j in range(stacked.shape[2])]
        kind = "quintic Hermite" if qdd is not None else "cubic Hermite"

        def fn(t, order):
            return np.stack([p(t, order) for p in polys], axis=-1)

        return cls(robot, fn, float(t_knots[-1] - t_knots[0]), dt, kind=kind,
                   knots={"kind": kind, "t": t_knots.copy(), "q": np.array(q, float), "qd": np.array(qd, float),
                          "qdd": None if qdd is None else np.array(qdd, float)})

    # --- evaluation -----------------------------------------------------------------------------
    def __call__(self, t, order: int = 0) -> np.ndarray:
        """Joint positions (order 0), velocities (1) or accelerations (2) at ``t`` (s).

        ``t`` scalar gives (n,); an array (T,) gives (T, n). Times are clipped to the motion.
        """
        scalar = np.ndim(t) == 0
        tt = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        out = np.asarray(self._fn(tt, order), dtype=float).reshape(tt.size, -1)
        return out[0] if scalar else out

    def grid(self, dt: float | None = None) -> np.ndarray:
        """Sample times from 0 to ``duration`` inclusive with step at most ``dt`` (s)."""
        dt = self.dt if dt is None else dt
        steps = max(1, int(np.ceil(self.duration / dt - 1e-9)))
        return np.linspace(0.0, self.duration, steps + 1)

    def sample(self, t) -> Samples:
        """Positions, velocities, accelerations, torques and tool positions at times ``t`` (T,), s."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        q, qd, qdd = self(t, 0), self(t, 1), self(t, 2)
        robot = self.robot
        tau = np.array([robot.inverse_dynamics(q[i], qd[i], qdd[i]) for i in range(len(t))])
        tool = np.array([robot.position(qi) for qi in q])
        return Samples(t=t, q=q, qd=qd, qdd=qdd, tau=tau, tool=tool)

    def torques(self, t: np.ndarray) -> np.ndarray:
        """Inverse-dynamics torques along the motion at times ``t`` (T,), N m, shape (T, n)."""
        q, qd, qdd = self(t, 0), self(t, 1), self(t, 2)
        return np.array([self.robot.inverse_dynamics(q[i], qd[i], qdd[i]) for i in range(len(t))])

    def tool_positions(self, t: np.ndarray | None = None) -> np.ndarray:
        """Tool positions at times ``t`` (default: the sampling grid), m, shape (T, m)."""
        t = self.t if t is None else np.asarray(t, float)
        q = self(t, 0)
        return np.array([self.robot.position(qi) for qi in q])

    @cached_property
    def t(self) -> np.ndarray:
        """Sampling grid, s (T,)."""
        return self.grid()

    @cached_property
    def q(self) -> np.ndarray:
        """Joint positions on the grid, rad (T, n)."""
        return self(self.t, 0)

    @cached_property
    def qd(self) -> np.ndarray:
        """Joint velocities on the grid, rad/s (T, n)."""
        return self(self.t, 1)

    @cached_property
    def qdd(self) -> np.ndarray:
        """Joint accelerations on the grid, rad/s^2 (T, n)."""
        return self(self.t, 2)

    @cached_property
    def tau(self) -> np.ndarray:
        """Inverse-dynamics torques on the grid (Pinocchio RNEA), N m (T, n)."""
        return self.torques(self.t)

    def to_dict(self, dt: float | None = None) -> dict:
        """Sampled arrays as lists, for JSON (``dt`` defaults to the sampling step)."""
        t = self.t if dt is None else self.grid(dt)
        return {
            "kind": self.kind,
            "duration_s": self.duration,
            "t": t.tolist(),
            "q": self(t, 0).tolist(),
            "qd": self(t, 1).tolist(),
            "qdd": self(t, 2).tolist(),
            "tau": (self.tau if dt is None else self.torques(t)).tolist(),
            "knots": None if self.knots is None else {k: np.asarray(v).tolist() if k != "kind" else v
                                                      for k, v in self.knots.items() if v is not None},
        }
