"""Problems: a robot, a tool path, its timing and the disturbance.

A :class:`Problem` is immutable: a change (another duration, other limits) is a new problem
(:meth:`Problem.with_changes`), and :attr:`Problem.fingerprint` digests its content for caches.
Problem files are read by :mod:`dynshape.task.loader`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path as FsPath
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from dynshape.cache import content_key
from dynshape.model.control import OPEN_LOOP, Tracking
from dynshape.model.robot import Robot
from dynshape.model.orientation import Orientation
from dynshape.task.cell import Cell
from dynshape.task.path import Path
from dynshape.task.timelaw import ConstantSpeed, TimeLaw

__all__ = ["Problem", "Disturbance", "Friction", "ModelUncertainty"]


def _ranges(value) -> np.ndarray:
    """A read-only (n, 2) float array of [lo, hi] ranges."""
    a = np.array(value, dtype=float, copy=True).reshape(-1, 2)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Friction:
    """Unmodelled joint friction of the arm (``[disturbance.friction]``).

    Each Monte Carlo trial draws every joint's coefficients uniformly in ``[lo, hi]``.

    Attributes
    ----------
    viscous : ndarray (n, 2)
        ``[lo, hi]`` of the viscous coefficient ``b_j`` per joint, N m s/rad.
    coulomb : ndarray (n, 2)
        ``[lo, hi]`` of the dry-friction level ``c_j`` per joint, N m (dry friction with
        stiction: the joint is held at rest up to ``c_j``).
    """

    viscous: np.ndarray
    coulomb: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "viscous", _ranges(self.viscous))
        object.__setattr__(self, "coulomb", _ranges(self.coulomb))

    def to_dict(self) -> dict:
        return {"viscous": self.viscous.tolist(), "coulomb": self.coulomb.tolist()}


@dataclass(frozen=True, eq=False)
class ModelUncertainty:
    """Errors of the planning model the controller's feedforward uses (``[disturbance.model]``).

    Attributes
    ----------
    mass : float
        Relative standard deviation of every moving link's mass; its first moment and rotational
        inertia are scaled with it (dimensionless).
    payload : float
        Upper end of an unknown extra point mass at the tool centre point, drawn uniformly in
        ``[0, payload]``, kg.
    """

    mass: float = 0.0
    payload: float = 0.0

    def to_dict(self) -> dict:
        return {"mass": float(self.mass), "payload": float(self.payload)}


@dataclass(frozen=True, eq=False)
class Disturbance:
    """What disturbs the arm: zero-mean white-noise joint torques, each sample held for
    ``period`` seconds, and optionally unmodelled friction and model errors.

    Attributes
    ----------
    variance : ndarray (n,)
        Per-joint variance of each held sample, N^2 m^2.
    period : float
        Hold time of one sample, s.
    trials : int
        Default number of Monte Carlo trials.
    friction : Friction or None
        Unmodelled joint friction drawn per trial (None: none).
    model : ModelUncertainty or None
        Errors of the planning model drawn per trial (None: the plant is the planning model).
    """

    variance: np.ndarray
    period: float = 1e-3
    trials: int = 50
    friction: Friction | None = None
    model: ModelUncertainty | None = None

    @property
    def std(self) -> np.ndarray:
        """Per-joint standard deviation, N m (n,)."""
        return np.sqrt(self.variance)

    def to_dict(self) -> dict:
        # Absent parts are left out, so problems without them keep their fingerprints.
        d = {"variance": self.variance.tolist(), "period": self.period, "trials": self.trials}
        if self.friction is not None:
            d["friction"] = self.friction.to_dict()
        if self.model is not None:
            d["model"] = self.model.to_dict()
        return d


def _frozen_options(planner: Mapping[str, Mapping[str, Any]]) -> Mapping[str, Mapping[str, Any]]:
    return MappingProxyType({str(k): MappingProxyType(dict(v)) for k, v in planner.items()})


@dataclass(frozen=True, eq=False)
class Problem:
    """A planning problem.

    Attributes
    ----------
    name : str
    robot : Robot
    path : Path
    duration : float
        Motion time ``t_f``, s.
    disturbance : Disturbance
    planner : mapping
        Planner name -> options from ``[planner.NAME]`` (read-only).
    source : pathlib.Path or None
        The problem file.
    tracking : Tracking
        The controller that tracks the plan (``[tracking]``; open loop by default).
    orientation : Orientation or None
        A tool axis held along a world direction (``[orientation]``), or none.
    cell : Cell or None
        Obstacles and the robot's and tool's capsules (``[[obstacle]]``, ``[cell]``, ``[tool]
        radius``), or none.
    """

    name: str
    robot: Robot
    path: Path
    duration: float
    disturbance: Disturbance
    planner: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    source: FsPath | None = None
    tracking: Tracking = OPEN_LOOP
    orientation: Orientation | None = None
    constant_speed: ConstantSpeed | None = None  # travel speed of [timing] speed (TimeLaw)
    cell: Cell | None = None

    def __post_init__(self):
        object.__setattr__(self, "planner", _frozen_options(self.planner))

    @property
    def time_law(self) -> TimeLaw:
        """Prescribed ``s(t)`` along the path."""
        return TimeLaw(self.path, self.duration, self.constant_speed)

    @cached_property
    def _point_times(self) -> np.ndarray:
        t = self.time_law.time_at(self.path.point_s())
        t.flags.writeable = False
        return t

    def point_times(self) -> np.ndarray:
        """Times at which the prescribed motion passes the path points, s (K,)."""
        return self._point_times.copy()

    def options(self, planner: str) -> dict:
        """Options for ``planner`` from the problem file (a copy)."""
        return dict(self.planner.get(planner, {}))

    def with_changes(self, **changes) -> "Problem":
        """A copy with some fields replaced (e.g. ``duration=0.3``)."""
        return replace(self, **changes)

    @cached_property
    def fingerprint(self) -> str:
        """Digest of the problem's content: robot, path, duration, disturbance, planner options.

        Options that are not plain data (a previous plan passed as ``initial``) are left out.
        """
        opts = {k: {o: v for o, v in d.items() if isinstance(v, (int, float, str, bool, list, tuple))}
                for k, d in self.planner.items()}
        return content_key("problem", self.robot.fingerprint, self.path.to_dict(), self.duration,
                           self.disturbance.to_dict(), self.tracking.to_dict(),
                           None if self.orientation is None else self.orientation.to_dict(), opts,
                           *(() if self.constant_speed is None else (self.constant_speed.to_dict(),)),
                           # Only a problem with a cell digests one: the others keep their keys.
                           *(() if self.cell is None else (self.cell.to_dict(),)))

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "source": None if self.source is None else str(self.source),
            "robot": {"name": self.robot.name, "n": self.robot.n, "task": self.robot.task,
                      "frame": self.robot.frame, "joints": self.robot.joint_names,
                      "torque_limits": self.robot.torque_limits.tolist()},
            "path": self.path.to_dict(),
            "duration_s": self.duration,
            "disturbance": self.disturbance.to_dict(),
            "tracking": self.tracking.to_dict(),
            "orientation": None if self.orientation is None else self.orientation.to_dict(),
            **({} if self.constant_speed is None else {"constant_speed": self.constant_speed.to_dict()}),
            **({} if self.cell is None else {"cell": self.cell.to_dict()}),
        }
