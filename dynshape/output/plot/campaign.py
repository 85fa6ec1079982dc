"""The figure of a campaign: across and along RMS by planner and controller, problems on the x axis."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from matplotlib.figure import Figure

from dynshape.studies.campaign.summary import finite

__all__ = ["campaign_rms"]


def _label(planner: str, variant: str, controller: str, one_variant: bool) -> str:
    label = planner if one_variant else f"{planner} / {variant}"
    return f"{label} [{'open loop' if controller == 'none' else controller}]"


def campaign_rms(rows: Sequence[Mapping[str, Any]], title: str | None = None) -> Figure:
    """Across- and along-path RMS (mm) of a campaign's runs, one series per planner x variant
    (its controller in the label), the problems (seams) on the x axis.

    Filled markers: the Monte Carlo RMS, mean over seeds with min-max bars; hollow markers: the
    linearized prediction (mean over seeds). A panel spanning more than a factor 30 is drawn on
    a log scale.

    Parameters
    ----------
    rows : sequence of mapping
        Rows of ``results.csv`` (as written, or read back as strings).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    problems = list(dict.fromkeys(r["problem"] for r in rows))
    series = list(dict.fromkeys((r["planner"], r["variant"], r["controller"]) for r in rows))
    fig = Figure(figsize=(max(6.0, 1.3 * len(problems) + 4.0), 6.5 + 0.25 * ((len(series) + 2) // 3)),
                 layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / max(1, len(series))
    one_variant = len({s[1] for s in series}) == 1
    colors = [f"C{j % 10}" for j in range(len(series))]
    for j, key in enumerate(series):
        for ax, name in zip(axes, ("across", "along")):
            xs, ys, lo, hi, px, py = [], [], [], [], [], []
            for i, problem in enumerate(problems):
                group = [r for r in rows if (r["problem"], r["planner"], r["variant"], r["controller"]) == (problem, *key)]
                x = i - 0.4 + width * (j + 0.5)
                mc = [1e3 * v for v in finite(r.get(f"{name}_rms_m") for r in group)]
                if mc:
                    m = sum(mc) / len(mc)
                    xs.append(x)
                    ys.append(m)
                    lo.append(m - min(mc))
                    hi.append(max(mc) - m)
                pred = [1e3 * v for v in finite(r.get(f"predicted_{name}_rms_m") for r in group)]
                if pred:
                    px.append(x)
                    py.append(sum(pred) / len(pred))
            if xs:
                ax.errorbar(xs, ys, yerr=[lo, hi], fmt="o", capsize=3, color=colors[j],
                            label=_label(*key, one_variant) if ax is axes[0] else None)
            if py:
                ax.plot(px, py, "o", mfc="none", ms=9, color=colors[j])
    for ax in axes:
        values = [v for line in ax.get_lines() for v in line.get_ydata() if v > 0]
        if values and max(values) > 30 * min(values):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("across-path RMS [mm]")
    axes[1].set_ylabel("along-path RMS [mm]")
    axes[1].set_xticks(range(len(problems)), problems, rotation=20 if len(problems) > 4 else 0)
    axes[1].set_xlabel("problem (seam)")
    if series:  # below the axes: markers of many series would hide behind a legend inside
        fig.legend(loc="outside lower center", fontsize="small", ncols=min(3, len(series)),
                   title="filled: Monte Carlo, hollow: predicted", title_fontsize="small")
    fig.suptitle(title or "Across / along RMS by planner and controller (mean over seeds, min-max bars)")
    return fig
