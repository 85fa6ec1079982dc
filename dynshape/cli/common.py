"""Helpers shared by the command modules."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path as FsPath

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.model.control import CONTROLLERS, Tracking
from dynshape.task import Problem, default_problem_path, load_problem

__all__ = ["load", "vec", "figure_path", "sibling", "positive_int", "add_tracking_arguments", "tracking_from_args"]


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


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def add_tracking_arguments(p: argparse.ArgumentParser) -> None:
    """Options overriding the problem's ``[tracking]`` section."""
    g = p.add_argument_group("tracking controller (overrides the problem's [tracking] section)")
    g.add_argument("--controller", choices=CONTROLLERS, default=None, help="tracking controller")
    g.add_argument("--bandwidth", type=float, default=None, help="closed-loop bandwidth w, rad/s (inertia gains)")
    g.add_argument("--damping", type=float, default=None, help="damping ratio (inertia gains)")
    g.add_argument("--kp", type=_floats, default=None, metavar="K1,K2,...", help="explicit position gains, one per joint")
    g.add_argument("--kd", type=_floats, default=None, metavar="K1,K2,...", help="explicit velocity gains, one per joint")


def tracking_from_args(args: argparse.Namespace, problem: Problem) -> Tracking | None:
    """The controller the options ask for (None: the problem's own)."""
    given = {k: getattr(args, k) for k in ("controller", "bandwidth", "damping", "kp", "kd")
             if getattr(args, k, None) is not None}
    if not given:
        return None
    if "kp" in given or "kd" in given:
        given["gains"] = "explicit"
    elif "bandwidth" in given or "damping" in given:
        given["gains"] = "inertia"
    base = problem.tracking
    if base.gains == "explicit" and given.get("gains") == "inertia":
        base = replace(base, kp=None, kd=None)
    if given.get("gains") == "explicit":
        given.setdefault("kp", base.kp)
        given.setdefault("kd", base.kd)
    return replace(base, **given)
