"""Global initial guesses for the NLP: dynamic programming over sampled self-motion postures.

Ipopt finds a local optimum; on a redundant arm the objective has several basins (the
self-motion's branches, and for the across-path objective pointwise optima that switch branch
along the path). The roadmap here gives the NLP a globally good start:

1. at every path point, sample postures that put the tool on the point: random joint vectors
   (seeded) pulled onto the point by damped Newton steps, plus the previous point's postures
   carried over (so that continuous families are represented);
2. score every posture with the pointwise objective (numpy SVD / eigen-decomposition of the
   batched ``W = N N^T``);
3. choose one posture per point by dynamic programming (Viterbi): node cost plus a joint-motion
   cost between consecutive points, with transitions faster than the joint velocity limits allow
   forbidden.

Newton steps and the measure are evaluated in batches with the CasADi mirror mapped over all
samples (``Function.map``), which is verified against Pinocchio to 1e-9.
"""

from __future__ import annotations

from collections.abc import Callable

import weakref

import casadi as ca
import numpy as np

from ..robot import Robot
from ..measure import normal_basis, symbolic_measure

__all__ = ["sample_postures", "roadmap_chain", "pointwise_cost", "chain_to_knots"]


_BATCHES: "weakref.WeakKeyDictionary[Robot, dict]" = weakref.WeakKeyDictionary()


def _batch(robot: Robot, size: int) -> "_Batch":
    """Mapped functions for ``size`` postures, built once per robot and size."""
    per_robot = _BATCHES.setdefault(robot, {})
    if size not in per_robot:
        per_robot[size] = _Batch(robot, size)
    return per_robot[size]


class _Batch:
    """Mapped CasADi evaluations over ``size`` postures."""

    def __init__(self, robot: Robot, size: int):
        self.size = size
        self.position = robot.symbolic.position.map(size)
        self.jacobian = robot.symbolic.jacobian.map(size)
        self.gram = symbolic_measure(robot).gram.map(size)
        self.jminv = symbolic_measure(robot).jminv.map(size)
        self.n, self.m = robot.n, robot.m

    def _call(self, fn: ca.Function, Q: np.ndarray, rows: int, cols: int) -> np.ndarray:
        k = Q.shape[0]
        pad = np.vstack([Q, np.repeat(Q[-1:], self.size - k, axis=0)]) if k < self.size else Q
        out = np.asarray(fn(pad.T))  # (rows, cols * size)
        return out.reshape(rows, self.size, cols).transpose(1, 0, 2)[:k]

    def positions(self, Q):
        return self._call(self.position, Q, self.m, 1)[:, :, 0]

    def jacobians(self, Q):
        return self._call(self.jacobian, Q, self.m, self.n)

    def grams(self, Q):
        return self._call(self.gram, Q, self.m, self.m)

    def jminvs(self, Q):
        return self._call(self.jminv, Q, self.m, self.n)


def _bucket(k: int) -> int:
    """Round batch sizes up to a power of two so few mapped functions are built."""
    return 1 << max(0, int(np.ceil(np.log2(max(k, 1)))))


def _newton(batch: _Batch, Q: np.ndarray, p: np.ndarray, iters: int = 30, damping: float = 1e-8):
    """Batched damped minimum-norm Newton steps towards tool position ``p``; returns (Q, ok)."""
    Q = Q.copy()
    for _ in range(iters):
        err = p - batch.positions(Q)
        if np.all(np.linalg.norm(err, axis=1) < 1e-11):
            break
        J = batch.jacobians(Q)
        JJt = J @ J.transpose(0, 2, 1) + damping * np.eye(batch.m)
        Q += (J.transpose(0, 2, 1) @ np.linalg.solve(JJt, err[:, :, None]))[:, :, 0]
    ok = np.linalg.norm(p - batch.positions(Q), axis=1) < 1e-9
    return Q, ok


def _within_limits(robot: Robot, Q: np.ndarray) -> np.ndarray:
    lo, hi = robot.position_limits.T
    return np.all((Q >= lo - 1e-9) & (Q <= hi + 1e-9), axis=1)


def _dedupe(Q: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Drop postures within ``tol`` (max-abs, rad) of an earlier one."""
    if len(Q) < 2:
        return Q
    D = np.abs(Q[:, None, :] - Q[None, :, :]).max(axis=2)
    dup = np.tril(D < tol, k=-1).any(axis=1)
    return Q[~dup]


def sample_postures(robot: Robot, points: np.ndarray, samples: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Postures reaching each path point, (S_j, n) per point (see module docstring)."""
    batch = _batch(robot, samples)
    lo, hi = robot.position_limits.T
    lo_s = np.where(np.isfinite(lo), lo, -np.pi)
    hi_s = np.where(np.isfinite(hi), hi, np.pi)
    out = []
    prev = np.zeros((0, robot.n))
    for p in points:
        fresh = rng.uniform(lo_s, hi_s, size=(samples - min(len(prev), samples // 2), robot.n))
        carried = prev[: samples // 2]
        Q = np.vstack([carried, fresh])
        Q, ok = _newton(batch, Q, p)
        Q = Q[ok & _within_limits(robot, Q)]
        Q = _dedupe(Q)
        out.append(Q)
        prev = Q[rng.permutation(len(Q))] if len(Q) else Q
    return out


def pointwise_cost(robot: Robot, Q: np.ndarray, tangent: np.ndarray, objective: str,
                   weights: dict, variance: np.ndarray) -> np.ndarray:
    """The NLP's per-point objective for postures ``Q`` (S, n) at a path point with ``tangent``."""
    batch = _batch(robot, _bucket(len(Q)))
    if objective.startswith("across"):
        JM = batch.jminvs(Q)
        Nb = normal_basis(tangent)
        G = Nb.T @ JM  # (S, m-1, n)
        return np.einsum("sij,j,sij->s", G, variance, G)
    W = batch.grams(Q)
    lam, vec = np.linalg.eigh(W)  # ascending
    t = tangent / np.linalg.norm(tangent)
    cos2 = (vec[:, :, -1] @ t) ** 2
    logc = 0.5 * (np.log(np.maximum(lam[:, -1], 1e-300)) - np.log(np.maximum(lam[:, 0], 1e-300)))
    return weights["w_dev"] * (1 - cos2) - weights["w_cond"] * logc


def roadmap_chain(robot: Robot, samples_per_point: list[np.ndarray], costs: list[np.ndarray],
                  times: np.ndarray, motion_weight: float = 1e-3, speed_factor: float = 0.8) -> np.ndarray | None:
    """Viterbi over the sampled postures: one posture per point, (P, n), or None if no chain.

    A transition between consecutive points is allowed when no joint moves faster, on average,
    than ``speed_factor`` times its velocity limit; its cost is ``motion_weight * |dq|^2 / dt``.
    """
    vmax = np.where(np.isfinite(robot.velocity_limits), robot.velocity_limits, 1e3)
    P = len(samples_per_point)
    if any(len(s) == 0 for s in samples_per_point):
        return None
    value = costs[0].copy()
    back = []
    for j in range(1, P):
        A, B = samples_per_point[j - 1], samples_per_point[j]
        dt = times[j] - times[j - 1]
        dq = B[None, :, :] - A[:, None, :]  # (SA, SB, n)
        too_fast = np.any(np.abs(dq) > speed_factor * vmax * dt, axis=2)
        edge = motion_weight * np.sum(dq ** 2, axis=2) / dt
        total = value[:, None] + edge
        total[too_fast] = np.inf
        best_prev = np.argmin(total, axis=0)
        value = total[best_prev, np.arange(len(B))] + costs[j]
        back.append(best_prev)
    if not np.isfinite(value).any():
        return None
    idx = [int(np.argmin(value))]
    for bp in reversed(back):
        idx.append(int(bp[idx[-1]]))
    idx.reverse()
    return np.array([samples_per_point[j][i] for j, i in enumerate(idx)])


def chain_to_knots(robot: Robot, chain: np.ndarray, point_index: np.ndarray, t: np.ndarray,
                   p_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray,
                   newton: Callable[[Robot, np.ndarray, np.ndarray], tuple[np.ndarray, bool]]):
    """Fill the knots between chained path-point postures: interpolate, project onto the path.

    Returns ``(q, qd, qdd)`` each (K, n), or None when a projection fails.
    """
    K = len(t)
    Q = np.empty((K, robot.n))
    for j in range(len(point_index) - 1):
        a, b = point_index[j], point_index[j + 1]
        for k in range(a, b + 1):
            r = (t[k] - t[a]) / (t[b] - t[a])
            guess = (1 - r) * chain[j] + r * chain[j + 1]
            q, ok = newton(robot, p_des[k], guess)
            if not ok:
                return None
            Q[k] = q
    # Velocities: the path's own motion by the pseudo-inverse, plus the self-motion the chain
    # makes (finite differences projected onto the null space); accelerations likewise.
    QD = np.empty_like(Q)
    QDD = np.empty_like(Q)
    qd_fd = np.gradient(Q, t, axis=0)
    for k in range(K):
        J = robot.jacobian(Q[k])
        Jp = np.linalg.pinv(J)
        null = np.eye(robot.n) - Jp @ J
        QD[k] = Jp @ v_des[k] + null @ qd_fd[k]
    QD[0] = QD[-1] = 0.0
    qdd_fd = np.gradient(QD, t, axis=0)
    for k in range(K):
        J = robot.jacobian(Q[k])
        Jp = np.linalg.pinv(J)
        null = np.eye(robot.n) - Jp @ J
        eps = 1e-6
        jdot_qd = (robot.jacobian(Q[k] + eps * QD[k]) - robot.jacobian(Q[k] - eps * QD[k])) @ QD[k] / (2 * eps)
        QDD[k] = Jp @ (a_des[k] - jdot_qd) + null @ qdd_fd[k]
    QDD[0] = QDD[-1] = 0.0
    return Q, QD, QDD
