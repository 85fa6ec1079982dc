"""Pareto fronts and tables of study records (dicts of figures, one per plan).

:func:`pareto_front` picks the records that no other record beats in every one of the chosen
figures (by default: smallest max deviation, largest min condition number, smallest Monte Carlo
across-path RMS); :func:`records_table` prints records (lengths in mm).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.tables import format_table

__all__ = ["SENSE", "DEFAULT_FRONT_KEYS", "pareto_front", "records_table", "as_float"]

#: Whether a smaller ("min") or larger ("max") value of a record's figure is better.
SENSE = {
    "max_deviation_deg": "min",
    "min_condition_number": "max",
    "across_rms_m": "min",
    "across_max_m": "min",
    "along_rms_m": "min",
    "across_gain": "min",
    "nominal_path_error_m": "min",
    "max_torque_ratio": "min",
    "solve_time_s": "min",
    "cost": "min",
}
DEFAULT_FRONT_KEYS = ("max_deviation_deg", "min_condition_number", "across_rms_m")

_TABLE_COLUMNS = ("label", "value", "success", "max_deviation_deg", "min_condition_number",
                  "across_gain", "across_rms_m", "across_max_m", "solve_time_s", "ipopt_iterations")
_HEAD = {"label": "sweep", "value": "weight", "success": "ok", "max_deviation_deg": "max dev deg",
         "min_condition_number": "min cond", "across_gain": "across gain", "across_rms_m": "across rms mm",
         "across_max_m": "across max mm", "along_rms_m": "along rms mm", "solve_time_s": "solve s",
         "ipopt_iterations": "iter", "nominal_path_error_m": "path err mm",
         "max_torque_ratio": "torque ratio", "cost": "cost", "index": "#"}


# --- Pareto front ---------------------------------------------------------------------------------

def as_float(v) -> float:
    if v is None or isinstance(v, (bool, np.bool_)):
        return float("nan") if v is None else float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _senses(keys: Sequence[str] | Mapping[str, str]) -> list[tuple[str, float]]:
    items = keys.items() if isinstance(keys, Mapping) else ((k, SENSE.get(k)) for k in keys)
    out = []
    for k, sense in items:
        if sense not in ("min", "max"):
            raise DynshapeError(f"pareto_front: say whether '{k}' is to be minimized or maximized "
                                f"(pass {{'{k}': 'min'}} or {{'{k}': 'max'}})")
        out.append((k, 1.0 if sense == "min" else -1.0))
    if not out:
        raise DynshapeError("pareto_front needs at least one key")
    return out


def pareto_front(records: Sequence[Mapping], keys: Sequence[str] | Mapping[str, str] = DEFAULT_FRONT_KEYS,
                 rtol: float = 0.0, include_failed: bool = False) -> list[int]:
    """Indices of the non-dominated records, sorted by the first key (best first).

    Parameters
    ----------
    records : sequence of dict
        E.g. ``sweep.records`` or the records of several sweeps concatenated.
    keys : sequence of str, or mapping name -> "min" / "max"
        The figures to trade; names of :data:`SENSE` know their sense.
    rtol : float
        Relative tolerance: differences below ``rtol * |value|`` count as ties. Along a sweep the
        figures often change in the fourth digit only; ``rtol = 0.01`` keeps the points that
        trade at least 1 %.
    include_failed : bool
        Also consider records whose ``success`` is False (default: only successful ones).

    Record ``a`` dominates ``b`` when, in every key, ``a`` is no worse than ``b`` by more than
    the tolerance and, in at least one key, better by more than it. Records with a missing or
    NaN value of a key are left out; records tied in every key are all kept.
    """
    if not (math.isfinite(rtol) and rtol >= 0):
        raise DynshapeError(f"pareto_front: rtol must be a number >= 0, got {rtol!r}")
    senses = _senses(keys)
    rows, idx = [], []
    for i, rec in enumerate(records):
        if not include_failed and not rec.get("success", True):
            continue
        vals = [s * as_float(rec.get(k)) for k, s in senses]
        if all(math.isfinite(v) for v in vals):
            rows.append(vals)
            idx.append(i)
    if not rows:
        return []
    F = np.array(rows)
    keep = []
    for a in range(len(F)):
        tol = rtol * np.abs(F[a])
        no_worse = np.all(F <= F[a] + tol, axis=1)
        better = np.any(F < F[a] - tol, axis=1)
        if not np.any(no_worse & better):
            keep.append(a)
    keep.sort(key=lambda a: tuple(F[a]))
    return [idx[a] for a in keep]


def _record_cell(col: str):
    """Formatter of one record column: lengths (``*_m``) in mm, counts as integers."""
    def cell(v) -> str:
        if col in ("label", "status", "swept", "objective", "warm_start"):
            return str(v)
        if col == "success":
            return "yes" if v else "NO"
        x = as_float(v)
        if not math.isfinite(x):
            return "-"
        if col.endswith("_m"):
            return f"{x * 1e3:.4g}"
        if col in ("index", "ipopt_iterations", "starts"):
            return str(int(x))
        if col == "max_deviation_deg":
            return f"{x:.3g}"
        return f"{x:.4g}"

    return cell


def records_table(records: Sequence[Mapping], columns: Sequence[str] = _TABLE_COLUMNS) -> str:
    """A plain-text table of records; lengths in mm, NaN as ``-``."""
    # Missing values go through the formatter too (a success column must say NO, not '-').
    rows = [{c: r.get(c, float("nan")) for c in columns} for r in records]
    return format_table(rows, [(c, _HEAD.get(c, c), _record_cell(c)) for c in columns])
