"""Figures of the paper (Figs. 3-10) and planner comparisons, drawn with matplotlib.

Every function takes an optional axes (``ax=`` or ``axes=``) to draw into and returns the
:class:`matplotlib.figure.Figure`. Without axes a new figure is created with
``matplotlib.figure.Figure`` directly: no pyplot state, no backend selection, nothing shown, so the
functions are safe in scripts, tests, servers and notebooks alike (display a returned figure in a
notebook by making it the cell's value, save it with :func:`dynshape.io.save_figure`).

Geometry is x-y: planar arms are drawn in their plane; spatial arms and 3-D tasks are drawn as
their x-y projection (titles say so).

Lines that tests and users may want to find carry a gid: ``"u_max"``, ``"u_min"``, ``"arm"``,
``"desired"``, ``"locus"``, ``"nominal"``, ``"disturbed"``, ``"predicted"`` (the linearized
error ellipse), ``"u_max_best"`` and ``"u_max_history"``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot
from dynshape.measure.selfmotion import self_motion
from dynshape.measure.sensitivity import sensitivity

if TYPE_CHECKING:  # annotations only: plotting a robot must not import the planners
    from dynshape.planners.result import PlanResult
    from dynshape.task.problem import Problem
    from dynshape.evaluate.simulate import AtRestResult, SimulationResult

__all__ = [
    "arm", "arm_points", "self_motion_sweep", "error_cloud", "phase_postures", "joint_trajectory",
    "tool_x", "joint_torque", "loci", "knot_measures",
]

U_MAX_COLOR = "tab:red"
U_MIN_COLOR = "tab:blue"
ARM_COLOR = "0.25"
DESIRED_COLOR = "black"


# --- helpers ------------------------------------------------------------------------------------

def _new_axes(ax: Axes | None, figsize=(5.0, 4.5)) -> tuple[Figure, Axes]:
    if ax is not None:
        return _root(ax), ax
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def _new_axes_row(axes: Sequence[Axes] | None, count: int, figsize, sharex: bool = False,
                  vertical: bool = False) -> tuple[Figure, list[Axes]]:
    if axes is not None:
        axes = list(np.ravel(axes))
        if len(axes) != count:
            raise DynshapeError(f"expected {count} axes, got {len(axes)}")
        return _root(axes[0]), axes
    fig = Figure(figsize=figsize, layout="constrained")
    shape = (count, 1) if vertical else (1, count)
    return fig, list(np.ravel(fig.subplots(*shape, sharex=sharex, squeeze=False)))


def _root(ax: Axes) -> Figure:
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


def _xy(v: np.ndarray) -> np.ndarray:
    return np.asarray(v)[..., :2]


def _projection_note(robot: Robot) -> str:
    planar = robot.task == "xy"
    return "" if planar else " (x-y projection)"


def _draw_arm(ax: Axes, robot: Robot, q: np.ndarray, color=ARM_COLOR, alpha: float = 1.0,
              lw: float = 2.5, label: str | None = None, joints: bool = True, zorder: float = 2) -> None:
    pts = _xy(arm_points(robot, q))
    (line,) = ax.plot(pts[:, 0], pts[:, 1], "-", color=color, alpha=alpha, lw=lw, label=label,
                      solid_capstyle="round", zorder=zorder)
    line.set_gid("arm")
    if joints:
        ax.plot(pts[:-1, 0], pts[:-1, 1], "o", ms=4.5, mfc="white", mec=color, alpha=alpha,
                zorder=zorder + 0.1)
        ax.plot(pts[0, 0], pts[0, 1], "s", ms=7, color=color, alpha=alpha, zorder=zorder + 0.1)
        ax.plot(pts[-1, 0], pts[-1, 1], ".", ms=5, color=color, alpha=alpha, zorder=zorder + 0.1)


def _direction_line(ax: Axes, center: np.ndarray, u: np.ndarray, half_length: float, gid: str,
                    **kw):
    u = _xy(np.asarray(u, float))
    norm = np.linalg.norm(u)
    u = u / norm if norm > 0 else u
    c = _xy(np.asarray(center, float))
    ends = np.array([c - half_length * u, c + half_length * u])
    (line,) = ax.plot(ends[:, 0], ends[:, 1], **kw)
    line.set_gid(gid)
    return line


def _reach(robot: Robot) -> float:
    """Sum of the joint-to-joint distances (3-D, posture independent), m: the scale of lines."""
    pts = arm_points(robot, np.zeros(robot.n))
    reach = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    return reach if reach > 1e-9 else 1.0


def _finish_xy(ax: Axes) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, lw=0.4, alpha=0.5)


def _fmt_deg(q: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in np.rad2deg(q)) + ") deg"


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
    fig, ax = _new_axes(ax)
    q = np.asarray(q, float)
    sens = sensitivity(robot, q)
    _draw_arm(ax, robot, q, label="arm")
    tool = arm_points(robot, q)[-1]
    if path is not None:
        _draw_path(ax, path)
    if directions:
        h = 0.3 * _reach(robot) if scale is None else float(scale)
        s = sens.singular_values
        _direction_line(ax, tool, sens.u_max, h, "u_max", color=U_MAX_COLOR, lw=2,
                        label=rf"$u_{{\max}}$ ($\sigma$ = {s[0]:.3g})")
        if robot.m > 1:
            _direction_line(ax, tool, sens.u_min, h, "u_min", color=U_MIN_COLOR, lw=2, ls="--",
                            label=rf"$u_{{\min}}$ ($\sigma$ = {s[-1]:.3g})")
    _finish_xy(ax)
    ax.legend(loc="best", fontsize="small", title=f"c = {sens.condition_number:.2f}",
              title_fontsize="small")
    sep = "\n" if robot.n > 4 else ""
    ax.set_title(f"posture {sep}{_fmt_deg(q)}{_projection_note(robot)}", fontsize="medium")
    return fig


def _draw_path(ax: Axes, path, label: str = "desired path", lw: float = 1.5) -> None:
    s = np.linspace(0.0, path.length, 200)
    pts = _xy(path.point(s))
    (line,) = ax.plot(pts[:, 0], pts[:, 1], "--", color=DESIRED_COLOR, lw=lw, label=label, zorder=3)
    line.set_gid("desired")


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
    fig, ax = _new_axes(ax, figsize=(5.6, 5.4))
    sm = self_motion(robot, point, samples=samples, direction=direction)
    pick = np.unique(np.linspace(0, len(sm) - 1, min(n, len(sm))).round().astype(int))
    h = 0.25 * _reach(robot) if scale is None else float(scale)
    cond = sm.condition_number[pick]
    norm = Normalize(float(cond.min()), float(cond.max()) if cond.max() > cond.min() else float(cond.min()) + 1)
    cmap = _cmap("viridis")
    for i in pick:
        color = cmap(norm(sm.condition_number[i]))
        _draw_arm(ax, robot, sm.q[i], color=color, alpha=0.45, lw=1.4, joints=False, zorder=1)
        _direction_line(ax, sm.point, sm.u_max[i], h, "u_max", color=color, lw=1.4, zorder=2)
    title = (f"self-motion at p = ({sm.point[0]:.3g}, {sm.point[1]:.3g}) m:\n"
             f"$u_{{\\max}}$ of {len(pick)} postures reaching p{_projection_note(robot)}")
    if direction is not None:
        best = self_motion(robot, point, samples=samples, direction=direction, refine=True)
        _draw_arm(ax, robot, best.q[0], color="black", lw=2.5, label=(
            f"best aligned posture {_fmt_deg(best.q[0])}: deviation "
            f"{best.deviation_deg[0]:.2g} deg, c = {best.condition_number[0]:.2f}"))
        _direction_line(ax, best.point, best.u_max[0], h, "u_max_best", color=U_MAX_COLOR, lw=2.5,
                        label=r"$u_{\max}$ of the best aligned posture", zorder=4)
        if own:
            fig.legend(loc="outside lower center", fontsize="small")
        else:
            ax.legend(loc="best", fontsize="small")
    ax.plot(*sm.point, "k+", ms=10, mew=2, zorder=5)
    _finish_xy(ax)
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="condition number c (color)",
                 shrink=0.8)
    ax.set_title(title, fontsize="medium")
    return fig


def _cmap(name: str):
    from matplotlib import colormaps

    return colormaps[name]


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
    fig, ax = _new_axes(ax)
    predicted = getattr(errors, "predicted", None)
    errors = np.atleast_2d(np.asarray(getattr(errors, "errors", errors), float))
    if errors.shape[1] != robot.m:
        raise DynshapeError(f"errors must have {robot.m} columns (task dimension), got {errors.shape[1]}")
    if unit not in ("mm", "m"):
        raise DynshapeError(f"unit must be 'mm' or 'm', got {unit!r}")
    factor = {"mm": 1e3, "m": 1.0}[unit]
    sens = sensitivity(robot, q)
    e = _xy(errors) * factor
    ax.plot(e[:, 0], e[:, 1], "x", color="0.2", ms=6, label=f"{errors.shape[0]} trials")
    ax.plot(0, 0, "k+", ms=12, mew=1.5)
    s = sens.singular_values
    h_max = float(np.max(np.abs(errors @ sens.u_max))) * factor if errors.size else 1.0
    h_max = h_max if h_max > 0 else 1.0
    _direction_line(ax, np.zeros(2), sens.u_max, h_max, "u_max", color=U_MAX_COLOR, lw=2,
                    label=r"$u_{\max}$")
    if robot.m > 1:
        _direction_line(ax, np.zeros(2), sens.u_min, h_max * s[-1] / s[0], "u_min",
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
    ax.set_title(f"error distribution at rest\n{_fmt_deg(q)}{_projection_note(robot)}",
                 fontsize="medium")
    return fig


# --- Fig. 6 ------------------------------------------------------------------------------------

def _phase1_postures(result: PlanResult) -> np.ndarray | None:
    """Phase-1 posture history ``result.info["phase1_history"]`` (S, n), rad, if recorded."""
    hist = (result.info or {}).get("phase1_history")
    if hist is None or not len(hist):
        return None
    return np.atleast_2d(np.asarray(hist, float))


def phase_postures(result: PlanResult, problem: Problem, ax: Axes | Sequence[Axes] | None = None,
                   scale: float | None = None) -> Figure:
    """Postures at the plan's knots with their ``u_max`` and the desired path (paper Fig. 6a/b).

    For the randomized planner (or any plan that recorded a phase-1 history in
    ``result.info["phase1_history"]``, postures (S, n) in rad) two panels are drawn: (a) phase 1,
    the start posture with ``u_max`` / ``u_min`` (and the history's candidates, faint, when
    recorded); (b) phase 2, the postures at all path points. Other planners get panel (b) only.
    Pass one axes for the knots panel only, two for both panels in your own layout.
    """
    history = _phase1_postures(result)
    two = result.planner == "randomized" or history is not None
    robot = problem.robot
    if ax is None:
        count = 2 if two and result.knots else 1
        fig, axes = _new_axes_row(None, count, figsize=(5.2 * count, 4.8))
    elif isinstance(ax, Axes):
        fig, axes = _root(ax), [ax]
    else:
        fig, axes = _new_axes_row(ax, len(list(np.ravel(ax))), None)
    h = 0.2 * _reach(robot) if scale is None else float(scale)
    if len(axes) == 2 and result.knots:
        a = axes[0]
        if history is not None:
            cmap = _cmap("viridis")
            for i, q in enumerate(history):
                color = cmap(i / max(1, len(history) - 1))
                _draw_arm(a, robot, q, color=color, alpha=0.3, lw=1.2, joints=False, zorder=1)
                _direction_line(a, arm_points(robot, q)[-1], sensitivity(robot, q).u_max, h, "u_max_history",
                                color=color, lw=1, alpha=0.5, zorder=1)
        q0 = result.knots[0].q
        sens = sensitivity(robot, q0)
        tool = arm_points(robot, q0)[-1]
        _draw_arm(a, robot, q0, label="start posture")
        _direction_line(a, tool, sens.u_max, h, "u_max", color=U_MAX_COLOR, lw=2, label=r"$u_{\max}$")
        _direction_line(a, tool, sens.u_min, h, "u_min", color=U_MIN_COLOR, lw=2, ls="--",
                        label=r"$u_{\min}$")
        _draw_path(a, problem.path)
        _finish_xy(a)
        a.legend(loc="best", fontsize="small", title=f"c = {sens.condition_number:.2f}",
                 title_fontsize="small")
        k0 = result.knots[0]
        trials = result.iterations.get("phase1_trials") if isinstance(result.iterations, Mapping) else None
        found = f", found at trial {trials}" if trials else ""
        a.set_title(f"(a) phase 1: start posture{found}\ndeviation {k0.deviation_deg:.2g} deg",
                    fontsize="medium")
    a = axes[-1]
    _draw_path(a, problem.path, lw=1.0)
    K = len(result.knots)
    # Short u_max segments (under half the point spacing) so each point's direction stays visible.
    h_k = h if scale is not None else min(h, 0.4 * problem.path.length / max(1, K - 1))
    cmap = _cmap("viridis")
    for i, knot in enumerate(result.knots):
        color = cmap(i / max(1, K - 1))
        _draw_arm(a, robot, knot.q, color=color, alpha=0.8, lw=1.6, joints=False)
        sens = sensitivity(robot, knot.q)
        _direction_line(a, arm_points(robot, knot.q)[-1], sens.u_max, h_k, "u_max", color=U_MAX_COLOR,
                        lw=2.2, label=r"$u_{\max}$" if i == 0 else None, zorder=4)
    pts = _xy(problem.path.points)
    a.plot(pts[:, 0], pts[:, 1], "o", color=DESIRED_COLOR, ms=3.5, label="path points")
    _finish_xy(a)
    a.legend(loc="best", fontsize="small")
    tag = "(b) phase 2: " if len(axes) == 2 else ""
    a.set_title(f"{tag}{result.planner}, postures at {K} path points\nmax deviation "
                f"{result.max_deviation_deg:.2g} deg, min c = {result.min_condition_number:.3g}"
                f"{_projection_note(robot)}", fontsize="medium")
    return fig


def joint_trajectory(result: PlanResult, ax: Axes | None = None) -> Figure:
    """Joint angles vs time with the knots marked (paper Fig. 6c)."""
    fig, ax = _new_axes(ax, figsize=(6.0, 4.0))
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
        raise DynshapeError(f"plan '{result.planner}' has no trajectory to plot ({result.status})")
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
    fig, (ax_p, ax_v) = _new_axes_row(axes, 2, figsize=(6.0, 5.0), sharex=True, vertical=True)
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
    fig, ax = _new_axes(ax, figsize=(6.0, 3.8))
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
    fig, ax = _new_axes(ax, figsize=(6.4, 4.2))
    P = np.asarray(simulation.positions)
    if max_trials is not None:
        P = P[:max_trials]
    for i, p in enumerate(P):
        (line,) = ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=0.6, alpha=0.45,
                          label=f"{P.shape[0]} disturbed trials" if i == 0 else None)
        line.set_gid("locus")
    nominal = np.asarray(simulation.nominal)
    ax.plot(nominal[:, 0], nominal[:, 1], "-", color="tab:green", lw=1.2, label="no disturbance")
    _draw_path(ax, problem.path, lw=2)
    pts = _xy(problem.path.points)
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
    fig, (ax_d, ax_c) = _new_axes_row(axes, 2, figsize=(10.0, 3.8))
    floor = 1e-4
    all_dev = []
    markers = "osD^v<>p*h"
    for i, (label, res) in enumerate(results.items()):
        idx = [k.index for k in res.knots]
        dev = np.array([k.deviation_deg for k in res.knots], float)
        all_dev.append(dev)
        cond = [k.condition_number for k in res.knots]
        mk = markers[i % len(markers)]
        ax_d.plot(idx, np.maximum(dev, floor), "-" + mk, ms=5, label=label)
        ax_c.plot(idx, cond, "-" + mk, ms=5, label=label)
    dev = np.concatenate(all_dev) if all_dev else np.array([])
    if dev.size and np.nanmax(dev) / max(np.nanmin(np.maximum(dev, floor)), floor) > 100:
        ax_d.set_yscale("log")
        ax_d.set_ylabel(f"deviation of $u_{{\\max}}$ from path [deg] (log, floor {floor:g})")
    else:
        ax_d.set_ylabel(r"deviation of $u_{\max}$ from path [deg]")
    ax_c.set_ylabel("condition number c")
    for a in (ax_d, ax_c):
        a.set_xlabel("path point")
        a.grid(True, lw=0.4, alpha=0.5)
        a.legend(loc="best", fontsize="small")
    ax_d.set_title("alignment at the path points", fontsize="medium")
    ax_c.set_title("condition number at the path points", fontsize="medium")
    return fig
