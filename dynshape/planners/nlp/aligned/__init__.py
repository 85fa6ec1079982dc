"""Exactly aligned postures along a path, and the best velocity-feasible chain through them.

The NLP's global start for the paper objective. With the alignment held as an equality
at every path point, the NLP can only move each path-point posture along the set of *aligned*
postures (``u_max`` of N along the path tangent) while it raises ``sum log cond``, and Ipopt
converges to the chain of aligned postures nearest its start: so the start should already be the
best chain. For small redundancy that chain is found exactly:

1. **enumerate** the aligned postures at every path point (:mod:`.enumeration`, m = 2 and
   r = n - m = 1 or 2: every IK branch along a free-joint grid, the signed alignment residual
   bracketed and refined to machine precision), and keep those that keep the cell's margin
   (:func:`clear_sets`);
2. **chain** them (:mod:`.chain`): dynamic programming over the path points, maximizing
   ``sum log cond`` with velocity-feasible steps;
3. for r > 2 or a 3-D task, a budgeted **multi-start** (:mod:`.multistart`) samples the aligned
   set instead (a sample, not an enumeration).

:func:`aligned_chain` runs these for a :class:`~dynshape.task.problem.Problem`;
:func:`cached_chain` keeps the default run per problem content (a small LRU, and on disk), so that
:func:`resolve_alignment` (called before the program is built) and the initial guess
(:func:`dynshape.planners.nlp.guess.initial_guesses`) enumerate once.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from dynshape.cache.lru import LRUCache
from dynshape.errors import DynshapeError
from dynshape.measure.numeric import PostureMeasure, gravity_acts
from dynshape.planners.nlp.aligned.chain import AlignedChain, best_chain, first_break
from dynshape.planners.nlp.aligned.common import AlignedSet
from dynshape.planners.nlp.aligned.enumeration import can_enumerate, enumerate_aligned, scan_free_joints
from dynshape.planners.nlp.aligned.multistart import aligned_multistart
from dynshape.planners.nlp.aligned.chain_cache import load_outcome, store_outcome
from dynshape.task.problem import Problem

__all__ = ["AlignedChain", "AlignedSet", "ChainOutcome", "aligned_chain", "aligned_multistart", "best_chain",
           "cached_chain", "can_search", "clear_sets", "default_objective", "enumerate_aligned", "resolve_alignment",
           "scan_free_joints"]

#: The multi-start's budget when it runs by default (r > 2 or a 3-D task): starts per path point
#: and wall time for the whole path, s.
MULTISTART_BUDGET = {"samples": 64, "time_budget_s": 1.0}

_CACHE_SIZE = 16


class ChainOutcome:
    """What the search found for a problem: the chain, or why there is none.

    Attributes
    ----------
    chain : AlignedChain or None
    sets : list of AlignedSet
        The aligned postures per path point (also when no chain was formed).
    method : str
        ``"scan r=1"``, ``"scan r=2"`` or ``"multistart"``.
    missing : list of int
        Path points without an aligned posture.
    reason : str
        Why there is no chain (empty when there is one).
    time_s : float
        Wall time of the search, s.
    """

    def __init__(self, chain: AlignedChain | None, sets: list[AlignedSet], method: str, reason: str,
                 time_s: float):
        self.chain, self.sets, self.method, self.reason, self.time_s = chain, sets, method, reason, time_s
        self.missing = [j for j, s in enumerate(sets) if not s.exact or len(s) == 0]

    @property
    def exhaustive(self) -> bool:
        """Whether the sets are an enumeration (the scan) rather than a sample (the multi-start)."""
        return self.method.startswith("scan")


def can_search(problem: Problem) -> bool:
    """Whether the aligned set of ``problem`` is searched: no held tool axis (its equations are
    not part of the search) and at least one redundant joint."""
    return problem.orientation is None and problem.robot.n > problem.robot.m


def aligned_chain(problem: Problem, method: str = "auto", free: Sequence[int] | None = None,
                  speed_factor: float = 0.8, motion_weight: float = 1e-3, rest_factor: float = 0.5,
                  seed: int = 0, **options) -> ChainOutcome:
    """The best velocity-feasible chain of aligned postures for ``problem`` (module docstring).

    Parameters
    ----------
    method : {"auto", "scan", "multistart"}
        ``"auto"``: :func:`enumerate_aligned` for a 2-D task with r = 1 or 2, else
        :func:`aligned_multistart` within :data:`MULTISTART_BUDGET`.
    free : sequence of int, optional
        Free joints of the scan (default :func:`scan_free_joints`).
    speed_factor, motion_weight, rest_factor : float
        See :func:`best_chain`.
    **options
        Passed to the enumeration (``grid_size``, ``outer_grid``...) or the multi-start
        (``samples``, ``time_budget_s``...).

    Returns
    -------
    ChainOutcome
        ``chain`` is None (with a ``reason`` naming the points) when no chain can be formed.
    """
    robot = problem.robot
    if not can_search(problem):
        raise DynshapeError(f"the aligned set of '{problem.name}' is not searched (a held tool axis, "
                            "or no redundant joint)")
    points = problem.path.points
    tangents = problem.path.tangent(problem.path.point_s())
    times = problem.point_times()
    if method == "auto":
        method = "scan" if can_enumerate(robot) else "multistart"
    t0 = time.perf_counter()
    if method == "scan":
        free = scan_free_joints(robot, points, tangents, seed=seed) if free is None else tuple(free)
        sets = enumerate_aligned(robot, points, tangents, free=free, **options)
        label = f"scan r={robot.n - robot.m}"
    elif method == "multistart":
        sets = aligned_multistart(robot, points, tangents, seed=seed, **{**MULTISTART_BUDGET, **options})
        free, label = (), "multistart"
    else:
        raise DynshapeError(f"method must be 'auto', 'scan' or 'multistart', got {method!r}")
    sets = clear_sets(problem, sets)
    t1 = time.perf_counter()
    res = best_chain(robot, sets, times, speed_factor=speed_factor, motion_weight=motion_weight,
                     rest_factor=rest_factor)
    t2 = time.perf_counter()
    if res is None:
        empty = [j for j, s in enumerate(sets) if len(s) == 0]
        j = first_break(robot, sets, times, speed_factor, rest_factor) if not empty else 0
        clear = " keeping the cell's margin" if problem.cell is not None else ""
        why = (f"no postures{clear} at path points {_points(empty)}" if empty else
               f"no velocity-feasible step into path point {j}")
        return ChainOutcome(None, sets, label, why, t2 - t0)
    measure = PostureMeasure(robot)
    devs, conds = [], []
    for q, t in zip(res["q"], tangents):
        dev, cond = measure(q, t / np.linalg.norm(t))
        devs.append(float(np.rad2deg(dev)))
        conds.append(cond)
    chain = AlignedChain(q=res["q"], condition_number=np.array(conds), deviation_deg=np.array(devs),
                         sum_log_condition=res["sum_log_condition"], motion_cost=res["motion_cost"],
                         chains=res["chains"], postures=res["postures"],
                         fallback_points=[j for j, s in enumerate(sets) if not s.exact], sets=sets,
                         timing={"enumerate": t1 - t0, "chain": t2 - t1, "total": t2 - t0},
                         method=label, free=tuple(free))
    return ChainOutcome(chain, sets, label, "", t2 - t0)


#: The default search's outcome per problem content, in this process.
_CACHE: LRUCache[str, ChainOutcome] = LRUCache(_CACHE_SIZE)


def cached_chain(problem: Problem) -> ChainOutcome:
    """:func:`aligned_chain` at its defaults, once per problem content (:attr:`Problem.fingerprint`)
    in a process and once per machine (the disk cache, :mod:`.chain_cache`: read back to the last bit).

    Thread-safe; two threads asking at once may both search (the result is the same).
    """
    return _CACHE.get_or_build(problem.fingerprint, lambda: _search_once(problem))


def _search_once(problem: Problem) -> ChainOutcome:
    """The stored outcome of ``problem``'s default search, else the search (then stored)."""
    outcome = load_outcome(problem, ChainOutcome)
    if outcome is None:
        outcome = aligned_chain(problem)
        store_outcome(problem, outcome)
    return outcome


def clear_sets(problem: Problem, sets: list[AlignedSet]) -> list[AlignedSet]:
    """``sets`` with only the postures that keep the cell's margin (:meth:`Cell.keeps_margin
    <dynshape.task.cell.Cell.keeps_margin>`); unchanged without a cell.

    A point whose aligned postures all break the margin keeps none (``stats["colliding"]``
    counts the dropped): a chain through the part is no start, and the roadmap, which keeps the
    margin too, is the fallback.
    """
    cell = problem.cell
    if cell is None:
        return sets
    out = []
    for s in sets:
        keep = cell.keeps_margin(problem.robot, s.q) if len(s) else np.zeros(0, dtype=bool)
        if keep.all():
            out.append(s)
            continue
        out.append(replace(s, q=s.q[keep], condition_number=s.condition_number[keep],
                           deviation_deg=s.deviation_deg[keep],
                           stats={**s.stats, "colliding": int((~keep).sum())}))
    return out


def _points(idx: Sequence[int]) -> str:
    return ", ".join(str(int(j)) for j in idx)


def default_objective(problem: Problem) -> str:
    """The NLP objective of ``problem`` when its options name none: ``"robust"`` with friction or
    model error in ``[disturbance]``; else ``"paper"`` without gravity;
    with gravity, where the paper's N is ill-posed, ``"covariance"`` under a tracking controller
    and ``"across"`` open loop (:func:`resolve_alignment`)."""
    explicit = problem.options("nlp").get("objective")
    if explicit is not None:
        return explicit
    if problem.disturbance.friction is not None or problem.disturbance.model is not None:
        return "robust"
    if gravity_acts(problem.robot):
        return "covariance" if problem.tracking.closed_loop else "across"
    return "paper"


def resolve_alignment(problem: Problem, options: dict) -> tuple[dict, str]:
    """The NLP options with the objective, alignment form and graph decided, and a note for the status.

    Options given explicitly always win. Otherwise:

    * ``objective``: ``"paper"``, except when gravity acts on the robot
      (:func:`~dynshape.measure.numeric.gravity_acts`), where the paper's N is ill-posed:
      ``"covariance"`` under a tracking controller, ``"across"`` open loop;
    * ``alignment`` (paper objective): ``"constraint"`` when the search (:func:`cached_chain`)
      finds an aligned posture at every path point and a velocity-feasible chain of them (the
      0.001 deg target is then met exactly); else ``"penalty"``, with a note naming the path
      points without an aligned posture (or the step no chain makes). Without a search (a held
      tool axis) ``"penalty"``;
    * ``graph``: ``"mx"`` (builds in a fraction of the time, and is the graph a compiled program
      is generated from: a plan built in the process and one loaded from the cache agree to
      rounding); ``"sx"`` evaluates faster in CasADi's virtual machine but its build (the
      symbolic Hessian) costs more than a whole cold plan saves.

    Parameters
    ----------
    problem : Problem
    options : dict
        The NLP options as given (checked, defaults not filled in).

    Returns
    -------
    (dict, str)
        The options with those keys set, and a note (empty when there is nothing to say).
    """
    opts = dict(options)
    if opts.get("objective") is None:
        opts["objective"] = default_objective(problem)
    if opts.get("graph") is None:
        opts["graph"] = "mx"
    note = ""
    if opts["objective"] == "paper" and opts.get("alignment") is None:
        opts["alignment"], note = _default_alignment(problem)
    elif opts.get("alignment") is None:
        opts["alignment"] = "penalty"  # not used by the other objectives; one program key
    return opts, note


def _default_alignment(problem: Problem) -> tuple[str, str]:
    if not can_search(problem):
        return "penalty", ""
    outcome = cached_chain(problem)
    if outcome.missing:
        how = "" if outcome.exhaustive else " by the multi-start"
        if problem.cell is not None:
            how += " keeping the cell's margin"
        return "penalty", (f"alignment as a penalty: no exactly aligned posture{how} at path points "
                           f"{_points(outcome.missing)}")
    if outcome.chain is None:
        return "penalty", f"alignment as a penalty: aligned postures at every path point but {outcome.reason}"
    return "constraint", ""
