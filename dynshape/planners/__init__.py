"""Planners: ``plan(problem, planner, seed, **options)`` dispatches to one of them.

See :mod:`dynshape.planners.registry` for the names; every planner returns a
:class:`~dynshape.planners.result.PlanResult`.
"""

from dynshape.planners.registry import PLANNER_NAMES, plan, planner_function
from dynshape.planners.result import Knot, PlanResult, Status

__all__ = ["Knot", "PlanResult", "Status", "plan", "planner_function", "PLANNER_NAMES"]
