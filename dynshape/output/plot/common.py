"""Shared drawing helpers of the figure modules: axes, the arm, direction lines, colors.

Figures are drawn with :class:`matplotlib.figure.Figure` directly: no pyplot state, no backend
selection, nothing shown, so the functions are safe in scripts, tests, servers and notebooks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot

__all__ = ["U_MAX_COLOR", "U_MIN_COLOR", "ARM_COLOR", "DESIRED_COLOR", "new_axes", "new_axes_grid", "new_axes_row", "root",
           "arm_points", "xy", "projection_note", "draw_arm", "direction_line", "reach", "finish_xy",
           "fmt_deg", "draw_path", "colormap"]

U_MAX_COLOR = "tab:red"
U_MIN_COLOR = "tab:blue"
ARM_COLOR = "0.25"
DESIRED_COLOR = "black"


# --- helpers ------------------------------------------------------------------------------------

def new_axes(ax: Axes | None, figsize=(5.0, 4.5)) -> tuple[Figure, Axes]:
    if ax is not None:
        return root(ax), ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def new_axes_grid(axes: Axes | Sequence[Axes] | None, count: int, figsize, nrows: int = 1,
                  sharex: bool = False) -> tuple[Figure, list[Axes]]:
    """``count`` axes: the caller's (checked), or a new figure's on ``nrows`` rows (extras removed)."""
    if axes is not None:
        axes = [axes] if isinstance(axes, Axes) else list(np.ravel(axes))
        if len(axes) != count:
            raise DynshapeError(f"expected {count} axes, got {len(axes)}")
        return root(axes[0]), axes
    fig = Figure(figsize=figsize, layout="constrained")
    ncols = math.ceil(count / nrows)
    grid = np.ravel(fig.subplots(nrows, ncols, sharex=sharex, squeeze=False))
    for extra in grid[count:]:
        extra.remove()
    return fig, list(grid[:count])


def new_axes_row(axes: Sequence[Axes] | None, count: int, figsize, sharex: bool = False,
                 vertical: bool = False) -> tuple[Figure, list[Axes]]:
    """``count`` axes in one row (or one column with ``vertical``)."""
    return new_axes_grid(axes, count, figsize, nrows=count if vertical else 1, sharex=sharex)


def root(ax: Axes) -> Figure:
    fig = ax.figure
    while not isinstance(fig, Figure):  # a SubFigure: climb to the figure that owns the canvas
        fig = fig.figure
    return fig


def arm_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """World positions of the joints (Pinocchio ``data.oMi``) and of the tool frame, m (n + 1, 3)."""
    q = np.asarray(q, float)
    model, data = robot.model, robot.model.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacement(model, data, robot.frame_id)
    pts = [np.array(data.oMi[j].translation) for j in range(1, model.njoints)]
    pts.append(np.array(data.oMf[robot.frame_id].translation))
    return np.array(pts)


def xy(v: np.ndarray) -> np.ndarray:
    return np.asarray(v)[..., :2]


def projection_note(robot: Robot) -> str:
    planar = robot.task == "xy"
    return "" if planar else " (x-y projection)"


def draw_arm(ax: Axes, robot: Robot, q: np.ndarray, color=ARM_COLOR, alpha: float = 1.0,
              lw: float = 2.5, label: str | None = None, joints: bool = True, zorder: float = 2) -> None:
    pts = xy(arm_points(robot, q))
    (line,) = ax.plot(pts[:, 0], pts[:, 1], "-", color=color, alpha=alpha, lw=lw, label=label,
                      solid_capstyle="round", zorder=zorder)
    line.set_gid("arm")
    if joints:
        ax.plot(pts[:-1, 0], pts[:-1, 1], "o", ms=4.5, mfc="white", mec=color, alpha=alpha,
                zorder=zorder + 0.1)
        ax.plot(pts[0, 0], pts[0, 1], "s", ms=7, color=color, alpha=alpha, zorder=zorder + 0.1)
        ax.plot(pts[-1, 0], pts[-1, 1], ".", ms=5, color=color, alpha=alpha, zorder=zorder + 0.1)


def direction_line(ax: Axes, center: np.ndarray, u: np.ndarray, half_length: float, gid: str,
                    **kw):
    u = xy(np.asarray(u, float))
    norm = np.linalg.norm(u)
    u = u / norm if norm > 0 else u
    c = xy(np.asarray(center, float))
    ends = np.array([c - half_length * u, c + half_length * u])
    (line,) = ax.plot(ends[:, 0], ends[:, 1], **kw)
    line.set_gid(gid)
    return line


def reach(robot: Robot) -> float:
    """Sum of the joint-to-joint distances (3-D, posture independent), m: the scale of lines."""
    pts = arm_points(robot, np.zeros(robot.n))
    reach = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    return reach if reach > 1e-9 else 1.0


def finish_xy(ax: Axes) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.4, alpha=0.5)


def fmt_deg(q: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in np.rad2deg(q)) + ") deg"


def draw_path(ax: Axes, path, label: str = "desired path", lw: float = 1.5) -> None:
    s = np.linspace(0.0, path.length, 200)
    pts = xy(path.point(s))
    (line,) = ax.plot(pts[:, 0], pts[:, 1], "--", color=DESIRED_COLOR, lw=lw, label=label, zorder=3)
    line.set_gid("desired")


def colormap(name: str):
    from matplotlib import colormaps

    return colormaps[name]


