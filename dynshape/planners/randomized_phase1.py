"""Phase 1 of the randomized planner (Sec. III-A): the branches searched and the searches at path point 0.

:func:`branches_to_search` decides which IK branches phase 1 searches (and, with a held tool axis,
the full-IK postures that seed them), :func:`phase1` runs ``n_cand`` searches of the paper
(:meth:`~dynshape.planners.randomized_search.SearchContext.search`) on each, and
:func:`least_starts` gathers the distinct local minima the least-deviation search follows along
the path (:func:`other_starts`: the further starts of a threshold search that missed). Every
random draw comes from a seeded generator (the planner's, or one of their own derived from the
seed, which leaves the planner's stream unchanged).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.stats import qmc

from dynshape.model.free_joints import task_branches
from dynshape.model.redundancy import branch_key, branch_solutions, ik_branches, nearest_turn, same_posture, wide_joints
from dynshape.planners.randomized_search import Key, Posture, Search, SearchContext

__all__ = ["branches_to_search", "phase1", "scan_aligned", "least_starts", "other_starts", "remember"]

# Draws of the free joints at which ik_branches finds the branches (remainders with an elbow factor).
_BRANCH_SCAN_DRAWS = 16
# Held axis: full-IK starts at point 0 that give the branches and Newton seeds; seeds per draw.
_AXIS_STARTS, _AXIS_SEEDS = 32, 3
# scan_aligned: draws per branch (a power of 2: Sobol), alignments from the least deviations and
# their least distance apart (rad, max over joints).
_SCAN_SAMPLES, _SCAN_ALIGNS, _SCAN_APART = 512, 40, 0.05


def remember(rep: list[np.ndarray], q: np.ndarray, several: bool) -> None:
    """Keep ``q`` as the first Newton seed of the branch's next draws (the last one, or four).

    A 3-joint remainder keeps four: from one seed Newton often misses a far draw, and a miss costs
    a branch enumeration (27 Newton solves) instead of one.
    """
    rep.insert(0, q)
    del rep[4 if several else 1:]


# --- phase 1 (Sec. III-A) ------------------------------------------------------------------------

def branches_to_search(ctx: SearchContext, p: np.ndarray, ranges: np.ndarray, seed: int, k: int = 0
                       ) -> tuple[list[Key], dict, dict]:
    """The branch keys phase 1 searches at path point ``k`` (``p``), in order, the scan behind them,
    and Newton seeds per key.

    ``det J_s`` alone (a 2R remainder): both signs, as the paper does. With the elbow factor: the
    keys :func:`ik_branches` finds at no fewer than a quarter of ``_BRANCH_SCAN_DRAWS`` draws of
    the free joints that reach the point (a rarer branch spans a sliver of their range: its
    failing draws, 27 Newton solves each, spend ``i_max`` for a start phase 2 could hardly
    continue). With a held axis: every key among ``_AXIS_STARTS`` full-IK postures (4 and 16
    times as many while none is usable)
    (:func:`~dynshape.model.free_joints.task_branches`), most frequent first, with those postures
    as seeds. Generators of their own (derived from ``seed`` and, k > 0, ``k``): the planner's
    stream is unchanged.
    """
    at = [k] if k else []
    if ctx.equations is not None:
        rng = np.random.default_rng([int(seed), 0xA515, *at])
        starts = reached = 0
        banks: dict = {}
        # Where few postures hold the axis inside the limits (Unitree Z1 on a seam: 5 of 128 solves)
        # the first starts can all miss: more, up to 128 and then 512 in all, before giving up.
        for more in (_AXIS_STARTS, 3 * _AXIS_STARTS, 12 * _AXIS_STARTS):
            if banks:
                break
            banks, got = task_branches(ctx.robot, ctx.equations, k, more, rng, ctx.key, ctx.lo, ctx.hi)
            starts, reached = starts + more, reached + got
        keys = sorted(banks, key=lambda k: (-len(banks[k]), tuple(-x for x in k)))
        return keys, {"starts": starts, "reached": reached,
                      "found": {str(list(k)): len(banks[k]) for k in keys}}, banks
    if ctx.pair is None:
        return [(1,), (-1,)], {}, {}
    keys = [(a, b) for a in (1, -1) for b in (1, -1)]
    rng = np.random.default_rng([int(seed), 0xB4A, *at])
    counts = dict.fromkeys(keys, 0)
    reached = 0
    robot = ctx.robot
    for _ in range(_BRANCH_SCAN_DRAWS):
        qz = robot.mid_configuration()
        qz[ctx.free] = rng.uniform(ranges[:, 0], ranges[:, 1])
        ctx.branch_enumerations += 1
        found = {branch_key(robot, q, ctx.solved, pair=ctx.pair) for q in ik_branches(robot, p, qz, ctx.free)}
        reached += bool(found)
        for k in found & set(keys):
            counts[k] += 1
    scan = {"draws": _BRANCH_SCAN_DRAWS, "reached": reached,
            "found": {str(list(k)): c for k, c in counts.items()}}
    if not reached:
        return keys, scan, {}
    return [k for k in keys if counts[k] > 0 and 4 * counts[k] >= reached], scan, {}


def _sampler(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, key: Key, banks: dict,
             draw: Callable[[], np.ndarray], rng: np.random.Generator) -> Callable[[], Posture | None]:
    """Step 1 of the search on branch ``key`` at ``p``: IK for the free joints at ``draw()``.

    Without a held axis: Newton from the branch's last postures, else the branches enumerated at
    the draw (``rng`` picks among the paper's two branches' solutions); with one: Newton from the
    branch's postures (``banks``, growing) nearest the draw in the free joints, modulo a turn.
    """
    robot = ctx.robot
    mid = robot.mid_configuration()
    if ctx.equations is None:
        rep: list[np.ndarray] = []  # last postures found on this branch: cheap seeds for Newton

        def sample() -> Posture | None:
            z = draw()
            for seed_q in rep:
                # A fresh start: wide joints at the turn nearest the mid configuration.
                cand = ctx.evaluate(z, seed_q, p, u_t, key, ref=mid)
                if cand is not None:
                    remember(rep, cand.q, ctx.pair is not None)
                    return cand
            # Newton from the branch's last postures missed: enumerate the branches at z.
            ctx.branch_enumerations += 1
            qz = mid.copy()
            qz[ctx.free] = z
            if ctx.pair is None:
                # The paper's two branches: one solution each, drawn at random if more.
                sols = [q for q in ik_branches(robot, p, qz, ctx.free) if ctx.key(q, robot.jacobian(q)) == key]
                if not sols:
                    return None
                q = sols[int(rng.integers(len(sols)))] if len(sols) > 1 else sols[0]
            else:
                # Up to four branches, and this one is wanted: stop at its first solution.
                q = next((q for q in branch_solutions(robot, p, qz, ctx.solved)
                          if ctx.key(q, robot.jacobian(q)) == key), None)
                if q is None:
                    return None
            remember(rep, q, ctx.pair is not None)
            return ctx.evaluate(z, q, p, u_t, key)

        return sample
    revolute = np.array([robot.kinds[j] == "R" for j in ctx.free])
    bank = list(banks.get(key, []))  # postures on this branch, and their free joints:
    zb = np.array([b[ctx.free] for b in bank]).reshape(len(bank), len(ctx.free))

    def sample_axis() -> Posture | None:
        nonlocal zb
        z = draw()
        d = np.abs(zb - z)
        d = np.where(revolute, np.minimum(d % (2 * np.pi), 2 * np.pi - d % (2 * np.pi)), d).max(axis=1)
        for i in np.argsort(d, kind="stable")[:_AXIS_SEEDS]:
            cand = ctx.evaluate(z, bank[i], p, u_t, key, ref=mid)
            if cand is not None:
                bank.append(cand.q)
                zb = np.vstack([zb, cand.q[ctx.free]])
                return cand
        return None

    return sample_axis


def phase1(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, ranges: np.ndarray, n_cand: int,
           rng: np.random.Generator, keys: list[Key], banks: dict) -> list[Search]:
    """Phase 1 at point ``p``: ``n_cand`` searches per branch of ``keys`` (polished: least deviation)."""
    searches = []
    for key in keys:
        sample = _sampler(ctx, p, u_t, key, banks, lambda: rng.uniform(ranges[:, 0], ranges[:, 1]), rng)
        for _ in range(n_cand):
            s = ctx.search(p, u_t, key, sample)
            if ctx.stall_window is not None:
                ctx.polish(s, p, u_t)
            searches.append(s)
    return searches


def scan_aligned(ctx: SearchContext, points: np.ndarray, tangents: np.ndarray, k: int, ranges: np.ndarray,
                 seed: int) -> list[Search]:
    """Threshold search on a spatial task: the aligned postures a scan finds at path point ``k``.

    Per branch at ``k`` (:func:`branches_to_search`), the free joints at ``_SCAN_SAMPLES`` points of a
    scrambled Sobol sequence over ``ranges`` (IK as in step 1); from the ``_SCAN_ALIGNS`` of least
    deviation, at least ``_SCAN_APART`` rad apart, :meth:`SearchContext.align`. The paper's random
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
        sample = _sampler(ctx, p, u_t, key, banks, lambda: next(z), np.random.default_rng([int(seed), 0x5CA5, k, i]))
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


def least_starts(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, searches: list[Search],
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


def other_starts(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, searches: list[Search],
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
