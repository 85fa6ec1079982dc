"""The one registry of planner names and their options.

Problem files (``[planner.NAME]`` sections), :func:`dynshape.plan`, the command line and the weight
sweeps all read it: a planner or an option exists exactly when it is listed here, with its default,
its type and what it does. Checks that need the robot (a list with one value per joint, joint
names) are done by the planner itself.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from dynshape.errors import ProblemError

__all__ = ["Option", "PLANNER_OPTIONS", "PLANNER_NAMES", "NLP_WEIGHTS", "NLP_STRUCTURE", "check_options",
           "default_options"]


@dataclass(frozen=True)
class Option:
    """One planner option.

    Attributes
    ----------
    default : Any
        Value when the option is not given (``None``: the planner derives it).
    kind : str
        ``"number"`` (finite), ``"positive"``, ``"nonnegative"``, ``"fraction"`` ([0, 1)),
        ``"integer"`` (>= ``minimum``), ``"bool"``, ``"choice"`` (one of ``choices``), ``"list"``,
        ``"object"`` (anything; API only, e.g. a previous plan).
    doc : str
        One line, with the unit.
    choices : tuple of str
    minimum : int
        For ``"integer"``.
    maximum : float
        Inclusive upper bound for ``"positive"`` (inf: none).
    """

    default: Any
    kind: str
    doc: str
    choices: tuple = ()
    minimum: int = 1
    maximum: float = math.inf


PLANNER_OPTIONS: dict[str, dict[str, Option]] = {
    "randomized": {
        "epsilon_deg": Option(0.001, "positive", "stop when the deviation angle is below this, deg (paper: 0.001)"),
        "eps_factor": Option(1.0 / 25.0, "positive", "local step = eps_factor x deviation (paper: q / 25)"),
        "i_max": Option(2000, "integer", "iterations (steps 2-5) per search before giving up"),
        "phase1_candidates": Option(1, "integer", "independent phase-1 searches per IK branch"),
        "candidates": Option(2, "integer", "independent phase-2 searches per path point"),
        "dtheta_max_deg": Option(None, "positive", "phase-2 range of the free joints around point k-1, deg "
                                 "(default: velocity limit x time between the points)"),
        "global_range_deg": Option(None, "list", "phase-1 range of the free joints, deg: [lo, hi] or one pair "
                                   "per free joint (default: their position limits)"),
        "free_joints": Option(None, "list", "the search coordinates, joint indices or names (default: first n - m)"),
        "bound_joint_steps": Option(True, "bool", "phase 2: no joint moves further than its velocity limit x the "
                                    "time between the points"),
    },
    "quintic": {
        "q0_deg": Option(None, "list", "reference posture for the start IK, deg (default: mid configuration)"),
        "dt": Option(0.002, "positive", "resolved-rate grid step, s", maximum=0.05),
    },
    "nlp": {
        "knots": Option(None, "integer", "number of knots K (default 4 (P - 1) + 1), >= the path points",
                        minimum=2),
        "objective": Option(None, "choice", "cost: the paper's criterion, the open-loop across-path variance, "
                            "the closed-loop across-path covariance under the problem's controller, or the across-path mean "
                            "square of every disturbance (noise, friction, model error) propagated along the motion "
                            "(default: robust with [disturbance.friction] or [disturbance.model]; else paper; "
                            "where gravity acts, covariance under a controller, else across)",
                            choices=("paper", "across", "covariance", "robust")),
        "alignment": Option(None, "choice", "paper objective: u_max along the path as a weighted penalty or "
                            "as a constraint (default: the constraint when an aligned posture exists at every "
                            "path point and a velocity-feasible chain of them, else the penalty; the other "
                            "objectives do not use it)", choices=("penalty", "constraint")),
        "midpoints": Option(True, "bool", "also constrain torques and velocities inside the segments"),
        "torque_margin": Option(0.0, "fraction", "fraction of the torque limit kept free"),
        "graph": Option(None, "choice", "expression graph: sx evaluates fastest, mx builds faster and is what "
                        "the cache compiles (default: mx)", choices=("sx", "mx")),
        "max_iter": Option(1000, "integer", "Ipopt iterations"),
        "tol": Option(1e-8, "positive", "Ipopt tolerance"),
        "verbose": Option(False, "bool", "let Ipopt print"),
        "w_dev": Option(100.0, "nonnegative", "weight of sum sin^2(deviation) (paper objective, penalty form)"),
        "w_cond": Option(1.0, "nonnegative", "weight of -sum log(condition number) (paper objective)"),
        "w_smooth": Option(1e-3, "nonnegative", "weight of int |qdd|^2 dt, s^3/rad^2"),
        "w_across": Option(1.0, "nonnegative", "weight of the normalized across-path variance (across and "
                           "covariance objectives)"),
        "substeps": Option(None, "integer", "robust objective: propagation steps per knot segment (default: "
                           "refined from 1 until the solution's measure is within 3 % of four times as many steps)"),
        "starts": Option(1, "integer", "initial guesses without 'initial' (1: the roadmap; more add IK tracks)"),
        "initial": Option(None, "object", "a previous plan to start from (API only)"),
    },
}

PLANNER_NAMES: tuple[str, ...] = tuple(PLANNER_OPTIONS)

#: NLP weights: program parameters, a change re-solves without rebuilding.
NLP_WEIGHTS: tuple[str, ...] = ("w_dev", "w_cond", "w_smooth", "w_across")
#: NLP options that change the program's structure: a change builds another program.
NLP_STRUCTURE: tuple[str, ...] = ("knots", "objective", "alignment", "midpoints", "torque_margin", "graph",
                                  "max_iter", "tol", "verbose", "substeps")


def _fail(planner: str, key: str, what: str, value: Any) -> ProblemError:
    return ProblemError(f"planner.{planner}.{key} must be {what}, got {type(value).__name__} {value!r}")


def _check(planner: str, key: str, opt: Option, value: Any) -> Any:
    if value is None or opt.kind == "object":
        return value
    if opt.kind == "bool":
        if not isinstance(value, bool):
            raise _fail(planner, key, "true or false", value)
        return value
    if opt.kind == "choice":
        if value not in opt.choices:
            raise ProblemError(f"planner.{planner}.{key} must be one of {', '.join(map(repr, opt.choices))}, "
                               f"got {value!r}")
        return value
    if opt.kind == "list":
        if not isinstance(value, (list, tuple)):
            raise _fail(planner, key, "a list", value)
        return value
    if opt.kind == "integer":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise _fail(planner, key, "an integer", value)
        if value < opt.minimum:
            raise _fail(planner, key, f"an integer >= {opt.minimum}", value)
        return int(value)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _fail(planner, key, "a number", value)
    value = float(value)
    bounds = {"number": (-math.inf, math.inf, "a finite number"),
              "positive": (0.0, opt.maximum, "a positive finite number" if math.isinf(opt.maximum)
                           else f"a number in (0, {opt.maximum:g}]"),
              "nonnegative": (0.0, math.inf, "a finite number >= 0"),
              "fraction": (0.0, 1.0, "a number in [0, 1)")}[opt.kind]
    lo, hi, what = bounds
    ok = math.isfinite(value) and ((value > lo if opt.kind == "positive" else value >= lo)
                                   and (value < hi if opt.kind == "fraction" else value <= hi))
    if not ok:
        raise _fail(planner, key, what, value)
    return value


def _known(planner: str) -> dict[str, Option]:
    if not isinstance(planner, str) or planner not in PLANNER_OPTIONS:
        raise ProblemError(f"unknown planner {planner!r} (available: {', '.join(PLANNER_NAMES)})")
    return PLANNER_OPTIONS[planner]


def check_options(planner: str, options: Mapping[str, Any], from_file: bool = False) -> dict[str, Any]:
    """``options`` checked against the registry (one-line ProblemError naming the key).

    ``from_file``: options that only the API can pass (a previous plan) are refused.

    Returns the given options, numbers normalized (ints for integers, floats for numbers);
    defaults are not filled in (see :func:`default_options`).
    """
    spec = _known(planner)
    out = {}
    for key, value in options.items():
        if key not in spec:
            raise ProblemError(f"unknown option 'planner.{planner}.{key}' (allowed: {', '.join(spec)})")
        if from_file and spec[key].kind == "object":
            raise ProblemError(f"planner.{planner}.{key} can only be passed from Python, not from a problem file")
        out[key] = _check(planner, key, spec[key], value)
    return out


def default_options(planner: str) -> dict[str, Any]:
    """Every option of ``planner`` at its default."""
    return {key: opt.default for key, opt in _known(planner).items()}
