"""Reports of a solve: ``result.json``, the paper-style figures and a plain-text summary.

:func:`solve_report` writes into a directory; the CLI calls it inside
:class:`dynshape.io.AtomicOutputDir` so that a run either publishes all its files or none.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dynshape.version import __version__
from dynshape.output.files import save_figure, write_json_atomic
from dynshape.tables import format_table

if TYPE_CHECKING:
    from dynshape.planners.result import PlanResult
    from dynshape.task.problem import Problem
    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.evaluate.prediction import Prediction

__all__ = ["solve_report", "compare_report", "result_record", "summary_lines", "FIGURES"]

#: File name -> what the figure shows (paper figure it mirrors).
FIGURES = {
    "postures.png": "arm postures at the path points with u_max (Fig. 6a/b)",
    "joints.png": "joint angles vs time with the planned postures (Fig. 6c)",
    "tool_x.png": "tool x position and velocity vs time, planned and prescribed (Fig. 7)",
    "torque.png": "joint-1 nominal torque and one disturbed input (Fig. 8)",
    "loci.png": "tool loci of all disturbed trials and the desired path (Figs. 9/10)",
    "knot_measures.png": "deviation angle and condition number at the path points",
    "errors_path_frame.png": "tool error vs time in the path frame: along, lateral, normal (3-D paths) or along "
                             "and signed across (planar paths)",
    "loci_3d.png": "3-D paths: the loci in space (deviations exaggerated) with the arm at the first, middle and "
                   "last path point",
    "cross_section.png": "3-D paths: the tool error in the plane normal to the path with its 1-sigma ellipse",
    "seam.png": "seams from files and constant-speed paths: tool speed, path error, held axis and across-path RMS "
                "(normal, lateral) along the seam's arc length",
}


def _along_seam(problem: Problem) -> bool:
    """Whether the seam figure (``seam.png``) is drawn: a seam from a file or a constant travel speed."""
    return problem.path.kind == "points" or problem.constant_speed is not None


def result_record(problem: Problem, result: PlanResult, simulation: SimulationResult | None,
                  meta: dict | None = None, prediction: Prediction | None = None) -> dict:
    """The content of ``result.json``: ``PlanResult.to_dict()`` plus problem, prediction, simulation, meta.

    NaN and infinite numbers are written as ``null`` (:func:`dynshape.io.write_json_atomic`).
    """
    rec: dict[str, Any] = {"dynshape_version": __version__}
    if meta:
        rec.update(meta)
    rec.update(result.to_dict())
    rec["problem"] = problem.to_dict()
    rec["prediction"] = None if prediction is None else prediction.to_dict()
    rec["simulation"] = None if simulation is None else simulation.to_dict()
    return rec


def solve_report(problem: Problem, result: PlanResult, simulation: SimulationResult | None,
                 out_dir: str | os.PathLike, figures: bool = True, meta: dict | None = None,
                 prediction: Prediction | None = None) -> list[Path]:
    """Write ``result.json`` and (with ``figures``) the PNGs of :data:`FIGURES` into ``out_dir``.

    Figures that need a trajectory or a simulation are skipped when the plan has none;
    ``loci_3d.png`` and ``cross_section.png`` are drawn for 3-D paths only.

    Returns
    -------
    list of pathlib.Path
        The files written, ``result.json`` first.
    """
    from dynshape.output import plot  # matplotlib only when figures are drawn
    from dynshape.output.plot.common import projection_note

    out = Path(out_dir)
    written = [write_json_atomic(out / "result.json", result_record(problem, result, simulation, meta, prediction))]
    if not figures:
        return written

    def save(name: str, fig) -> None:
        written.append(save_figure(fig, out / name))

    if result.knots:
        save("postures.png", plot.phase_postures(result, problem))
    if result.trajectory is not None:
        save("joints.png", plot.joint_trajectory(result))
        save("tool_x.png", plot.tool_x(result, problem))
        save("torque.png", plot.joint_torque(result, simulation, joint=0))
    if simulation is not None:
        note = projection_note(problem.robot)
        # With the note a one-line title runs past the axes: break it there (planar titles unchanged).
        head = f"{result.planner}: {simulation.trials} disturbed trials" + (f"{note},\n" if note else ", ")
        save("loci.png", plot.loci(problem, simulation, title=(
            f"{head}across-path RMS {simulation.across_rms_m * 1e3:.2f} mm, "
            f"max {simulation.across_max_m * 1e3:.2f} mm")))
        save("errors_path_frame.png", plot.path_frame_errors(problem, simulation, label=result.planner))
        if problem.path.m == 3:
            save("loci_3d.png", plot.loci_3d(problem, simulation, q=_postures(result), label=result.planner))
            save("cross_section.png", plot.cross_section(problem, simulation, label=result.planner))
    if result.knots:
        save("knot_measures.png", plot.knot_measures({result.planner: result}))
    if result.trajectory is not None and _along_seam(problem):
        save("seam.png", plot.along_seam(problem, {result.planner: result}, {result.planner: simulation}))
    return written


def _postures(result: PlanResult | None) -> np.ndarray | None:
    """The plan's postures at its first, middle and last knot, rad (<= 3, n), or None without knots."""
    if result is None or not result.knots:
        return None
    K = len(result.knots)
    return np.array([result.knots[i].q for i in sorted({0, K // 2, K - 1})])


def summary_lines(problem: Problem, result: PlanResult, simulation: SimulationResult | None,
                  prediction: Prediction | None = None) -> list[str]:
    """A short plain-text summary: the plan, a table of its path points, prediction and simulation."""
    robot = problem.robot
    lines = [f"problem {problem.name}: robot {robot.name} ({robot.n} joints), "
             f"{problem.path.kind} path of {problem.path.length:.3g} m, {problem.duration:g} s",
             f"planner {result.planner}: {'success' if result.success else 'FAILED'} - {result.message}",
             f"solve time {result.solve_time_s:.3f} s (build {result.build_time_s:.3f} s)"]
    if result.knots:
        rows = [{"point": k.index, "t": k.t, **{f"q{j + 1}": v for j, v in enumerate(np.rad2deg(k.q))},
                 "dev": k.deviation_deg, "c": k.condition_number, "ok": "y" if k.converged else "n"}
                for k in result.knots]
        cols = ([("point", "point", "{}"), ("t", "t [s]", "{:.3f}")]
                + [(f"q{j + 1}", f"q{j + 1}", "{:.2f}") for j in range(robot.n)]
                + [("dev", "dev [deg]", "{:.3g}"), ("c", "c", "{:.3f}"), ("ok", "ok", "{}")])
        lines.extend(format_table(rows, cols).splitlines())
        lines.append(f"max deviation {result.max_deviation_deg:.3g} deg, "
                     f"min condition number {result.min_condition_number:.3g}")
    if result.check is not None and hasattr(result.check, "summary"):
        lines.append(f"post-check: {result.check.summary}")
    if prediction is not None:
        lines.append(f"prediction ({problem.tracking.controller}): across-path RMS {prediction.across_rms_m * 1e3:.3f} mm, "
                     f"along RMS {prediction.along_rms_m * 1e3:.3f} mm"
                     + ("" if prediction.linear else " (errors too large for the linearization: see the simulation)"))
    if simulation is not None:
        lines.append(f"simulation ({simulation.trials} trials): across-path RMS "
                     f"{simulation.across_rms_m * 1e3:.3f} mm, max {simulation.across_max_m * 1e3:.3f} mm; "
                     f"along RMS {simulation.along_rms_m * 1e3:.3f} mm; noise-free across max "
                     f"{simulation.nominal_across_max_m * 1e3:.3f} mm")
    return lines


def compare_report(comparison, out_dir: str | os.PathLike, figures: bool = True) -> list[Path]:
    """Write ``compare.json`` and the comparison figures into ``out_dir``.

    Parameters
    ----------
    comparison : dynshape.comparison.ComparisonResult
    """
    from matplotlib.figure import Figure

    from dynshape.output import plot
    from dynshape.output.plot.common import projection_note

    out = Path(out_dir)
    data = {"dynshape_version": __version__, **comparison.to_dict()}
    written = [write_json_atomic(out / "compare.json", data)]
    if not figures:
        return written
    problem = comparison.problem
    sims = {k: v for k, v in comparison.simulations.items() if v is not None}
    if sims:
        fig = Figure(figsize=(5.0 * len(sims), 4.5), layout="constrained")
        # One scale for every panel: the spreads compare at a glance.
        axes = fig.subplots(1, len(sims), squeeze=False, sharex=True, sharey=True)[0]
        for ax, (name, sim) in zip(axes, sims.items()):
            note = projection_note(problem.robot)
            plot.loci(problem, sim, ax=ax, title=(
                f"{name}: across RMS {sim.across_rms_m * 1e3:.2f} mm, max {sim.across_max_m * 1e3:.2f} mm"
                + (f"\n{note.strip()}" if note else "")))
        written.append(save_figure(fig, out / "loci.png"))
        rows = 3 if problem.path.m == 3 else 2
        fig = Figure(figsize=(4.6 * len(sims), 2.3 * rows + 0.4), layout="constrained")
        # Own y scale per panel: plans' spreads can differ a thousandfold (the titles give the RMS).
        grid = fig.subplots(rows, len(sims), squeeze=False, sharex=True)
        for j, (name, sim) in enumerate(sims.items()):
            plot.path_frame_errors(problem, sim, axes=list(grid[:, j]), label=name)
        written.append(save_figure(fig, out / "errors_path_frame.png"))
        if problem.path.m == 3:
            # Each panel its own exaggeration (in its title): one common factor would leave the
            # smaller spreads invisible, and the 3-D view is for the shape of a spread.
            fig = Figure(figsize=(5.6 * len(sims), 5.4), layout="constrained")
            for j, (name, sim) in enumerate(sims.items()):
                ax = fig.add_subplot(1, len(sims), j + 1, projection="3d")
                plot.loci_3d(problem, sim, ax=ax, q=_postures(comparison.results.get(name)), label=name)
            written.append(save_figure(fig, out / "loci_3d.png"))
    plans = {k: r for k, r in comparison.results.items() if r.knots}
    if plans:
        written.append(save_figure(plot.knot_measures(plans), out / "knot_measures.png"))
    if _along_seam(problem) and any(r.trajectory is not None for r in comparison.results.values()):
        written.append(save_figure(plot.along_seam(problem, comparison.results, sims), out / "seam.png"))
    trajs = {k: r for k, r in comparison.results.items() if r.trajectory is not None}
    if trajs:
        robot = problem.robot
        fig = Figure(figsize=(4.2 * robot.n, 3.6), layout="constrained")
        axes = fig.subplots(1, robot.n, squeeze=False)[0]
        for j, ax in enumerate(axes):
            for name, res in trajs.items():
                ax.plot(res.trajectory.t, res.trajectory.tau[:, j], label=name)
            lim = robot.torque_limits[j]
            if np.isfinite(lim):
                for sign in (-1, 1):
                    ax.axhline(sign * lim, color="0.5", ls="--", lw=0.8)
            ax.set_title(f"joint '{robot.joint_names[j]}'")
            ax.set_xlabel("t [s]")
            ax.set_ylabel("torque [N m]")
            ax.grid(alpha=0.3)
        axes[0].legend()
        written.append(save_figure(fig, out / "torques.png"))
    return written
