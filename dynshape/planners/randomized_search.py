"""The paper's search at one path point (Sec. III-A steps 1-5), for the randomized planner.

A :class:`SearchContext` holds what every search of a plan shares (robot, measure, free and
solved joints, tolerances, counters); :meth:`SearchContext.search` runs steps 1-5 at one point
from a sampler of global draws (step 1), and :func:`pick` chooses among independent searches the
converged one with the largest condition number (paper: "choose the arm posture which has the
largest condition number").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dynshape.measure.numeric import PostureMeasure
from dynshape.model.ik import newton_ik
from dynshape.model.limits import POSITION_TOL
from dynshape.model.robot import Robot

__all__ = ["Posture", "Search", "SearchContext", "pick", "det_sign"]


def det_sign(A: np.ndarray) -> int:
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
    branch: int = 0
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
    log: list = field(default_factory=list)

    def __post_init__(self):
        self.lo, self.hi = self.robot.position_limits.T.copy()
        self.lo -= POSITION_TOL  # rounding slack, as in model.limits
        self.hi += POSITION_TOL

    def evaluate(self, z: np.ndarray, seed_q: np.ndarray, p: np.ndarray, u_t: np.ndarray,
                 sign: int) -> Posture | None:
        """IK for the solved joints with the free joints at ``z``, seeded from ``seed_q``.

        None when IK fails, leaves the joint limits, lands on another branch than ``sign`` or
        (phase 2) moves a joint further from the previous point's posture than ``step_bound``.
        """
        self.evaluations += 1
        q0 = seed_q.copy()
        q0[self.free] = z
        q, err, _, J, _ = newton_ik(self.robot, p, q0, self.solved)
        if err > 1e-10 or ((q < self.lo) | (q > self.hi)).any():
            self.ik_failures += 1
            return None
        if self.step_bound is not None and np.any(np.abs(q - self.step_bound[0]) > self.step_bound[1]):
            self.step_rejections += 1
            return None
        if det_sign(J[:, self.solved]) != sign:
            self.ik_failures += 1  # Newton jumped to another branch: not continuous with the seed
            return None
        dev, cond = self.measure(q, u_t, J)
        return Posture(q, dev, cond)

    def search(self, p: np.ndarray, u_t: np.ndarray, sign: int,
               sample: Callable[[], Posture | None]) -> Search:
        """Steps 1-5 of the paper's search at one path point."""
        out = Search(branch=sign)
        r = len(self.free)
        while out.iterations < self.i_max:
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
                        cand = self.evaluate(z, center.q, p, u_t, sign)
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


def pick(searches: list[Search]) -> Search | None:
    """The converged search with the largest condition number, else the smallest deviation."""
    done = [s for s in searches if s.converged]
    if done:
        return max(done, key=lambda s: s.best.cond)
    found = [s for s in searches if s.best is not None]
    return min(found, key=lambda s: s.best.dev) if found else None


