"""The cell's obstacles (and the robot's capsules) drawn into 3-D and x-y figures.

Every artist carries the gid ``obstacle:<name>`` (or ``capsule:<link>``) so tests and users can
find it. Obstacles are drawn as wireframes in a light colour, so the loci stay readable.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon
from scipy.spatial import ConvexHull

from dynshape.model.geometry import Box, Capsule, CapsuleObstacle, Obstacle, Plane, Sphere

__all__ = ["draw_obstacles", "draw_capsules", "OBSTACLE_COLOR"]

OBSTACLE_COLOR = "0.55"
_BOX_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]


def _box_corners(box: Box) -> np.ndarray:
    half = box.size / 2
    local = half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return local @ box.rotation.T + box.center


def _ring(center: np.ndarray, u: np.ndarray, v: np.ndarray, r: float, k: int = 40) -> np.ndarray:
    s = np.linspace(0, 2 * np.pi, k)
    return center + r * (np.cos(s)[:, None] * u + np.sin(s)[:, None] * v)


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _capsule_lines(a: np.ndarray, b: np.ndarray, r: float) -> list[np.ndarray]:
    d = b - a
    length = float(np.linalg.norm(d))
    axis = d / length if length > 0 else np.array([0, 0, 1.0])
    u, v = _basis(axis)
    lines = [_ring(a, u, v, r), _ring(b, u, v, r)]
    for e in (u, v, -u, -v):
        lines.append(np.array([a + r * e, b + r * e]))
    return lines


def _lines_3d(obstacle: Obstacle, extent: float) -> list[np.ndarray]:
    if isinstance(obstacle, Box):
        c = _box_corners(obstacle)
        return [c[[i, j]] for i, j in _BOX_EDGES]
    if isinstance(obstacle, Sphere):
        e = np.eye(3)
        return [_ring(obstacle.center, e[i], e[(i + 1) % 3], obstacle.radius) for i in range(3)]
    if isinstance(obstacle, CapsuleObstacle):
        return _capsule_lines(obstacle.a, obstacle.b, obstacle.radius)
    u, v = _basis(obstacle.normal)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * extent
    return [obstacle.point + square[:, :1] * u + square[:, 1:] * v]


def _outline_xy(obstacle: Obstacle):
    if isinstance(obstacle, Box):
        pts = _box_corners(obstacle)[:, :2]
        hull = ConvexHull(pts)
        return Polygon(pts[hull.vertices], closed=True)
    if isinstance(obstacle, Sphere):
        return Circle(obstacle.center[:2], obstacle.radius)
    if isinstance(obstacle, CapsuleObstacle):
        ring = np.vstack([_ring(obstacle.a, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), obstacle.radius),
                          _ring(obstacle.b, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), obstacle.radius)])[:, :2]
        hull = ConvexHull(ring)
        return Polygon(ring[hull.vertices], closed=True)
    return None  # a plane has no footprint in an x-y view unless it is vertical; its line is drawn


def draw_obstacles(ax: Axes, obstacles: Sequence[Obstacle], extent: float = 0.3) -> None:
    """Draw ``obstacles`` into ``ax``: wireframes on a 3-D axes, footprints on a 2-D (x-y) one.

    Parameters
    ----------
    extent : float
        Half-width of the square drawn for a plane, m.
    """
    three_d = getattr(ax, "name", "") == "3d"
    for o in obstacles:
        gid = f"obstacle:{o.name}"
        if three_d:
            for k, line in enumerate(_lines_3d(o, extent)):
                ax.plot(*line.T, color=OBSTACLE_COLOR, lw=0.8, gid=gid, label=o.name if k == 0 else None)
            continue
        patch = _outline_xy(o)
        if patch is not None:
            patch.set(facecolor=OBSTACLE_COLOR, alpha=0.25, edgecolor=OBSTACLE_COLOR, gid=gid, label=o.name)
            ax.add_patch(patch)
        elif isinstance(o, Plane) and abs(o.normal[2]) < 1 - 1e-9:
            u = np.array([-o.normal[1], o.normal[0]])
            u /= np.linalg.norm(u)
            ends = np.array([o.point[:2] - extent * u, o.point[:2] + extent * u])
            ax.plot(*ends.T, color=OBSTACLE_COLOR, lw=2.0, gid=gid, label=o.name)


def draw_capsules(ax: Axes, capsules: Sequence[tuple[str, Capsule]], color: str = "tab:blue") -> None:
    """Draw world-frame capsules ``(link, capsule)`` as wireframes into a 3-D axes."""
    for link, cap in capsules:
        for line in _capsule_lines(cap.a, cap.b, cap.radius):
            ax.plot(*line.T, color=color, lw=0.5, alpha=0.6, gid=f"capsule:{link}")
