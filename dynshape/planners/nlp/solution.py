"""What an NLP solve returns and how its knot data becomes a motion.

:class:`NLPResult` is the :class:`~dynshape.planners.result.PlanResult` of the NLP with what a
re-solve needs (:class:`WarmStart`: Ipopt's primal-dual solution) and where the program came from;
:class:`QuinticMotion` evaluates the quintic Hermite pieces through the knots (the plan's
trajectory and the dense-grid limit check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from dynshape.planners.nlp.hermite import QUINTIC_BASIS
from dynshape.planners.result import PlanResult

__all__ = ["WarmStart", "NLPResult", "QuinticMotion", "IpoptRun"]


@dataclass(frozen=True)
class WarmStart:
    """Ipopt's primal-dual solution of a plan: where a re-solve of the same program starts.

    Attributes
    ----------
    x : ndarray (N,)
        Decision vector (:class:`~.hermite.Layout`: rad, rad/s, rad/s^2).
    lam_x : ndarray (N,)
        Multipliers of the variable bounds.
    lam_g : ndarray (M,)
        Multipliers of the constraint rows.
    program : str
        :attr:`~.program.NLPPlanner.key` of the program that produced them (they fit no other).
    """

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    program: str


@dataclass
class NLPResult(PlanResult):
    """A plan of the NLP: a :class:`~dynshape.planners.result.PlanResult` and what a re-solve needs.

    Attributes
    ----------
    warm_start : WarmStart or None
        The primal-dual solution (None when Ipopt produced none); ``solve(initial=result)``
        starts from it.
    program_source : str
        Where the program came from: ``"cache"`` (the compiled program loaded from the disk
        cache) or ``"built"`` (its expression graph built in this process).
    """

    warm_start: WarmStart | None = None
    program_source: str = ""


class QuinticMotion:
    """The quintic Hermite pieces through knot data, evaluated with numpy (vectorized).

    The same piecewise polynomials as :meth:`dynshape.trajectory.Trajectory.hermite` (the unique
    quintic matching position, velocity and acceleration at both ends of every segment), in the
    monomial basis of :mod:`.hermite`: one matrix product per call instead of SciPy's per-joint
    Bernstein construction, so that decoding a plan and its dense-grid check cost microseconds.

    Parameters
    ----------
    t : ndarray (K,)
        Knot times, s (increasing).
    q, qd, qdd : ndarray (K, n)
        Positions (rad), velocities (rad/s), accelerations (rad/s^2) at the knots.
    """

    def __init__(self, t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
        self.t = np.asarray(t, dtype=float)
        h = np.diff(self.t)[:, None]  # (K - 1, 1)
        data = np.stack([q[:-1], qd[:-1] * h, qdd[:-1] * h ** 2, q[1:], qd[1:] * h, qdd[1:] * h ** 2], axis=1)
        self.coef = np.einsum("ij,kjn->kin", QUINTIC_BASIS, data)  # (K - 1, 6, n): coefficient of r^i per segment

    def __call__(self, t: np.ndarray, order: int = 0) -> np.ndarray:
        """Positions (order 0), velocities (1) or accelerations (2) at times ``t`` (T,), (T, n)."""
        return self.apply(*self.basis(self.t, t, order))

    @staticmethod
    def basis(knots: np.ndarray, t: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray]:
        """``(segment (T,), weights (T, 6))``: what :meth:`apply` needs for ``order`` at times ``t``.

        It depends on the knot times only, not on the knot data: a fixed grid computes it once.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        seg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
        h = (knots[seg + 1] - knots[seg])[:, None]
        r = (t[:, None] - knots[seg][:, None]) / h
        i = np.arange(6)
        if order == 0:
            return seg, r ** i
        if order == 1:
            return seg, np.where(i >= 1, i * r ** np.maximum(i - 1, 0), 0.0) / h
        if order == 2:
            return seg, np.where(i >= 2, i * (i - 1) * r ** np.maximum(i - 2, 0), 0.0) / h ** 2
        raise ValueError(f"order must be 0, 1 or 2, got {order}")

    def apply(self, seg: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """The motion for a precomputed :meth:`basis`, (T, n)."""
        return np.einsum("ti,tin->tn", weights, self.coef[seg])

    @classmethod
    def operator(cls, knots: np.ndarray, t: np.ndarray) -> sp.csr_matrix:
        """Sparse (3T, 6(K - 1)): :meth:`basis` of orders 0, 1, 2 at times ``t`` (T,) stacked, to
        multiply :attr:`coef` reshaped to (6(K - 1), n); the same sums as :meth:`apply`, one product."""
        rows = []
        for order in range(3):
            seg, w = cls.basis(knots, t, order)
            cols = (6 * seg[:, None] + np.arange(6)).ravel()
            rows.append(sp.csr_matrix((w.ravel(), (np.repeat(np.arange(seg.size), 6), cols)),
                                      shape=(seg.size, 6 * (knots.size - 1))))
        return sp.vstack(rows, format="csr")


@dataclass
class IpoptRun:
    """One Ipopt run of a solve: its record (for ``info["runs"]``) and the solution, when it produced one."""

    record: dict
    ok: bool = False
    x: np.ndarray | None = None
    f: float = float("nan")
    violation: float = float("inf")
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    status: str = ""

    @property
    def rank(self) -> tuple:
        """Higher is better: success, then the least violation, then the lowest cost."""
        return (self.ok, -self.violation if not self.ok else 0.0, -self.f)

    def warm_start(self, program: str) -> WarmStart | None:
        """Where a re-solve of ``program`` (its key) starts from this run, or None without multipliers."""
        return None if self.lam_x is None else WarmStart(self.x.copy(), self.lam_x, self.lam_g, program)
