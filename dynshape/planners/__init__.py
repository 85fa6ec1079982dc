"""Planners: ``plan(problem, planner, seed, **options)`` dispatches to one of them.

* ``"randomized"``: the paper's three-phase random search (:mod:`.randomized`);
* ``"quintic"``: the paper's comparison trajectory, minimum-norm resolved-rate IK along the
  path under the problem's time law (:mod:`.quintic`);
* ``"nlp"``: the CasADi/Ipopt program (:mod:`.nlp`), imported on first use.
"""

from __future__ import annotations

from collections.abc import Callable

from dynshape.errors import DynshapeError
from dynshape.task.problem import Problem
from dynshape.planners.result import Knot, PlanResult
from dynshape.planners.resolved_rate import plan_quintic
from dynshape.planners.randomized import plan_randomized

__all__ = ["Knot", "PlanResult", "plan", "PLANNERS", "get_planner_function"]


def _nlp(problem: Problem, seed: int = 0, **options) -> PlanResult:
    try:
        from dynshape.planners.nlp import plan_nlp
    except ModuleNotFoundError as exc:
        if exc.name not in (f"{__name__}.nlp", f"{__name__}.nlp.planner"):
            raise
        raise DynshapeError("the NLP planner is not available (dynshape/planners/nlp is missing)") from None
    return plan_nlp(problem, seed=seed, **options)


PLANNERS: dict[str, Callable[..., PlanResult]] = {
    "randomized": plan_randomized,
    "quintic": plan_quintic,
    "nlp": _nlp,
}


def get_planner_function(name: str) -> Callable[..., PlanResult]:
    """The planner function registered as ``name``; DynshapeError listing the names otherwise."""
    if not isinstance(name, str) or name not in PLANNERS:
        raise DynshapeError(f"unknown planner {name!r} (available: {', '.join(PLANNERS)})")
    return PLANNERS[name]


def plan(problem: Problem, planner: str = "randomized", seed: int = 0, **options) -> PlanResult:
    """Plan ``problem`` with ``planner``.

    Options come from the problem file's ``[planner.<name>]`` section, updated by ``**options``.

    Returns
    -------
    PlanResult
        Planning failures are ``success=False`` with a status line, not exceptions.

    Raises
    ------
    DynshapeError
        Unknown planner name; ProblemError for unknown or ill-typed options.
    """
    fn = get_planner_function(planner)
    opts = problem.options(planner)
    opts.update(options)
    return fn(problem, seed=seed, **opts)
