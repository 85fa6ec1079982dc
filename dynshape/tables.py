"""The one plain-text table printer (comparison, sweeps, benchmarks, the command line)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

__all__ = ["format_table", "mm"]

Format = str | Callable[[Any], str]


def mm(x: float | None) -> float | None:
    """Metres to millimetres (None stays None)."""
    return None if x is None else 1e3 * x


def _cell(fmt: Format, value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if callable(fmt):
        return fmt(value)
    try:
        return fmt.format(value)
    except (TypeError, ValueError):
        return str(value)


def format_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[tuple[str, str, Format]]) -> str:
    """Right-aligned plain-text table.

    Parameters
    ----------
    rows : sequence of mapping
        One mapping per row.
    columns : sequence of (key, header, format)
        ``format`` is a ``str.format`` pattern (``"{:.3f}"``) or a callable value -> text.
        Missing, None and non-finite values print as ``-``.
    """
    heads = [h for _, h, _ in columns]
    cells = [[_cell(fmt, r.get(key)) for key, _, fmt in columns] for r in rows]
    widths = [max([len(h)] + [len(c[i]) for c in cells]) for i, h in enumerate(heads)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(heads, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    return "\n".join(lines)
