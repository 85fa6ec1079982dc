"""The best velocity-feasible chain of aligned postures: dynamic programming over the path points.

Viterbi over the aligned postures (one per path point), maximizing
``sum_j log cond_j - motion_weight * sum_j |q_j - q_(j-1)|^2 / dt_j``: the NLP's conditioning
objective with the alignment held (``alignment="constraint"``), ties broken towards less motion.
A step is allowed only if no joint moves more than ``speed_factor`` times its velocity limit times
the time between the points (``rest_factor`` times less on the first and last interval, which
start or end at rest). :func:`cheapest_chain` is that dynamic program for any per-posture cost; the
roadmap guess (:func:`dynshape.planners.nlp.guess.roadmap_chain`) runs it on sampled postures. With
``speed_factor = rest_factor = 1`` the test is necessary for any motion within the velocity
limits, so when no chain passes it (and the enumeration is complete, r = 1) the constrained NLP
is infeasible.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynshape.model.redundancy import wide_joints
from dynshape.model.robot import Robot
from dynshape.model.angles import TWO_PI
from dynshape.planners.nlp.aligned.common import AlignedSet

__all__ = ["AlignedChain", "best_chain", "cheapest_chain", "first_break", "step_bounds"]


@dataclass(frozen=True)
class AlignedChain:
    """One aligned posture per path point, chosen by :func:`best_chain`.

    Attributes
    ----------
    q : ndarray (P, n)
        Postures at the path points, rad.
    condition_number, deviation_deg : ndarray (P,)
        Their measure (deg for the deviation).
    sum_log_condition : float
        ``sum_j log cond_j``: the NLP's conditioning objective (``alignment="constraint"``).
    motion_cost : float
        ``sum_j |q_j - q_(j-1)|^2 / dt_j``, rad^2/s.
    chains : int
        Velocity-feasible chains the dynamic programme compared (counted by the same recursion;
        a float count rounded, so exact up to 2^53).
    postures : int
        Aligned postures it chose from (2 pi copies of wide joints included).
    fallback_points : list of int
        Path points without an aligned posture (their least-deviation postures were used).
    sets : list of AlignedSet
        The enumeration the chain was chosen from.
    timing : dict
        Wall times, s: ``"enumerate"``, ``"chain"``, ``"total"``.
    method : str
        ``"scan r=1"``, ``"scan r=2"`` or ``"multistart"``.
    free : tuple of int
        Free joints of the scan (empty for the multi-start).
    """

    q: np.ndarray
    condition_number: np.ndarray
    deviation_deg: np.ndarray
    sum_log_condition: float
    motion_cost: float
    chains: int
    postures: int
    fallback_points: list
    sets: list = field(repr=False)
    timing: dict
    method: str
    free: tuple


def _with_turn_copies(robot: Robot, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Q`` plus copies shifted by 2 pi on joints whose limits span more than a turn (the same
    physical posture, reached by a different motion); returns (postures, source index)."""
    out, src = [Q], [np.arange(len(Q))]
    lo, hi = robot.position_limits.T
    for j in wide_joints(robot):
        for shift in (TWO_PI, -TWO_PI):
            A = np.concatenate(out)
            B = A.copy()
            B[:, j] += shift
            inside = (B[:, j] >= lo[j] - 1e-12) & (B[:, j] <= hi[j] + 1e-12)
            out.append(B[inside])
            src.append(np.concatenate(src)[: len(A)][inside])
    return np.concatenate(out), np.concatenate(src)


def step_bounds(robot: Robot, times: np.ndarray, speed_factor: float, rest_factor: float) -> list[np.ndarray]:
    """Largest joint step (n,) allowed into each path point j >= 1, rad (m)."""
    vmax = np.where(np.isfinite(robot.velocity_limits), robot.velocity_limits, 1e3)
    P = len(times)
    return [speed_factor * (rest_factor if j in (1, P - 1) else 1.0) * vmax * (times[j] - times[j - 1])
            for j in range(1, P)]


def cheapest_chain(nodes: list[np.ndarray], costs: list[np.ndarray], times: np.ndarray, bounds: list[np.ndarray],
                   motion_weight: float) -> tuple[list[int], float] | None:
    """Viterbi: one posture per path point minimizing ``sum_j costs[j][i_j] + motion_weight *
    sum_j |dq_j|^2 / dt_j`` over the steps within ``bounds`` (:func:`step_bounds`).

    Parameters
    ----------
    nodes : list of ndarray (S_j, n)
        Candidate postures per path point.
    costs : list of ndarray (S_j,)
        Their costs.
    times : ndarray (P,)
        Times of the path points, s.
    bounds : list of ndarray (n,)
        Largest joint step into each point j >= 1, rad.
    motion_weight : float
        Weight of ``|dq|^2 / dt`` (rad^2/s).

    Returns
    -------
    (list of int, float) or None
        The index of the chosen posture at every point and the number of feasible chains (a float:
        it overflows integers); None when no chain is feasible.
    """
    value = costs[0].copy()
    count = np.ones(len(value))  # feasible partial chains ending at each node
    back = []
    for j, bound in enumerate(bounds, start=1):
        dq = nodes[j][None, :, :] - nodes[j - 1][:, None, :]  # (A, B, n)
        feasible = ~np.any(np.abs(dq) > bound, axis=2)
        total = value[:, None] + motion_weight * np.sum(dq ** 2, axis=2) / (times[j] - times[j - 1])
        total[~feasible] = np.inf
        arg = np.argmin(total, axis=0)
        value = total[arg, np.arange(total.shape[1])] + costs[j]
        count = count @ feasible
        back.append(arg)
    if not np.isfinite(value).any():
        return None
    idx = [int(np.argmin(value))]
    for arg in reversed(back):
        idx.append(int(arg[idx[-1]]))
    idx.reverse()
    return idx, float(count.sum())


def best_chain(robot: Robot, sets: list[AlignedSet], times: np.ndarray, speed_factor: float = 0.8,
               motion_weight: float = 1e-3, rest_factor: float = 0.5) -> dict | None:
    """Viterbi over the aligned postures: one per point, maximizing conditioning.

    Parameters
    ----------
    sets : list of AlignedSet
        One per path point.
    times : ndarray (P,)
        Times at which the motion passes the points, s (``problem.point_times()``).
    speed_factor : float
        A step is allowed iff ``|q_j - q_(j-1)| <= speed_factor * v_max * (t_j - t_(j-1))`` for
        every joint: the average speed between two points leaves room for the peak.
    motion_weight : float
        Weight of the motion cost ``|dq|^2 / dt`` (rad^2/s) against ``log cond``.
    rest_factor : float
        Extra factor on the first and last interval (the motion starts and ends at rest).

    Returns
    -------
    dict or None
        ``q`` (P, n), ``index`` (P,) into the sets, ``sum_log_condition``, ``motion_cost``,
        ``chains`` and ``postures`` (see :class:`AlignedChain`); None when no velocity-feasible
        chain exists.
    """
    nodes, values, sources = [], [], []
    for s in sets:
        Qc, src = _with_turn_copies(robot, s.q)
        nodes.append(Qc)
        sources.append(src)
        values.append(np.log(s.condition_number[src]) if len(src) else np.zeros(0))
    if any(len(v) == 0 for v in values):
        return None
    # Maximizing conditioning is minimizing -log cond (negation is exact: the same chain and ties).
    found = cheapest_chain(nodes, [-v for v in values], times, step_bounds(robot, times, speed_factor, rest_factor),
                           motion_weight)
    if found is None:
        return None
    idx, count = found
    Q = np.array([nodes[j][i] for j, i in enumerate(idx)])
    return {"q": Q, "index": np.array([sources[j][i] for j, i in enumerate(idx)]),
            "sum_log_condition": float(sum(values[j][i] for j, i in enumerate(idx))),
            "motion_cost": float(sum(np.sum((Q[j] - Q[j - 1]) ** 2) / (times[j] - times[j - 1])
                                     for j in range(1, len(Q)))),
            "chains": int(min(count, 2.0 ** 62)), "postures": int(sum(len(v) for v in values))}


def first_break(robot: Robot, sets: list[AlignedSet], times: np.ndarray, speed_factor: float = 0.8,
                rest_factor: float = 0.5) -> int:
    """The first path point that no velocity-feasible chain from point 0 reaches (P if all are)."""
    reach = np.ones(len(sets[0]), bool)
    for j, bound in enumerate(step_bounds(robot, times, speed_factor, rest_factor), start=1):
        A, B = sets[j - 1].q[reach], sets[j].q
        reach = (~np.any(np.abs(B[None] - A[:, None]) > bound, axis=2)).any(axis=0)
        if not reach.any():
            return j
    return len(sets)
