"""Phase 1 of the randomized planner (Sec. III-A): the searches at path point 0 and the starts they give.

:func:`initial_searches` runs ``n_cand`` searches of the paper
(:meth:`~dynshape.planners.randomized.point_search.SearchContext.search`) on each branch phase 1
searches (:func:`~dynshape.planners.randomized.branches.branches_to_search`);
:func:`least_deviation_starts` gathers the distinct local minima the least-deviation search
follows along the path, :func:`other_initial_starts` the further starts of a threshold search
that missed.
"""

from __future__ import annotations

import numpy as np

from dynshape.model.redundancy import nearest_turn, same_posture, wide_joints
from dynshape.planners.randomized.branches import branch_sampler
from dynshape.planners.randomized.point_search import Key, Search, SearchContext

__all__ = ["initial_searches", "least_deviation_starts", "other_initial_starts"]


def initial_searches(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, ranges: np.ndarray, n_cand: int,
           rng: np.random.Generator, keys: list[Key], banks: dict) -> list[Search]:
    """Phase 1 at point ``p``: ``n_cand`` searches per branch of ``keys`` (polished: least deviation)."""
    searches = []
    for key in keys:
        sample = branch_sampler(ctx, p, u_t, key, banks, lambda: rng.uniform(ranges[:, 0], ranges[:, 1]), rng)
        for _ in range(n_cand):
            s = ctx.search(p, u_t, key, sample)
            if ctx.stall_window is not None:
                ctx.polish(s, p, u_t)
            searches.append(s)
    return searches


def least_deviation_starts(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, searches: list[Search],
                 banks: dict) -> list[Search]:
    """Least deviation: distinct local minima at point 0 for phase 2 to follow, least deviation first.

    Phase 1's searches (polished) and the polished full-IK postures of the branches: these reach
    loops of the self-motion a random search on one branch of the free joints misses, and which
    minimum stays least along the path is not known at point 0.
    """
    out = [s for s in searches if s.best is not None]
    for key, bank in banks.items():
        for q in bank:
            start = ctx.project(q, p, u_t)
            if start is not None:
                s = Search(best=start, branch=key)
                ctx.polish(s, p, u_t)
                out.append(s)
    distinct: list[Search] = []
    for s in sorted(out, key=lambda s: s.best.dev):
        if not any(same_posture(ctx.robot, s.best.q, d.best.q, 1e-4) for d in distinct):
            distinct.append(s)
    return distinct


def other_initial_starts(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, searches: list[Search],
                 chosen: Search) -> list[Search]:
    """Threshold search on a spatial task: phase 1's other searches, aligned or polished, distinct.

    The aligned postures form curves along the path that can end (at a joint limit, or where two
    meet); the curve the paper's choice starts on may end early while another one, from a branch
    phase 1 did not converge on, covers more of the path. The converged ones first, largest
    condition number first (the paper's choice), then the others by deviation. Followed only when
    the first chain misses.
    """
    out = [s for s in searches if s is not chosen and s.best is not None]
    for s in out:
        if not s.converged:
            ctx.fall_back(s, p, u_t)
    mid, wide = ctx.robot.mid_configuration(), wide_joints(ctx.robot)
    distinct: list[Search] = []
    for s in sorted(out, key=lambda s: (not s.converged, -s.best.cond if s.converged else s.best.dev)):
        # The descent may carry a wide joint past a turn: a start is within one of mid.
        s.best.q = nearest_turn(s.best.q, mid, wide)
        if not any(same_posture(ctx.robot, s.best.q, d.best.q, 1e-3) for d in [chosen, *distinct]):
            distinct.append(s)
    return distinct
