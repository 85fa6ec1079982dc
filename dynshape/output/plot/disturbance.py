"""Figure of the predicted across-path error by disturbance: white noise, joint friction, model error.

Gids: ``"part:NAME"`` on each bar segment (``noise``, ``friction``, ``model``), ``"monte_carlo"``
on the Monte Carlo markers.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from dynshape.errors import DynshapeError
from dynshape.output.plot.common import new_axes_row

if TYPE_CHECKING:
    from dynshape.evaluate.monte_carlo import SimulationResult
    from dynshape.evaluate.prediction import Prediction

__all__ = ["disturbance_parts", "PARTS"]

#: The segments of each bar, bottom to top, with their colors.
PARTS = (("noise", "tab:blue"), ("friction", "tab:orange"), ("model", "tab:green"))


def _segments(prediction: Prediction) -> tuple[float, dict[str, float]]:
    """The predicted across RMS (m) and each part's share of it, m: the bar's height is the total
    and its segments split it in the proportion of the parts' mean squares (the signed cross term
    shared out in the same proportion)."""
    total = prediction.across_rms_m
    rms = prediction.disturbance_rms_m("across")
    if rms is None:  # white noise only
        return total, {"noise": total, "friction": 0.0, "model": 0.0}
    ms = {name: rms[name] ** 2 for name, _ in PARTS}
    whole = sum(ms.values())
    return total, {name: (total * v / whole if whole > 0 else 0.0) for name, v in ms.items()}


def disturbance_parts(cells: Mapping[str, Mapping[str, Prediction]],
                      simulations: Mapping[str, Mapping[str, SimulationResult]] | None = None,
                      axes: Sequence[Axes] | None = None) -> Figure:
    """Predicted across-path RMS by disturbance part, one panel per cell, one bar per planner.

    Parameters
    ----------
    cells : mapping
        Cell name -> planner -> :class:`~dynshape.evaluate.prediction.Prediction` (as
        ``ComparisonResult.predictions``). Each bar's height is the predicted across RMS, mm;
        its segments the white noise, the friction (bias and spread) and the model error, in
        the proportion of their mean squares.
    simulations : mapping, optional
        Cell name -> planner -> :class:`~dynshape.evaluate.monte_carlo.SimulationResult`: the
        Monte Carlo's across RMS as a marker on each bar.
    axes : sequence of Axes, optional
        One per cell.
    """
    cells = {name: {k: v for k, v in plans.items() if v is not None} for name, plans in cells.items()}
    if not cells or not any(cells.values()):
        raise DynshapeError("disturbance-parts figure: no predictions")
    fig, axs = new_axes_row(axes, len(cells), figsize=(3.6 * len(cells) + 1.0, 3.8))
    for ax, (cell, plans) in zip(axs, cells.items()):
        names = list(plans)
        x = np.arange(len(names))
        bottom = np.zeros(len(names))
        for part, color in PARTS:
            heights = np.array([_segments(plans[p])[1][part] for p in names]) * 1e3
            bars = ax.bar(x, heights, 0.6, bottom=bottom, color=color, label=part)
            for b in bars:
                b.set_gid(f"part:{part}")
            bottom += heights
        sims = (simulations or {}).get(cell) or {}
        mc = [(i, sims[p].across_rms_m * 1e3) for i, p in enumerate(names) if sims.get(p) is not None]
        if mc:
            ax.plot(*zip(*mc), "kD", ms=5, label="Monte Carlo", gid="monte_carlo")
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.set_title(cell)
        ax.set_ylabel("across-path RMS, mm")
        ax.set_ylim(0.0, 1.15 * max(bottom.max(), max((v for _, v in mc), default=0.0)))
    axs[0].legend(loc="upper right", fontsize="small")
    return fig
