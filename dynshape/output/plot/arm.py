"""The paper's figures of postures and the measure (Figs. 3-5): the arm, its self-motion, error clouds.

Every function takes an optional axes (``ax=``) to draw into and returns the
:class:`matplotlib.figure.Figure`. Geometry is x-y: planar arms are drawn in their plane; spatial
arms and 3-D tasks as their x-y projection (titles say so). Lines carry gids for tests and users:
``"u_max"``, ``"u_min"``, ``"arm"``, ``"desired"``, ``"predicted"`` (the linearized error
ellipse), ``"u_max_best"``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.measure.selfmotion import self_motion
from dynshape.measure.numeric import sensitivity
from dynshape.model.robot import Robot
from dynshape.output.plot.common import (U_MAX_COLOR, U_MIN_COLOR, arm_points, colormap,
                                         direction_line, draw_arm, draw_path, finish_xy, fmt_deg, new_axes,
                                         projection_note, reach, xy)

if TYPE_CHECKING:
    from dynshape.evaluate.at_rest import AtRestResult

__all__ = ["arm", "self_motion_sweep", "error_cloud"]


# --- Figs. 3a / 4a -----------------------------------------------------------------------------

def arm(robot: Robot, q: np.ndarray, ax: Axes | None = None, directions: bool = True,
        scale: float | None = None, path=None) -> Figure:
    """The arm at posture ``q`` with its singular directions at the tool (paper Figs. 3a, 4a).

    Parameters
    ----------
    robot : Robot
    q : ndarray (n,)
        Posture, rad.
    ax : Axes, optional
    directions : bool
        Draw the ``u_max`` (red, solid) and ``u_min`` (blue, dashed) lines through the tool.
    scale : float, optional
        Half-length of the ``u_max`` line, m; ``u_min``'s is the same (the paper draws
        directions, not magnitudes). Default: 30 % of the arm's reach.
    path : dynshape.Path, optional
        Desired path, drawn dashed.
    """
    fig, ax = new_axes(ax)
    q = np.asarray(q, float)
    sens = sensitivity(robot, q)
    draw_arm(ax, robot, q, label="arm")
    tool = arm_points(robot, q)[-1]
    if path is not None:
        draw_path(ax, path)
    if directions:
        h = 0.3 * reach(robot) if scale is None else float(scale)
        s = sens.singular_values
        direction_line(ax, tool, sens.u_max, h, "u_max", color=U_MAX_COLOR, lw=2,
                        label=rf"$u_{{\max}}$ ($\sigma$ = {s[0]:.3g})")
        if robot.m > 1:
            direction_line(ax, tool, sens.u_min, h, "u_min", color=U_MIN_COLOR, lw=2, ls="--",
                            label=rf"$u_{{\min}}$ ($\sigma$ = {s[-1]:.3g})")
    finish_xy(ax)
    ax.legend(loc="best", fontsize="small", title=f"c = {sens.condition_number:.2f}",
              title_fontsize="small")
    sep = "\n" if robot.n > 4 else ""
    ax.set_title(f"posture {sep}{fmt_deg(q)}{projection_note(robot)}", fontsize="medium")
    return fig


# --- Fig. 5 ------------------------------------------------------------------------------------

def self_motion_sweep(robot: Robot, point, ax: Axes | None = None, n: int = 16,
                      direction=None, scale: float | None = None, samples: int = 360) -> Figure:
    """``u_max`` along the self-motion at a fixed tool point (paper Fig. 5).

    Draws ``n`` postures evenly spaced along the self-motion (both elbow branches, inside the
    joint limits; :func:`dynshape.selfmotion.self_motion`), faintly, each colored by its
    condition number, with its ``u_max`` line through the tool in the same color. With
    ``direction`` (the path tangent) the best aligned posture is drawn bold.

    Parameters
    ----------
    robot : Robot
        Planar 3R arm.
    point : array (2,)
        Tool point, m.
    n : int
        Number of postures drawn.
    direction : array (2,), optional
    scale : float, optional
        Half-length of the ``u_max`` lines, m (default 25 % of the reach).
    samples : int
        Tool-link angles sampled per branch before picking ``n`` postures.
    """
    own = ax is None
    fig, ax = new_axes(ax, figsize=(5.6, 5.4))
    sm = self_motion(robot, point, samples=samples, direction=direction)
    pick = np.unique(np.linspace(0, len(sm) - 1, min(n, len(sm))).round().astype(int))
    h = 0.25 * reach(robot) if scale is None else float(scale)
    cond = sm.condition_number[pick]
    norm = Normalize(float(cond.min()), float(cond.max()) if cond.max() > cond.min() else float(cond.min()) + 1)
    cmap = colormap("viridis")
    for i in pick:
        color = cmap(norm(sm.condition_number[i]))
        draw_arm(ax, robot, sm.q[i], color=color, alpha=0.45, lw=1.4, joints=False, zorder=1)
        direction_line(ax, sm.point, sm.u_max[i], h, "u_max", color=color, lw=1.4, zorder=2)
    title = (f"self-motion at p = ({sm.point[0]:.3g}, {sm.point[1]:.3g}) m:\n"
             f"$u_{{\\max}}$ of {len(pick)} postures reaching p{projection_note(robot)}")
    if direction is not None:
        best = self_motion(robot, point, samples=samples, direction=direction, refine=True)
        draw_arm(ax, robot, best.q[0], color="black", lw=2.5, label=(
            f"best aligned posture {fmt_deg(best.q[0])}: deviation "
            f"{best.deviation_deg[0]:.2g} deg, c = {best.condition_number[0]:.2f}"))
        direction_line(ax, best.point, best.u_max[0], h, "u_max_best", color=U_MAX_COLOR, lw=2.5,
                        label=r"$u_{\max}$ of the best aligned posture", zorder=4)
        if own:
            fig.legend(loc="outside lower center", fontsize="small")
        else:
            ax.legend(loc="best", fontsize="small")
    ax.plot(*sm.point, "k+", ms=10, mew=2, zorder=5)
    finish_xy(ax)
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="condition number c (color)",
                 shrink=0.8)
    ax.set_title(title, fontsize="medium")
    return fig


# --- Figs. 3b / 4b -----------------------------------------------------------------------------

def error_cloud(robot: Robot, q: np.ndarray, errors: np.ndarray | AtRestResult, ax: Axes | None = None,
                unit: str = "mm") -> Figure:
    """At-rest tool error distribution with the singular directions (paper Figs. 3b, 4b).

    Parameters
    ----------
    robot : Robot
    q : ndarray (n,)
        Posture at rest, rad.
    errors : ndarray (trials, m) or AtRestResult
        Tool position errors (disturbed minus rest position), m, or the result of
        :func:`dynshape.simulation.simulate_at_rest` (then its linearized prediction is drawn too,
        as the 2-sigma ellipse of ``predicted``).
    unit : {"mm", "m"}
        Display unit.

    The ``u_max`` and ``u_min`` lines are scaled by the singular values: ``u_max``'s half-length
    is the largest error component along ``u_max``, ``u_min``'s that times ``sigma_min /
    sigma_max`` (so their length ratio is the condition number).
    """
    fig, ax = new_axes(ax)
    predicted = getattr(errors, "predicted", None)
    errors = np.atleast_2d(np.asarray(getattr(errors, "errors", errors), float))
    if errors.shape[1] != robot.m:
        raise DynshapeError(f"errors must have {robot.m} columns (task dimension), got {errors.shape[1]}")
    if unit not in ("mm", "m"):
        raise DynshapeError(f"unit must be 'mm' or 'm', got {unit!r}")
    factor = {"mm": 1e3, "m": 1.0}[unit]
    sens = sensitivity(robot, q)
    e = xy(errors) * factor
    ax.plot(e[:, 0], e[:, 1], "x", color="0.2", ms=6, label=f"{errors.shape[0]} trials")
    ax.plot(0, 0, "k+", ms=12, mew=1.5)
    s = sens.singular_values
    h_max = float(np.max(np.abs(errors @ sens.u_max))) * factor if errors.size else 1.0
    h_max = h_max if h_max > 0 else 1.0
    direction_line(ax, np.zeros(2), sens.u_max, h_max, "u_max", color=U_MAX_COLOR, lw=2,
                    label=r"$u_{\max}$")
    if robot.m > 1:
        direction_line(ax, np.zeros(2), sens.u_min, h_max * s[-1] / s[0], "u_min",
                        color=U_MIN_COLOR, lw=2, ls="--", label=r"$u_{\min}$ (length $\times\,1/c$)")
    if predicted is not None:
        cov = np.asarray(predicted, float)[:2, :2] * factor ** 2
        w, V = np.linalg.eigh(0.5 * (cov + cov.T))
        a = np.linspace(0, 2 * np.pi, 200)
        ell = (V * (2.0 * np.sqrt(np.clip(w, 0, None)))) @ np.vstack([np.cos(a), np.sin(a)])
        (line,) = ax.plot(ell[0], ell[1], ":", color="tab:orange", lw=1.5,
                          label=r"linearized 2$\sigma$ ellipse")
        line.set_gid("predicted")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel(f"x error [{unit}]")
    ax.set_ylabel(f"y error [{unit}]")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small", title=f"c = {sens.condition_number:.2f}",
              title_fontsize="small")
    ax.set_title(f"error distribution at rest\n{fmt_deg(q)}{projection_note(robot)}",
                 fontsize="medium")
    return fig


