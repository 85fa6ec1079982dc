"""Tool orientation in the task: a tool axis held along a world direction, exactly or within a cone.

A welding torch's axis is held along the workpiece normal while the roll about it is free; that
is the redundancy a 6-joint arm has left for shaping. ``[orientation]`` in a problem file::

    axis = "z"                  # the tool's axis ("x", "y", "z", or "-z" etc. for its opposite)
    direction = [0, 0, -1]      # world direction, or "path-normal" / "-path-normal" ([path] normal)
    tolerance_deg = 0.0         # 0: the axis exactly along the direction; > 0: within this cone

Position stays the measure's output (the tool point, m = 3); the orientation is a constraint
that the planners respect and the post-check verifies on its dense grid. For inverse kinematics
an equality is two more task equations, ``Nd^T a(q) = 0`` (``a`` the tool axis, ``Nd`` a basis
of the plane orthogonal to the direction): :meth:`Orientation.residual` and
:meth:`Orientation.jacobian` give them, and :meth:`Orientation.symbolic_axis` the axis in CasADi.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dynshape.errors import ProblemError

__all__ = ["Orientation"]

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True, eq=False)
class Orientation:
    """A tool axis held along a world direction.

    Attributes
    ----------
    axis : str
        ``"x"``, ``"y"``, ``"z"`` (the tool frame's axes) or the same with a leading ``"-"``.
    direction : ndarray (3,)
        Unit world direction the axis must point along.
    tolerance_deg : float
        0 for an equality; the half-angle of the allowed cone otherwise, deg (< 90).
    follow : float
        0: one direction for the whole path. +1 or -1: the axis follows plus or minus the path's
        workpiece normal point by point (a seam whose normals turn); ``direction`` is then their
        mean, and the orientation at a time is ``TimeLaw.held_orientations``.
    """

    axis: str
    direction: np.ndarray
    tolerance_deg: float = 0.0
    follow: float = 0.0

    def __post_init__(self):
        if self.axis.lstrip("-") not in _AXES or self.axis.count("-") > 1:
            raise ProblemError(f"orientation.axis must be one of x, y, z (or -x, -y, -z), got {self.axis!r}")
        d = np.asarray(self.direction, dtype=float).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-12:
            raise ProblemError(f"orientation.direction must be a non-zero 3-vector, got {self.direction!r}")
        d = d / np.linalg.norm(d)
        d.flags.writeable = False
        object.__setattr__(self, "direction", d)
        # Once: IK and the guesses ask for the basis hundreds of times per plan.
        e = np.eye(3)[int(np.argmin(np.abs(d)))]
        n1 = e - (e @ d) * d
        n1 /= np.linalg.norm(n1)
        basis = np.column_stack([n1, np.cross(d, n1)])
        basis.flags.writeable = False
        object.__setattr__(self, "_normals", basis)
        tol = self.tolerance_deg
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and 0 <= tol < 90):
            raise ProblemError(f"orientation.tolerance_deg must be a number in [0, 90), got {tol!r}")
        object.__setattr__(self, "tolerance_deg", float(tol))

    @property
    def index(self) -> int:
        """Column of the tool rotation matrix that is the constrained axis."""
        return _AXES[self.axis.lstrip("-")]

    @property
    def sign(self) -> float:
        return -1.0 if self.axis.startswith("-") else 1.0

    @property
    def equality(self) -> bool:
        return self.tolerance_deg == 0.0

    def normals(self) -> np.ndarray:
        """Orthonormal basis (3, 2) of the plane orthogonal to ``direction`` (read-only)."""
        return self._normals

    def tool_axis(self, R: np.ndarray) -> np.ndarray:
        """The constrained tool axis in the world for rotations ``R`` (..., 3, 3), (..., 3)."""
        return self.sign * np.asarray(R)[..., :, self.index]

    def error_deg(self, R: np.ndarray, direction: np.ndarray | None = None) -> np.ndarray:
        """Angle between the tool axis and ``direction`` (default :attr:`direction`; or one unit
        direction per rotation, (..., 3)) for rotations ``R`` (..., 3, 3), deg."""
        a = self.tool_axis(R)
        d = self.direction if direction is None else np.asarray(direction, dtype=float)
        c = np.clip(a @ d if direction is None else np.sum(a * d, axis=-1), -1.0, 1.0)
        s = np.linalg.norm(np.cross(a, d), axis=-1)
        return np.degrees(np.arctan2(s, c))

    def residual(self, R: np.ndarray) -> np.ndarray:
        """``Nd^T a`` (2,): zero when the tool axis (of rotation ``R``) is along the direction
        (or against it: :meth:`error_deg` tells the two apart)."""
        return self.normals().T @ self.tool_axis(R)

    def jacobian(self, R: np.ndarray, J_angular: np.ndarray) -> np.ndarray:
        """Derivative of :meth:`residual` with respect to q, (2, n), from the tool's angular
        Jacobian ``J_angular`` (3, n) in world axes: ``da/dq = -[a]_x J_w``."""
        a = self.tool_axis(R)
        skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        return -self.normals().T @ skew @ J_angular

    def symbolic_axis(self, R):
        """The tool axis (3,) from a CasADi rotation ``R`` (3, 3)."""
        return self.sign * R[:, self.index]

    def to_dict(self) -> dict:
        return {"axis": self.axis, "direction": self.direction.tolist(), "tolerance_deg": self.tolerance_deg,
                **({"follow_path_normal": self.follow} if self.follow else {})}
