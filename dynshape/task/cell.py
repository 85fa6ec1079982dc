"""The work cell around the arm: obstacles, the clearance to keep, the robot's and tool's capsules.

A problem file declares it with ``[[obstacle]]`` tables (:func:`dynshape.model.geometry.obstacle_from_dict`),
``[cell]`` (``margin``: the least distance, m, between the robot or tool and any obstacle;
``self_collision``: also keep non-adjacent links apart, default true) and the tool's
``[tool] radius`` / ``contact`` (the torch as a capsule from the flange to ``contact`` m short of
the TCP). The robot's link capsules come from its URDF's collision elements
(:func:`dynshape.model.geometry.link_capsules`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from dynshape.errors import ProblemError
from dynshape.model.geometry import (LinkCapsule, Obstacle, link_capsules, obstacle_from_dict, placed_segments,
                                     segment_segment_distance, self_collision_pairs, tool_capsule)
from dynshape.model.robot import Robot

__all__ = ["Cell", "read_cell", "check_path_clear", "CELL_KEYS", "TOOL_GEOMETRY_KEYS"]

#: Keys of ``[cell]`` and the tool geometry keys of ``[tool]`` (types as the loader checks them).
CELL_KEYS = {"margin": (int, float), "self_collision": (bool,)}
TOOL_GEOMETRY_KEYS = {"radius": (int, float), "contact": (int, float)}


@dataclass(frozen=True, eq=False)
class Cell:
    """Obstacles and the robot's collision capsules.

    Attributes
    ----------
    obstacles : tuple of Obstacle
        World frame.
    margin : float
        Least distance to keep between any capsule and any obstacle (and between non-adjacent
        links' capsules), m.
    capsules : tuple of LinkCapsule
        The robot's links, then the tool (link name ``"tool"``) when ``[tool] radius`` is given.
    self_pairs : tuple of (int, int)
        Indices into ``capsules`` checked against each other (empty without self-collision).
    exempt : tuple of frozenset of str
        Per obstacle, the links allowed to touch it (its ``ignore_links``: a table the base and
        shoulder stand on); links on the fixed base (joint 0) are never checked against obstacles.
    """

    obstacles: tuple[Obstacle, ...]
    margin: float
    capsules: tuple[LinkCapsule, ...]
    self_pairs: tuple[tuple[int, int], ...]
    exempt: tuple[frozenset[str], ...]

    def distances(self, robot: Robot, q: np.ndarray) -> tuple[np.ndarray, list[tuple[str, str]]]:
        """Signed distance of every checked pair at every posture: ``(d (T, P) m, pairs)``.

        ``q`` (T, n) rad; ``pairs[k]`` names pair ``k`` (link, obstacle or other link). Closed
        forms, vectorized over postures (:func:`dynshape.model.geometry.placed_segments` and the
        obstacles' ``segment_distance``); empty ``(T, 0)`` when nothing is checked.
        """
        a, b = placed_segments(robot, self.capsules, q)
        radii = np.array([c.capsule.radius for c in self.capsules])
        cols, names = [np.zeros((a.shape[0], 0))], []
        for m, obstacle in enumerate(self.obstacles):
            idx = [i for i in range(len(self.capsules)) if self.checked(m, i)]
            if idx:
                cols.append(obstacle.segment_distance(a[:, idx], b[:, idx]) - radii[idx])
                names += [(self.capsules[i].link, obstacle.name) for i in idx]
        if self.self_pairs:
            i, j = np.array(self.self_pairs).T
            cols.append(segment_segment_distance(a[:, i], b[:, i], a[:, j], b[:, j]) - radii[i] - radii[j])
            names += [(self.capsules[x].link, self.capsules[y].link) for x, y in self.self_pairs]
        return np.concatenate(cols, axis=1), names

    def checked(self, obstacle: int, capsule: int) -> bool:
        """Whether capsule ``capsule`` is kept clear of obstacle ``obstacle`` (indices)."""
        c = self.capsules[capsule]
        return c.joint != 0 and c.link not in self.exempt[obstacle]

    def to_dict(self) -> dict:
        def arr(x):
            return np.asarray(x).tolist()

        obstacles = []
        for o in self.obstacles:
            fields = {k: (arr(v) if isinstance(v, np.ndarray) else v) for k, v in vars(o).items()}
            obstacles.append({"kind": type(o).__name__.lower().replace("obstacle", ""), **fields,
                              "ignore_links": sorted(self.exempt[len(obstacles)])})
        return {"margin": self.margin, "obstacles": obstacles,
                "capsules": [{"link": c.link, "joint": c.joint, "a": arr(c.capsule.a), "b": arr(c.capsule.b),
                              "radius": c.capsule.radius} for c in self.capsules],
                "self_pairs": [list(p) for p in self.self_pairs]}


def _nonneg(key: str, value, default: float) -> float:
    if value is None:
        return default
    value = float(value)
    if not (np.isfinite(value) and value >= 0):
        raise ProblemError(f"{key} must be a number >= 0 (m), got {value!r}")
    return value


def read_cell(data: dict, robot: Robot, urdf: FsPath, mount: str) -> Cell | None:
    """The cell a problem file declares, or None when it declares no obstacle and no tool radius.

    Parameters
    ----------
    data : dict
        The whole problem file (``obstacle``, ``cell`` and ``tool`` are read).
    robot : Robot
        The problem's robot, with its TCP.
    urdf : path
        The robot's URDF (its collision elements).
    mount : str
        The frame the tool is mounted on (the TCP's parent frame).

    Raises
    ------
    ProblemError
        One line naming the key: a bad obstacle, margin, radius or contact, or a margin the TCP
        cannot keep (``cell.margin`` above ``tool.contact`` while the TCP touches the seam).
    """
    tables = data.get("obstacle", [])
    if not isinstance(tables, list):
        raise ProblemError("obstacle must be an array of tables ([[obstacle]])")
    cell, tool = data.get("cell", {}), data.get("tool", {})
    if not tables and "radius" not in tool and not cell:
        return None
    if not all(isinstance(t, dict) for t in tables):
        raise ProblemError("each [[obstacle]] must be a table")
    obstacles = tuple(obstacle_from_dict({k: v for k, v in t.items() if k != "ignore_links"}, i)
                      for i, t in enumerate(tables))
    names = [o.name for o in obstacles]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ProblemError(f"obstacle names must differ: {dup!r} is used twice")
    margin = _nonneg("cell.margin", cell.get("margin"), 0.0)
    capsules = list(link_capsules(urdf, robot.model))
    if "radius" in tool:
        radius = _nonneg("tool.radius", tool["radius"], 0.0)
        contact = _nonneg("tool.contact", tool.get("contact"), 0.0)
        if obstacles and contact < margin:
            raise ProblemError(f"cell.margin = {margin:g} m cannot be kept at the TCP: the torch ends tool.contact = "
                               f"{contact:g} m short of it (set tool.contact >= cell.margin)")
        try:
            capsules.append(tool_capsule(robot.model, mount, robot.frame, radius, contact))
        except ValueError as exc:
            raise ProblemError(f"tool.radius / tool.contact: {exc}") from None
    elif "contact" in tool:
        raise ProblemError("tool.contact needs tool.radius (the torch's capsule)")
    links = {c.link for c in capsules}
    exempt = []
    for i, t in enumerate(tables):
        ignore = t.get("ignore_links", [])
        if not isinstance(ignore, list) or not all(isinstance(x, str) for x in ignore):
            raise ProblemError(f"obstacle[{i}].ignore_links must be a list of link names, got {ignore!r}")
        unknown = sorted(set(ignore) - links)
        if unknown:
            raise ProblemError(f"obstacle[{i}].ignore_links: {unknown[0]!r} is not a link with collision "
                               f"geometry (links: {', '.join(sorted(links))})")
        exempt.append(frozenset(ignore))
    pairs = self_collision_pairs(robot, tuple(capsules), margin) if cell.get("self_collision", True) else ()
    return Cell(obstacles, margin, tuple(capsules), pairs, tuple(exempt))


def check_path_clear(cell: Cell, points: np.ndarray) -> None:
    """Raise when a path point lies inside an obstacle (a seam may lie on a face, not in it).

    Parameters
    ----------
    points : ndarray (K, 3) or (K, 2)
        The path points, m; a planar task's (x, y) points lie in the world plane z = 0.
    """
    pts = np.atleast_2d(points)
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    for o in cell.obstacles:
        d = o.signed_distance(pts)
        inside = np.flatnonzero(d < -1e-6)
        if inside.size:
            k = int(inside[0])
            raise ProblemError(f"path point {k} {np.round(pts[k], 4).tolist()} lies inside obstacle {o.name!r} "
                               f"({-d[k] * 1e3:.1f} mm deep)")
