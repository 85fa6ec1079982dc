"""Dense-grid limit refinement of an NLP solution (adaptive constraint sampling).

The program samples torque, velocity and position limits at the knots and inside every segment
(:data:`~.constraints.TORQUE_FRACTIONS`, :data:`~.constraints.LIMIT_FRACTIONS`); between the
samples a motion can still exceed them. :meth:`DenseLimits.tighten` measures the solution on
the post-check's dense grid (1 ms) and tightens the bounds of the joints that exceed: torque and
velocity limits (:class:`~.constraints.SymmetricLimit`) are scaled by the worst overshoot, joint
position limits moved inwards by it; the planner then re-solves, so that a plan the NLP calls
solved also passes the independent check. The dense motion is evaluated in one vectorized pass
(:class:`~.solution.QuinticMotion`, the CasADi mirror's RNEA mapped over the grid).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynshape.model.casadi_call import call_dense
from dynshape.planners.nlp.constraints import Bounds, ConstraintRows, ConstraintTerm, PositionLimit, SymmetricLimit
from dynshape.planners.nlp.solution import QuinticMotion
from dynshape.planners.nlp.transcription import Transcription
from dynshape.trajectory import DEFAULT_DT, Samples

__all__ = ["DenseLimits", "dense_grid", "DENSE_TOL", "POSITION_TOL"]

DENSE_TOL = 1e-7  # relative: a limit exceeded by less on the dense grid counts as respected
POSITION_TOL = 1e-9  # rad (m): a position limit exceeded by less on the dense grid counts as respected


def dense_grid(t: np.ndarray) -> np.ndarray:
    """The post-check's grid over knot times ``t`` (K,): step at most 1 ms, both ends included, s."""
    duration = float(t[-1] - t[0])
    steps = max(1, int(np.ceil(duration / DEFAULT_DT - 1e-9)))
    return np.linspace(0.0, duration, steps + 1)


class DenseLimits:
    """The limits of one program checked on the post-check's dense grid, and tightened where exceeded.

    Parameters
    ----------
    tr : Transcription
    constraints : list of ConstraintTerm
        The program's terms; the limits among them (:class:`~.constraints.SymmetricLimit`,
        :class:`~.constraints.PositionLimit`) are refined.
    rows : ConstraintRows
        The program's constraint vector (the limits' rows in it).
    rnea : casadi.Function, optional
        The inverse dynamics mapped over the dense grid, compiled (a program loaded from the
        cache); default: the robot's CasADi mirror mapped.

    Attributes
    ----------
    t : ndarray (T,)
        The dense grid, s (:func:`dense_grid`).
    """

    def __init__(self, tr: Transcription, constraints: list[ConstraintTerm], rows: ConstraintRows,
                 rnea: ca.Function | None = None):
        self.tr, self.rows, self.rnea = tr, rows, rnea
        self.limits = [term for term in constraints if isinstance(term, (SymmetricLimit, PositionLimit))]
        self.t = dense_grid(tr.t)
        self._basis = QuinticMotion.operator(tr.t, self.t)  # Hermite weights on the grid
        self._last: tuple[bytes, Samples] | None = None

    def samples(self, xs: np.ndarray) -> Samples:
        """The motion of the decision vector ``xs`` on the dense grid: q, qd, qdd and torques.

        Torques are the CasADi mirror's RNEA mapped over the grid (one call, compiled with a program
        loaded from the cache; equal to Pinocchio's to ~1e-12); tool positions are left empty (no
        limit needs them). The last call is kept: checking the same solution twice is free.
        """
        key = xs.tobytes()
        last = self._last
        if last is not None and last[0] == key:
            return last[1]
        tr, t = self.tr, self.t
        motion = QuinticMotion(tr.t, *tr.layout.unpack(xs))
        q, qd, qdd = np.split(self._basis @ motion.coef.reshape(-1, motion.coef.shape[2]), 3)
        rnea = self.rnea if self.rnea is not None else tr.robot.mapped("inverse_dynamics", t.size)
        tau = call_dense(rnea, q, qd, qdd)[0][0].reshape(q.shape)
        samples = Samples(t=t, q=q, qd=qd, qdd=qdd, tau=tau, tool=np.zeros((t.size, 0)))
        self._last = (key, samples)
        return samples

    def tighten(self, xs: np.ndarray, bounds: Bounds) -> Bounds | None:
        """``bounds`` tightened where the motion of ``xs`` exceeds a limit on the dense grid, or
        None when it exceeds none (module docstring)."""
        if not self.limits:
            return None
        tr = self.tr
        samples = self.samples(xs)
        lbx, ubx, lbg, ubg = bounds
        changed = False
        for term in self.limits:
            if isinstance(term, PositionLimit):
                moved = self._moved_positions(samples.q, lbx, ubx)
                if moved is None:
                    continue
                if not changed:
                    lbx, ubx, lbg, ubg, changed = lbx.copy(), ubx.copy(), lbg.copy(), ubg.copy(), True
                lo, hi = moved
                for k in range(tr.K):
                    sq, _, _ = tr.layout.slices(k)
                    lbx[sq], ubx[sq] = np.maximum(lbx[sq], lo), np.minimum(ubx[sq], hi)
                for rows, block in self.rows.rows_of(term):
                    lbg[rows] = np.maximum(lbg[rows], lo[block.joint])
                    ubg[rows] = np.minimum(ubg[rows], hi[block.joint])
                continue
            # Per joint, the worst overshoot over all segments: a motion riding the limit would
            # otherwise just move its overshoot to the next segment at every round.
            ratio = term.dense_ratio(tr, samples)  # (n,)
            scale = np.where(ratio > 1.0 + DENSE_TOL, (1.0 - DENSE_TOL) / np.maximum(ratio, 1e-300), 1.0)
            if np.all(scale == 1.0):
                continue
            if not changed:
                lbx, ubx, lbg, ubg, changed = lbx.copy(), ubx.copy(), lbg.copy(), ubg.copy(), True
            term.scale_bounds(tr, lbx, ubx, scale)
            for rows, block in self.rows.rows_of(term):
                lbg[rows] *= scale[block.joint]
                ubg[rows] *= scale[block.joint]
        return Bounds(lbx, ubx, lbg, ubg) if changed else None

    def _moved_positions(self, q: np.ndarray, lbx: np.ndarray, ubx: np.ndarray):
        """The position bounds in force ``(lo, hi)`` (n,) moved inwards by the dense grid's overshoot of
        the joint limits, or None when the motion ``q`` (T, n) stays inside the limits."""
        tr = self.tr
        lo0, hi0 = tr.robot.position_limits.T
        over_hi = np.max(q - hi0, axis=0)
        over_lo = np.max(lo0 - q, axis=0)
        if not (np.any(over_hi > POSITION_TOL) or np.any(over_lo > POSITION_TOL)):
            return None
        n = tr.n
        sq = np.arange(n)[None, :] + 3 * n * np.arange(tr.K)[:, None]  # (K, n): the q entries of x
        lo, hi = lbx[sq].max(axis=0), ubx[sq].min(axis=0)  # the bounds in force at the knots
        hi = np.where(over_hi > POSITION_TOL, hi - over_hi - POSITION_TOL, hi)
        lo = np.where(over_lo > POSITION_TOL, lo + over_lo + POSITION_TOL, lo)
        return lo, np.maximum(hi, lo)
