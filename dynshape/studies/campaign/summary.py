"""The summary of a campaign: mean and spread over seeds per problem x planner x variant."""

from __future__ import annotations

import math
import statistics
from collections.abc import Iterable, Mapping
from typing import Any

from dynshape.tables import format_table, mm

__all__ = ["SUMMARY_COLUMNS", "summarize", "format_summary", "finite"]

#: Columns of ``summary.csv``, in order.
SUMMARY_COLUMNS: tuple[str, ...] = (
    "problem", "planner", "variant", "controller", "runs", "ok", "errors",
    "across_rms_mm", "across_rms_mm_std", "along_rms_mm", "along_rms_mm_std",
    "predicted_across_rms_mm", "predicted_along_rms_mm",
    "max_deviation_deg", "min_condition_number", "nominal_path_error_mm", "solve_time_s")


def finite(values: Iterable[Any]) -> list[float]:
    """The finite numbers among ``values`` (CSV strings included; empty cells and None skipped)."""
    out = []
    for v in values:
        if v is None or v == "":
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(x):
            out.append(x)
    return out


def _mean(values: Iterable[Any]) -> float | None:
    v = finite(values)
    return statistics.fmean(v) if v else None


def _std(values: Iterable[Any]) -> float | None:
    v = finite(values)
    return statistics.stdev(v) if len(v) > 1 else None


def _ok(value: Any) -> bool:
    return value is True or value == "True"


def summarize(rows: Iterable[Mapping[str, Any]]) -> list[dict]:
    """One entry per problem x planner x variant x controller (first-seen order): runs, successes,
    errors, and the mean (standard deviation) over seeds of the errors, mm, and plan figures.

    ``rows`` are rows of ``results.csv`` (as written, or read back as strings).
    """
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["problem"], row["planner"], row["variant"], row["controller"]), []).append(row)
    out = []
    for (problem, planner, variant, controller), rs in groups.items():
        def col(name: str, rs=rs) -> list:
            return [r.get(name) for r in rs]

        path_errors = finite(col("nominal_path_error_m"))
        out.append({
            "problem": problem, "planner": planner, "variant": variant, "controller": controller,
            "runs": len(rs), "ok": sum(1 for r in rs if _ok(r.get("success"))),
            "errors": sum(1 for r in rs if r.get("error")),
            "across_rms_mm": mm(_mean(col("across_rms_m"))), "across_rms_mm_std": mm(_std(col("across_rms_m"))),
            "along_rms_mm": mm(_mean(col("along_rms_m"))), "along_rms_mm_std": mm(_std(col("along_rms_m"))),
            "predicted_across_rms_mm": mm(_mean(col("predicted_across_rms_m"))),
            "predicted_along_rms_mm": mm(_mean(col("predicted_along_rms_m"))),
            "max_deviation_deg": _mean(col("max_deviation_deg")),
            "min_condition_number": _mean(col("min_condition_number")),
            "nominal_path_error_mm": mm(max(path_errors)) if path_errors else None,
            "solve_time_s": _mean(col("solve_time_s")),
        })
    return out


def _ok_cell(entry: Mapping[str, Any]) -> str:
    return f"{entry['ok']}/{entry['runs']}" + (f" ({entry['errors']} err)" if entry["errors"] else "")


def format_summary(summary: Iterable[Mapping[str, Any]]) -> str:
    """A plain-text table of :func:`summarize`."""
    rows = [{**s, "ok_runs": _ok_cell(s)} for s in summary]
    return format_table(rows, [
        ("problem", "problem", "{}"), ("planner", "planner", "{}"), ("variant", "variant", "{}"),
        ("controller", "controller", "{}"), ("ok_runs", "ok", "{}"),
        ("predicted_across_rms_mm", "pred across mm", "{:.4f}"), ("across_rms_mm", "MC across mm", "{:.4f}"),
        ("predicted_along_rms_mm", "pred along mm", "{:.4f}"), ("along_rms_mm", "MC along mm", "{:.4f}"),
        ("max_deviation_deg", "max dev deg", "{:.2e}"), ("min_condition_number", "min cond", "{:.3f}"),
        ("nominal_path_error_mm", "path err mm", "{:.2e}"), ("solve_time_s", "solve s", "{:.3f}")])
