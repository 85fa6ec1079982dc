"""The clearance check: how close a motion brings the robot and its tool to the cell's obstacles.

Every capsule of the cell is placed at every sample of the motion and its signed distance to every
obstacle, and to the capsules of non-adjacent links, is taken in closed form
(:meth:`dynshape.task.cell.Cell.distances`: segment-segment and segment-plane distances exactly,
segment-box by golden section on the box's convex distance; each checked against coal in
``tests/test_geometry.py``). Where a capsule overlaps an obstacle the figure is the depth of the
segment's deepest point less the radius.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynshape.model.robot import Robot
from dynshape.task.cell import Cell

__all__ = ["Clearance", "clearance"]

@dataclass(frozen=True)
class Clearance:
    """The least distance a motion keeps, and where.

    Attributes
    ----------
    distance : float
        Least signed distance over the samples, m (negative: they overlap); ``inf`` when the cell
        has nothing to check.
    link : str
        The robot link (or ``"tool"``) at the least distance.
    other : str
        The obstacle, or the other link, at the least distance.
    t : float
        When, s.
    margin : float
        The distance to keep, m.
    """

    distance: float
    link: str
    other: str
    t: float
    margin: float

    @property
    def ok(self) -> bool:
        """Whether the motion keeps the margin (to 1 um)."""
        return self.distance >= self.margin - 1e-6

    @property
    def message(self) -> str:
        """One line: the least distance, the pair and the time."""
        if not np.isfinite(self.distance):
            return "no obstacles and no link pairs to check"
        word = "keeps" if self.ok else "breaks"
        return (f"{word} the {self.margin * 1e3:.1f} mm margin: least distance {self.distance * 1e3:.2f} mm "
                f"between {self.link} and {self.other} at t = {self.t:.3f} s")

    def to_dict(self) -> dict:
        return {"distance_m": self.distance, "link": self.link, "other": self.other, "t": self.t,
                "margin_m": self.margin, "ok": self.ok}


def clearance(robot: Robot, cell: Cell, t: np.ndarray, q: np.ndarray) -> Clearance:
    """The least distance the motion ``q(t)`` keeps to the cell's obstacles and between links.

    Parameters
    ----------
    robot : Robot
        The problem's robot (its model carries the capsules' joints).
    cell : Cell
    t : ndarray (T,)
        Sample times, s.
    q : ndarray (T, n)
        Postures, rad.
    """
    d, names = cell.distances(robot, q)
    if not names:
        return Clearance(np.inf, "", "", 0.0, cell.margin)
    k, c = np.unravel_index(int(np.argmin(d)), d.shape)
    return Clearance(float(d[k, c]), *names[c], float(t[k]), cell.margin)
