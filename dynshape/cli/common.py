"""Helpers shared by the command modules."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.task import Problem, default_problem_path, load_problem

__all__ = ["load", "vec", "figure_path", "sibling", "positive_int"]


def load(path: str | None) -> Problem:
    """The problem file ``path``, or the built-in default problem."""
    return load_problem(default_problem_path() if path is None else path)


def vec(v: np.ndarray, fmt: str = ".4f") -> str:
    """``(x, y, ...)`` text of a vector."""
    return "(" + ", ".join(format(float(x), fmt) for x in np.atleast_1d(v)) + ")"


def figure_path(path: str) -> FsPath:
    """``--out`` for a figure: a .png, .pdf or .svg file name."""
    out = FsPath(path)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise DynshapeError(f"--out {path}: expected a .png (or .pdf / .svg) file name")
    return out


def sibling(path: FsPath, tag: str) -> FsPath:
    """``dir/name-tag.ext`` next to ``dir/name.ext``."""
    return path.with_name(f"{path.stem}-{tag}{path.suffix}")


def positive_int(option: str, value: int | None) -> int | None:
    """``value`` unless it is below 1 (one-line error naming ``option``)."""
    if value is not None and value < 1:
        raise DynshapeError(f"{option} must be >= 1, got {value}")
    return value
