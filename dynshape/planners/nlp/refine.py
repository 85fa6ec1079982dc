"""Dense-grid limit refinement of an NLP solution (adaptive constraint sampling).

The program samples torque, velocity and position limits at the knots and inside every segment
(:data:`~.constraints.TORQUE_FRACTIONS`, :data:`~.constraints.LIMIT_FRACTIONS`); between the
samples a motion can still exceed them. :func:`tighten` measures the solution on the
post-check's dense grid (1 ms) and tightens the bounds of the joints that exceed: torque and
velocity limits (:class:`~.constraints.SymmetricLimit`) are scaled by the worst overshoot, joint
position limits moved inwards by it; the planner then re-solves, so that a plan the NLP calls
solved also passes the independent check. The dense motion is evaluated in one vectorized pass
(:class:`~.solution.QuinticMotion`, the CasADi mirror's RNEA mapped over the grid).
"""

from __future__ import annotations

import numpy as np

from dynshape.model.casadi_call import call_dense
from dynshape.planners.nlp import terms as T
from dynshape.planners.nlp.constraints import PositionLimit
from dynshape.planners.nlp.solution import QuinticMotion
from dynshape.trajectory import DEFAULT_DT, Samples

__all__ = ["dense_grid", "dense_samples", "tighten", "DENSE_TOL", "POSITION_TOL"]

DENSE_TOL = 1e-7  # relative: a limit exceeded by less on the dense grid counts as respected
POSITION_TOL = 1e-9  # rad (m): a position limit exceeded by less on the dense grid counts as respected


def dense_grid(t: np.ndarray) -> np.ndarray:
    """The post-check's grid over knot times ``t`` (K,): step at most 1 ms, both ends included, s."""
    duration = float(t[-1] - t[0])
    steps = max(1, int(np.ceil(duration / DEFAULT_DT - 1e-9)))
    return np.linspace(0.0, duration, steps + 1)


def dense_samples(program, xs: np.ndarray) -> Samples:
    """The motion of the decision vector ``xs`` on the dense grid: q, qd, qdd and torques.

    Torques are the CasADi mirror's RNEA mapped over the grid (one call, compiled with a program
    loaded from the cache; equal to Pinocchio's to ~1e-12); tool positions are left empty (no limit needs them). ``program`` (an
    :class:`~.program.NLPPlanner`) keeps the last call: checking the same solution twice is free.
    """
    key = xs.tobytes()
    memo = program._dense_memo
    if memo is not None and memo[0] == key:
        return memo[1]
    motion = QuinticMotion(program.t, *program.unpack(xs))
    t = program._dense_t
    q, qd, qdd = np.split(program._dense_basis @ motion.coef.reshape(-1, motion.coef.shape[2]), 3)
    rnea = program._dense_tau if program._dense_tau is not None else program.robot.mapped("inverse_dynamics", t.size)
    tau = call_dense(rnea, q, qd, qdd)[0][0].reshape(q.shape)
    samples = Samples(t=t, q=q, qd=qd, qdd=qdd, tau=tau, tool=np.zeros((t.size, 0)))
    program._dense_memo = (key, samples)
    return samples


def tighten(program, xs: np.ndarray, bounds: tuple):
    """``bounds = (lbx, ubx, lbg, ubg)`` tightened where the motion of ``xs`` exceeds a limit on
    the dense grid, or None when it exceeds none (module docstring)."""
    limits = [term for term in program.constraints if isinstance(term, (T.SymmetricLimit, PositionLimit))]
    if not limits:
        return None
    samples = dense_samples(program, xs)
    lbx, ubx, lbg, ubg = bounds
    changed = False
    for term in limits:
        if isinstance(term, PositionLimit):
            moved = _moved_positions(program, samples.q, lbx, ubx)
            if moved is None:
                continue
            if not changed:
                lbx, ubx, lbg, ubg, changed = lbx.copy(), ubx.copy(), lbg.copy(), ubg.copy(), True
            lo, hi = moved
            for k in range(program.K):
                sq, _, _ = program.tr.layout.slices(k)
                lbx[sq], ubx[sq] = np.maximum(lbx[sq], lo), np.minimum(ubx[sq], hi)
            for rows, block in _rows(program, term):
                lbg[rows] = np.maximum(lbg[rows], lo[block.joint])
                ubg[rows] = np.minimum(ubg[rows], hi[block.joint])
            continue
        # Per joint, the worst overshoot over all segments: a motion riding the limit would
        # otherwise just move its overshoot to the next segment at every round.
        ratio = term.dense_ratio(program.tr, samples)  # (n,)
        scale = np.where(ratio > 1.0 + DENSE_TOL, (1.0 - DENSE_TOL) / np.maximum(ratio, 1e-300), 1.0)
        if np.all(scale == 1.0):
            continue
        if not changed:
            lbx, ubx, lbg, ubg, changed = lbx.copy(), ubx.copy(), lbg.copy(), ubg.copy(), True
        term.scale_bounds(program.tr, lbx, ubx, scale)
        for rows, block in _rows(program, term):
            lbg[rows] *= scale[block.joint]
            ubg[rows] *= scale[block.joint]
    return (lbx, ubx, lbg, ubg) if changed else None


def _rows(program, term):
    """``(rows, block)`` of the constraint vector for every block of ``term``."""
    for b, block in enumerate(program.blocks):
        if block.term is term:
            yield slice(program._starts[b], program._starts[b] + block.size), block


def _moved_positions(program, q: np.ndarray, lbx: np.ndarray, ubx: np.ndarray):
    """The position bounds in force ``(lo, hi)`` (n,) moved inwards by the dense grid's overshoot of
    the joint limits, or None when the motion ``q`` (T, n) stays inside the limits."""
    lo0, hi0 = program.robot.position_limits.T
    over_hi = np.max(q - hi0, axis=0)
    over_lo = np.max(lo0 - q, axis=0)
    if not (np.any(over_hi > POSITION_TOL) or np.any(over_lo > POSITION_TOL)):
        return None
    n = program.tr.n
    sq = np.arange(n)[None, :] + 3 * n * np.arange(program.K)[:, None]  # (K, n): the q entries of x
    lo, hi = lbx[sq].max(axis=0), ubx[sq].min(axis=0)  # the bounds in force at the knots
    hi = np.where(over_hi > POSITION_TOL, hi - over_hi - POSITION_TOL, hi)
    lo = np.where(over_lo > POSITION_TOL, lo + over_lo + POSITION_TOL, lo)
    return lo, np.maximum(hi, lo)
