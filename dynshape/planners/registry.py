"""The planners by name: ``"randomized"``, ``"quintic"``, ``"nlp"`` (names and options: task.options).

* ``"randomized"``: the paper's three-phase random search (:mod:`.randomized`);
* ``"quintic"``: the paper's comparison trajectory, minimum-norm resolved-rate IK along the
  path under the problem's time law (:mod:`.resolved_rate`);
* ``"nlp"``: the CasADi/Ipopt program (:mod:`.nlp`), imported on first use (building CasADi
  functions is not free, and the other planners do not need it).
"""

from __future__ import annotations

from collections.abc import Callable

from dynshape.errors import DynshapeError
from dynshape.planners.result import PlanResult
from dynshape.task.options import PLANNER_NAMES, check_options
from dynshape.task.problem import Problem

__all__ = ["run_planner", "planner_function", "PLANNER_NAMES"]


def planner_function(name: str) -> Callable[..., PlanResult]:
    """The function planning with ``name``; DynshapeError listing the names otherwise."""
    if not isinstance(name, str) or name not in PLANNER_NAMES:
        raise DynshapeError(f"unknown planner {name!r} (available: {', '.join(PLANNER_NAMES)})")
    if name == "randomized":
        from dynshape.planners.randomized import plan_randomized
        return plan_randomized
    if name == "quintic":
        from dynshape.planners.resolved_rate import plan_resolved_rate
        return plan_resolved_rate
    from dynshape.planners.nlp import plan_nlp
    return plan_nlp


def run_planner(problem: Problem, planner: str = "randomized", seed: int = 0, **options) -> PlanResult:
    """Run the planner ``planner`` on ``problem``, without the post-check (:func:`dynshape.plan` adds it).

    Options come from the problem file's ``[planner.<name>]`` section, updated by ``**options``,
    and are checked against the registry (:mod:`dynshape.task.options`).

    Returns
    -------
    PlanResult
        Planning failures are results with a :class:`~dynshape.planners.result.Status` and
        a one-line message, not exceptions.

    Raises
    ------
    DynshapeError
        Unknown planner name; ProblemError for unknown or ill-typed options.
    """
    fn = planner_function(planner)
    if isinstance(seed, bool) or not isinstance(seed, int) and not hasattr(seed, "__index__"):
        raise DynshapeError(f"seed must be an integer, got {seed!r}")
    opts = problem.options(planner)
    opts.update(options)
    return fn(problem, seed=int(seed), **check_options(planner, opts))
