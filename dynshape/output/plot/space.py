"""Figures of the tool error in the path frame and in space, for 3-D (and planar) tasks.

The x-y figures of :mod:`.plan` hide an across error along z; these show the error in the path
frame (along the tangent, beside the seam, along the workpiece normal), the loci in a 3-D view,
and the cross-section of the error in the plane normal to the path. Gids: ``"disturbed"``,
``"nominal"``, ``"rms"`` (error histories; each panel's axes is labelled with its component),
``"desired"``, ``"locus"``, ``"arm"`` (3-D view), ``"samples"``, ``"ellipse"``, ``"mean"``
(cross-section).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.output.plot.cell import draw_obstacles
from dynshape.output.plot.common import ARM_COLOR, DESIRED_COLOR, arm_points, new_axes, new_axes_grid, root

if TYPE_CHECKING:  # annotations only: plotting must not import the planners
    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.task.path import Path
    from dynshape.task.problem import Problem

__all__ = ["path_frame_errors", "loci_3d", "cross_section", "signed_across_2d", "default_exaggeration", "exaggerated"]

_TRIAL_COLOR = "tab:blue"
_NOMINAL_COLOR = "tab:green"
_RMS_COLOR = "tab:orange"
_MAX_SAMPLES = 20000  # cross-section points drawn (the ellipse uses all): a legible, light PNG
_UNITS = {"along": "+ ahead", "across": "+ left of travel", "lateral": "+ tangent x normal",
          "normal": "+ along the workpiece normal"}


def signed_across_2d(path: Path, p: np.ndarray) -> np.ndarray:
    """Signed across error of planar positions ``p`` (..., 2), m (...,): + left of the direction of travel.

    The offset from the path extended by its end tangents (as ``SimulationResult.across``)
    projected on the tangent turned +90 deg about z, so its magnitude equals the across error.
    """
    p = np.asarray(p, float)
    flat = p.reshape(-1, p.shape[-1])
    s, offset = path.project_extended(flat)
    t = np.atleast_2d(path.tangent(np.clip(s, 0.0, path.length)))
    left = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return np.einsum("ij,ij->i", offset, left).reshape(p.shape[:-1])


def _components(problem: Problem, simulation: SimulationResult) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, trials (trials, T), noise-free run (T,)) per path-frame component, m."""
    sim = simulation
    along = ("along", np.asarray(sim.along), np.asarray(sim.nominal_along))
    if problem.path.m == 3 and sim.across_normal is not None:
        # Deferred: dynshape.evaluate's package import pulls in the planners.
        from dynshape.evaluate.tracking_error import tracking_errors

        nom = tracking_errors(problem, sim.t, sim.nominal)
        return [along, ("lateral", np.asarray(sim.across_lateral), nom.across_lateral),
                ("normal", np.asarray(sim.across_normal), nom.across_normal)]
    return [along, ("across", signed_across_2d(problem.path, sim.positions),
                    signed_across_2d(problem.path, sim.nominal))]


def path_frame_errors(problem: Problem, simulation: SimulationResult, axes: Sequence[Axes] | None = None,
                      max_trials: int | None = None, label: str | None = None) -> Figure:
    """Tool error vs time in the path frame, one panel per component, mm.

    3-D paths: along (tangential, + ahead), lateral (beside the seam, + along tangent x normal)
    and normal (+ along the workpiece normal): ``simulation.along``, ``across_lateral`` and
    ``across_normal``. Planar paths: along and the *signed* across error
    (:func:`signed_across_2d`, + left of travel; its magnitude is ``simulation.across``).
    Each panel: the disturbed trials (faint, gid ``"disturbed"``), the noise-free run (gid
    ``"nominal"``), and the RMS over the trials at each time as a +-RMS band with its upper
    edge drawn (gid ``"rms"``); the title gives the RMS over all trials and times.

    Parameters
    ----------
    problem : Problem
    simulation : SimulationResult
    axes : sequence of Axes, optional
        One per component (3 for 3-D paths, 2 for planar ones), drawn top to bottom.
    max_trials : int, optional
        Draw only the first trials (all by default); the RMS always uses every trial.
    label : str, optional
        First line of the top panel's title (e.g. the planner's name).
    """
    comps = _components(problem, simulation)
    fig, axs = new_axes_grid(axes, len(comps), figsize=(7.0, 2.3 * len(comps)), nrows=len(comps), sharex=True)
    t = np.asarray(simulation.t)
    for i_ax, (ax, (name, data, nominal)) in enumerate(zip(axs, comps)):
        ax.set_label(name)
        mm = 1e3 * data
        rms_t = np.sqrt(np.mean(mm ** 2, axis=0))
        shown = mm if max_trials is None else mm[:max_trials]
        for i, e in enumerate(shown):
            (line,) = ax.plot(t, e, color=_TRIAL_COLOR, lw=0.5, alpha=0.25,
                              label=f"{shown.shape[0]} trials" if i == 0 else None)
            line.set_gid("disturbed")
        ax.fill_between(t, -rms_t, rms_t, color=_RMS_COLOR, alpha=0.18, lw=0)
        (line,) = ax.plot(t, rms_t, color=_RMS_COLOR, lw=1.4, label="RMS (band \u00b1RMS)")
        line.set_gid("rms")
        (line,) = ax.plot(t, 1e3 * np.asarray(nominal), color=_NOMINAL_COLOR, lw=1.2, label="noise-free")
        line.set_gid("nominal")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_ylabel(f"{name} [mm]\n({_UNITS[name]})", fontsize="small")
        ax.grid(True, lw=0.4, alpha=0.5)
        head = f"{label}\n" if label and i_ax == 0 else ""
        ax.set_title(f"{head}{name}: RMS {float(np.sqrt(np.mean(mm ** 2))):.3g} mm, "
                     f"max {float(np.max(np.abs(mm))):.3g} mm", fontsize="medium")
    axs[0].legend(loc="upper left", fontsize="x-small", ncol=3, framealpha=0.8)
    axs[-1].set_xlabel("time [s]")
    return fig


def default_exaggeration(problem: Problem, simulation: SimulationResult, fraction: float = 0.05) -> float:
    """Factor (1, 2 or 5 x 10^k, >= 1) that makes the across RMS about ``fraction`` of the path length."""
    rms = simulation.across_rms_m
    if not np.isfinite(rms) or rms <= 0.0:
        return 1.0
    raw = fraction * problem.path.length / rms
    if raw <= 1.0:
        return 1.0
    decade = 10.0 ** np.floor(np.log10(raw))
    # Rounded down so that a spread is never drawn larger than asked.
    return float(decade * max(m for m in (1.0, 2.0, 5.0) if m * decade <= raw * (1 + 1e-12)))


def _xyz(p: np.ndarray) -> np.ndarray:
    """Positions (..., m) as (..., 3): planar ones in the z = 0 plane."""
    p = np.asarray(p, float)
    return p if p.shape[-1] == 3 else np.concatenate([p, np.zeros(p.shape[:-1] + (3 - p.shape[-1],))], axis=-1)


def _equal_box(ax, pts: np.ndarray) -> None:
    """Limits and box aspect from the data ranges so that 1 m is as long on every axis."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = hi - lo
    # A flat seam has no z range: give every axis at least a tenth of the largest one.
    span = np.maximum(span, 0.1 * max(float(span.max()), 1e-9))
    center = 0.5 * (lo + hi)
    for setter, c, h in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), center, 0.5 * span):
        setter(c - h, c + h)
    ax.set_box_aspect(tuple(span))


def exaggerated(problem: Problem, p: np.ndarray, factor: float) -> np.ndarray:
    """Tool positions ``p`` (..., 3), m, with their across-path offsets scaled by ``factor``."""
    p = np.asarray(p, float)
    _, offset = problem.path.project_extended(p.reshape(-1, p.shape[-1]))
    offset = offset.reshape(p.shape)
    return p + (factor - 1.0) * offset


def loci_3d(problem: Problem, simulation: SimulationResult, ax: Axes | None = None, q: np.ndarray | None = None,
            max_trials: int | None = None, exaggerate: float | None = None, label: str | None = None) -> Figure:
    """3-D view of the desired path, the disturbed tool loci, the noise-free locus and the arm.

    The loci are drawn as ``foot(p) + exaggerate * (p - foot(p))``, ``foot`` the closest point of
    the path extended by its end tangents (:func:`exaggerated`): only the across error is scaled,
    so a lag along the seam neither runs the loci past its ends nor, on an arc, looks like an
    across error; the path and the arm are drawn true to scale. The axes have equal scale (box aspect from the data ranges).

    Parameters
    ----------
    ax : mpl_toolkits.mplot3d.Axes3D, optional
        A 3-D axes (``fig.add_subplot(projection="3d")``).
    q : ndarray (n,) or (P, n), optional
        Arm posture(s) to draw, rad.
    max_trials : int, optional
        Draw only the first trials (all by default).
    exaggerate : float, optional
        Scale of the deviations (> 0); default :func:`default_exaggeration` (across RMS drawn
        about 5 % of the path length). The title gives it.
    label : str, optional
        Prefix of the title (e.g. the planner's name).
    """
    if ax is None:
        fig = Figure(figsize=(7.0, 6.0), layout="constrained")
        ax = fig.add_subplot(projection="3d")
    elif not hasattr(ax, "get_zlim"):
        raise DynshapeError("loci_3d needs a 3-D axes: fig.add_subplot(projection='3d')")
    else:
        fig = root(ax)
    # Depth sorting would bury the desired path in the cloud of loci: draw in zorder instead.
    ax.computed_zorder = False
    k = default_exaggeration(problem, simulation) if exaggerate is None else float(exaggerate)
    if not np.isfinite(k) or k <= 0.0:
        raise DynshapeError(f"exaggerate must be a positive number, got {exaggerate}")
    P = _xyz(simulation.positions)
    if max_trials is not None:
        P = P[:max_trials]
    drawn = exaggerated(problem, P, k)
    for i, p in enumerate(drawn):
        (line,) = ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=_TRIAL_COLOR, lw=0.6, alpha=0.4, zorder=2,
                          label=f"{P.shape[0]} disturbed trials" if i == 0 else None)
        line.set_gid("locus")
    nominal = exaggerated(problem, _xyz(simulation.nominal), k)
    (line,) = ax.plot(*nominal.T, "-", color=_NOMINAL_COLOR, lw=1.2, zorder=2.5, label="no disturbance")
    line.set_gid("nominal")
    path = _xyz(problem.path.point(np.linspace(0.0, problem.path.length, 200)))
    (line,) = ax.plot(*path.T, "--", color=DESIRED_COLOR, lw=1.8, label="desired path", zorder=3)
    line.set_gid("desired")
    ax.plot(*_xyz(problem.path.points).T, "o", color=DESIRED_COLOR, ms=3, zorder=3.1, label="path points")
    everything = [drawn.reshape(-1, 3), nominal, path]
    if q is not None:
        for j, qj in enumerate(np.atleast_2d(np.asarray(q, float))):
            pts = _xyz(arm_points(problem.robot, qj))
            (line,) = ax.plot(*pts.T, "-", color=ARM_COLOR, lw=2.2, alpha=0.85, zorder=1,
                              label="arm" if j == 0 else None)
            line.set_gid("arm")
            ax.plot(*pts[:-1].T, "o", ms=3.5, mfc="white", mec=ARM_COLOR, zorder=1.1)
            everything.append(pts)
    _equal_box(ax, np.vstack(everything))
    if problem.cell is not None:
        # After the box: obstacles (a table's plane) must not stretch the view of the loci.
        limits = (ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d())
        draw_obstacles(ax, problem.cell.obstacles)
        ax.set_xlim3d(*limits[0]), ax.set_ylim3d(*limits[1]), ax.set_zlim3d(*limits[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize="x-small")
    parts = ""
    if simulation.across_normal_rms_m is not None:
        parts = (f" (normal {simulation.across_normal_rms_m * 1e3:.3g}, "
                 f"lateral {simulation.across_lateral_rms_m * 1e3:.3g})")
    prefix = f"{label}: " if label else ""
    ax.set_title(f"{prefix}tool loci, deviations x{k:g}\nacross RMS {simulation.across_rms_m * 1e3:.3g} mm"
                 f"{parts}", fontsize="medium")
    return fig


def cross_section(problem: Problem, simulation: SimulationResult, ax: Axes | None = None, at: int | None = None,
                  label: str | None = None) -> Figure:
    """The tool error in the plane normal to a 3-D path: lateral vs normal, mm, with its 1-sigma ellipse.

    Points are ``(simulation.across_lateral, simulation.across_normal)`` of every trial and time
    (gid ``"samples"``; at most 20000, evenly picked, are drawn), or of every trial at time
    index ``at``. The ellipse (gid ``"ellipse"``) is centred on the mean (gid ``"mean"``) with
    the semi-axes of the sample covariance (over all points, normalized by their number).

    Raises
    ------
    DynshapeError
        For a planar path (no plane normal to it to draw) or an ``at`` outside the time grid.
    """
    if problem.path.m != 3 or simulation.across_normal is None:
        raise DynshapeError("cross_section needs a 3-D path; for a planar path use path_frame_errors")
    lat = 1e3 * np.asarray(simulation.across_lateral)
    nor = 1e3 * np.asarray(simulation.across_normal)
    if at is None:
        when = "all trials and times"
    else:
        T = lat.shape[1]
        if not -T <= at < T:
            raise DynshapeError(f"time index {at} is not in the simulation (0..{T - 1})")
        lat, nor = lat[:, at], nor[:, at]
        when = f"t = {float(simulation.t[at]):.3f} s"
    x, y = lat.ravel(), nor.ravel()
    fig, ax = new_axes(ax, figsize=(5.4, 5.0))
    pick = np.unique(np.linspace(0, x.size - 1, min(x.size, _MAX_SAMPLES)).astype(int))
    (line,) = ax.plot(x[pick], y[pick], ".", color=_TRIAL_COLOR, ms=2.0 if pick.size > 2000 else 4.0,
                      alpha=0.35, label=f"{x.size} samples" + (f" ({pick.size} drawn)" if pick.size < x.size else ""),
                      rasterized=True)
    line.set_gid("samples")
    mean = np.array([x.mean(), y.mean()])
    cov = np.cov(np.vstack([x, y]), bias=True)
    w, V = np.linalg.eigh(cov)
    sig = np.sqrt(np.maximum(w, 0.0))
    phi = np.linspace(0.0, 2.0 * np.pi, 181)
    ring = mean[:, None] + V @ (sig[:, None] * np.vstack([np.cos(phi), np.sin(phi)]))
    (line,) = ax.plot(ring[0], ring[1], "-", color="tab:red", lw=1.6,
                      label=f"1-sigma ellipse (semi-axes {sig[1]:.3g}, {sig[0]:.3g} mm)")
    line.set_gid("ellipse")
    (line,) = ax.plot(*mean, "+", color="tab:red", ms=10, mew=1.6, label="mean")
    line.set_gid("mean")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("lateral error [mm] (+ tangent x normal)")
    ax.set_ylabel("normal error [mm] (+ workpiece normal)")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="x-small")
    prefix = f"{label}: " if label else ""
    ax.set_title(f"{prefix}error across the path, {when}\nRMS lateral {float(np.sqrt(np.mean(x ** 2))):.3g} mm, "
                 f"normal {float(np.sqrt(np.mean(y ** 2))):.3g} mm", fontsize="medium")
    return fig
