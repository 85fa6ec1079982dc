"""The work cell around the arm: obstacles, the clearance to keep, the robot's and tool's capsules.

A problem file declares it with ``[[obstacle]]`` tables (:func:`obstacle_from_dict`),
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
from scipy.spatial.transform import Rotation

from dynshape.errors import ProblemError
from dynshape.model.geometry import (LinkCapsule, link_capsules, placed_segments, segment_segment_distance,
                                     self_collision_pairs, tool_capsule)
from dynshape.model.obstacles import Box, CapsuleObstacle, Obstacle, Plane, Sphere
from dynshape.model.robot import Robot

__all__ = ["Cell", "read_cell", "obstacle_from_dict", "check_path_clear", "check_torch_clear", "torch_clearance", "CELL_KEYS", "TOOL_GEOMETRY_KEYS"]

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

    def keeps_margin(self, robot: Robot, q: np.ndarray) -> np.ndarray:
        """Whether each posture of ``q`` (T, n) rad keeps the margin to everything checked, (T,) bool.

        The planners' posture filter: :meth:`distances`' pairs, a box's only where its cheap bounds
        (:meth:`~dynshape.model.obstacles.Box.segment_bounds`) leave the answer open, and then to
        about 1e-5 of the segment's length (the decision needs no more).
        """
        q = np.atleast_2d(q)
        a, b = placed_segments(robot, self.capsules, q)
        radii = np.array([c.capsule.radius for c in self.capsules])
        ok = np.ones(len(q), dtype=bool)
        for m, obstacle in enumerate(self.obstacles):
            idx = [i for i in range(len(self.capsules)) if self.checked(m, i)]
            if not idx:
                continue
            ai, bi, ri = a[:, idx], b[:, idx], radii[idx]
            if isinstance(obstacle, Box):
                lower, upper = obstacle.segment_bounds(ai, bi)
                ok &= np.all(upper - ri >= self.margin, axis=1)
                open_ = ok[:, None] & (lower - ri < self.margin)
                if open_.any():
                    d = obstacle.segment_distance(ai[open_], bi[open_], iterations=24) - ri[np.nonzero(open_)[1]]
                    bad = np.zeros(open_.shape, dtype=bool)
                    bad[open_] = d < self.margin
                    ok &= ~bad.any(axis=1)
            else:
                ok &= np.all(obstacle.segment_distance(ai, bi) - ri >= self.margin, axis=1)
        if self.self_pairs:
            i, j = np.array(self.self_pairs).T
            gap = segment_segment_distance(a[:, i], b[:, i], a[:, j], b[:, j]) - radii[i] - radii[j]
            ok &= np.all(gap >= self.margin, axis=1)
        return ok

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


_KINDS = {"box": ("center", "size"), "plane": ("point", "normal"), "sphere": ("center", "radius"),
          "capsule": ("a", "b", "radius")}
_OPTIONAL = {"box": ("rpy_deg",)}


def _vec3(where: str, key: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ProblemError(f"{where}.{key} must be a list of 3 finite numbers, got {value!r}")
    return arr


def _positive(where: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
        raise ProblemError(f"{where}.{key} must be a positive number (m), got {value!r}")
    return float(value)


def obstacle_from_dict(spec: dict, index: int) -> Obstacle:
    """One ``[[obstacle]]`` table of a problem file as an obstacle.

    Keys: ``kind`` ("box": ``center``, ``size``, optional ``rpy_deg``; "plane": ``point``,
    ``normal``; "sphere": ``center``, ``radius``; "capsule": ``a``, ``b``, ``radius``), optional
    ``name`` (default ``"<kind> <index>"``). Lengths in m.

    Raises
    ------
    ProblemError
        One line naming ``obstacle[index].key``: a missing or unknown key, a size or radius not
        positive, a zero normal, a degenerate capsule.
    """
    where = f"obstacle[{index}]"
    if not isinstance(spec, dict):
        raise ProblemError(f"{where} must be a table, got {spec!r}")
    kind = spec.get("kind")
    if kind not in _KINDS:
        raise ProblemError(f"{where}.kind must be one of {', '.join(_KINDS)}, got {kind!r}")
    allowed = {"kind", "name", *_KINDS[kind], *_OPTIONAL.get(kind, ())}
    for key in spec:
        if key not in allowed:
            raise ProblemError(f"{where}: unknown key {key!r} for a {kind} (keys: {', '.join(sorted(allowed))})")
    for key in _KINDS[kind]:
        if key not in spec:
            raise ProblemError(f"{where}.{key} is missing (a {kind} needs {', '.join(_KINDS[kind])})")
    name = spec.get("name", f"{kind} {index}")
    if not isinstance(name, str) or not name:
        raise ProblemError(f"{where}.name must be a non-empty string, got {name!r}")
    if kind == "box":
        size = _vec3(where, "size", spec["size"])
        if np.any(size <= 0):
            raise ProblemError(f"{where}.size must be positive edge lengths (m), got {spec['size']!r}")
        rpy = _vec3(where, "rpy_deg", spec.get("rpy_deg", [0.0, 0.0, 0.0]))
        return Box(name, _vec3(where, "center", spec["center"]), size,
                   Rotation.from_euler("xyz", np.deg2rad(rpy)).as_matrix())
    if kind == "plane":
        normal = _vec3(where, "normal", spec["normal"])
        norm = float(np.linalg.norm(normal))
        if norm < 1e-12:
            raise ProblemError(f"{where}.normal must not be zero")
        return Plane(name, _vec3(where, "point", spec["point"]), normal / norm)
    if kind == "sphere":
        return Sphere(name, _vec3(where, "center", spec["center"]), _positive(where, "radius", spec["radius"]))
    a, b = _vec3(where, "a", spec["a"]), _vec3(where, "b", spec["b"])
    return CapsuleObstacle(name, a, b, _positive(where, "radius", spec["radius"]))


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


#: Samples of the torch's roll about its held axis, and of the tilt's azimuth within a cone.
_ROLLS, _TILTS = 72, 12


def _frame(v: np.ndarray) -> np.ndarray:
    """A right-handed orthonormal frame (3, 3) whose first column is the unit vector ``v``."""
    helper = np.eye(3)[int(np.argmin(np.abs(v)))]
    p = helper - (helper @ v) * v
    p /= np.linalg.norm(p)
    return np.column_stack([v, p, np.cross(v, p)])


def torch_clearance(cell: Cell, robot: Robot, point: np.ndarray, direction: np.ndarray, axis: np.ndarray,
                    tolerance_deg: float, obstacle: int, contact: float) -> tuple[float, float]:
    """The most the torch's capsule can keep from obstacle ``obstacle`` with the TCP on ``point``.

    The TCP axis ``axis`` (3,) (its frame's, signed) is held along ``direction`` (3,) (within
    ``tolerance_deg``), and the roll about it is free: the largest distance over the roll (and
    the tilt within the cone), sampled every 5 deg, of the capsule stopping ``contact`` m short
    of the TCP (:func:`~dynshape.model.geometry.tool_capsule`'s geometry). Returns ``(distance m,
    angle deg)``: the angle between the torch's TCP-flange line and the reversed axis
    (0 for a straight torch).
    """
    c = next(c for c in cell.capsules if c.link == "tool")
    frame = robot.model.frames[robot.model.getFrameId(robot.frame)]
    R, tip = frame.placement.rotation, frame.placement.translation
    flange = R.T @ (c.capsule.a - tip)  # in the TCP frame
    length = float(np.linalg.norm(flange))
    r = c.capsule.radius
    end = flange * (contact + r) / length
    dirs = [direction]
    if tolerance_deg > 0:
        basis = _frame(direction)
        tol = np.deg2rad(tolerance_deg)
        for beta in np.linspace(0.0, 2 * np.pi, _TILTS, endpoint=False):
            dirs.append(np.cos(tol) * direction + np.sin(tol) * (np.cos(beta) * basis[:, 1] + np.sin(beta) * basis[:, 2]))
    psi = np.linspace(0.0, 2 * np.pi, _ROLLS, endpoint=False)
    rolls = np.zeros((_ROLLS, 3, 3))
    rolls[:, 0, 0] = 1.0
    rolls[:, 1, 1] = rolls[:, 2, 2] = np.cos(psi)
    rolls[:, 2, 1], rolls[:, 1, 2] = np.sin(psi), -np.sin(psi)
    Fe = _frame(axis / np.linalg.norm(axis))
    W = np.concatenate([_frame(d / np.linalg.norm(d)) @ rolls @ Fe.T for d in dirs])  # (S, 3, 3) TCP rotations
    a = point + W @ flange
    b = point + W @ end
    d = cell.obstacles[obstacle].segment_distance(a[None], b[None])[0] - r
    angle = float(np.degrees(np.arccos(np.clip(-flange @ axis / length / np.linalg.norm(axis), -1.0, 1.0))))
    return float(d.max()), angle


def check_torch_clear(cell: Cell, robot: Robot, points: np.ndarray, directions: np.ndarray, axis: np.ndarray,
                      tolerance_deg: float, contact: float) -> None:
    """Raise when the torch cannot keep the margin from the obstacle whose face carries the seam.

    At every path point on (or within 1 mm of) an obstacle's surface, the TCP axis ``axis`` held
    along ``directions[j]`` (P, 3): the capsule beyond ``tool.contact`` must be able to keep
    ``cell.margin`` from that obstacle for some roll (:func:`torch_clearance`). An inclined torch
    (a bent neck, a TCP off the flange axis) brings its capsule's end nearer the face than
    ``contact``: ``(contact + radius) cos(angle) - radius`` on a flat face.

    Raises
    ------
    ProblemError
        One line naming ``tool.contact``, the path point, the obstacle, and the least
        ``tool.contact`` that keeps the margin (when one does).
    """
    tool = next((i for i, c in enumerate(cell.capsules) if c.link == "tool"), None)
    if tool is None or not cell.obstacles:
        return
    c = cell.capsules[tool]
    frame = robot.model.frames[robot.model.getFrameId(robot.frame)]
    longest = float(np.linalg.norm(c.capsule.a - frame.placement.translation)) - c.capsule.radius
    slack = 1e-4  # m: the 5 deg roll samples fall short of the best roll by less than this
    for m, obstacle in enumerate(cell.obstacles):
        if not cell.checked(m, tool):
            continue
        near = np.flatnonzero(np.abs(obstacle.signed_distance(points)) <= 1e-3)
        for j in near:
            args = (cell, robot, points[j], directions[j], axis, tolerance_deg, m)
            dist, angle = torch_clearance(*args, contact)
            if dist >= cell.margin - slack:
                continue
            lo, hi = contact, longest
            if torch_clearance(*args, hi)[0] < cell.margin:
                need = "no tool.contact keeps it"
            else:
                for _ in range(30):  # the capsule's end recedes from the face as contact grows
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if torch_clearance(*args, mid)[0] < cell.margin else (lo, mid)
                need = f"set tool.contact >= {hi:.3g} m"
            raise ProblemError(
                f"tool.contact = {contact:g} m: the torch, its flange-TCP line {angle:.0f} deg off the held axis, "
                f"cannot keep cell.margin = {cell.margin:g} m from obstacle {obstacle.name!r} at path point {int(j)} "
                f"(at most {dist * 1e3:.1f} mm over its roll; {need})")
