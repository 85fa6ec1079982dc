"""Figures of weight sweeps (:mod:`dynshape.sweep`): Pareto fronts, trends, postures along the path.

Like :mod:`dynshape.plot`, every function takes optional axes, draws with
:class:`matplotlib.figure.Figure` directly (no pyplot state, nothing shown) and returns the Figure.

``groups`` arguments take a :class:`~dynshape.sweep.WeightSweep`, a list of records, or a mapping
label -> either (several sweeps in one figure, each with its own marker).

Gids for tests and users: ``"sweep"`` (the points of a sweep), ``"front"`` (the Pareto-front
rings), ``"trend"`` (lines of :func:`trends`), ``"joint"`` (lines of :func:`joint_paths`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.output.plot.common import new_axes_grid
from dynshape.output.plot.plan import phase_postures
from dynshape.planners.result import PlanResult
from dynshape.studies.pareto import DEFAULT_FRONT_KEYS, SENSE, pareto_front
from dynshape.studies.sweep import WeightSweep
from dynshape.task.problem import Problem

__all__ = ["pareto", "pareto_panels", "trends", "postures", "joint_paths", "LABELS"]

#: Axis labels of record figures (lengths shown in mm).
LABELS = {
    "max_deviation_deg": r"max deviation of $u_{\max}$ from the path [deg]",
    "min_condition_number": "min condition number c",
    "across_rms_m": "Monte Carlo across-path RMS [mm]",
    "across_max_m": "Monte Carlo across-path max [mm]",
    "along_rms_m": "Monte Carlo along-path RMS [mm]",
    "across_gain": r"across-path gain $\|n^T J M^{-1} S^{1/2}\|$ (RMS) [m/s$^2$]",
    "nominal_path_error_m": "nominal path error [mm]",
    "solve_time_s": "solve time [s]",
    "cost": "objective value",
}
_MARKERS = "osD^v<>ph*"


def _scale(key: str) -> float:
    return 1e3 if key.endswith("_m") else 1.0


def _short(key: str) -> str:
    return LABELS.get(key, key).split(" [")[0]


def _groups(groups) -> list[tuple[str, list[dict], str]]:
    """``[(label, records, swept key)]`` from a sweep, a record list or a mapping of either."""
    def one(label, obj):
        if isinstance(obj, WeightSweep):
            return (label or obj.label or obj.key, list(obj.records), obj.key)
        recs = list(obj)
        if recs and not isinstance(recs[0], Mapping):
            raise DynshapeError("sweep figures take WeightSweep objects or lists of sweep records")
        key = recs[0].get("swept", "weight") if recs else "weight"
        return (label or (recs[0].get("label", key) if recs else key), recs, key)

    if isinstance(groups, Mapping):
        out = [one(str(k), v) for k, v in groups.items()]
    else:
        out = [one(None, groups)]
    if not any(recs for _, recs, _ in out):
        raise DynshapeError("no sweep records to draw")
    return out


def _values(recs: Sequence[Mapping], key: str) -> np.ndarray:
    out = []
    for r in recs:
        v = r.get(key)
        out.append(float("nan") if v is None or not r.get("success", True) else float(v))
    return np.array(out) * _scale(key)


def _maybe_log(ax: Axes, values: np.ndarray, axis: str) -> None:
    v = values[np.isfinite(values) & (values > 0)]
    if v.size and v.max() / v.min() > 100:
        (ax.set_yscale if axis == "y" else ax.set_xscale)("log")


# --- Pareto front ---------------------------------------------------------------------------------

def pareto(groups, x: str = "min_condition_number", y: str = "max_deviation_deg",
           color: str | None = "across_rms_m", ax: Axes | None = None,
           front_keys: Sequence[str] | None = None, rtol: float = 0.0, annotate: bool = True,
           colorbar: bool = True) -> Figure:
    """Two figures of every sweep point against each other, a third as the color.

    Parameters
    ----------
    groups : WeightSweep, list of records, or mapping label -> either
    x, y, color : str
        Record keys (``color=None``: one color per group).
    front_keys : sequence of str, optional
        Figures of the Pareto front ringed in black (default ``(x, y, color)``), computed over all
        groups together with :func:`dynshape.sweep.pareto_front` (``rtol`` as there).
    annotate : bool
        Write the weight next to the first and last point of each group.
    """
    fig, (ax,) = new_axes_grid(ax, 1, (6.4, 4.8))
    data = _groups(groups)
    keys = [k for k in (x, y, color) if k] if front_keys is None else list(front_keys)
    every = [r for _, recs, _ in data for r in recs]
    on_front = set(pareto_front(every, keys, rtol=rtol))
    norm = cmap = None
    if color:
        cvals = np.concatenate([_values(recs, color) for _, recs, _ in data])
        finite = cvals[np.isfinite(cvals)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            use_log = lo > 0 and hi / lo > 100
            norm = LogNorm(lo, hi) if use_log else Normalize(lo, hi if hi > lo else lo + 1)
            cmap = colormaps["viridis_r" if SENSE.get(color) == "min" else "viridis"]
    offset = 0
    all_y = []
    front_labelled = False
    for g, (label, recs, key) in enumerate(data):
        xs, ys = _values(recs, x), _values(recs, y)
        all_y.append(ys)
        line_color = f"C{g % 10}"
        ax.plot(xs, ys, "-", color=line_color, lw=0.8, alpha=0.6, zorder=1)
        kw = {"c": _values(recs, color), "cmap": cmap, "norm": norm} if norm is not None else {"color": line_color}
        marker = _MARKERS[g % len(_MARKERS)]
        sc = ax.scatter(xs, ys, marker=marker, s=36, edgecolors=line_color, linewidths=0.8, zorder=2, **kw)
        sc.set_gid("sweep")
        # Legend entry by marker and edge only: the face color belongs to the color scale.
        ax.scatter([], [], marker=marker, s=36, facecolors="white", edgecolors=line_color, label=label)
        ring = [i for i in range(len(recs)) if offset + i in on_front]
        if ring:
            (r,) = ax.plot(xs[ring], ys[ring], "o", ms=11, mfc="none", mec="black", mew=1.2, zorder=3,
                           label=None if front_labelled else "Pareto front")
            r.set_gid("front")
            front_labelled = True
        if annotate and recs:
            for i in (0, len(recs) - 1):
                if np.isfinite(xs[i]) and np.isfinite(ys[i]):
                    ax.annotate(f"{key} = {recs[i].get('value', float('nan')):.3g}", (xs[i], ys[i]),
                                textcoords="offset points", xytext=(5, 5), fontsize="x-small", color=line_color)
        offset += len(recs)
    _maybe_log(ax, np.concatenate(all_y), "y")
    ax.set_xlabel(LABELS.get(x, x))
    ax.set_ylabel(LABELS.get(y, y))
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    if norm is not None and colorbar:
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=LABELS.get(color, color), shrink=0.85)
    ax.set_title(f"{_short(y)} vs {_short(x)}" + (f"\ncolor: {_short(color)}" if color else ""),
                 fontsize="medium")
    return fig


def pareto_panels(groups, keys: Sequence[str] = DEFAULT_FRONT_KEYS, axes: Sequence[Axes] | None = None,
                  rtol: float = 0.0, annotate: bool = False) -> Figure:
    """The three-way trade-off of ``keys`` (a, b, c) as three panels: b vs a, c vs a, c vs b.

    Each panel colors the points by the remaining key and rings the Pareto front of all three
    (default keys: max deviation, min condition number, Monte Carlo across-path RMS).
    """
    if len(keys) != 3:
        raise DynshapeError(f"pareto_panels needs three keys, got {len(keys)}")
    a, b, c = keys
    fig, axs = new_axes_grid(axes, 3, (17.0, 5.0))
    for ax, (xk, yk, ck) in zip(axs, ((b, a, c), (b, c, a), (a, c, b))):
        pareto(groups, x=xk, y=yk, color=ck, ax=ax, front_keys=keys, rtol=rtol, annotate=annotate)
        if xk == "max_deviation_deg":
            _maybe_log(ax, np.concatenate([_values(r, xk) for _, r, _ in _groups(groups)]), "x")
    return fig


# --- trends ---------------------------------------------------------------------------------------

def trends(groups, keys: Sequence[str] = ("max_deviation_deg", "min_condition_number", "across_gain",
                                          "across_rms_m"),
           axes: Sequence[Axes] | None = None) -> Figure:
    """Each figure in ``keys`` against the swept weight (log scale), one panel per figure."""
    data = _groups(groups)
    fig, axs = new_axes_grid(axes, len(keys), (4.2 * len(keys), 3.8))
    swept = sorted({k for _, _, k in data})
    for ax, key in zip(axs, keys):
        for g, (label, recs, _) in enumerate(data):
            w = np.array([r.get("value", np.nan) for r in recs], float)
            (line,) = ax.plot(w, _values(recs, key), "-" + _MARKERS[g % len(_MARKERS)], ms=4, label=label)
            line.set_gid("trend")
        ax.set_xscale("log")
        _maybe_log(ax, np.concatenate([_values(r, key) for _, r, _ in data]), "y")
        ax.set_xlabel(" / ".join(swept))
        ax.set_ylabel(LABELS.get(key, key))
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.set_title(_short(key), fontsize="medium")
    axs[0].legend(loc="best", fontsize="small")
    return fig


# --- what the weights do to the postures ----------------------------------------------------------

def _plans(plans) -> list[tuple[str, PlanResult]]:
    items = list(plans.items()) if isinstance(plans, Mapping) else [(p.planner, p) for p in plans]
    if not items:
        raise DynshapeError("no plans to draw")
    for label, p in items:
        if not isinstance(p, PlanResult):
            raise DynshapeError(f"plan {label!r} is a {type(p).__name__}, not a PlanResult")
    return items


def postures(problem: Problem, plans: Mapping[str, PlanResult], axes: Sequence[Axes] | None = None,
             ncols: int = 3, scale: float | None = None) -> Figure:
    """The postures at the path points with their ``u_max``, one panel per plan (label -> plan).

    Each panel is :func:`dynshape.phase_postures` (knots panel) titled with the plan's label,
    its max deviation and min condition number.
    """
    items = _plans(plans)
    nrows = math.ceil(len(items) / ncols)
    fig, axs = new_axes_grid(axes, len(items), (5.0 * min(ncols, len(items)), 4.6 * nrows), nrows=nrows)
    for ax, (label, res) in zip(axs, items):
        if not res.knots:
            raise DynshapeError(f"plan {label!r} has no postures to draw ({res.message})")
        phase_postures(res, problem, ax=ax, scale=scale)
        ax.set_title(f"{label}\nmax dev {res.max_deviation_deg:.2g} deg, min c {res.min_condition_number:.3g}",
                     fontsize="medium")
    return fig


def joint_paths(plans: Mapping[str, PlanResult], axes: Sequence[Axes] | None = None) -> Figure:
    """Joint angles over the motion for several plans, one panel per joint, knots marked."""
    items = _plans(plans)
    for label, res in items:
        if res.trajectory is None:
            raise DynshapeError(f"plan {label!r} has no trajectory to draw ({res.message})")
    n = items[0][1].trajectory.robot.n
    fig, axs = new_axes_grid(axes, n, (3.6 * n, 3.4))
    names = items[0][1].trajectory.robot.joint_names
    for j, ax in enumerate(axs):
        for g, (label, res) in enumerate(items):
            traj = res.trajectory
            (line,) = ax.plot(traj.t, np.rad2deg(traj.q[:, j]), lw=1.5, color=f"C{g % 10}", label=label)
            line.set_gid("joint")
            ax.plot([k.t for k in res.knots], [np.rad2deg(k.q[j]) for k in res.knots], "o", ms=3.5,
                    mfc="white", color=line.get_color())
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"joint {j + 1} angle [deg]")
        ax.set_title(f"joint {j + 1} ({names[j]})", fontsize="medium")
        ax.grid(True, lw=0.4, alpha=0.5)
    axs[0].legend(loc="best", fontsize="x-small")
    return fig
