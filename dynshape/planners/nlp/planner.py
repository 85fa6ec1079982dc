"""The NLP planner's entry point: the program for a problem, built once, solved per call.

Programs are kept at two levels: in memory (:func:`get_planner`, least recently used first out)
and on disk, compiled (:class:`~.program.NLPPlanner`, :mod:`dynshape.cache`), so that neither a
second call nor a second process builds the same program again.
"""

from __future__ import annotations

import math
import time

from dynshape.cache.lru import LRUCache
from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.planners.nlp.aligned import resolve_alignment
from dynshape.planners.nlp.costs import REFINE_TOL, refinement_error
from dynshape.planners.nlp.program import DEFAULT_STARTS, NLPPlanner
from dynshape.planners.result import PlanResult, Status
from dynshape.task.options import NLP_STRUCTURE, NLP_WEIGHTS, check_options, default_options
from dynshape.task.problem import Problem

__all__ = ["get_planner", "plan_nlp", "structure_of"]

_CACHE_SIZE = 16
#: Programs by problem content and structure.
_PROGRAMS: LRUCache[tuple, NLPPlanner] = LRUCache(_CACHE_SIZE)
#: The unreachable path points per problem content and seed.
_REACH: LRUCache[tuple, tuple[int, ...]] = LRUCache(4 * _CACHE_SIZE)
#: The robust measure's refinement stops at this many propagation steps per knot segment.
MAX_SUBSTEPS = 16
#: Ipopt iterations of each refinement re-solve (it starts at a converged plan of the coarser
#: measure; one that does not converge within them leaves that plan, and says so).
REFINE_MAX_ITER = 200


def get_planner(problem: Problem, **structure) -> NLPPlanner:
    """The NLP for ``problem``'s content and these structural options (built or loaded once, then kept).

    Keyed on :attr:`Problem.fingerprint` (content, not the object), least recently used first out.
    A program not in memory is loaded from the disk cache when it was compiled there, else built
    (and its compilation scheduled: :func:`dynshape.cache.compile_policy`);
    :attr:`NLPPlanner.source` says which.
    """
    key = (problem.fingerprint, tuple(sorted(structure.items())))
    return _PROGRAMS.get_or_build(key, lambda: NLPPlanner(problem, **structure))


def _unreachable(problem: Problem, seed: int) -> list[int]:
    """:func:`check_reachable` for the problem's path, once per problem content and seed."""
    bad = _REACH.get_or_build((problem.fingerprint, int(seed)), lambda: tuple(
        check_reachable(problem.robot, problem.path.points, seed=seed, orientation=problem.orientation)))
    return list(bad)


def _resolve(problem: Problem, options: dict) -> tuple[dict, dict, str]:
    """The checked options with the alignment form decided, the program's structure, the note."""
    options = check_options("nlp", options)
    # The alignment form is decided before the program is built (a note joins the status).
    options, note = resolve_alignment(problem, options)
    structure = {k: options[k] for k in NLP_STRUCTURE if k in options}
    structure.setdefault("objective", default_options("nlp")["objective"])
    return options, structure, note


def structure_of(problem: Problem, options: dict | None = None) -> dict:
    """The structural options :func:`plan_nlp` builds ``problem``'s program with (the problem
    file's ``[planner.nlp]`` updated by ``options``), for :func:`get_planner`."""
    return _resolve(problem, {**problem.options("nlp"), **(options or {})})[1]


def plan_nlp(problem: Problem, seed: int = 0, **options) -> PlanResult:
    """Plan with the NLP (see the module docstring); :func:`dynshape.plan` adds the post-check.

    Options
    -------
    knots, objective, alignment, midpoints, torque_margin, verbose, max_iter, tol, graph
        Structure of the program (a change builds another one).
    w_dev, w_cond, w_smooth, w_across
        Weights (re-solve without rebuilding).
    initial : PlanResult
        Warm start from another plan: a plan of the same program restarts Ipopt from its
        primal-dual solution, any other plan's trajectory is a cold start.
    starts : int
        Number of initial guesses when ``initial`` is not given (default 1: the roadmap guess;
        more starts add IK tracks spread over the self-motion, and the best solution wins).
    substeps : int
        The robust objective's propagation steps per knot segment. Unset, the plan is refined: solved
        with one step, then, while four times as many steps change the solution's measure by more
        than :data:`~.costs.REFINE_TOL` (:func:`~.costs.refinement_error`), solved again from it
        with enough more steps for the error, second order in the step, to fall under it (at most
        :data:`MAX_SUBSTEPS`, each re-solve at most :data:`REFINE_MAX_ITER` iterations; a plan
        that did not converge is not refined); ``result.info["robust_substeps"]`` and
        ``["refinement_error"]`` say where it stopped.
    """
    options, structure, note = _resolve(problem, options)
    weights = {k: options[k] for k in NLP_WEIGHTS if k in options}
    t0 = time.perf_counter()
    points = problem.path.points
    unreachable = _unreachable(problem, seed)
    if unreachable:
        return PlanResult("nlp", Status.UNREACHABLE, unreachable_message(problem.robot, points, unreachable),
                          claims_path=True, solve_time_s=time.perf_counter() - t0)
    refine = structure["objective"] == "robust" and structure.get("substeps") is None
    steps = int(structure.get("substeps") or 1)
    planner = get_planner(problem, **{**structure, "substeps": steps})
    result = planner.solve(initial=options.get("initial"), seed=seed,
                           starts=int(options.get("starts") or DEFAULT_STARTS), **weights)
    if refine:
        result = _refine(problem, structure, weights, seed, planner, result)
    if note:
        result.message = f"{result.message}; {note}"
    return result


def _refine(problem: Problem, structure: dict, weights: dict, seed: int, planner: NLPPlanner,
            result: PlanResult) -> PlanResult:
    """Re-solve a robust plan with more propagation steps until its measure has converged
    (:func:`plan_nlp`'s ``substeps``); the solve times and iterations are the sums."""
    steps, error = planner.substeps, math.nan
    spent, iterations = result.solve_time_s, result.solver_iterations
    while result.trajectory is not None:
        error = refinement_error(problem, result.trajectory, planner.t, steps)
        if error <= REFINE_TOL or steps >= MAX_SUBSTEPS or result.status is not Status.SOLVED:
            break
        finer_steps = min(MAX_SUBSTEPS, max(2 * steps, math.ceil(steps * math.sqrt(error / REFINE_TOL))))
        budget = min(int(structure.get("max_iter") or REFINE_MAX_ITER), REFINE_MAX_ITER)
        finer = get_planner(problem, **{**structure, "substeps": finer_steps, "max_iter": budget})
        again = finer.solve(initial=result, seed=seed, **weights)
        spent, iterations = spent + again.solve_time_s, iterations + again.solver_iterations
        if again.status is not Status.SOLVED or again.trajectory is None:
            # Keep the converged plan of the coarser measure; say what the finer one did.
            result.message = f"{result.message}; with {finer_steps} steps per segment: {again.message}"
            break
        planner, result, steps = finer, again, finer_steps
    result.solve_time_s, result.solver_iterations = spent, iterations
    result.info["robust_substeps"] = steps
    result.info["refinement_error"] = error
    return result
