"""Newton iterations on a task: one loop, its step rules and its safeguards.

A *task* maps a posture to its residual and Jacobian, ``task(q) -> (e (rows,), J (rows, n))``
with ``e = target - f(q)`` and ``J = df/dq``, so that a Newton step solves ``J dq = e``.
:func:`newton` iterates a step rule on the ``solved`` joints (the others held at their start
values), optionally projected onto box limits:

* :class:`SquareStep`: ``J_s dq = e`` for a square ``J_s`` (as many solved joints as task rows);
  the start decides the solution branch;
* :class:`MinNormStep`: ``dq = J_s^T (J_s J_s^T + lambda I)^-1 e``, the smallest step that meets
  the linearized task (a redundant arm moves as little as possible along its self-motion);
* :class:`LevenbergMarquardt`: the same with a damping relative to ``|J_s|^2`` that shrinks after
  every accepted step and grows when no step is accepted.

The safeguards (:class:`Safeguards`) are the same for every rule: a step cap, a halving line
search, and two early exits, a crawl (a residual that barely shrinks: a target out of reach) and
a stationary point with a residual (the closest posture). :func:`newton_batch` is the loop for
many postures at once (each step taken as it is, no line search) on a batched task.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgesv

__all__ = ["Task", "BatchTask", "Safeguards", "NewtonResult", "StepRule", "SquareStep", "MinNormStep",
           "LevenbergMarquardt", "BatchMinNormStep", "newton", "newton_batch", "solve_square", "as_index",
           "CONVERGED", "MAX_ITER", "NO_DESCENT", "CRAWLING", "STATIONARY", "SINGULAR"]

# A task at one target: posture (n,) -> (residual (rows,), Jacobian (rows, n)).
Task = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
# A task over a batch: postures (S, n) and their row numbers in the batch (S,) -> (residuals (S, rows),
# Jacobians (S, rows, n)). The row numbers let each posture have its own target.
BatchTask = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

# Why an iteration ended (NewtonResult.status).
CONVERGED = "converged"      # residual norm at most tol
MAX_ITER = "max_iter"        # max_iter steps taken without converging
NO_DESCENT = "no_descent"    # no halving of the step reduced the residual (out of reach or singular)
CRAWLING = "crawling"        # the residual shrank by less than the crawl ratio several steps running
STATIONARY = "stationary"    # J_s^T e vanishes with a residual: the closest posture (out of reach)
SINGULAR = "singular"        # the step's linear system is singular (or its solution not finite)


@dataclass(frozen=True)
class Safeguards:
    """How :func:`newton` keeps a step rule safe.

    Attributes
    ----------
    max_step : float or None
        Largest change of any joint in one step, rad (m for prismatic joints); longer steps are
        scaled down. None: steps are not capped.
    halvings : int or None
        A step that does not reduce the residual norm is halved, up to this many times; None:
        every step is taken as it is (no line search).
    stalls : int or None
        Give up (``CRAWLING``) after this many accepted steps in a row that each leave more than
        ``crawl`` of the residual norm, while it is above ``crawl_floor``; None: never.
    crawl : float
        Residual ratio of a crawling step.
    crawl_floor : float
        Residual norm below which crawling is convergence, not a failure.
    stationary : bool
        Give up (``STATIONARY``) where ``|J_s^T e| < 1e-12 |J_s| |e|`` (``J_s`` of the step just
        taken, ``e`` after it): a stationary point of ``|e|`` with a residual.
    """

    max_step: float | None = 0.5
    halvings: int | None = 12
    stalls: int | None = 5
    crawl: float = 0.999
    crawl_floor: float = 1e-6
    stationary: bool = False


class NewtonResult(NamedTuple):
    """Outcome of :func:`newton` (a named tuple: cheap to make in the planners' inner loops).

    Attributes
    ----------
    q : ndarray (n,)
        Final posture: the last accepted iterate (the converged one on success).
    residual : ndarray (rows,)
        The task residual at ``q``.
    J : ndarray (rows, n)
        The task Jacobian at ``q``.
    error : float
        ``|residual|``.
    iterations : int
        Steps computed (a Levenberg-Marquardt retry with more damping counts as one).
    status : str
        ``CONVERGED``, ``MAX_ITER``, ``NO_DESCENT``, ``CRAWLING``, ``STATIONARY`` or ``SINGULAR``.
    """

    q: np.ndarray
    residual: np.ndarray
    J: np.ndarray
    error: float
    iterations: int
    status: str

    @property
    def converged(self) -> bool:
        """Whether the residual norm reached the tolerance."""
        return self.status == CONVERGED


def solve_square(A: np.ndarray, b: np.ndarray, strict: bool = False) -> np.ndarray:
    """``A^-1 b`` for a small square ``A`` (r, r), ``b`` (r,).

    LAPACK's ``gesv`` called directly: the routine behind ``np.linalg.solve`` (the same bits at
    these sizes) without the NumPy wrapper's overhead, which is several times the work for the
    3 x 3 to 5 x 5 systems of the planners' inner loops. Not ``strict``: Cramer's rule for 2 x 2
    (the call overhead dominates there), and the least-squares solution when ``A`` is singular.
    ``strict``: ``gesv`` at every size.

    Raises
    ------
    numpy.linalg.LinAlgError
        ``strict`` and ``A`` singular, or the solution not finite (a numerical failure).
    """
    if strict:
        _, _, x, info = dgesv(A, b)
        if info == 0 and math.isfinite(float(x.sum())):  # sum: NaN or inf if any entry is
            return x
        raise np.linalg.LinAlgError(f"singular {A.shape[0]} x {A.shape[0]} system (LAPACK gesv info {info})")
    if A.shape == (2, 2):
        # On Python floats: the same IEEE operations as on NumPy scalars (the same bits) at a
        # fraction of their cost.
        (a00, a01), (a10, a11) = A.tolist()
        det = a00 * a11 - a01 * a10
        if abs(det) > 1e-14 * max(max(abs(a00), abs(a01), abs(a10), abs(a11)) ** 2, 1e-300):
            b0, b1 = b.tolist()
            return np.array([(a11 * b0 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det])
    else:
        _, _, x, info = dgesv(A, b)
        if info == 0 and math.isfinite(float(x.sum())):
            return x
    return np.linalg.lstsq(A, b, rcond=None)[0]


def as_index(joints: Sequence[int] | slice | None) -> slice | list[int]:
    """Joint indices as a slice when contiguous (cheaper than fancy indexing in the inner loops)."""
    if joints is None:
        return slice(None)
    if isinstance(joints, slice):
        return joints
    idx = [int(j) for j in joints]
    if idx and idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return idx


class StepRule:
    """How :func:`newton` steps: ``rule(J_s, e) -> dq``; ``numpy.linalg.LinAlgError`` when its system is singular.

    ``retry`` and ``accepted`` let a rule adapt (:class:`LevenbergMarquardt`); a plain rule
    never retries a step that no halving made descend.
    """

    def __call__(self, Js: np.ndarray, e: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def retry(self) -> bool:
        """Whether to recompute a step that no halving made descend (then it counts as a step)."""
        return False

    def accepted(self) -> None:
        """Called after every accepted step."""


class SquareStep(StepRule):
    """``J_s dq = e`` with ``J_s`` square (:func:`solve_square`; ``strict``: a singular ``J_s`` ends the solve)."""

    def __init__(self, strict: bool = False):
        self.strict = strict

    def __call__(self, Js: np.ndarray, e: np.ndarray) -> np.ndarray:
        return solve_square(Js, e, self.strict)


class MinNormStep(StepRule):
    """``dq = J_s^T (J_s J_s^T + damping I)^-1 e``: the least-norm step meeting the linearized task.

    ``damping`` is absolute (the task's units squared); 0 gives the pseudo-inverse step of a full
    row rank ``J_s``. A singular system ends the solve (``SINGULAR``).
    """

    def __init__(self, damping: float = 0.0):
        self.damping = damping

    def __call__(self, Js: np.ndarray, e: np.ndarray) -> np.ndarray:
        return Js.T @ solve_square(Js @ Js.T + self.damping * np.eye(len(e)), e, strict=True)


class LevenbergMarquardt(StepRule):
    """Damped least squares with an adaptive damping ``lambda |J_s|_F^2`` (a fresh object per solve).

    ``lambda`` starts at ``damping``, is divided by ``shrink`` (down to ``floor``) after every
    accepted step and multiplied by ``grow`` when no halving of a step descends (the step is then
    recomputed, while ``lambda`` is below ``ceiling``): Gauss-Newton near a solution, a short
    gradient step where the linearization is poor.
    """

    def __init__(self, damping: float = 1e-6, grow: float = 100.0, shrink: float = 10.0, floor: float = 1e-12,
                 ceiling: float = 1e3):
        self.lam, self.grow, self.shrink, self.floor, self.ceiling = damping, grow, shrink, floor, ceiling

    def __call__(self, Js: np.ndarray, e: np.ndarray) -> np.ndarray:
        JJ = Js @ Js.T
        scale = max(float(JJ.trace()), 1e-300)
        return Js.T @ solve_square(JJ + self.lam * scale * np.eye(len(e)), e, strict=True)

    def retry(self) -> bool:
        """Raise the damping and recompute the step, unless it is at the ceiling."""
        if self.lam < self.ceiling:
            self.lam *= self.grow
            return True
        return False

    def accepted(self) -> None:
        """Lower the damping towards Gauss-Newton."""
        self.lam = max(self.lam / self.shrink, self.floor)


def newton(task: Task, q: np.ndarray, step: StepRule, solved: Sequence[int] | slice | None = None, *,
           tol: float = 1e-10, max_iter: int = 50, guard: Safeguards = Safeguards(),
           limits: tuple[np.ndarray, np.ndarray] | None = None) -> NewtonResult:
    """Iterate ``step`` on the ``solved`` joints of ``q`` (n,) until ``|task(q)[0]| <= tol``.

    Parameters
    ----------
    task : callable
        ``task(q) -> (residual (rows,), J (rows, n))``, residual ``target - f(q)``, ``J = df/dq``.
    q : ndarray (n,)
        Start posture (not modified).
    step : StepRule
        :class:`SquareStep`, :class:`MinNormStep` or :class:`LevenbergMarquardt` (a fresh one per
        solve: it adapts its damping).
    solved : sequence of int or slice, optional
        The joints stepped (default all); the others keep their start values. A slice is
        cheaper in the inner loops (:func:`as_index`).
    tol : float
        Residual norm of convergence (the task's units).
    max_iter : int
        Maximum number of steps.
    guard : Safeguards
    limits : (lo, hi), optional
        Bounds of the solved joints, each (len(solved),): the start and every step are projected
        (clipped) onto them.

    Returns
    -------
    NewtonResult
    """
    # Not turned into a slice here: the layout of J[:, sel] (a view, or a column-gathered copy in
    # Fortran order) decides which BLAS kernels, and so which roundings, the step takes.
    sel = slice(None) if solved is None else (solved if isinstance(solved, slice) else list(solved))
    q = np.array(q, dtype=float)
    if limits is not None:
        lo, hi = limits
        q[sel] = np.clip(q[sel], lo, hi)
    e, J = task(q)
    # ``e.dot(e)``: the BLAS dot product ``e @ e`` calls, without the matmul dispatch (a third of the cost).
    err = math.sqrt(e.dot(e))
    adapts = type(step).accepted is not StepRule.accepted
    max_step, halvings, stalls_max, crawl = guard.max_step, guard.halvings, guard.stalls, guard.crawl
    trials = 1 if halvings is None else halvings + 1
    it = stalls = 0
    while True:
        if err <= tol:
            return NewtonResult(q, e, J, err, it, CONVERGED)
        if it >= max_iter:
            return NewtonResult(q, e, J, err, it, MAX_ITER)
        it += 1
        Js = J[:, sel]
        try:
            dq = step(Js, e)
        except np.linalg.LinAlgError:
            return NewtonResult(q, e, J, err, it, SINGULAR)
        if max_step is not None:
            biggest = max(map(abs, dq.tolist()))  # Python's max: a fraction of NumPy's cost at these sizes
            if biggest > max_step:
                dq *= max_step / biggest
        for _ in range(trials):
            q_try = q.copy()
            if limits is None:
                moved = q_try[sel]  # a view for a slice: the sum lands in q_try; a copy for a list
                moved += dq
                if not isinstance(sel, slice):
                    q_try[sel] = moved
            else:
                q_try[sel] = np.clip(q_try[sel] + dq, lo, hi)
            e_try, J_try = task(q_try)
            err_try = math.sqrt(e_try.dot(e_try))
            if halvings is None or err_try < err:
                break
            dq = dq * 0.5
        else:
            if step.retry():
                continue
            return NewtonResult(q, e, J, err, it, NO_DESCENT)
        if adapts:
            step.accepted()
        slow = err_try > crawl * err
        q, e, J, err = q_try, e_try, J_try, err_try
        if err <= tol:
            continue
        if stalls_max is not None:
            stalls = stalls + 1 if slow else 0
            if stalls >= stalls_max and err > guard.crawl_floor:
                return NewtonResult(q, e, J, err, it, CRAWLING)
        if guard.stationary and np.linalg.norm(Js.T @ e) < 1e-12 * max(np.linalg.norm(Js), 1e-12) * err:
            return NewtonResult(q, e, J, err, it, STATIONARY)


class BatchMinNormStep:
    """Batched damped minimum-norm steps ``dq_s = J_s^T (J_s J_s^T + lambda_s I)^-1 e_s``.

    ``lambda_s = damping + relative tr(J_s J_s^T)``: ``relative`` alone (tiny) is exact Newton
    where a square ``J_s`` is regular and a bounded step where it is singular; ``damping`` alone
    the absolute damping of :class:`MinNormStep`.
    """

    def __init__(self, damping: float = 0.0, relative: float = 0.0):
        self.damping, self.relative = damping, relative

    def __call__(self, Js: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Steps (S, len(solved)) for Jacobians ``Js`` (S, rows, len(solved)) and residuals ``e`` (S, rows)."""
        JJt = Js @ Js.transpose(0, 2, 1)
        eye = np.eye(JJt.shape[1])
        if self.relative:
            lam = self.relative * np.trace(JJt, axis1=1, axis2=2)[:, None, None] + self.damping
            A = JJt + lam * eye
        else:
            A = JJt + self.damping * eye
        return (Js.transpose(0, 2, 1) @ np.linalg.solve(A, e[:, :, None]))[:, :, 0]


def newton_batch(task: BatchTask, Q: np.ndarray, step: BatchMinNormStep, solved: Sequence[int] | None = None, *,
                 stop_tol: float, max_iter: int, max_step: float | None = None, freeze: bool = True,
                 give_up: tuple[int, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton steps on many postures at once, each step taken as it is (no line search).

    Every posture's numbers are those of a batch of one: postures are evaluated and stepped
    together only for speed.

    Parameters
    ----------
    task : callable
        ``task(Q (k, n), rows (k,)) -> (residuals (k, rows), J (k, rows, n))`` (``rows``: the
        postures' indices in ``Q``, for per-posture targets).
    Q : ndarray (S, n)
        Start postures (not modified).
    step : BatchMinNormStep
    solved : sequence of int, optional
        The joints stepped (default all).
    stop_tol : float
        A posture whose residual norm is below this stops stepping.
    max_iter : int
        Maximum number of steps.
    max_step : float, optional
        Largest change of any joint in one step of a posture (its step is scaled down).
    freeze : bool
        Stop stepping each posture on its own once below ``stop_tol``. False: every posture steps
        until all are below it.
    give_up : (iterations, error), optional
        Stop stepping a posture whose residual norm is still above ``error`` after ``iterations``
        steps. A posture with a non-finite residual always stops (a numerical failure).

    Returns
    -------
    Q : ndarray (S, n)
        Final postures.
    error : ndarray (S,)
        Residual norm at each final posture.
    J : ndarray (S, rows, n)
        Task Jacobian at each final posture.
    """
    Q = np.array(Q, dtype=float)
    S = Q.shape[0]
    if S == 0:
        return Q, np.zeros(0), np.zeros((0, 0, Q.shape[1]))
    error = np.full(S, np.nan)
    J_out = None
    cols = None if solved is None else np.asarray(solved)
    live = np.arange(S)
    for it in range(max_iter + 1):
        e, J = task(Q[live], live)
        err = np.sqrt(np.einsum("si,si->s", e, e))
        if J_out is None:
            J_out = np.empty((S,) + J.shape[1:])
        error[live], J_out[live] = err, J
        done = err < stop_tol
        keep = ~done if freeze else np.full(live.size, not done.all())
        keep &= np.isfinite(err)
        if give_up is not None and it >= give_up[0]:
            keep &= ~(err > give_up[1])
        if it == max_iter or not keep.any():
            break
        live, e, J = live[keep], e[keep], J[keep]
        Js = J if cols is None else J[:, :, cols]
        dq = step(Js, e)
        if max_step is not None:
            biggest = np.abs(dq).max(axis=1)
            dq *= np.minimum(1.0, max_step / np.maximum(biggest, 1e-300))[:, None]
        if cols is None:
            Q[live] += dq
        else:
            Q[np.ix_(live, cols)] += dq
    return Q, error, J_out
