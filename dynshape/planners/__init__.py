"""Planners: ``run_planner(problem, planner, seed, **options)`` dispatches to one of them.

See :mod:`dynshape.planners.registry` for the names; every planner returns a
:class:`~dynshape.planners.result.PlanResult`.
"""

from dynshape.planners.registry import PLANNER_NAMES, planner_function, run_planner
from dynshape.planners.result import Knot, PlanResult, Status

__all__ = ["Knot", "PlanResult", "Status", "run_planner", "planner_function", "PLANNER_NAMES"]
