"""The NLP planner's entry point: the program for a problem, built once, solved per call."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.planners.nlp.program import DEFAULT_STARTS, NLPPlanner, _DEFAULTS
from dynshape.planners.result import PlanResult, Status
from dynshape.task.options import NLP_STRUCTURE, NLP_WEIGHTS, check_options
from dynshape.task.problem import Problem

__all__ = ["get_planner", "plan_nlp"]

_CACHE: "OrderedDict[tuple, NLPPlanner]" = OrderedDict()
_CACHE_SIZE = 16
_CACHE_LOCK = threading.Lock()


def get_planner(problem: Problem, **structure) -> NLPPlanner:
    """The built NLP for ``problem``'s content and these structural options (built once, then kept).

    Keyed on :attr:`Problem.fingerprint` (content, not the object), least recently used first out.
    """
    key = (problem.fingerprint, tuple(sorted(structure.items())))
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    planner = NLPPlanner(problem, **structure)
    with _CACHE_LOCK:
        planner = _CACHE.setdefault(key, planner)
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return planner


def plan_nlp(problem: Problem, seed: int = 0, **options) -> PlanResult:
    """Plan with the NLP (see the module docstring); :func:`dynshape.plan` adds the post-check.

    Options
    -------
    knots, objective, alignment, midpoints, torque_margin, verbose, max_iter, tol, graph
        Structure of the program (a change builds another one).
    w_dev, w_cond, w_smooth, w_across
        Weights (re-solve without rebuilding).
    initial : PlanResult
        Warm start from another plan's trajectory (e.g. the randomized planner's).
    starts : int
        Number of initial guesses when ``initial`` is not given (default 1: the roadmap guess;
        more starts add IK tracks spread over the self-motion, and the best solution wins).
    """
    options = check_options("nlp", options)
    structure = {k: options[k] for k in NLP_STRUCTURE if k in options}
    structure.setdefault("objective", _DEFAULTS["objective"])
    weights = {k: options[k] for k in NLP_WEIGHTS if k in options}
    t0 = time.perf_counter()
    points = problem.path.points
    unreachable = check_reachable(problem.robot, points, seed=seed)
    if unreachable:
        return PlanResult("nlp", Status.UNREACHABLE, unreachable_message(problem.robot, points, unreachable),
                          claims_path=True, solve_time_s=time.perf_counter() - t0)
    planner = get_planner(problem, **structure)
    return planner.solve(initial=options.get("initial"), seed=seed,
                         starts=int(options.get("starts") or DEFAULT_STARTS), **weights)
