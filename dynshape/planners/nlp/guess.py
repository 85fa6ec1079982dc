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

import weakref

import casadi as ca
import numpy as np

from dynshape.model.ik import jacobian_derivative
from dynshape.model.robot import Robot
from dynshape.measure.sensitivity import normal_basis, symbolic_measure

__all__ = ["sample_postures", "roadmap_chain", "pointwise_cost", "chain_to_knots", "ik_track",
           "newton_ik", "path_rates"]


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


def newton_ik(robot: Robot, p: np.ndarray, q: np.ndarray, iters: int = 50, tol: float = 1e-12,
              damping: float = 1e-6) -> tuple[np.ndarray, bool]:
    """Damped least-squares Newton steps putting the tool at ``p`` (m,) from ``q`` (n,).

    Minimum-norm steps (unlike :func:`dynshape.kinematics.solve_ik`, which projects onto the
    limits), so a redundant arm moves as little as possible along its self-motion.
    """
    for _ in range(iters):
        err = p - robot.position(q)
        if np.linalg.norm(err) < tol:
            return q, True
        J = robot.jacobian(q)
        q = q + J.T @ np.linalg.solve(J @ J.T + damping * np.eye(robot.m), err)
    return q, bool(np.linalg.norm(p - robot.position(q)) < 1e-10)


def path_rates(robot: Robot, Q: np.ndarray, t: np.ndarray, v_des: np.ndarray, a_des: np.ndarray,
               self_motion: bool) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocities and accelerations (K, n) for postures ``Q`` (K, n) on the path.

    The path's own motion by the pseudo-inverse, ``qd = J^+ v`` and ``qdd = J^+ (a - Jdot qd)``;
    with ``self_motion`` also the motion the postures make along the self-motion (finite
    differences of ``Q`` projected onto the null space). Zero at both ends (rest to rest).
    """
    K, n = Q.shape
    QD = np.empty_like(Q)
    QDD = np.empty_like(Q)
    pinvs = [np.linalg.pinv(robot.jacobian(q)) for q in Q]
    nulls = [np.eye(n) - Jp @ robot.jacobian(q) for Jp, q in zip(pinvs, Q)]
    qd_fd = np.gradient(Q, t, axis=0) if self_motion else np.zeros_like(Q)
    for k in range(K):
        QD[k] = pinvs[k] @ v_des[k] + nulls[k] @ qd_fd[k]
    QD[0] = QD[-1] = 0.0
    qdd_fd = np.gradient(QD, t, axis=0) if self_motion else np.zeros_like(Q)
    for k in range(K):
        jdot_qd = jacobian_derivative(robot, Q[k], QD[k]) @ QD[k]
        QDD[k] = pinvs[k] @ (a_des[k] - jdot_qd) + nulls[k] @ qdd_fd[k]
    QDD[0] = QDD[-1] = 0.0
    return QD, QDD


def ik_track(robot: Robot, rng: np.random.Generator, t: np.ndarray, p_des: np.ndarray,
             v_des: np.ndarray, a_des: np.ndarray):
    """One IK track of the motion from a random start posture: ``(q, qd, qdd)`` each (K, n),
    or None when the start is unreachable or the track leaves the joint limits."""
    lo, hi = robot.position_limits.T
    lo_s = np.where(np.isfinite(lo), lo, -np.pi)
    hi_s = np.where(np.isfinite(hi), hi, np.pi)
    q, ok = newton_ik(robot, p_des[0], rng.uniform(lo_s, hi_s))
    if not ok:
        return None
    Q = np.empty((len(t), robot.n))
    for k in range(len(t)):
        if k > 0:
            q, ok = newton_ik(robot, p_des[k], q)
            if not ok:
                return None
        if np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
            return None
        Q[k] = q
    return (Q, *path_rates(robot, Q, t, v_des, a_des, self_motion=False))


def chain_to_knots(robot: Robot, chain: np.ndarray, point_index: np.ndarray, t: np.ndarray,
                   p_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray):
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
            q, ok = newton_ik(robot, p_des[k], guess)
            if not ok:
                return None
            Q[k] = q
    return (Q, *path_rates(robot, Q, t, v_des, a_des, self_motion=True))
