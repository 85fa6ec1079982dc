"""The aligned postures a scan finds at one path point (threshold search on a spatial task).

The paper's random search walks the free joints; an aligned posture where the self-motion folds
over them has a basin too small for its draws. :func:`scan_aligned` samples each branch's free
joints on a scrambled Sobol sequence and aligns the least deviations along the self-motion
(:meth:`~dynshape.planners.randomized.point_search.SearchContext.align`); phase 2 follows the
postures it finds both ways along the path where a chain missed.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

from dynshape.model.redundancy import same_posture
from dynshape.planners.randomized.branches import branch_sampler, branches_to_search
from dynshape.planners.randomized.point_search import Posture, Search, SearchContext

__all__ = ["scan_aligned"]

# Draws per branch (a power of 2: Sobol), alignments from the least deviations and their least
# distance apart (rad, max over joints).
_SCAN_SAMPLES, _SCAN_ALIGNS, _SCAN_APART = 512, 40, 0.05


def scan_aligned(ctx: SearchContext, points: np.ndarray, tangents: np.ndarray, k: int, ranges: np.ndarray,
                 seed: int) -> list[Search]:
    """Threshold search on a spatial task: the aligned postures a scan finds at path point ``k``.

    Per branch at ``k`` (:func:`~dynshape.planners.randomized.branches.branches_to_search`), the
    free joints at ``_SCAN_SAMPLES`` points of a scrambled Sobol sequence over ``ranges`` (IK as
    in step 1); from the ``_SCAN_ALIGNS`` of least deviation, at least ``_SCAN_APART`` rad apart,
    :meth:`~dynshape.planners.randomized.point_search.SearchContext.align`. The paper's random
    search walks the free joints, and an aligned posture where the self-motion folds over them
    (Panda seam: 2 deg of joint 1 turn joint 3 by 15 deg and the deviation from 0 to 24 deg) has
    a basin too small for its draws; the alignment moves along the self-motion instead. Returns
    the distinct converged postures (branch relabelled), largest condition number first (the
    paper's choice). Generators of its own, derived from ``seed`` and ``k``.
    """
    p, u_t = points[k], tangents[k]
    keys, _, banks = branches_to_search(ctx, p, ranges, seed, k)
    lo, span = ranges[:, 0], ranges[:, 1] - ranges[:, 0]
    found: list[Search] = []
    for i, key in enumerate(keys):
        z = iter(lo + span * qmc.Sobol(len(ctx.free), seed=np.random.default_rng([int(seed), 0x5CA4, k, i]))
                 .random(_SCAN_SAMPLES))
        sample = branch_sampler(ctx, p, u_t, key, banks, lambda: next(z),
                                np.random.default_rng([int(seed), 0x5CA5, k, i]))
        postures = [c for c in (sample() for _ in range(_SCAN_SAMPLES)) if c is not None]
        starts: list[Posture] = []
        for c in sorted(postures, key=lambda c: c.dev):
            if len(starts) == _SCAN_ALIGNS:
                break
            if not any(same_posture(ctx.robot, c.q, b.q, _SCAN_APART) for b in starts):
                starts.append(c)
        for c in starts:
            s = Search(best=c, branch=key, trials=1)
            ctx.align(s, p, u_t)
            if s.converged and not any(same_posture(ctx.robot, s.best.q, f.best.q, 1e-3) for f in found):
                s.branch = ctx.branch_at(s.best.q, p)
                found.append(s)
    return sorted(found, key=lambda s: -s.best.cond)
