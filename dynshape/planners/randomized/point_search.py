"""The paper's search at one path point (Sec. III-A steps 1-5) for the randomized planner.

A :class:`SearchContext` holds what the searches of a plan share; :meth:`SearchContext.search`
runs steps 1-5 at one point from a sampler of global draws (step 1,
:func:`~dynshape.planners.randomized.branches.branch_sampler` at point 0, a draw around point
k-1's posture in phase 2), :func:`paper_choice` keeps the converged search with the largest
condition number (the paper's choice), :func:`missed_criterion` says whether a point's search
missed. Phase 1 runs the search at path point 0 (:mod:`~dynshape.planners.randomized.initial`),
phase 2 along the path (:mod:`~dynshape.planners.randomized.walk`).

A search stays on one IK branch, labelled by :func:`dynshape.model.redundancy.branch_key` (signs
of ``det J_s`` and, for a 3-joint positioning remainder, of the elbow factor): a posture whose key
differs is rejected as a jump to another branch. Wide joints (limits beyond one turn) are taken
modulo 2 pi nearest a reference posture, so that no joint ever jumps by a turn.

**Held tool axis** (``equations``, :class:`~dynshape.model.free_joints.AxisEquations`): IK solves
m + 2 equations on m + 2 joints, solutions with the axis reversed (the axis rows admit it) are
rejected, the measure stays on the position's m rows; phase 1 takes branches and Newton seeds from
full-IK postures at point 0, not a seed grid over the solved joints (3^5 Newton solves per draw).

**Least deviation** (``stall_window`` set: fewer free joints than u_max's direction has angles): a
phase-1 search stops when its best deviation has not improved by ``STALL_RTOL`` within
``stall_window`` iterations; :meth:`SearchContext.polish` then descends to a local minimum along
the self-motion (no joint is free there, so a free joint's fold, where the minimum often lies, is
no boundary), and phase 2 follows it (the polish from point k-1's posture, no global draws: the
greedy least deviation of each point jumps between basins, on the UR5 seam 58 deg of the base and
94 deg of a wrist between the last two points, too fast and away from the held-axis postures).
Without it every search is the paper's, bit for bit; ``fallback`` polishes a spatial task's
threshold search that missed ``epsilon`` and, in phase 2, also follows point k-1's posture along
the self-motion (:meth:`SearchContext.follow`), keeping the better.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from operator import attrgetter
from contextvars import ContextVar
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgesv

from dynshape.measure.numeric import PostureMeasure, normal_basis
from dynshape.model.free_joints import AxisEquations, PositionEquations, newton_on
from dynshape.model.ik import newton_ik
from dynshape.model.newton import as_index
from dynshape.model.limits import POSITION_TOL
from dynshape.model.redundancy import det_sign, elbow_sign, nearest_on_task, nearest_turn, self_motion_descent
from dynshape.model.robot import Robot

__all__ = ["Posture", "Search", "SearchContext", "paper_choice", "missed_criterion", "Key",
           "SEARCH_DEADLINE", "STALL_RTOL", "POLISH_STEP"]

Key = tuple[int, ...]  # an IK branch: signs of det J_s (and of the elbow factor)
_deviation = attrgetter("dev")

#: Wall-time deadline (``time.monotonic()``, s) of the searches of plans started under it, or None:
#: a caller that cannot wait (the NLP's baseline) sets it; a search past it stops as at i_max.
SEARCH_DEADLINE: ContextVar[float | None] = ContextVar("dynshape_search_deadline", default=None)

#: Least deviation: an improvement counts only when larger than this fraction of the best.
STALL_RTOL = 1e-3
#: rad: the polish stops when no step of this size improves the deviation (a local minimum).
POLISH_STEP = 1e-7
# The polish: least improvement, rad (the deviation rounds at ~1e-13 rad), evaluations (about 20
# halvings x 2r are needed), largest step along the self-motion, rad.
_POLISH_GAIN, _POLISH_MAX, _POLISH_MAX_STEP = 1e-11, 600, 0.05
# The alignment's Gauss-Newton (:meth:`SearchContext.align`): iterations (quadratic once near: a few
# suffice from degrees), forward-difference step and largest step along the self-motion, rad,
# step halvings before it gives up.
_ALIGN_ITERS, _ALIGN_FD, _ALIGN_MAX_STEP, _ALIGN_HALVINGS = 30, 1e-7, 0.2, 12


def _outside(q: list[float], lo: list[float], hi: list[float]) -> bool:
    """Whether a joint value of ``q`` lies below ``lo`` or above ``hi``.

    On Python floats: at the inner loop's three to seven joints a fraction of NumPy's per-call cost
    (the same comparisons).
    """
    for x, a, b in zip(q, lo, hi):
        if x < a or x > b:
            return True
    return False


def _beyond(q: list[float], bound: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether ``q`` moves a joint further from ``bound[0]`` than ``bound[1]`` (as :func:`_outside`)."""
    for x, c, w in zip(q, bound[0].tolist(), bound[1].tolist()):
        if abs(x - c) > w:
            return True
    return False


@dataclass(slots=True)
class Posture:
    q: np.ndarray
    dev: float  # rad
    cond: float
    J: np.ndarray | None = None  # held axis: the task Jacobian at q (the local steps' predictor)
    u: np.ndarray | None = None  # u_max at q, when kept (:meth:`SearchContext.project`; sign arbitrary)


@dataclass
class Search:
    best: Posture | None = None
    converged: bool = False
    trials: int = 0       # global draws (step 1)
    iterations: int = 0   # passes through steps 2-5 (the paper's i)
    branch: Key = (0,)
    history: list = field(default_factory=list)  # every candidate update, postures (n,)
    local_min: bool = False  # polished to a local minimum of the deviation (no smaller step improves)
    last_gain: int = 0       # least deviation: iteration of the last improvement beyond STALL_RTOL
    gain_dev: float = float("inf")  # the best deviation then, rad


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
    # Phase 2 with step bounds compares det J_s's sign only: the elbow factor can flip along a
    # continuous motion on non-anthropomorphic remainders (arm7, joints 1, 3, 4 solved: 2 flips
    # in 4000 small steps), while a jump to the other solution moves far beyond a step bound.
    det_only: bool = False
    limit_margin: float = 0.0  # rad inside the limits: the spline overshoots a knot at a limit
    deadline: float | None = field(default_factory=SEARCH_DEADLINE.get)  # time.monotonic(), s
    equations: AxisEquations | None = None  # a held tool axis (None: the tool position only)
    stall_window: int | None = None  # iterations; None: the paper's threshold search
    fallback: bool = False  # threshold search, spatial task: polish a point that missed epsilon
    axis_reversals: int = 0  # IK solutions rejected with the held axis reversed
    polish_evaluations: int = 0
    # The cell's posture filter (``Cell.keeps_margin`` of one posture), or None: no obstacles.
    clear: Callable[[np.ndarray], bool] | None = None
    collisions: int = 0  # IK solutions rejected for breaking the cell's margin

    def __post_init__(self):
        self.lo, self.hi = self.robot.position_limits.T.copy()
        self.lo += self.limit_margin - POSITION_TOL  # less the rounding slack of model.limits
        self.hi -= self.limit_margin - POSITION_TOL
        # The joint index lists as slices when contiguous: views instead of copies in the inner loop.
        self._solved, self._free = as_index(self.solved), as_index(self.free)
        self._lo_list, self._hi_list = self.lo.tolist(), self.hi.tolist()
        self._eqs = self.equations or PositionEquations(self.robot, np.zeros((1, self.robot.m)))

    def key(self, q: np.ndarray, J: np.ndarray) -> Key:
        """The branch of ``q``: ``J`` its task Jacobian (rows = task equations, square on the solved joints)."""
        if self.pair is None:
            return (det_sign(J[:, self._solved]),)  # the paper's 2R elbow: no second Pinocchio call
        return (det_sign(J[:, self._solved]), elbow_sign(self.robot, q, self.pair, J[:3]))  # position rows

    def evaluate(self, z: np.ndarray, seed_q: np.ndarray, p: np.ndarray, u_t: np.ndarray,
                 key: Key, ref: np.ndarray | None = None, J_seed: np.ndarray | None = None) -> Posture | None:
        """IK for the solved joints with the free joints at ``z``, seeded from ``seed_q``.

        Wide solved joints are taken at the turn nearest ``ref`` (default ``seed_q``). None when
        IK fails, leaves the limits, lands on another branch than ``key``, reverses a held axis,
        moves a joint beyond ``step_bound`` or breaks the cell's margin (``clear``). ``J_seed``, the
        task Jacobian at ``seed_q`` (on the task at ``p``): with a held axis Newton starts from
        ``-J_s^-1 J_f dz`` (one evaluation fewer).
        """
        self.evaluations += 1
        q0 = seed_q.copy()
        q0[self._free] = z
        eqs = self.equations
        if eqs is None:
            q, err, _, J, _ = newton_ik(self.robot, p, q0, self._solved)
        else:
            if J_seed is not None:
                _, _, dq, info = dgesv(J_seed[:, self._solved], J_seed[:, self.free] @ (z - seed_q[self.free]))
                if info == 0:
                    q0[self._solved] -= dq
            sol = newton_on(lambda x: eqs.at(x, p), q0, self._solved)
            (q, J), err = (sol, 0.0) if sol is not None else ((q0, None), np.inf)
        if self.wide:
            q = nearest_turn(q, seed_q if ref is None else ref, self.wide)
        q_list = q.tolist()
        if err > 1e-10 or _outside(q_list, self._lo_list, self._hi_list):
            self.ik_failures += 1
            return None
        bound = self.step_bound  # _beyond_step, inline: this is the search's inner loop
        if bound is not None and _beyond(q_list, bound):
            self.step_rejections += 1
            return None
        if (det_sign(J[:, self._solved]) != key[0]) if self.det_only else (self.key(q, J) != key):
            self.ik_failures += 1  # Newton jumped to another branch: not continuous with the seed
            return None
        if eqs is not None and not eqs.along(q):
            self.axis_reversals += 1  # the torch pointing away from the workpiece
            return None
        if self._collides(q):
            return None
        dev, cond, _ = self.measure.with_direction(q, u_t, J[:self.robot.m])  # the output: the tool position
        return Posture(q, dev, cond, None if eqs is None else J)

    def _beyond_step(self, q: np.ndarray) -> bool:
        """Whether ``q`` moves a joint beyond ``step_bound`` (counted as a step rejection)."""
        bound = self.step_bound
        if bound is None or not _beyond(q.tolist(), bound):
            return False
        self.step_rejections += 1
        return True

    def _collides(self, q: np.ndarray) -> bool:
        """Whether ``q`` breaks the cell's margin (``clear``; counted as a collision)."""
        if self.clear is None or self.clear(q):
            return False
        self.collisions += 1  # a link or the tool too close to an obstacle: the posture is skipped
        return True

    def _stalled(self, out: Search) -> bool:
        """Least deviation: no improvement by STALL_RTOL within the last stall_window iterations."""
        if out.best is not None and out.best.dev < out.gain_dev * (1.0 - STALL_RTOL):
            out.gain_dev, out.last_gain = out.best.dev, out.iterations
        return out.iterations - out.last_gain >= self.stall_window

    def search(self, p: np.ndarray, u_t: np.ndarray, key: Key,
               sample: Callable[[], Posture | None]) -> Search:
        """Steps 1-5 of the paper's search at one path point, on the branch ``key``."""
        out = Search(branch=key)
        r = len(self.free)
        stall = self.stall_window is not None
        evaluate, free = self.evaluate, self._free
        while out.iterations < self.i_max:
            if self.deadline is not None and time.monotonic() > self.deadline:
                break  # the caller's wall-time budget is spent
            if stall and self._stalled(out):
                return out
            out.trials += 1
            center = sample()  # step 1
            if center is None:
                out.iterations += 1
                continue
            while out.iterations < self.i_max:
                if stall and self._stalled(out):
                    return out
                out.iterations += 1
                eps = self.eps_factor * center.dev  # step 2
                trial = [center]
                qc, Jc = center.q, center.J
                z0 = qc[free]
                for j in range(r):
                    for sgn in (-1.0, 1.0):
                        z = z0.copy()
                        z[j] += sgn * eps
                        cand = evaluate(z, qc, p, u_t, key, J_seed=Jc)
                        if cand is not None:
                            trial.append(cand)
                m = min(trial, key=_deviation)  # step 3
                if out.best is None or m.dev < out.best.dev:
                    out.best = center = m
                    out.history.append(m.q)
                    if m.dev < self.epsilon:  # step 4
                        out.converged = True
                        return out
                else:
                    break  # back to step 1
        return out  # step 5: i > i_max

    def branch_at(self, q: np.ndarray, p: np.ndarray) -> Key:
        """The branch of ``q`` on the task at ``p`` (:meth:`key` with the task Jacobian there)."""
        return self.key(q, self.task(q, p)[1])

    def task(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(residual, task Jacobian)`` at ``q`` for the target ``p`` (position rows first)."""
        return self._eqs.at(q, p)

    def project(self, q: np.ndarray, p: np.ndarray, u_t: np.ndarray) -> Posture | None:
        """The posture meeting the task at ``p`` nearest ``q`` (a step along the self-motion), measured.

        None as :meth:`evaluate`, with no branch key (these steps are small and continuous).
        """
        self.evaluations += 1
        sol = nearest_on_task(lambda x: self.task(x, p), q)
        if sol is None or _outside(sol[0].tolist(), self._lo_list, self._hi_list):
            self.ik_failures += 1
            return None
        q, J = sol
        if self._beyond_step(q):
            return None
        if self.equations is not None and not self.equations.along(q):
            self.axis_reversals += 1
            return None
        if self._collides(q):
            return None
        dev, cond, u = self.measure.with_direction(q, u_t, J[:self.robot.m])
        return Posture(q, dev, cond, u=u)

    def follow(self, q: np.ndarray, p: np.ndarray, u_t: np.ndarray, key: Key) -> Search | None:
        """Point ``p``'s posture continuing ``q`` (point k-1's): :meth:`project`, then :meth:`polish`.

        None when the projection fails; the branch is relabelled as in :meth:`fall_back`.
        """
        held = self.project(q, p, u_t)
        if held is None:
            return None
        s = Search(best=held, branch=key, trials=1)
        self.fall_back(s, p, u_t)
        return s

    def fall_back(self, s: Search, p: np.ndarray, u_t: np.ndarray) -> None:
        """A threshold search that missed ``epsilon``: :meth:`align` its best, then :meth:`polish`
        what still misses (an aligned posture beyond a joint limit), and relabel its branch (the
        descent may cross a fold of the free joints, where ``det J_s`` changes sign)."""
        self.align(s, p, u_t)
        if not s.converged:
            self.polish(s, p, u_t)
        s.branch = self.branch_at(s.best.q, p)

    def align(self, s: Search, p: np.ndarray, u_t: np.ndarray) -> None:
        """Gauss-Newton along the self-motion on ``u_max``'s components across ``u_t`` (m - 1).

        Exact alignment is ``m - 1`` smooth equations in the ``r >= m - 1`` coordinates of the
        self-motion (the deviation angle itself is a cone there: the compass descent of
        :meth:`polish` creeps down its narrow valleys and can stop short, Panda seam: 0.86 -> 5e-3
        deg). Their Jacobian by forward differences of :meth:`project` steps, minimum-norm steps of
        at most ``_ALIGN_MAX_STEP`` rad, halved until the deviation falls (:meth:`project` keeps
        them inside the limits and ``step_bound``). Sets ``s.converged`` below ``epsilon``.
        """
        if s.best is None or s.best.dev < self.epsilon:
            return
        m = self.robot.m
        basis = normal_basis(u_t).T  # (m - 1, m)

        def across(b: Posture) -> np.ndarray:
            u = self.measure.singular(b.q)[1] if b.u is None else b.u
            return basis @ (u if u @ u_t >= 0.0 else -u)

        b, e = s.best, across(s.best)
        for _ in range(_ALIGN_ITERS):
            J = self.task(b.q, p)[1]
            V = np.linalg.svd(J)[2][J.shape[0]:].T  # (n, r): the self-motion's tangent
            D = np.empty((m - 1, V.shape[1]))
            for i in range(V.shape[1]):
                c = self.project(b.q + _ALIGN_FD * V[:, i], p, u_t)
                if c is None:
                    return
                D[:, i] = (across(c) - e) / _ALIGN_FD
            dq = V @ -np.linalg.lstsq(D, e, rcond=None)[0]
            dq *= min(1.0, _ALIGN_MAX_STEP / max(float(np.abs(dq).max()), 1e-300))
            for _ in range(_ALIGN_HALVINGS):
                c = self.project(b.q + dq, p, u_t)
                if c is not None and c.dev < b.dev:
                    break
                dq *= 0.5
            else:
                return  # no descent: a joint limit, a step bound or a fold of the self-motion
            b, e = c, across(c)
            s.best = b
            s.history.append(b.q)
            if b.dev < self.epsilon:
                s.converged = True
                return

    def polish(self, s: Search, p: np.ndarray, u_t: np.ndarray) -> None:
        """Descend from ``s.best`` to a local minimum of the deviation along the self-motion.

        :func:`~dynshape.model.redundancy.self_motion_descent` with steps :meth:`project`, from
        ``eps_factor x deviation`` down to ``POLISH_STEP`` rad. Sets ``s.local_min`` when it got
        there within ``_POLISH_MAX`` evaluations (and ``s.converged`` below ``epsilon``).
        """
        if s.best is None:
            return
        h = max(self.eps_factor * s.best.dev, POLISH_STEP)
        s.best, s.local_min, used, moves = self_motion_descent(
            lambda x: self.task(x, p), lambda x: self.project(x, p, u_t), s.best, h, POLISH_STEP,
            _POLISH_MAX_STEP, _POLISH_MAX, _POLISH_GAIN)
        s.history.extend(moves)
        self.polish_evaluations += used
        s.converged = bool(s.converged or s.best.dev < self.epsilon)


def paper_choice(searches: list[Search]) -> Search | None:
    """The converged search with the largest condition number, else the smallest deviation."""
    done = [s for s in searches if s.converged]
    if done:
        return max(done, key=lambda s: s.best.cond)
    found = [s for s in searches if s.best is not None]
    return min(found, key=lambda s: s.best.dev) if found else None


def missed_criterion(s: Search, least: bool) -> bool:
    """Whether a point's search missed its criterion (epsilon; least deviation: a local minimum)."""
    return not (s.converged or (least and s.local_min))
