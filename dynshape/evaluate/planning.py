"""``dynshape.plan``: plan with any planner, then post-check the result with Pinocchio."""

from __future__ import annotations

import time

from dynshape.evaluate.baseline import BaselineJob, baseline_record, default_budget, store_baseline
from dynshape.evaluate.check import attach_check
from dynshape.planners import PlanResult
from dynshape.planners import run_planner
from dynshape.task.problem import Problem

__all__ = ["plan"]


def plan(problem: Problem, planner: str = "randomized", seed: int = 0, check: bool = True,
         check_baseline: bool | None = None, baseline_budget_s: float | None = None, **options) -> PlanResult:
    """Plan a motion for ``problem`` and post-check it.

    Parameters
    ----------
    problem : Problem
    planner : {"randomized", "quintic", "nlp"}
    seed : int
        Seeds every random choice (random search, multi-start).
    check : bool
        Attach :func:`~dynshape.evaluate.check.post_check` (default True). A plan that fails it
        has status ``CHECK_FAILED`` and the failure in ``message``.
    check_baseline : bool, optional
        Also plan with the randomized baseline (same seed) and put its figures beside the check
        (default: only for the NLP). It comes from the disk cache when it is there, else it runs
        concurrently with the plan (:mod:`dynshape.evaluate.baseline`).
    baseline_budget_s : float, optional
        Longest wait for an uncached baseline once the plan is done, s (default: as long as the
        plan took, at least 0.5 s; ``math.inf``: until it is done). The wait happens when
        ``check.baseline`` is first read, not inside this call (which returns once the plan is
        post-checked), and only for what is left of the budget then. A baseline that misses it
        is reported as pending (or cut short) in ``check.baseline["source"]``; the Pinocchio
        checks of the plan itself always run.
    **options
        Planner options (override the problem file's ``[planner.NAME]``).
    """
    baseline = check and ((planner == "nlp") if check_baseline is None else bool(check_baseline))
    # Started first: a baseline that is not cached runs in a child process while we plan.
    job = BaselineJob(problem, seed) if baseline else None
    t0 = time.perf_counter()
    result = run_planner(problem, planner=planner, seed=seed, **options)
    elapsed = time.perf_counter() - t0
    if check:
        figures = None
        if job is not None and result.trajectory is not None:
            budget = default_budget(elapsed) if baseline_budget_s is None else float(baseline_budget_s)
            # Collected when check.baseline is first read, within the budget counted from now.
            figures = job.collector(max(budget, 0.0))
        attach_check(problem, result, figures)
        if planner == "randomized" and not options:
            # Every randomized plan of the problem's own options is a baseline for later plans.
            store_baseline(problem, seed, baseline_record(result))
    return result
