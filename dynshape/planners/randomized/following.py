"""The randomized planner's task equations for a tool axis that follows a seam's turning normals.

With ``[orientation] direction = "-path-normal"`` on a sampled seam whose normals turn
(``orientation.follow``), the held direction differs from path point to path point: the axis rows
at a target are those of :class:`~dynshape.model.free_joints.AxisEquations` for the direction
there. :func:`axis_equations` gives the planner's equations for any held axis: one
:class:`AxisEquations` for a fixed direction, :class:`FollowingAxisEquations` for turning normals.
"""

from __future__ import annotations

import numpy as np

from dynshape.errors import ProblemError
from dynshape.model.free_joints import AxisEquations, TaskEquations
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot
from dynshape.task.problem import Problem

__all__ = ["FollowingAxisEquations", "axis_equations"]

# deg: the held axis is told from its reverse by its sign against the normals' mean direction,
# which needs every normal well inside the hemisphere about it.
_MAX_TURN_DEG = 80.0


class FollowingAxisEquations(TaskEquations):
    """Tool position and an axis held along the path's workpiece normals, turning with them.

    At a target ``p`` the equations are :class:`AxisEquations`' for the direction the axis
    follows at the path's point nearest ``p`` (``sign`` times its workpiece normal there): the
    path points' directions are exact (from their arc lengths), any other target (the grid of the
    held-axis motion between them) is projected onto the path once and remembered.

    Parameters
    ----------
    robot : Robot
    problem : Problem
        Its path, path points and orientation (``orientation.follow`` not 0).
    """

    def __init__(self, robot: Robot, problem: Problem):
        orient = problem.orientation
        self.robot, self.orientation, self.path = robot, orient, problem.path
        self.points = problem.path.points
        self.m, self.n_points = robot.m + 2, len(self.points)
        normals = self.path.normal_at(self.path.point_s())
        off = np.degrees(np.arccos(np.clip(normals @ self.path.normal, -1.0, 1.0)))
        if off.max() > _MAX_TURN_DEG:
            raise ProblemError(f"orientation.direction: the seam's normals turn {off.max():.3g} deg from their mean "
                               f"(path point {int(np.argmax(off))}); the randomized planner tells the tool axis "
                               f"from its reverse by the mean and needs them within {_MAX_TURN_DEG:g} deg of it")
        self._mean = AxisEquations(robot, self.points[:1], orient)
        self._by_target: dict[bytes, AxisEquations] = {}
        for p, nk in zip(self.points, normals):
            self._by_target[p.tobytes()] = self._equations(orient.follow * nk)

    def _equations(self, direction: np.ndarray) -> AxisEquations:
        o = self.orientation
        return AxisEquations(self.robot, self.points[:1], Orientation(axis=o.axis, direction=direction))

    def _at_target(self, p: np.ndarray) -> AxisEquations:
        key = np.asarray(p, dtype=float).tobytes()
        eqs = self._by_target.get(key)
        if eqs is None:
            s, _ = self.path.project(np.asarray(p, dtype=float)[None])
            eqs = self._by_target[key] = self._equations(self.orientation.follow * self.path.normal_at(float(s[0])))
        return eqs

    def at(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(residual (m + 2,), J (m + 2, n))`` at ``q`` for the target ``p`` (m,), the axis
        along the direction there."""
        return self._at_target(p).at(q, p)

    def __call__(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.at(q, self.points[k])

    def along(self, q: np.ndarray) -> bool:
        """Whether the held axis points along (not against) the normals' mean direction at ``q``
        (every normal is within ``_MAX_TURN_DEG`` of it)."""
        return self._mean.along(q)


def axis_equations(robot: Robot, problem: Problem) -> TaskEquations | None:
    """The held-axis equations of ``problem`` at its path points: None without an orientation,
    :class:`FollowingAxisEquations` for an axis following turning normals, else
    :class:`AxisEquations`."""
    orient = problem.orientation
    if orient is None:
        return None
    if orient.follow:
        return FollowingAxisEquations(robot, problem)
    return AxisEquations(robot, problem.path.points, orient)
