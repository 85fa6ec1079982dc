"""The paper's search at one path point (Sec. III-A steps 1-5), for the randomized planner.

A :class:`SearchContext` holds what every search of a plan shares (robot, measure, free and
solved joints, tolerances, counters); :meth:`SearchContext.search` runs steps 1-5 at one point
from a sampler of global draws (step 1), and :func:`pick` chooses among independent searches the
converged one with the largest condition number (paper: "choose the arm posture which has the
largest condition number"). :func:`phase2` runs the searches along the path points (Sec. III-B).

A search stays on one IK branch, labelled by :func:`dynshape.model.redundancy.branch_key` (a
tuple of signs: ``det J_s`` alone for a 2R remainder, the paper's two branches; ``det J_s`` and
the elbow factor for a 3-joint positioning remainder, up to four): a posture whose key differs
from the search's is rejected as a jump to another branch. Wide joints (limits beyond one turn)
are taken modulo 2 pi nearest a reference posture, so that no joint ever jumps by a turn.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np

from dynshape.measure.numeric import PostureMeasure
from dynshape.model.ik import newton_ik
from dynshape.model.limits import POSITION_TOL
from dynshape.model.redundancy import elbow_sign, nearest_turn
from dynshape.model.robot import Robot
from dynshape.task.problem import Problem

__all__ = ["Posture", "Search", "SearchContext", "pick", "det_sign", "Key", "phase2", "remember"]

Key = tuple[int, ...]  # an IK branch: signs of det J_s (and of the elbow factor)

#: Wall-time deadline (``time.monotonic()``, s) of the searches of plans started under it, or None:
#: a caller that cannot wait (the NLP's baseline, dynshape.evaluate.baseline) sets it; a search
#: past it stops as if at i_max. Without a deadline nothing changes.
SEARCH_DEADLINE: ContextVar[float | None] = ContextVar("dynshape_search_deadline", default=None)


def det_sign(A: np.ndarray) -> int:
    """Sign of ``det A`` (+1, -1, 0) for a small square ``A``; Cramer's rule for 2 x 2 (inner loop)."""
    if A.shape == (2, 2):
        d = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    else:
        d = np.linalg.det(A)
    return 1 if d > 0 else (-1 if d < 0 else 0)


@dataclass
class Posture:
    q: np.ndarray
    dev: float  # rad
    cond: float


@dataclass
class Search:
    best: Posture | None = None
    converged: bool = False
    trials: int = 0       # global draws (step 1)
    iterations: int = 0   # passes through steps 2-5 (the paper's i)
    branch: Key = (0,)
    history: list = field(default_factory=list)  # every candidate update, postures (n,)


@dataclass
class SearchContext:
    robot: Robot
    measure: PostureMeasure
    free: list[int]
    solved: list[int]
    epsilon: float  # rad
    eps_factor: float
    i_max: int
    evaluations: int = 0
    ik_failures: int = 0
    step_rejections: int = 0
    step_bound: tuple[np.ndarray, np.ndarray] | None = None  # (previous posture, max |dq| per joint)
    branch_enumerations: int = 0
    pair: tuple[int, int] | None = None  # joints of the elbow factor of the branch key (None: det only)
    wide: list[int] = field(default_factory=list)  # solved joints whose limits span more than a turn
    # Compare only det J_s's sign (not the elbow factor) with the search's branch: phase 2 with
    # step bounds. The elbow factor labels the branches exactly on anthropomorphic remainders
    # only; on others it can flip along a continuous motion (the arm7 with joints 1, 3 and 4
    # solved: 2 flips in 4000 small steps), which would stop phase 2 for nothing, while a jump
    # to the other solution of the same det sign moves the shoulder by far more than a step bound.
    det_only: bool = False
    # rad: postures stay this far inside the position limits, so that the cubic spline through
    # them (phase 3), which overshoots a knot by up to about a degree where the search ran
    # against a limit, stays inside them.
    limit_margin: float = 0.0
    log: list = field(default_factory=list)
    deadline: float | None = field(default_factory=SEARCH_DEADLINE.get)  # time.monotonic(), s

    def __post_init__(self):
        self.lo, self.hi = self.robot.position_limits.T.copy()
        # Postures keep limit_margin inside the limits (minus the rounding slack of model.limits).
        self.lo += self.limit_margin - POSITION_TOL
        self.hi -= self.limit_margin - POSITION_TOL

    def key(self, q: np.ndarray, J: np.ndarray) -> Key:
        """The branch of ``q``: ``J`` its task Jacobian (rows = task equations, square on the solved joints)."""
        if self.pair is None:
            return (det_sign(J[:, self.solved]),)  # the paper's 2R elbow: no second Pinocchio call
        # The elbow factor needs the 3-D position Jacobian: J itself for a position task.
        return (det_sign(J[:, self.solved]), elbow_sign(self.robot, q, self.pair, J if J.shape[0] == 3 else None))

    def evaluate(self, z: np.ndarray, seed_q: np.ndarray, p: np.ndarray, u_t: np.ndarray,
                 key: Key, ref: np.ndarray | None = None) -> Posture | None:
        """IK for the solved joints with the free joints at ``z``, seeded from ``seed_q``.

        Wide solved joints are then taken at the turn nearest ``ref`` (default ``seed_q``).
        None when IK fails, leaves the joint limits, lands on another branch than ``key`` or
        (phase 2) moves a joint further from the previous point's posture than ``step_bound``.
        """
        self.evaluations += 1
        q0 = seed_q.copy()
        q0[self.free] = z
        q, err, _, J, _ = newton_ik(self.robot, p, q0, self.solved)
        if self.wide:
            q = nearest_turn(q, seed_q if ref is None else ref, self.wide)
        if err > 1e-10 or ((q < self.lo) | (q > self.hi)).any():
            self.ik_failures += 1
            return None
        if self.step_bound is not None and np.any(np.abs(q - self.step_bound[0]) > self.step_bound[1]):
            self.step_rejections += 1
            return None
        if (det_sign(J[:, self.solved]) != key[0]) if self.det_only else (self.key(q, J) != key):
            self.ik_failures += 1  # Newton jumped to another branch: not continuous with the seed
            return None
        dev, cond = self.measure(q, u_t, J)
        return Posture(q, dev, cond)

    def search(self, p: np.ndarray, u_t: np.ndarray, key: Key,
               sample: Callable[[], Posture | None]) -> Search:
        """Steps 1-5 of the paper's search at one path point, on the branch ``key``."""
        out = Search(branch=key)
        r = len(self.free)
        while out.iterations < self.i_max:
            if self.deadline is not None and time.monotonic() > self.deadline:
                break  # the caller's wall-time budget is spent
            out.trials += 1
            center = sample()  # step 1
            if center is None:
                out.iterations += 1
                continue
            while out.iterations < self.i_max:
                out.iterations += 1
                eps = self.eps_factor * center.dev  # step 2
                trial = [center]
                z0 = center.q[self.free]
                for j in range(r):
                    for sgn in (-1.0, 1.0):
                        z = z0.copy()
                        z[j] += sgn * eps
                        cand = self.evaluate(z, center.q, p, u_t, key)
                        if cand is not None:
                            trial.append(cand)
                m = min(trial, key=lambda c: c.dev)  # step 3
                if out.best is None or m.dev < out.best.dev:
                    out.best = center = m
                    out.history.append(m.q)
                    if m.dev < self.epsilon:  # step 4
                        out.converged = True
                        return out
                else:
                    break  # back to step 1
        return out  # step 5: i > i_max


def remember(rep: list[np.ndarray], q: np.ndarray, several: bool) -> None:
    """Keep ``q`` as the first Newton seed of the branch's next draws.

    The paper's 2R remainder keeps one (Newton from it almost always lands on the branch). A
    3-joint remainder keeps the last four: from one seed Newton often misses a far draw, and a
    miss costs a branch enumeration (27 Newton solves) instead of one.
    """
    rep.insert(0, q)
    del rep[4 if several else 1:]


# --- phase 2 (Sec. III-B) --------------------------------------------------------------------------

# Phase-2 range when a free joint has no velocity limit in the URDF, deg.
_FALLBACK_DTHETA_DEG = 20.0


def _phase2_point(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, prev: np.ndarray, key: Key,
                  dmax: np.ndarray, n_cand: int, rng: np.random.Generator) -> list[Search]:
    z_prev = prev[ctx.free]

    def sample() -> Posture | None:
        z = z_prev + rng.uniform(-dmax, dmax)
        return ctx.evaluate(z, prev, p, u_t, key)

    return [ctx.search(p, u_t, key, sample) for _ in range(n_cand)]


def phase2(ctx: SearchContext, problem: Problem, chosen1: Search, opts: dict, fraction: float,
            rng: np.random.Generator) -> tuple[list[Search], str, list[int], list[int], list]:
    """Phase 2 over path points 1..K-1 from phase 1's posture; ``fraction`` scales the step bounds.

    Returns the searches per point (point 0's first), the failure message (empty when every
    point has a posture), the trials and iterations per point, and the draw ranges used (deg).
    """
    robot, free = ctx.robot, ctx.free
    points = problem.path.points
    tangents = problem.path.tangent(problem.path.point_s())
    t_pts = problem.point_times()
    vlim = robot.velocity_limits[free]
    chosen = [chosen1]
    trials: list[int] = []
    iters: list[int] = []
    dmax_used = []
    for k in range(1, len(points)):
        prev = chosen[-1].best.q
        dt = t_pts[k] - t_pts[k - 1]
        if opts["dtheta_max_deg"] is not None:
            dmax = np.full(len(free), np.deg2rad(opts["dtheta_max_deg"]))
        else:
            dmax = np.where(np.isfinite(vlim), fraction * vlim * dt, np.deg2rad(_FALLBACK_DTHETA_DEG))
        dmax_used.append(np.rad2deg(dmax).tolist())
        if opts["bound_joint_steps"]:
            ctx.step_bound = (prev, fraction * robot.velocity_limits * dt)
        searches = _phase2_point(ctx, points[k], tangents[k], prev, chosen1.branch, dmax, opts["candidates"], rng)
        best = pick(searches)
        trials.append(sum(s.trials for s in searches) if best is None else best.trials)
        iters.append(sum(s.iterations for s in searches) if best is None else best.iterations)
        if best is None:
            # No draw produced a posture: keep the free joints of point k-1 (continuation).
            held = ctx.evaluate(prev[free], prev, points[k], tangents[k], chosen1.branch)
            if held is None:
                return chosen, (f"path point {k}: no posture on the IK branch of point {k - 1} found in "
                                f"{opts['i_max']} iterations (the branch may not reach it within the joint "
                                f"and velocity limits)"), trials, iters, dmax_used
            best = Search(best=held, branch=chosen1.branch)
        chosen.append(best)
    ctx.step_bound = None
    return chosen, "", trials, iters, dmax_used


def pick(searches: list[Search]) -> Search | None:
    """The converged search with the largest condition number, else the smallest deviation."""
    done = [s for s in searches if s.converged]
    if done:
        return max(done, key=lambda s: s.best.cond)
    found = [s for s in searches if s.best is not None]
    return min(found, key=lambda s: s.best.dev) if found else None


