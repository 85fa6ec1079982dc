"""The paper's randomized planner as the baseline every plan is compared with.

The design asks that each plan be put side by side with the paper's method on the same task:
:func:`baseline_figures` plans with ``"randomized"`` and measures the plan with the post-check's
figures (:func:`dynshape.evaluate.check.trajectory_figures`).
"""

from __future__ import annotations

from dynshape.evaluate.check import trajectory_figures
from dynshape.planners import plan as plan_raw
from dynshape.task.problem import Problem

__all__ = ["baseline_figures"]


def baseline_figures(problem: Problem, seed: int = 0) -> dict:
    """The randomized planner's outcome and Pinocchio figures on ``problem`` (JSON-ready)."""
    rnd = plan_raw(problem, planner="randomized", seed=seed)
    base = {"planner": "randomized", "success": rnd.success, "code": rnd.code.value, "status": rnd.status,
            "solve_time_s": rnd.solve_time_s}
    if rnd.trajectory is not None:
        base.update(trajectory_figures(problem, rnd))
    return base
