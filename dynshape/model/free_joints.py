"""Free joints of a redundant arm: which r = n - m_eff joints a search sets, the others solved.

The paper's convention, the first n - m joints, is right for planar arms (the distal joints form
a 2R "elbow" that places the tool), but on a 6-7 joint arm with a 3-D position task it leaves only
the wrist to place the tool: the solved joints' Jacobian is singular everywhere and no posture is
ever found. :func:`choose_free_joints` samples postures that reach the path points and keeps the
first n - m when their solved Jacobian is about as well conditioned there as the best subset's
(median smallest singular value within ``keep_default_ratio`` of the best); otherwise it scores
the well-conditioned subsets the way the randomized planner uses them (free joints drawn at
random, the rest solved by Newton) and takes the best.

Everything here works on a general *task Jacobian* (rows = task equations, :class:`TaskEquations`;
the first m rows are always the tool position's): the tool position (:class:`PositionEquations`),
or position + a held tool axis (:class:`AxisEquations`, m_eff = m + 2: a torch axis held with its
roll free); :func:`square_newton` solves the remainder of any such task.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError
from dynshape.model.limits import POSITION_TOL
from dynshape.model.newton import LevenbergMarquardt, Safeguards, SquareStep, newton
from dynshape.model.orientation import Orientation
from dynshape.model.redundancy import elbow_is_exact, nearest_turn, one_turn_range, wide_joints
from dynshape.model.robot import Robot

__all__ = ["TaskEquations", "PositionEquations", "AxisEquations", "square_newton", "newton_on", "reaching_postures",
           "task_branches", "FreeJointChoice", "choose_free_joints"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Safeguards (dynshape.model.newton): full IK takes one trial per step (a failed one raises the
# damping instead of halving); the square solve halves up to 11 times and gives up on a crawl.
_REACH = Safeguards(halvings=0, stalls=None)
_SQUARE = Safeguards(halvings=11)
_STRICT_SQUARE = SquareStep(strict=True)


class TaskEquations:
    """The equations a posture must satisfy at path point ``k``: ``e(q, k) = 0`` and ``de/dq``.

    Subclass (or duck-type) with ``m`` (number of equations, the rows of the task Jacobian) and
    ``__call__(q, k) -> (residual (m,), J (m, n))`` where ``residual = target_k - f(q)`` and
    ``J = df/dq`` (so that a Newton step is ``J^-1 residual``). :class:`PositionEquations` is the
    tool position; a position + orientation task stacks its extra rows the same way.
    """

    m: int
    n_points: int

    def __call__(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError


@dataclass
class PositionEquations(TaskEquations):
    """The tool position at the path points: ``residual = p_k - p(q)``, ``J`` the position Jacobian."""

    robot: Robot
    points: np.ndarray  # (P, m)

    def __post_init__(self):
        self.points = np.atleast_2d(np.asarray(self.points, dtype=float))
        self.m = self.robot.m
        self.n_points = len(self.points)

    def __call__(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.at(q, self.points[k])

    def at(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(residual (m,), J (m, n))`` at ``q`` for the target ``p`` (m,)."""
        robot = self.robot
        model, data, fid = robot.model, robot.data, robot.frame_id
        J = pin.computeFrameJacobian(model, data, q, fid, _LWA)[robot.rows]
        # updateFramePlacement: the placement computeFrameJacobian stored, recomputed (the same
        # bits), for less than reading data.oMf[fid].
        return p - pin.updateFramePlacement(model, data, fid).translation[robot.rows], J


class AxisEquations(TaskEquations):
    """Tool position and a held tool axis at the path points: ``m + 2`` equations.

    The rows of :func:`dynshape.model.task_space.task_and_jacobian` (``p_k - p(q)``, then
    ``-Nd^T a(q)``; Jacobian ``[J_p; (a x n_i)^T J_w]``), evaluated lean for the planners' inner
    loop: the normal basis ``Nd`` is computed once and the cross products are one product with a
    constant matrix (NumPy's ``cross`` would cost four times the rest of the evaluation). The
    axis rows vanish for the reversed axis too: screen solutions with :meth:`along`. A cone
    (``tolerance_deg > 0``) is held here as an equality at its axis.

    Parameters
    ----------
    robot : Robot
    points : ndarray (P, m)
        Target tool positions, m (path points, or any grid of targets).
    orientation : Orientation
    """

    def __init__(self, robot: Robot, points: np.ndarray, orientation: Orientation):
        self.robot, self.orientation = robot, orientation
        self.points = np.atleast_2d(np.asarray(points, dtype=float))
        self.m, self.n_points = robot.m + 2, len(self.points)
        rows = list(robot.rows)
        self._m = len(rows)
        self._rows = slice(rows[0], rows[-1] + 1) if rows == list(range(rows[0], rows[-1] + 1)) else rows
        self._d = np.asarray(orientation.direction, dtype=float)
        self._col, self._sign = orientation.index, orientation.sign

        def minus_skew(v):  # a -> a x v
            return -np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])

        nd = orientation.normals()  # (3, 2)
        self._nt = nd.T.copy()
        self._w = np.vstack([minus_skew(nd[:, 0]), minus_skew(nd[:, 1])])  # (6, 3): a -> [a x n_1, a x n_2]

    def at(self, q: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(residual (m + 2,), J (m + 2, n))`` at ``q`` for the target ``p`` (m,)."""
        robot = self.robot
        data = robot.data
        J6 = pin.computeFrameJacobian(robot.model, data, q, robot.frame_id, _LWA)
        oMf = data.oMf[robot.frame_id]  # each access of Pinocchio's attributes copies: once each
        a = self._sign * oMf.rotation[:, self._col]
        m, rows = self._m, self._rows
        e = np.empty(m + 2)
        e[:m] = p - oMf.translation[rows]
        e[m:] = -(self._nt @ a)
        J = np.empty((m + 2, robot.n))
        J[:m] = J6[rows]
        J[m:] = (self._w @ a).reshape(2, 3) @ J6[3:]
        return e, J

    def __call__(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.at(q, self.points[k])

    def along(self, q: np.ndarray) -> bool:
        """Whether the held axis points along (not against) its direction at ``q`` (n,)."""
        robot = self.robot
        pin.framesForwardKinematics(robot.model, robot.data, q)
        return bool(self._sign * (robot.data.oMf[robot.frame_id].rotation[:, self._col] @ self._d) > 0.0)


def _reach(eqs: TaskEquations, k: int, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, tol: float = 1e-10,
           max_iter: int = 100) -> np.ndarray | None:
    """Full IK of all joints (Levenberg-Marquardt projected onto the limits), None on failure."""
    r = newton(lambda x: eqs(x, k), q, LevenbergMarquardt(), tol=tol, max_iter=max_iter, guard=_REACH, limits=(lo, hi))
    return r.q if r.converged else None


def square_newton(eqs: TaskEquations, k: int, q: np.ndarray, solved: list[int], tol: float = 1e-10,
                  max_iter: int = 30) -> tuple[np.ndarray, np.ndarray] | None:
    """Newton on the ``solved`` joints only (square) for any :class:`TaskEquations`; ``(q, J)`` or None.

    The general-task counterpart of :func:`dynshape.model.ik.newton_ik` at path point ``k``
    (:func:`newton_on` with ``eqs(., k)``); joint limits are not checked.
    """
    return newton_on(lambda x: eqs(x, k), q, solved, tol, max_iter)


def newton_on(task, q: np.ndarray, solved: list[int] | slice, tol: float = 1e-10, max_iter: int = 30
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """Square Newton on the ``solved`` joints for ``task(q) -> (residual, J)``; ``(q, J)`` or None.

    :func:`dynshape.model.newton.newton` with a strict :class:`~dynshape.model.newton.SquareStep`:
    steps of at most 0.5 rad, halved while they do not reduce the residual (up to 11 times). It
    gives up (None) when the residual norm stays above ``tol`` after ``max_iter`` steps, when
    no halving reduces it, when the solved joints' Jacobian is singular, or when it crawls (less
    than 0.1 % per step five times running, while above 1e-6): a target the solved joints cannot
    reach for these free joints, which would otherwise cost all ``max_iter`` steps. ``J`` is the
    task Jacobian at the returned ``q``.
    """
    r = newton(task, q, _STRICT_SQUARE, solved, tol=tol, max_iter=max_iter, guard=_SQUARE)
    return (r.q, r.J) if r.converged else None


def reaching_postures(robot: Robot, equations: TaskEquations, indices: Sequence[int], per_point: int,
                      rng: np.random.Generator) -> dict[int, list[np.ndarray]]:
    """Postures inside the limits that satisfy ``equations`` at path points ``indices``.

    Full IK from ``per_point`` starts drawn uniformly (``rng``) over the joints' one-turn ranges
    (:func:`one_turn_range`); failed starts are dropped. Returns ``{k: [q, ...]}``.
    """
    lo, hi = robot.position_limits.T
    box = one_turn_range(robot, range(robot.n))
    out: dict[int, list[np.ndarray]] = {}
    for k in indices:
        out[k] = []
        for _ in range(per_point):
            q = _reach(equations, k, rng.uniform(box[:, 0], box[:, 1]), lo, hi)
            if q is not None:
                out[k].append(q)
    return out


def task_branches(robot: Robot, equations: TaskEquations, k: int, starts: int, rng: np.random.Generator,
                  key: Callable[[np.ndarray, np.ndarray], tuple[int, ...]], lo: np.ndarray, hi: np.ndarray
                  ) -> tuple[dict[tuple[int, ...], list[np.ndarray]], int]:
    """Full-IK postures at path point ``k`` by IK branch, ``{key: [q (n,), ...]}``, and how many solves reached it.

    :func:`reaching_postures` from ``starts`` draws (``rng``); a solution is kept with its wide
    joints at the turn nearest the mid configuration (a fresh start), inside ``[lo, hi]``, a held
    axis along its direction (``equations.along``, when it has one) and ``key(q, J)`` (a tuple
    of signs) non-singular. The branches a search starts on, and its first Newton seeds.
    """
    mid, wide = robot.mid_configuration(), wide_joints(robot)
    found = reaching_postures(robot, equations, [k], starts, rng)[k]
    banks: dict = {}
    for q in found:
        q = nearest_turn(q, mid, wide)
        if ((q < lo) | (q > hi)).any() or (hasattr(equations, "along") and not equations.along(q)):
            continue
        b = key(q, equations(q, k)[1])
        if 0 not in b:
            banks.setdefault(b, []).append(q)
    return banks, len(found)


# --- free joints: the choice ---------------------------------------------------------------------

@dataclass
class FreeJointChoice:
    """The free joints of a plan and why (:func:`choose_free_joints`).

    Attributes
    ----------
    free, solved : list of int
        The r free and m_eff solved joints, sorted.
    reason : str
        ``"explicit"`` (given), ``"default"`` (the first n - m, well conditioned) or
        ``"chosen"`` (the default was not; the best-scoring subset).
    samples : int
        Sampled postures that reach the path points (the basis of every figure below).
    sigma_median : dict
        Solved joints (tuple) -> median over the samples of ``sigma_min(J[:, solved])``.
    draw_score : dict
        Solved joints -> mean ``sigma_min(J_s)`` over random free-joint draws, 0 for a draw the
        solved joints cannot complete (scored subsets only).
    singular : bool
        The chosen solved joints' Jacobian is singular (``sigma_min <= 1e-8 sigma_max(J)``) at
        every sample: a search over these free joints cannot start.
    suggestion : list of int or None
        The best-scoring free joints (for messages when the given ones are singular).
    """

    free: list[int]
    solved: list[int]
    reason: str
    samples: int = 0
    sigma_median: dict = field(default_factory=dict)
    draw_score: dict = field(default_factory=dict)
    singular: bool = False
    suggestion: list[int] | None = None

    def summary(self, robot: Robot) -> dict:
        """A JSON-ready record (joint names, figures) for a plan's ``info``."""
        names = robot.joint_names
        solved = tuple(self.solved)
        return {"free_joints": [names[j] for j in self.free], "reason": self.reason, "samples": self.samples,
                "sigma_min_median": self.sigma_median.get(solved),
                "draw_score": self.draw_score.get(solved),
                "singular": self.singular,
                "suggestion": None if self.suggestion is None else [names[j] for j in self.suggestion]}


def choose_free_joints(robot: Robot, points: np.ndarray | None = None, seed: int = 0, *,
                       equations: TaskEquations | None = None, free: Sequence[int] | None = None,
                       per_point: int = 6, draws_per_point: int = 8, keep_default_ratio: float = 0.1,
                       max_scored: int = 8, exact_ratio: float = 0.5) -> FreeJointChoice:
    """Choose the free joints so that the solved joints' task Jacobian is well conditioned.

    1. Sample postures that reach the path points (``per_point`` full-IK starts at the first,
       middle and last point, seeded).
    2. For every subset S of m_eff joints, the median over the samples of
       ``sigma_min(J[:, S])``. The first n - m joints stay free (the paper's convention) when
       their solved joints' median is at least ``keep_default_ratio`` times the best subset's.
    3. Otherwise the ``max_scored`` subsets with the largest medians are scored as the
       randomized planner uses them: at each of those points ``draws_per_point`` draws of the
       free joints uniform over their (one-turn) ranges, the solved joints by Newton from the
       sampled postures; the score is the mean ``sigma_min(J_S)`` at the solutions, 0 for a draw
       no seed completes (so it counts both how often a draw works and how well conditioned it
       is). The best score wins (ties: the larger median, then the lower joint indices), unless
       a subset whose branch labels are exact (:func:`dynshape.model.redundancy.elbow_is_exact`:
       an anthropomorphic remainder) scores at least ``exact_ratio`` times as much: then the
       best such subset.

    Parameters
    ----------
    robot : Robot
    points : ndarray (P, m), optional
        The path points (used by the default :class:`PositionEquations`).
    seed : int
        Seed of this function's own generator (independent of the planner's).
    equations : TaskEquations, optional
        The task's equations (rows = task equations); default the tool position at ``points``.
        A position + orientation task passes its own; m_eff is ``equations.m``.
    free : sequence of int, optional
        Given free joints: they are kept (``reason = "explicit"``) and only assessed.

    Returns
    -------
    FreeJointChoice
    """
    if equations is None:
        if points is None:
            raise DynshapeError("choose_free_joints needs the path points or the task equations")
        equations = PositionEquations(robot, points)
    m_eff = int(equations.m)
    if not 0 < m_eff < robot.n:
        raise DynshapeError(f"choose_free_joints needs fewer task equations than joints ({m_eff} >= {robot.n})")
    default = list(range(robot.n - m_eff))
    P = int(equations.n_points)
    indices = sorted({0, (P - 1) // 2, P - 1})
    # Deterministic: a generator of its own, so the planner's random stream is untouched.
    rng = np.random.default_rng([int(seed), 0x5F3E])
    samples = reaching_postures(robot, equations, indices, per_point, rng)
    Q = [(k, q) for k in indices for q in samples[k]]
    subsets = [list(S) for S in itertools.combinations(range(robot.n), m_eff)]

    def complement(S: Sequence[int]) -> list[int]:
        return [j for j in range(robot.n) if j not in S]

    explicit = None if free is None else sorted(int(j) for j in free)
    if not Q:
        # Nothing reaches the path (the planner's reachability check reports it): the default.
        f = explicit if explicit is not None else default
        return FreeJointChoice(free=f, solved=complement(f), reason="explicit" if explicit else "default")
    Js = np.array([equations(q, k)[1] for k, q in Q])  # (S, m_eff, n)
    smax = np.linalg.svd(Js, compute_uv=False)[:, 0]
    sig = {tuple(S): np.linalg.svd(Js[:, :, S], compute_uv=False)[:, -1] for S in subsets}
    med = {S: float(np.median(v)) for S, v in sig.items()}
    best_med = max(med.values())

    def singular(S: list[int]) -> bool:
        return bool(np.all(sig[tuple(S)] <= 1e-8 * smax))

    def finish(f: list[int], reason: str, scores: dict, suggestion=None) -> FreeJointChoice:
        S = complement(f)
        return FreeJointChoice(free=f, solved=S, reason=reason, samples=len(Q), sigma_median=med,
                               draw_score=scores, singular=singular(S), suggestion=suggestion)

    if explicit is not None and not singular(complement(explicit)):
        return finish(explicit, "explicit", {})
    if explicit is None and med[tuple(complement(default))] >= keep_default_ratio * best_med:
        return finish(default, "default", {})

    # Score the best-conditioned subsets by draws as phase 1 makes them.
    ranked = sorted(subsets, key=lambda S: (-med[tuple(S)], S))[:max_scored]
    lo, hi = robot.position_limits.T
    lo, hi = lo - POSITION_TOL, hi + POSITION_TOL
    scores: dict = {}
    for S in ranked:
        F = complement(S)
        box = one_turn_range(robot, F)
        total, count = 0.0, 0
        for k in indices:
            for _ in range(draws_per_point):
                z = rng.uniform(box[:, 0], box[:, 1])
                count += 1
                for q in samples[k][:4]:
                    q0 = q.copy()
                    q0[F] = z
                    sol = square_newton(equations, k, q0, S)
                    if sol is not None and np.all((sol[0] >= lo) & (sol[0] <= hi)):
                        total += float(np.linalg.svd(sol[1][:, S], compute_uv=False)[-1])
                        break
        scores[tuple(S)] = total / max(count, 1)
    order = sorted(ranked, key=lambda S: (-scores[tuple(S)], -med[tuple(S)], S))
    best = order[0]
    # Exact branch labels (an anthropomorphic remainder) are worth a somewhat lower score: on the
    # arm7 seam the spherical-shoulder remainder (joints 1, 2, 4) converged on 2 of 2 seeds where
    # the 5 % better scored joints 1, 3, 4 (elbow label not exact) converged on 0 of 4.
    exact = {tuple(S): all(elbow_is_exact(robot, q, S) for _, q in Q[:4]) for S in order}
    labelled = [S for S in order if exact[tuple(S)]]
    if labelled and scores[tuple(labelled[0])] >= exact_ratio * scores[tuple(best)]:
        best = labelled[0]
    if explicit is not None:
        return finish(explicit, "explicit", scores, suggestion=complement(best))
    return finish(complement(best), "chosen", scores)
