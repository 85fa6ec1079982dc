"""The paper's figures of plans and simulations (Figs. 6-10) and planner comparisons.

Every function takes an optional axes (``ax=`` or ``axes=``) to draw into and returns the
:class:`matplotlib.figure.Figure`; nothing is shown (display a returned figure in a notebook by
making it the cell's value, save it with :func:`dynshape.output.files.save_figure`). Lines carry
gids: ``"u_max"``, ``"u_min"``, ``"arm"``, ``"desired"``, ``"locus"``, ``"nominal"``,
``"disturbed"``, ``"u_max_history"``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.measure.numeric import sensitivity
from dynshape.output.plot.cell import draw_obstacles
from dynshape.output.plot.common import (DESIRED_COLOR, U_MAX_COLOR, U_MIN_COLOR, arm_points, colormap,
                                         direction_line, draw_arm, draw_path, finish_xy, new_axes,
                                         new_axes_row, projection_note, reach, root, xy)

if TYPE_CHECKING:  # annotations only: plotting a robot must not import the planners
    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.planners.result import PlanResult
    from dynshape.task.problem import Problem

__all__ = ["phase_postures", "joint_trajectory", "tool_x", "joint_torque", "loci", "knot_measures"]


# --- Fig. 6 ------------------------------------------------------------------------------------

def _phase1_postures(result: PlanResult) -> np.ndarray | None:
    """The plan's search history ``result.search_history`` (S, n), rad (phase 1), if recorded."""
    hist = result.search_history
    if hist is None or not len(hist):
        return None
    return np.atleast_2d(np.asarray(hist, float))


def phase_postures(result: PlanResult, problem: Problem, ax: Axes | Sequence[Axes] | None = None,
                   scale: float | None = None) -> Figure:
    """Postures at the plan's knots with their ``u_max`` and the desired path (paper Fig. 6a/b).

    For the randomized planner (or any plan that recorded a phase-1 history in
    ``result.search_history``, postures (S, n) in rad) two panels are drawn: (a) phase 1,
    the start posture with ``u_max`` / ``u_min`` (and the history's candidates, faint, when
    recorded); (b) phase 2, the postures at all path points. Other planners get panel (b) only.
    Pass one axes for the knots panel only, two for both panels in your own layout.
    """
    history = _phase1_postures(result)
    two = result.planner == "randomized" or history is not None
    robot = problem.robot
    if ax is None:
        count = 2 if two and result.knots else 1
        fig, axes = new_axes_row(None, count, figsize=(5.2 * count, 4.8))
    elif isinstance(ax, Axes):
        fig, axes = root(ax), [ax]
    else:
        fig, axes = new_axes_row(ax, len(list(np.ravel(ax))), None)
    h = 0.2 * reach(robot) if scale is None else float(scale)
    if len(axes) == 2 and result.knots:
        a = axes[0]
        if history is not None:
            cmap = colormap("viridis")
            for i, q in enumerate(history):
                color = cmap(i / max(1, len(history) - 1))
                draw_arm(a, robot, q, color=color, alpha=0.3, lw=1.2, joints=False, zorder=1)
                direction_line(a, arm_points(robot, q)[-1], sensitivity(robot, q).u_max, h, "u_max_history",
                                color=color, lw=1, alpha=0.5, zorder=1)
        q0 = result.knots[0].q
        sens = sensitivity(robot, q0)
        tool = arm_points(robot, q0)[-1]
        draw_arm(a, robot, q0, label="start posture")
        direction_line(a, tool, sens.u_max, h, "u_max", color=U_MAX_COLOR, lw=2, label=r"$u_{\max}$")
        direction_line(a, tool, sens.u_min, h, "u_min", color=U_MIN_COLOR, lw=2, ls="--",
                        label=r"$u_{\min}$")
        draw_path(a, problem.path)
        finish_xy(a)
        a.legend(loc="best", fontsize="small", title=f"c = {sens.condition_number:.2f}",
                 title_fontsize="small")
        k0 = result.knots[0]
        trials = result.iterations.get("phase1_trials") if isinstance(result.iterations, Mapping) else None
        found = f", found at trial {trials}" if trials else ""
        a.set_title(f"(a) phase 1: start posture{found}\ndeviation {k0.deviation_deg:.2g} deg",
                    fontsize="medium")
    a = axes[-1]
    draw_path(a, problem.path, lw=1.0)
    K = len(result.knots)
    # Short u_max segments (under half the point spacing) so each point's direction stays visible.
    h_k = h if scale is not None else min(h, 0.4 * problem.path.length / max(1, K - 1))
    cmap = colormap("viridis")
    for i, knot in enumerate(result.knots):
        color = cmap(i / max(1, K - 1))
        draw_arm(a, robot, knot.q, color=color, alpha=0.8, lw=1.6, joints=False)
        sens = sensitivity(robot, knot.q)
        direction_line(a, arm_points(robot, knot.q)[-1], sens.u_max, h_k, "u_max", color=U_MAX_COLOR,
                        lw=2.2, label=r"$u_{\max}$" if i == 0 else None, zorder=4)
    pts = xy(problem.path.points)
    a.plot(pts[:, 0], pts[:, 1], "o", color=DESIRED_COLOR, ms=3.5, label="path points")
    finish_xy(a)
    a.legend(loc="best", fontsize="small")
    tag = "(b) phase 2: " if len(axes) == 2 else ""
    a.set_title(f"{tag}{result.planner}, postures at {K} path points\nmax deviation "
                f"{result.max_deviation_deg:.2g} deg, min c = {result.min_condition_number:.3g}"
                f"{projection_note(robot)}", fontsize="medium")
    return fig


def joint_trajectory(result: PlanResult, ax: Axes | None = None) -> Figure:
    """Joint angles vs time with the knots marked (paper Fig. 6c)."""
    fig, ax = new_axes(ax, figsize=(6.0, 4.0))
    traj = _trajectory(result)
    q = np.rad2deg(traj.q)
    names = traj.robot.joint_names
    for j in range(q.shape[1]):
        (line,) = ax.plot(traj.t, q[:, j], lw=1.8, label=rf"$\theta_{{{j + 1}}}$ ({names[j]})")
        if result.knots:
            ax.plot([k.t for k in result.knots], [np.rad2deg(k.q[j]) for k in result.knots], "o",
                    color=line.get_color(), mfc="white", ms=5)
    if result.knots:
        ax.plot([], [], "o", color="0.3", mfc="white", label="planned postures (knots)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint angle [deg]")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"{result.planner}: joint trajectory ({traj.kind or 'trajectory'})", fontsize="medium")
    return fig


def _trajectory(result: PlanResult):
    if result.trajectory is None:
        raise DynshapeError(f"plan '{result.planner}' has no trajectory to plot ({result.message})")
    return result.trajectory


# --- Fig. 7 ------------------------------------------------------------------------------------

def tool_x(result: PlanResult, problem: Problem, axes: Sequence[Axes] | None = None,
           coordinate: int = 0) -> Figure:
    """Tool position and velocity along x vs time, planned and prescribed (paper Fig. 7).

    Parameters
    ----------
    axes : two Axes, optional
        Position and velocity panels.
    coordinate : int
        Task coordinate to show (0 = x).
    """
    fig, (ax_p, ax_v) = new_axes_row(axes, 2, figsize=(6.0, 5.0), sharex=True, vertical=True)
    traj = _trajectory(result)
    robot = traj.robot
    t = traj.t
    p = np.array([robot.position(q) for q in traj.q])
    v = np.array([robot.jacobian(q) @ qd for q, qd in zip(traj.q, traj.qd)])
    law = problem.time_law
    name = "xyz"[coordinate]
    ax_p.plot(t, p[:, coordinate], lw=2, color="tab:green", label="planned")
    ax_p.plot(t, law.position(t)[:, coordinate], "--", color=DESIRED_COLOR, lw=1.2, label="prescribed")
    ax_v.plot(t, v[:, coordinate], lw=2, color="tab:green", label="planned")
    ax_v.plot(t, law.velocity(t)[:, coordinate], "--", color=DESIRED_COLOR, lw=1.2, label="prescribed")
    if result.knots:
        tk = np.array([k.t for k in result.knots])
        ax_p.plot(tk, [k.point[coordinate] for k in result.knots], "o", color="0.3", mfc="white", ms=5,
                  label="path points")
    ax_p.set_ylabel(f"{name} position [m]")
    ax_v.set_ylabel(f"{name} velocity [m/s]")
    ax_v.set_xlabel("time [s]")
    for a in (ax_p, ax_v):
        a.grid(True, lw=0.4, alpha=0.5)
        a.legend(loc="best", fontsize="small")
    ax_p.set_title(f"{result.planner}: tool {name} position and velocity", fontsize="medium")
    return fig


# --- Fig. 8 ------------------------------------------------------------------------------------

def joint_torque(result: PlanResult, simulation: SimulationResult | None = None, joint: int = 0, ax: Axes | None = None,
                 trial: int = 0) -> Figure:
    """Nominal torque of one joint and, with a simulation, one disturbed input (paper Fig. 8).

    Parameters
    ----------
    result : PlanResult
    simulation : dynshape.simulation.SimulationResult, optional
        When given, the input torque of trial ``trial`` is drawn: the nominal torque at the
        noise-period starts plus that trial's held disturbance samples (exactly what the
        simulation applied, as a step curve).
    joint : int
        Joint index (0 = joint 1).
    """
    fig, ax = new_axes(ax, figsize=(6.0, 3.8))
    traj = _trajectory(result)
    robot = traj.robot
    if not 0 <= joint < robot.n:
        raise DynshapeError(f"joint {joint} is not a joint of robot '{robot.name}' (0..{robot.n - 1})")
    if simulation is not None:
        if not 0 <= trial < simulation.trials:
            raise DynshapeError(f"trial {trial} is not in the simulation (0..{simulation.trials - 1})")
        t = simulation.t
        applied = simulation.torque[:-1, joint] + simulation.noise[trial, :, joint]
        (line,) = ax.step(t[:-1], applied, where="post", color="0.55", lw=0.6,
                          label=f"with disturbance (trial {trial})")
        line.set_gid("disturbed")
    (line,) = ax.plot(traj.t, traj.tau[:, joint], color="tab:purple", lw=2, label="nominal")
    line.set_gid("nominal")
    limit = robot.torque_limits[joint]
    if np.isfinite(limit):
        lo, hi = ax.get_ylim()
        if hi > 0.5 * limit or lo < -0.5 * limit:
            for sgn in (1, -1):
                ax.axhline(sgn * limit, color="tab:red", ls=":", lw=1)
            ax.plot([], [], color="tab:red", ls=":", lw=1, label=f"limit {limit:g} N m")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"joint {joint + 1} torque [N m]")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(f"{result.planner}: torque of joint {joint + 1} ({robot.joint_names[joint]})",
                 fontsize="medium")
    return fig


# --- Figs. 9 / 10 ------------------------------------------------------------------------------

def loci(problem: Problem, simulation: SimulationResult, ax: Axes | None = None, title: str | None = None,
         max_trials: int | None = None) -> Figure:
    """Tool loci of all disturbed trials with the desired path (paper Figs. 9, 10).

    Parameters
    ----------
    problem : Problem
    simulation : dynshape.simulation.SimulationResult
    title : str, optional
        Defaults to the across-path error statistics.
    max_trials : int, optional
        Draw only the first trials (all by default).

    The axes are not equal: the across-path spread is small next to the path length, and the
    y axis is scaled to show it (as in the paper's figures).
    """
    fig, ax = new_axes(ax, figsize=(6.4, 4.2))
    P = np.asarray(simulation.positions)
    if max_trials is not None:
        P = P[:max_trials]
    for i, p in enumerate(P):
        (line,) = ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=0.6, alpha=0.45,
                          label=f"{P.shape[0]} disturbed trials" if i == 0 else None)
        line.set_gid("locus")
    nominal = np.asarray(simulation.nominal)
    ax.plot(nominal[:, 0], nominal[:, 1], "-", color="tab:green", lw=1.2, label="no disturbance")
    if problem.cell is not None:
        draw_obstacles(ax, problem.cell.obstacles)
    draw_path(ax, problem.path, lw=2)
    pts = xy(problem.path.points)
    ax.plot(pts[:, 0], pts[:, 1], "o", color=DESIRED_COLOR, ms=3.5, label="path points")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    if title is None:
        title = (f"tool loci{' (x-y projection)' if problem.robot.task != 'xy' else ''}: across-path "
                 f"RMS {simulation.across_rms_m * 1e3:.2f} mm, max {simulation.across_max_m * 1e3:.2f} mm")
    ax.set_title(title, fontsize="medium")
    return fig


# --- planner comparison ------------------------------------------------------------------------

def knot_measures(results: Mapping[str, PlanResult], axes: Sequence[Axes] | None = None) -> Figure:
    """Deviation angle and condition number at the path points for several plans, side by side.

    Parameters
    ----------
    results : mapping label -> PlanResult
    axes : two Axes, optional
    """
    if not results:
        raise DynshapeError("knot_measures needs at least one plan")
    fig, (ax_d, ax_c) = new_axes_row(axes, 2, figsize=(10.0, 3.8))
    floor = 1e-4
    all_dev, all_cond = [], []
    markers = "osD^v<>p*h"
    for i, (label, res) in enumerate(results.items()):
        idx = [k.index for k in res.knots]
        dev = np.array([k.deviation_deg for k in res.knots], float)
        all_dev.append(dev)
        cond = [k.condition_number for k in res.knots]
        all_cond.extend(cond)
        mk = markers[i % len(markers)]
        ax_d.plot(idx, np.maximum(dev, floor), "-" + mk, ms=5, label=label)
        ax_c.plot(idx, cond, "-" + mk, ms=5, label=label)
    dev = np.concatenate(all_dev) if all_dev else np.array([])
    if dev.size and np.nanmax(dev) / max(np.nanmin(np.maximum(dev, floor)), floor) > 100:
        ax_d.set_yscale("log")
        ax_d.set_ylabel(f"deviation of $u_{{\\max}}$ from path [deg] (log, floor {floor:g})")
    else:
        ax_d.set_ylabel(r"deviation of $u_{\max}$ from path [deg]")
    cond = np.array(all_cond, float)
    cond = cond[np.isfinite(cond) & (cond > 0)]
    # Plans whose condition numbers differ by decades (Panda seam: 1e2 against 7e6) on a linear
    # axis would show all but the largest as zero.
    log_c = cond.size > 0 and cond.max() / cond.min() > 100
    if log_c:
        ax_c.set_yscale("log")
    ax_c.set_ylabel("condition number c" + (" (log)" if log_c else ""))
    for a in (ax_d, ax_c):
        a.set_xlabel("path point")
        a.grid(True, lw=0.4, alpha=0.5)
        a.legend(loc="best", fontsize="small")
    ax_d.set_title("alignment at the path points", fontsize="medium")
    ax_c.set_title("condition number at the path points", fontsize="medium")
    return fig
