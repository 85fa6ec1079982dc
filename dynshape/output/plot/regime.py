"""Figures of the closed loop: where shaping helps (:mod:`dynshape.studies.regime`), error histories.

Gids: ``"predicted"`` (prediction lines), ``"monte_carlo"`` (Monte Carlo markers).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from dynshape.errors import DynshapeError
from dynshape.output.plot.common import new_axes, new_axes_row

if TYPE_CHECKING:
    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.evaluate.prediction import Prediction
    from dynshape.studies.regime import RegimeStudy

__all__ = ["regime", "error_histories"]

_STYLE = {"open loop": "-", "inertia": "-", "equal": "--"}


def regime(study: RegimeStudy, axes: Sequence[Axes] | None = None) -> Figure:
    """Across-path RMS ratio plan / reference against noise (open loop) and bandwidth (PD).

    Lines: the linearized prediction; markers: Monte Carlo spot checks (same draws for all plans).
    """
    plans = [p for p in dict.fromkeys(r["plan"] for r in study.records) if p != study.reference]
    if not plans:
        raise DynshapeError("regime figure: the study has no plan besides the reference")
    fig, (ax_n, ax_w) = new_axes_row(axes, 2, figsize=(11.0, 4.2))
    for i, plan in enumerate(plans):
        color = f"C{i % 10}"
        for ax, axis, modes in ((ax_n, "noise", ("open loop",)), (ax_w, "bandwidth", ("inertia", "equal"))):
            for mode in modes:
                rows = study.rows(axis, mode, plan)
                if not rows:
                    continue
                x = np.array([r["value"] for r in rows])
                (line,) = ax.plot(x, [r["predicted_ratio"] for r in rows], _STYLE[mode], color=color,
                                  label=f"{plan}, {mode} (prediction)")
                line.set_gid("predicted")
                mc = np.array([r["mc_ratio"] for r in rows], float)
                ok = np.isfinite(mc)
                if ok.any():
                    (pts,) = ax.plot(x[ok], mc[ok], "o" if mode != "equal" else "s", color=color, mfc="white",
                                     label=f"{plan}, {mode} (Monte Carlo, {study.trials} trials)")
                    pts.set_gid("monte_carlo")
    variance = float(np.mean(study.problem.disturbance.variance))
    ax_n.set_xscale("log")
    ax_n.set_xlabel(f"noise variance / {variance:g} N$^2$m$^2$ (open loop)")
    ax_w.set_xscale("log")
    ws = sorted({r["value"] for r in study.records if r["axis"] == "bandwidth"})
    if ws:
        ax_w.set_xticks(ws, [f"{w:g}" for w in ws])
        ax_w.xaxis.set_minor_formatter(NullFormatter())
    ax_w.set_xlabel("PD bandwidth $\\omega$ [rad/s]")
    for ax, title in ((ax_n, "open loop: the linear regime ends with the benefit"),
                      (ax_w, "closed loop (joint PD): the gain structure decides")):
        ax.axhline(1.0, color="0.5", lw=0.8)
        ax.set_ylabel(f"across-path RMS / {study.reference}'s")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, lw=0.4, alpha=0.5)
        ax.legend(loc="best", fontsize="x-small")
        ax.set_title(title, fontsize="medium")
    return fig


def error_histories(predictions: Mapping[str, Prediction], simulations: Mapping[str, SimulationResult] | None = None,
                    ax: Axes | None = None) -> Figure:
    """Across-path standard deviation over time: prediction (lines) and Monte Carlo (dots), mm."""
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    for i, (label, pred) in enumerate(predictions.items()):
        color = f"C{i % 10}"
        (line,) = ax.plot(pred.t, 1e3 * np.sqrt(pred.across_mean ** 2 + pred.across_var), color=color,
                          label=f"{label}: prediction")
        line.set_gid("predicted")
        sim = (simulations or {}).get(label)
        if sim is not None:
            step = max(1, sim.t.size // 60)
            rms = 1e3 * np.sqrt(np.mean(sim.across ** 2, axis=0))
            (pts,) = ax.plot(sim.t[::step], rms[::step], ".", color=color, label=f"{label}: Monte Carlo")
            pts.set_gid("monte_carlo")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("across-path RMS [mm]")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    ax.set_title("across-path error over the motion", fontsize="medium")
    return fig
