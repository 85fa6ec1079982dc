"""The IK branches at a path point and the postures drawn on one (step 1 of the paper's search).

A branch is a key of signs (:func:`dynshape.model.redundancy.branch_key`): ``det J_s`` of the
solved joints and, for a 3-joint positioning remainder, the elbow factor. :func:`branches_to_search`
decides which branches a point's searches run on (and, with a held tool axis, the full-IK postures
that seed them); :func:`branch_sampler` is the global step of a search on one branch: IK for the
solved joints at a draw of the free joints, Newton from the branch's last postures
(:func:`remember_seed`), else the branches enumerated at the draw. Every random draw comes from a
seeded generator (the planner's, or one of their own derived from the seed, which leaves the
planner's stream unchanged).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dynshape.model.free_joints import task_branches
from dynshape.model.redundancy import branch_key, branch_solutions, ik_branches
from dynshape.planners.randomized.point_search import Key, Posture, SearchContext

__all__ = ["branches_to_search", "branch_sampler", "remember_seed"]

# Draws of the free joints at which ik_branches finds the branches (remainders with an elbow factor).
_BRANCH_SCAN_DRAWS = 16
# Held axis: full-IK starts at the point that give the branches and Newton seeds; seeds per draw.
_AXIS_STARTS, _AXIS_SEEDS = 32, 3


def remember_seed(rep: list[np.ndarray], q: np.ndarray, several: bool) -> None:
    """Keep ``q`` as the first Newton seed of the branch's next draws (the last one, or four).

    A 3-joint remainder keeps four: from one seed Newton often misses a far draw, and a miss costs
    a branch enumeration (27 Newton solves) instead of one.
    """
    rep.insert(0, q)
    del rep[4 if several else 1:]


def branches_to_search(ctx: SearchContext, p: np.ndarray, ranges: np.ndarray, seed: int, k: int = 0
                       ) -> tuple[list[Key], dict, dict]:
    """The branch keys phase 1 searches at path point ``k`` (``p``), in order, the scan behind them,
    and Newton seeds per key.

    ``det J_s`` alone (a 2R remainder): both signs, as the paper does. With the elbow factor: the
    keys :func:`~dynshape.model.redundancy.ik_branches` finds at no fewer than a quarter of
    ``_BRANCH_SCAN_DRAWS`` draws of the free joints that reach the point (a rarer branch spans a
    sliver of their range: its failing draws, 27 Newton solves each, spend ``i_max`` for a start
    phase 2 could hardly continue). With a held axis: every key among ``_AXIS_STARTS`` full-IK
    postures (4 and 16 times as many while none is usable)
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


def branch_sampler(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, key: Key, banks: dict,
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
                    remember_seed(rep, cand.q, ctx.pair is not None)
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
            remember_seed(rep, q, ctx.pair is not None)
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
