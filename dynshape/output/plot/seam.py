"""Figures along a seam's arc length: tool speed, path error, held axis and across-path RMS vs ``s``.

A process runs its seam at a travel speed, and what matters is where on the seam the tool is
slow, off the path or tilted: these figures put the seam's arc length on the x axis (m, 0 at the
seam's first point, negative on the lead-in, beyond the seam's length on the lead-out; the leads
are shaded). :func:`seam_profile` computes the curves of one plan, :func:`along_seam` draws them
for one or more plans (and their Monte Carlo runs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.output.plot.common import new_axes_grid

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.planners.result import PlanResult
    from dynshape.task.problem import Problem

__all__ = ["seam_profile", "along_seam", "seam_arc_length"]


def seam_arc_length(problem: Problem, t: np.ndarray) -> np.ndarray:
    """Arc length from the seam's first point where the time law has the tool at times ``t`` (T,), m."""
    return problem.time_law.s(np.asarray(t, dtype=float)) - problem.path.seam_range[0]


def seam_profile(problem: Problem, result: PlanResult, dt: float = 1e-3) -> dict[str, np.ndarray]:
    """The plan's figures along the seam on a grid of step ``dt`` (s).

    Returns
    -------
    dict
        ``t`` (T,) s; ``s`` (T,) the seam arc length of the time law's point at ``t``, m
        (:func:`seam_arc_length`); ``speed`` (T,) the tool speed ``|J qd|``, m/s;
        ``path_error`` (T,) the tool's distance from the path, m; with a held tool axis
        ``axis_error`` (T,) its angle from the held direction (the workpiece normal there, for an
        axis following turning normals), deg.
    """
    robot, law = problem.robot, problem.time_law
    traj = result.trajectory
    if traj is None:
        raise DynshapeError(f"the {result.planner} plan has no trajectory to profile")
    t = traj.grid(dt)
    q, qd = traj(t), traj(t, 1)
    speed = np.array([np.linalg.norm(robot.jacobian(qi) @ vi) for qi, vi in zip(q, qd)])
    _, dist = problem.path.project(traj.tool_positions(t))
    out = {"t": t, "s": seam_arc_length(problem, t), "speed": speed, "path_error": dist}
    orient = problem.orientation
    if orient is not None:
        held = law.held_frames(t, orient.follow)[0] if orient.follow else None
        out["axis_error"] = orient.error_deg(np.array([robot.tool_rotation(qi) for qi in q]), held)
    return out


def _shade_leads(ax: Axes, problem: Problem) -> None:
    lo, hi = problem.path.seam_range
    if lo > 0:
        ax.axvspan(-lo, 0.0, color="0.85", lw=0, zorder=0)
    if problem.path.length > hi:
        ax.axvspan(hi - lo, problem.path.length - lo, color="0.85", lw=0, zorder=0)


def along_seam(problem: Problem, results: Mapping[str, PlanResult],
               simulations: Mapping[str, SimulationResult | None] | None = None,
               axes: Sequence[Axes] | None = None, dt: float = 1e-3) -> Figure:
    """Tool speed, path error, held axis and across-path RMS against the seam's arc length.

    Panels top to bottom: the tool speed (mm/s; the set travel speed dashed) and, at a constant
    travel speed, its relative error (%, the y range that of the seam between the leads), the distance of the
    tool from the path (mm), with a held tool axis its angle from the held direction (deg), and
    with ``simulations`` the across-path RMS over the trials at each time (mm; 3-D paths: along
    the workpiece normal solid, lateral dashed). One line per plan, labelled by its key; the
    leads shaded grey.

    Parameters
    ----------
    problem : Problem
    results : mapping of str to PlanResult
        The plans (those without a trajectory are skipped).
    simulations : mapping of str to SimulationResult, optional
        Monte Carlo runs by the same keys.
    axes : sequence of Axes, optional
        One per panel.
    dt : float
        Grid step of the plan's curves, s.
    """
    plans = {k: r for k, r in results.items() if r.trajectory is not None}
    sims = {k: v for k, v in (simulations or {}).items() if v is not None}
    held = problem.orientation is not None
    cs = problem.constant_speed
    names = (["speed"] + (["speed error"] if cs is not None else []) + ["path error"] + (["axis"] if held else [])
             + (["across RMS"] if sims else []))
    fig, axs = new_axes_grid(axes, len(names), figsize=(7.0, 2.2 * len(names)), nrows=len(names), sharex=True)
    panel = dict(zip(names, axs))
    colors = {k: f"C{i}" for i, k in enumerate(dict.fromkeys([*plans, *sims]))}
    seam_length = float(np.diff(problem.path.seam_range)[0])
    worst = 0.0  # the largest speed error on the seam, %: the leads' ramps would hide it
    for name, res in plans.items():
        prof = seam_profile(problem, res, dt)
        c = colors[name]
        panel["speed"].plot(prof["s"], 1e3 * prof["speed"], color=c, lw=1.2, label=name)
        if cs is not None:
            on = (prof["s"] >= 0.0) & (prof["s"] <= seam_length)
            err = 100.0 * (prof["speed"] / cs.speed - 1.0)
            panel["speed error"].plot(prof["s"], err, color=c, lw=1.2, label=name)
            worst = max(worst, float(np.abs(err[on]).max(initial=0.0)))
        panel["path error"].plot(prof["s"], 1e3 * prof["path_error"], color=c, lw=1.2, label=name)
        if held:
            panel["axis"].plot(prof["s"], prof["axis_error"], color=c, lw=1.2, label=name)
    if cs is not None:
        panel["speed"].axhline(1e3 * cs.speed, color="0.3", lw=0.9, ls="--", label="set speed")
        panel["speed error"].set_ylim(-1.5 * worst - 1e-6, 1.5 * worst + 1e-6)
        panel["speed error"].set_ylabel("speed error [%]\n(on the seam)", fontsize="small")
    if sims:
        ax = panel["across RMS"]
        for name, sim in sims.items():
            s = seam_arc_length(problem, sim.t)
            c = colors[name]
            if sim.across_normal is not None:
                ax.plot(s, 1e3 * np.sqrt(np.mean(np.asarray(sim.across_normal) ** 2, axis=0)), color=c, lw=1.2,
                        label=f"{name} normal")
                ax.plot(s, 1e3 * np.sqrt(np.mean(np.asarray(sim.across_lateral) ** 2, axis=0)), color=c, lw=1.2,
                        ls="--", label=f"{name} lateral")
            else:
                ax.plot(s, 1e3 * np.sqrt(np.mean(np.asarray(sim.across) ** 2, axis=0)), color=c, lw=1.2, label=name)
        ax.set_ylabel("across RMS [mm]", fontsize="small")
    panel["speed"].set_ylabel("tool speed [mm/s]", fontsize="small")
    panel["path error"].set_ylabel("path error [mm]", fontsize="small")
    if held:
        panel["axis"].set_ylabel("axis off [deg]", fontsize="small")
    for ax in axs:
        _shade_leads(ax, problem)
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.legend(loc="best", fontsize="x-small", framealpha=0.8)
    axs[0].set_title(f"{problem.name}: along the seam ({seam_length:.3g} m; leads shaded)",
                     fontsize="medium")
    axs[-1].set_xlabel("arc length along the seam s [m]")
    return fig
