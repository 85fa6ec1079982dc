"""Phase 2 of the randomized planner (Sec. III-B): the walk along the path from a point's posture.

:func:`walk_from` runs the search of :class:`~dynshape.planners.randomized.point_search.SearchContext`
at the points before and after a start point, each continuing the posture of its neighbour
(draws of the free joints within their velocity limit times the time between the points, IK
seeded from it); :func:`backfill_missed_runs` (spatial tasks, threshold search) runs it backwards
over a chain's missed points from the converged point after them; :func:`best_chain` walks from
each of phase 1's starts (and the aligned postures scanned where a chain missed) and keeps the
best chain by :func:`chain_score`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dynshape.planners.randomized.point_search import (Key, Posture, Search, SearchContext, missed_criterion,
                                                      paper_choice)
from dynshape.task.problem import Problem

__all__ = ["walk_from", "backfill_missed_runs", "best_chain", "chain_score"]

# Phase-2 range when a free joint has no velocity limit in the URDF, deg.
_FALLBACK_DTHETA_DEG = 20.0


def _searches_at(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, prev: np.ndarray, key: Key,
                 dmax: np.ndarray, n_cand: int, rng: np.random.Generator) -> list[Search]:
    """``n_cand`` searches at ``p`` whose global step draws the free joints within ``dmax`` of ``prev``'s."""

    def sample() -> Posture | None:
        return ctx.evaluate(prev[ctx.free] + rng.uniform(-dmax, dmax), prev, p, u_t, key)

    return [ctx.search(p, u_t, key, sample) for _ in range(n_cand)]


def _continue_at(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, prev: Search, dt: float, opts: dict,
                 fraction: float, rng: np.random.Generator, follow_only: bool = False
                 ) -> tuple[Search | None, int, int, list]:
    """The search at target ``p`` continuing ``prev`` (the neighbouring point's, ``dt`` s away).

    ``follow_only`` (threshold search, spatial task):
    :meth:`~dynshape.planners.randomized.point_search.SearchContext.follow` alone, no draws (an
    aligned curve followed; where it ends the point misses). Returns the search (None: no
    posture), its trials and iterations, and the draw range (deg).
    """
    robot, free = ctx.robot, ctx.free
    vlim = robot.velocity_limits[free]
    q, key = prev.best.q, prev.branch
    if opts["dtheta_max_deg"] is not None:
        dmax = np.full(len(free), np.deg2rad(opts["dtheta_max_deg"]))
    else:
        dmax = np.where(np.isfinite(vlim), fraction * vlim * dt, np.deg2rad(_FALLBACK_DTHETA_DEG))
    if opts["bound_joint_steps"]:
        ctx.step_bound = (q, fraction * robot.velocity_limits * dt)
    if ctx.stall_window is not None or (follow_only and ctx.fallback):
        # Least deviation: follow the local minimum from the neighbouring point (module docstring);
        # follow_only: the aligned curve.
        best = ctx.follow(q, p, u_t, key)
        return best, 1, 0 if best is None else len(best.history), np.rad2deg(dmax).tolist()
    searches = _searches_at(ctx, p, u_t, q, key, dmax, opts["candidates"], rng)
    best = paper_choice(searches)
    trials = sum(s.trials for s in searches) if best is None else best.trials
    iters = sum(s.iterations for s in searches) if best is None else best.iterations
    if ctx.fallback and (best is None or not best.converged):
        # Missed epsilon: also follow the neighbour's posture along the self-motion, which
        # crosses the folds of the free joints where the aligned postures change branch.
        if best is not None:
            ctx.fall_back(best, p, u_t)
        found = [s for s in (ctx.follow(q, p, u_t, key), best) if s is not None]
        best = min(found, key=lambda s: (not s.converged, s.best.dev), default=None)
    if best is None:
        # No draw produced a posture: keep the free joints of the neighbour (continuation).
        held = ctx.evaluate(q[free], q, p, u_t, key)
        best = None if held is None else Search(best=held, branch=key)
    return best, trials, iters, np.rad2deg(dmax).tolist()


def walk_from(ctx: SearchContext, problem: Problem, k0: int, start: Search, opts: dict, fraction: float,
              rng: np.random.Generator, max_missed: int | None = None, follow_only: bool = False
              ) -> tuple[list[Search], str, list[int], list[int], list]:
    """Phase 2 from ``start``, point ``k0``'s posture: backwards to point 0, then forwards to K-1.

    The paper's phase 2 is ``k0 = 0`` with phase 1's posture; ``fraction`` scales the step bounds.
    ``max_missed``: give the chain up (a failure) once more points than that missed their criterion
    (a chain that can no longer beat one already found). ``follow_only`` (threshold search,
    spatial task): :meth:`~dynshape.planners.randomized.point_search.SearchContext.follow` alone
    at every point, no draws (an aligned curve followed; where it ends the point misses). Returns the searches per point in point order (on
    a failure, the points reached), the failure message (empty when every point has a posture),
    the trials and iterations per point and the draw ranges used (deg), listed by point, point
    ``k0``'s left out.
    """
    points = problem.path.points
    tangents = problem.path.tangent(problem.path.point_s())
    t_pts = problem.point_times()
    least = ctx.stall_window is not None
    K = len(points)
    got = {k0: start}
    figures: dict[int, tuple] = {}
    failure = ""
    for k in [*range(k0 - 1, -1, -1), *range(k0 + 1, K)]:
        prev = k + 1 if k < k0 else k - 1
        best, n_trials, n_iters, dmax = _continue_at(ctx, points[k], tangents[k], got[prev],
                                                    abs(t_pts[k] - t_pts[prev]), opts, fraction, rng,
                                                    follow_only)
        figures[k] = (n_trials, n_iters, dmax)
        if best is None:
            failure = (f"path point {k}: the aligned curve from point {k0} ends, no posture continues point "
                       f"{prev}'s within the joint and velocity limits" if follow_only else
                       f"path point {k}: no posture on the IK branch of point {prev} found in "
                       f"{opts['i_max']} iterations (the branch may not reach it within the joint "
                       f"and velocity limits)")
            break
        got[k] = best
        if max_missed is not None and sum(missed_criterion(s, least) for s in got.values()) > max_missed:
            failure = f"path point {k}: given up, more points missed than a chain already found"
            break
    ctx.step_bound = None
    order = sorted(figures)
    return ([got[k] for k in sorted(got)], failure, [figures[k][0] for k in order], [figures[k][1] for k in order],
            [figures[k][2] for k in order])


def backfill_missed_runs(ctx: SearchContext, problem: Problem, chain: list[Search], opts: dict, fraction: float,
                         rng: np.random.Generator) -> list[Search]:
    """Threshold search on a spatial task: every run of points that missed ``epsilon`` followed by
    a converged point, searched again from that point backwards (the same search, continuing the
    later point's posture).

    An aligned curve phase 2 reaches only at point b may extend back over the points before it,
    while the curve the chain came along ended (Panda seam: at a joint limit, or where two aligned
    curves meet). The backward postures replace the run when fewer of them miss (ties: the
    chain's own) and, inside the chain, the point before the run is within the step bound
    (``bound_joint_steps``: velocity limit x ``fraction`` x time) of the run's first posture.
    Returns the chain, possibly with runs replaced.
    """
    points = problem.path.points
    tangents = problem.path.tangent(problem.path.point_s())
    t_pts = problem.point_times()
    vlim = ctx.robot.velocity_limits
    chain = list(chain)
    b = len(chain) - 1
    while b > 0:
        if not chain[b].converged or chain[b - 1].converged:
            b -= 1
            continue
        a = b - 1
        while a > 0 and not chain[a - 1].converged:
            a -= 1
        back = [chain[b]]
        for k in range(b - 1, a - 1, -1):
            best, *_ = _continue_at(ctx, points[k], tangents[k], back[-1], t_pts[k + 1] - t_pts[k], opts, fraction, rng)
            if best is None:
                break
            back.append(best)
        ctx.step_bound = None
        run = back[:0:-1]  # points a..b-1
        joins = a == 0 or not opts["bound_joint_steps"] or bool(np.all(
            np.abs(run[0].best.q - chain[a - 1].best.q) <= fraction * vlim * (t_pts[a] - t_pts[a - 1])))
        if len(run) == b - a and joins and (sum(not s.converged for s in run)
                                            < sum(not s.converged for s in chain[a:b])):
            chain[a:b] = run
        b = a - 1
    return chain


def chain_score(chain: list[Search], least: bool) -> tuple[int, float, float]:
    """A chain's rank (smaller wins): points that missed their criterion, largest deviation, -smallest cond."""
    return (sum(missed_criterion(s, least) for s in chain), max(s.best.dev for s in chain),
            -min(s.best.cond for s in chain))


def best_chain(ctx: SearchContext, problem: Problem, starts: list[Search], opts: dict, fraction: float,
               rng: np.random.Generator, scan: Callable[[int], list[Search]] | None = None) -> tuple:
    """Phase 2 from each of phase 1's ``starts`` in turn; the best chain, as :func:`walk_from` returns it.

    A threshold search stops at the first chain converged at every point (the paper's). On a
    spatial task (``ctx.fallback``) every chain is backfilled (:func:`backfill_missed_runs`), a later chain is
    given up once it misses more points than the best so far, and when the first chain missed, the
    aligned postures ``scan(k)`` finds at each point k it missed are followed both ways
    (:func:`walk_from`) before the other starts, each given up at its first miss that leaves it no
    fewer misses than the best: any chain aligned at every point passes through one of them. They
    follow the aligned curve from point to point (``follow_only``): with r = m - 1 an aligned
    posture is isolated on its point's aligned set, the paper's draws would find the same one,
    slowly, and where the curve ends the chain misses at once. Best: no failure, then
    :func:`chain_score`. Returns :func:`walk_from`'s tuple and the point it started from.
    """
    least = ctx.stall_window is not None
    chains: list[tuple] = []
    bound = None

    def run(k0: int, s1: Search, fewer: bool = False) -> bool:
        nonlocal bound
        chain, fail, *rest = walk_from(ctx, problem, k0, s1, opts, fraction, rng,
                                     max_missed=bound - 1 if fewer and bound else bound, follow_only=fewer)
        if ctx.fallback and not fail:
            chain = backfill_missed_runs(ctx, problem, chain, opts, fraction, rng)
            score = chain_score(chain, least)[0]
            bound = score if bound is None else min(bound, score)
        chains.append((chain, fail, *rest, k0))
        return not least and not fail and all(s.converged for s in chain)

    def best() -> tuple:
        return min(chains, key=lambda c: (bool(c[1]), chain_score(c[0], least)))

    if run(0, starts[0]):
        return best()
    # The scan before phase 1's other starts: it looks where the chain missed, and a chain that
    # misses spends i_max at every point it misses.
    for k in [] if scan is None else [k for k, s in enumerate(best()[0]) if missed_criterion(s, least)]:
        if any(run(k, s, fewer=True) for s in scan(k)):
            return best()
    any(run(0, s1) for s1 in starts[1:])
    return best()
