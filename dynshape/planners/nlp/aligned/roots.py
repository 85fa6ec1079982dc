"""Roots of the alignment residual along the self-motion, refined to machine precision.

Between two neighbouring samples ``q_a``, ``q_b`` of the self-motion (an edge of :mod:`.scan`)
the self-motion is parametrized by ``s`` in [0, 1]: the posture where it cuts the hyperplane
``d^T (q - q_a) = s |d|^2`` (``d = q_b - q_a``), found by an augmented Newton projection on
``[p(q) - p; d^T (q - q_a - s d)] = 0`` over the free-and-solved joints. That system is square and
regular wherever the self-motion crosses the hyperplane transversally, also at a fold of the
free-joint parametrization, so brackets across folds refine as well as any other.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq, minimize_scalar

from dynshape.measure.numeric import sensitivity
from dynshape.model.robot import Robot
from dynshape.planners.nlp.aligned.common import alignment_terms, gram, joint_diff, kinematics, revolute, unit_frame
from dynshape.planners.nlp.aligned.scan import Slices

__all__ = ["refine_roots", "least_deviation"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class _ProjectionFailed(Exception):
    """The augmented Newton projection did not converge."""


class _Refiner:
    """Pinocchio numerics of one posture on the self-motion: projection and alignment terms.

    The reference refinement (``method="brentq"``) and the fallback's 1-D minimization use it.
    """

    def __init__(self, robot: Robot, gravity: bool):
        self.robot, self.gravity = robot, gravity

    def project(self, target: np.ndarray, qa: np.ndarray, d: np.ndarray, s: float,
                active: np.ndarray) -> np.ndarray | None:
        """The posture where the hyperplane ``d^T (q - qa) = s |d|^2`` cuts the self-motion, or None.

        Newton on the ``active`` joints (m + 1 of them) from the segment point ``qa + s d``.
        """
        robot = self.robot
        model, data, fid, rows = robot.model, robot.data, robot.frame_id, robot.rows
        q = qa + s * d
        q_lin = q.copy()
        da = d[active]
        for _ in range(20):
            J = pin.computeFrameJacobian(model, data, q, fid, _LWA)[rows][:, active]
            e = target - data.oMf[fid].translation[rows]
            h = -float(da @ (q[active] - q_lin[active]))
            if math.sqrt(float(e @ e)) < 1e-13 and abs(h) < 1e-14:
                return q
            try:
                step = np.linalg.solve(np.vstack([J, da]), np.append(e, h))
            except np.linalg.LinAlgError:
                return None
            big = float(np.abs(step).max())
            if big > 0.3:
                step *= 0.3 / big
            q[active] += step
        return q if float(np.linalg.norm(target - robot.position(q))) < 1e-10 else None

    def terms(self, q: np.ndarray, t: np.ndarray, nrm: np.ndarray) -> tuple[float, float, float]:
        """Residual, margin and deviation (rad) of :func:`.common.alignment_terms` at ``q``."""
        robot = self.robot
        if self.gravity:
            N = sensitivity(robot, q).N
            W = N @ N.T
        else:
            JM = np.linalg.solve(robot.mass_matrix(q), robot.jacobian(q).T).T  # J M^-1 (M symmetric)
            W = JM @ JM.T
        rho, margin, dev = alignment_terms(W, t, nrm)
        return float(rho), float(margin), float(dev)


def _project_batch(robot: Robot, targets: np.ndarray, qa: np.ndarray, d: np.ndarray, s: np.ndarray,
                   active: np.ndarray, max_iter: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Batched :meth:`_Refiner.project`: row ``b`` cuts the self-motion at ``d_b^T (q - qa_b) = s_b |d_b|^2``.

    Returns postures (B, n) and a converged mask (B,).
    """
    q_lin = qa + s[:, None] * d
    q = q_lin.copy()
    da = d[:, active]
    B = len(q)
    ok = np.zeros(B, bool)
    live = np.arange(B)
    for it in range(max_iter + 1):
        if live.size == 0:
            break
        P, J = kinematics(robot, q[live])
        e = targets[live] - P
        h = -np.einsum("bi,bi->b", da[live], q[live][:, active] - q_lin[live][:, active])
        done = (np.einsum("bi,bi->b", e, e) < 1e-26) & (np.abs(h) < 1e-14)
        ok[live[done]] = True
        if it == max_iter:
            break
        live, e, h, J = live[~done], e[~done], h[~done], J[~done]
        A = np.concatenate([J[:, :, active], da[live][:, None, :]], axis=1)
        rhs = np.concatenate([e, h[:, None]], axis=1)[:, :, None]
        try:
            step = np.linalg.solve(A, rhs)[:, :, 0]
        except np.linalg.LinAlgError:  # a singular row: least squares for all (rare)
            step = (np.linalg.pinv(A) @ rhs)[:, :, 0]
        big = np.abs(step).max(axis=1)
        step *= np.minimum(1.0, 0.3 / np.maximum(big, 1e-300))[:, None]
        q[np.ix_(live, active)] += step
    # converged to the tool tolerance after max_iter steps is good enough
    P, _ = kinematics(robot, q)
    ok |= np.linalg.norm(targets - P, axis=1) < 1e-10
    return q, ok


def refine_roots(robot: Robot, sl: Slices, ea: np.ndarray, eb: np.ndarray, rho: np.ndarray,
                 margin: np.ndarray, gravity: bool, method: str = "batched",
                 max_iter: int = 60) -> tuple[list[list[np.ndarray]], dict]:
    """Roots of the residual on every bracketing edge, per slice (postures, not yet measured).

    An edge ``(a, b)`` brackets when ``rho`` changes sign between its samples and ``u_max`` is
    the nearer eigenvector to the tangent at one of them (margin > -0.1; ``u_min`` roots are
    dropped later by the measured deviation).

    ``method="batched"``: all brackets at once by the Illinois rule (regula falsi with the stale
    end's value halved: superlinear and always bracketing), each iteration one batched
    projection and one batched ``W``. ``method="brentq"``: :func:`scipy.optimize.brentq` per
    bracket on Pinocchio numerics (the reference; slower with many brackets).

    Returns
    -------
    roots : list of list of ndarray (n,)
        Per slice.
    stats : dict
        ``"brackets"`` and ``"refine_failures"`` per slice, (L,) each.
    """
    rev = revolute(robot)
    L, G, K, n = sl.Q.shape
    Qf = sl.Q.reshape(-1, n)
    active = np.array(sorted([sl.free] + list(sl.solved)))
    with np.errstate(invalid="ignore"):
        bracket = (rho[ea] * rho[eb] <= 0) & (np.maximum(margin[ea], margin[eb]) > -0.1)
    A, B = ea[bracket], eb[bracket]
    slice_of = A // (G * K)
    qa = Qf[A]
    d = joint_diff(Qf[B], qa, rev)
    targets = sl.targets[slice_of]
    tangents = sl.tangents[slice_of] / np.linalg.norm(sl.tangents[slice_of], axis=1, keepdims=True)
    normals = np.column_stack([-tangents[:, 1], tangents[:, 0]])
    roots: list[list[np.ndarray]] = [[] for _ in range(L)]
    stats = {"brackets": np.bincount(slice_of, minlength=L)}
    failed = np.zeros(len(A), bool)
    if method == "brentq":
        refiner = _Refiner(robot, gravity)
        for i in range(len(A)):
            def f(s: float, i: int = i) -> float:
                q = refiner.project(targets[i], qa[i], d[i], s, active)
                if q is None:
                    raise _ProjectionFailed
                return refiner.terms(q, tangents[i], normals[i])[0]

            fa, fb = rho[A[i]], rho[B[i]]
            try:
                s_star = 0.0 if fa == 0 else 1.0 if fb == 0 else brentq(f, 0.0, 1.0, xtol=1e-15, maxiter=100)
                q = refiner.project(targets[i], qa[i], d[i], s_star, active)
            except (_ProjectionFailed, ValueError, RuntimeError):
                q = None
            if q is None:
                failed[i] = True
            else:
                roots[slice_of[i]].append(q)
        stats["refine_failures"] = np.bincount(slice_of[failed], minlength=L)
        return roots, stats

    def residual(idx: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, ok = _project_batch(robot, targets[idx], qa[idx], d[idx], s, active)
        return alignment_terms(gram(robot, q), tangents[idx], normals[idx])[0], q, ok

    x0, x1 = np.zeros(len(A)), np.ones(len(A))
    f0, f1 = rho[A].copy(), rho[B].copy()
    q_best = np.where((np.abs(f0) <= np.abs(f1))[:, None], qa, Qf[B])
    f_best = np.minimum(np.abs(f0), np.abs(f1))
    live = np.flatnonzero((f0 != 0) & (f1 != 0))
    for _ in range(max_iter):
        if live.size == 0:
            break
        a0, a1, g0, g1 = x0[live], x1[live], f0[live], f1[live]
        x2 = a1 - g1 * (a1 - a0) / (g1 - g0)
        # Safeguard: stay strictly inside the bracket (bisection otherwise).
        lo, hi = np.minimum(a0, a1), np.maximum(a0, a1)
        bad = ~((x2 > lo) & (x2 < hi))
        x2[bad] = 0.5 * (lo[bad] + hi[bad])
        g2, q2, ok = residual(live, x2)
        failed[live[~ok]] = True
        better = ok & (np.abs(g2) < f_best[live])
        f_best[live[better]] = np.abs(g2[better])
        q_best[live[better]] = q2[better]
        flip = g2 * g1 < 0
        # Illinois: the end kept twice in a row has its value halved, so it cannot stall.
        x0[live] = np.where(flip, a1, a0)
        f0[live] = np.where(flip, g1, 0.5 * g0)
        x1[live], f1[live] = x2, g2
        width = np.abs(x1[live] - x0[live])
        done = ~ok | (g2 == 0) | (width < 1e-15) | (np.abs(g2) < 1e-16)
        live = live[~done]
    for i in np.flatnonzero(~failed):
        roots[slice_of[i]].append(q_best[i])
    stats["refine_failures"] = np.bincount(slice_of[failed], minlength=L)
    return roots, stats


def least_deviation(robot: Robot, sl: Slices, ea: np.ndarray, eb: np.ndarray, dev: np.ndarray,
                    slices: np.ndarray, gravity: bool, count: int = 3) -> list[np.ndarray]:
    """Fallback for a point without aligned postures: the ``count`` deepest local minima of the
    deviation along the self-motion (over the samples of ``slices``), each refined along its edges."""
    rev = revolute(robot)
    L, G, K, n = sl.Q.shape
    Qf = sl.Q.reshape(-1, n)
    refiner = _Refiner(robot, gravity)
    active = np.array(sorted([sl.free] + list(sl.solved)))
    in_slices = np.isin(np.arange(L * G * K) // (G * K), slices) & np.isfinite(dev)
    # A sample is a local minimum if no edge neighbour has a smaller deviation.
    worse = np.zeros(L * G * K, bool)
    worse[ea[dev[eb] < dev[ea]]] = True
    worse[eb[dev[ea] < dev[eb]]] = True
    cand = np.flatnonzero(in_slices & ~worse)
    cand = cand[np.argsort(dev[cand])][:count]
    out = []
    for c in cand:
        l = c // (G * K)
        t, nrm = unit_frame(sl.tangents[l])
        best_q, best_dev = Qf[c].copy(), dev[c]
        target, qc = sl.targets[l], Qf[c]
        for other in np.concatenate([eb[ea == c], ea[eb == c]]):
            d = joint_diff(Qf[other], qc, rev)

            def g(s: float, target=target, qc=qc, d=d, t=t, nrm=nrm) -> float:
                q = refiner.project(target, qc, d, s, active)
                return math.pi if q is None else refiner.terms(q, t, nrm)[2]

            res = minimize_scalar(g, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-12})
            if res.fun < best_dev:
                q = refiner.project(target, qc, d, float(res.x), active)
                if q is not None:
                    best_q, best_dev = q, res.fun
        out.append(best_q)
    return out
