"""``dynshape.plan``: plan with any planner, then post-check the result with Pinocchio."""

from __future__ import annotations

from dynshape.evaluate.baseline import baseline_figures
from dynshape.evaluate.check import attach_check
from dynshape.planners import PlanResult
from dynshape.planners import plan as plan_raw
from dynshape.task.problem import Problem

__all__ = ["plan"]


def plan(problem: Problem, planner: str = "randomized", seed: int = 0, check: bool = True,
         check_baseline: bool | None = None, **options) -> PlanResult:
    """Plan a motion for ``problem`` and post-check it.

    Parameters
    ----------
    problem : Problem
    planner : {"randomized", "quintic", "nlp"}
    seed : int
        Seeds every random choice (random search, multi-start).
    check : bool
        Attach :func:`~dynshape.evaluate.check.post_check` (default True). A plan that fails it
        has code ``CHECK_FAILED`` and the failure in ``status``.
    check_baseline : bool, optional
        Also plan with the randomized baseline and put its figures beside the check (default:
        only for the NLP).
    **options
        Planner options (override the problem file's ``[planner.NAME]``).
    """
    result = plan_raw(problem, planner=planner, seed=seed, **options)
    if check:
        baseline = (planner == "nlp") if check_baseline is None else check_baseline
        attach_check(problem, result, baseline_figures(problem, seed) if baseline and result.trajectory else None)
    return result
