"""Aligned postures by a budgeted multi-start, for any n and m = 2 or 3 (where the scan does not apply).

For r > 2, or a 3-D task (where alignment is m - 1 = 2 equations), the aligned set is not
enumerated: random postures are projected onto it and climb ``log cond`` along it. The result is
a scattered sample of the aligned set near its conditioning maxima, not an enumeration: coverage
grows with ``samples``, and a point where no start converged is no proof that none exists.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from dynshape.measure.numeric import normal_basis
from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.model.redundancy import one_turn_range
from dynshape.model.robot import Robot
from dynshape.planners.nlp.aligned.common import AlignedSet, Buffered, measured_set

__all__ = ["aligned_multistart", "project_aligned"]


def _function(robot: Robot, full: bool) -> Buffered:
    """``(q, p, t, Nb) -> (F, dF/dq, margin / tr W[, log c, d log c / dq])`` with
    ``F = [p(q) - p; Nb^T W t / tr W]`` (2m - 1,): the NLP's alignment constraint on the point.
    ``full``: with ``log c`` and its gradient (several times the cost of the rest)."""
    n, m = robot.n, robot.m
    meas = symbolic_measure(robot)
    q, p, t = ca.SX.sym("q", n), ca.SX.sym("p", m), ca.SX.sym("t", m)
    nb = ca.SX.sym("nb", m, m - 1)
    W = meas.gram(q)
    tr = ca.trace(W)
    F = ca.vertcat(robot.symbolic.position(q) - p, nb.T @ W @ t / tr)
    _, marg = meas.alignment(q, t, nb)
    outs = [F, ca.jacobian(F, q), marg / tr]
    if full:
        lc = meas.log_condition(q)
        outs += [lc, ca.gradient(lc, q)]
    return Buffered(ca.Function("aligned_ms" if full else "aligned_proj", [q, p, t, nb], outs, {"cse": True}))


def _evaluate(robot: Robot, Q: np.ndarray, p: np.ndarray, t: np.ndarray, nb: np.ndarray, full: bool) -> tuple:
    """``F`` (S, 2m-1), ``dF/dq`` (S, 2m-1, n), the margin (S,) [, ``log c`` (S,), its gradient (S, n)]
    at ``Q`` (S, n) for points ``p``, unit tangents ``t`` (S, m) and normals ``nb`` (S, m, m-1)."""
    fn = robot.cached(("aligned", "multistart", full), lambda: _function(robot, full))
    S, n, k = len(Q), robot.n, 2 * robot.m - 1
    out = fn(Q, p, t, nb.transpose(0, 2, 1).reshape(S, -1))  # nb vec-ed column-major
    F, JF, marg = out[0], out[1].reshape(S, n, k).transpose(0, 2, 1), out[2][:, 0]
    return (F, JF, marg, out[3][:, 0], out[4]) if full else (F, JF, marg)


def project_aligned(robot: Robot, Q: np.ndarray, p: np.ndarray, t: np.ndarray, iters: int = 30,
                    with_condition: bool = True) -> tuple:
    """Postures ``Q`` (S, n) projected onto the aligned set at points ``p`` with unit tangents ``t``.

    ``p`` and ``t``: (m,) for all rows, or (S, m) one per row. Minimum-norm Gauss-Newton on
    ``F = [p(q) - p; Nb^T W t / tr W] = 0`` (steps of at most 0.5 rad per joint), ``iters``
    steps at most.

    Returns
    -------
    (Q, |F|, dF/dq, log c, d log c / dq, margin)
        Final postures (S, n), residual norms (S,), ``dF/dq`` (S, 2m-1, n), ``log c`` (S,), its
        gradient (S, n) (both None unless ``with_condition``) and the margin (S,): >= 0 where
        ``u_max`` (not ``u_min``) is aligned.
    """
    S, m = len(Q), robot.m
    p = np.broadcast_to(np.asarray(p, float), (S, m))
    t = np.broadcast_to(np.asarray(t, float), (S, m))
    nb = np.array([normal_basis(ti) for ti in np.unique(t, axis=0)])
    _, inverse = np.unique(t, axis=0, return_inverse=True)
    nb = nb[inverse.ravel()]  # (S, m, m-1)
    k = 2 * m - 1
    Q = np.array(Q, dtype=float)
    res, JF, marg = np.full(S, np.inf), np.zeros((S, k, robot.n)), np.full(S, -np.inf)
    live = np.arange(S)
    for it in range(iters + 1):
        Fv, JFl, mg = _evaluate(robot, Q[live], p[live], t[live], nb[live], full=False)
        r = np.linalg.norm(Fv, axis=1)
        res[live], JF[live], marg[live] = r, JFl, mg
        # Converged rows stop; so do rows still far off after 12 steps (they will not be kept).
        keep = (r >= 1e-13) & ~((it >= 12) & (r > 1e-3))
        if it == iters or not keep.any():
            break
        live, Fv, JFl = live[keep], Fv[keep], JFl[keep]
        A = JFl @ JFl.transpose(0, 2, 1) + 1e-12 * np.eye(k)
        dq = -(JFl.transpose(0, 2, 1) @ np.linalg.solve(A, Fv[:, :, None]))[:, :, 0]
        big = np.abs(dq).max(axis=1, keepdims=True)
        Q[live] += dq * np.minimum(1.0, 0.5 / np.maximum(big, 1e-300))
    if not with_condition:
        return Q, res, JF, None, None, marg
    _, _, _, lc, grad = _evaluate(robot, Q, p, t, nb, full=True)
    return Q, res, JF, lc, grad, marg


def aligned_multistart(robot: Robot, points: np.ndarray, tangents: np.ndarray, samples: int = 64,
                       projection_iters: int = 30, ascent_steps: int = 20, ascent_step_rad: float = 0.05,
                       time_budget_s: float | None = None, seed: int = 0) -> list[AlignedSet]:
    """Aligned postures at each path point by multi-start projection and conditioning ascent.

    For each path point, ``samples`` starts (uniform over the one-turn joint ranges, seeded;
    half of them the previous point's results, so continuous families carry along the path) are

    1. projected onto the aligned set ``{p(q) = p, Nb^T W t = 0}`` by batched minimum-norm
       Gauss-Newton (``projection_iters`` steps);
    2. moved up ``log cond`` along it: ``ascent_steps`` projected-gradient steps (the gradient
       projected onto the null space of ``dF/dq``, at most ``ascent_step_rad`` per joint, then
       re-projected; a step that lowers ``log cond`` is halved for that start);
    3. kept if ``u_max`` is the aligned eigenvector (margin >= 0), inside the limits and distinct.

    The budget: ``samples`` starts per point, the iteration counts, and ``time_budget_s`` (wall
    time, s, shared out evenly by the points: past its share a point's ascent stops; the
    projections always finish).

    Returns
    -------
    list of AlignedSet
        One per point (``exact = False`` with the least-residual postures where no start
        converged). ``stats["samples"]`` and ``stats["converged"]`` count the starts.
    """
    points = np.atleast_2d(np.asarray(points, float))
    tangents = np.atleast_2d(np.asarray(tangents, float))
    n = robot.n
    rng = np.random.default_rng([seed, 0x5A])
    box = one_turn_range(robot, range(n))
    t_start = time.perf_counter()

    out = []
    carried = np.zeros((0, n))
    for j, (p, tan) in enumerate(zip(points, tangents)):
        deadline = None if time_budget_s is None else t_start + time_budget_s * (j + 1) / len(points)
        t = tan / np.linalg.norm(tan)
        k = min(len(carried), samples // 2)
        Q = np.vstack([carried[:k], rng.uniform(box[:, 0], box[:, 1], size=(samples - k, n))])
        Q, res, JF, lc, grad, marg = project_aligned(robot, Q, p, t, projection_iters)
        alpha = np.full(len(Q), ascent_step_rad)
        for _ in range(ascent_steps):
            if deadline is not None and time.perf_counter() > deadline:
                break
            A = JF @ JF.transpose(0, 2, 1) + 1e-12 * np.eye(JF.shape[1])
            gN = grad - (JF.transpose(0, 2, 1) @ np.linalg.solve(A, (JF @ grad[:, :, None])))[:, :, 0]
            big = np.abs(gN).max(axis=1, keepdims=True)
            Qn = Q + gN * (alpha[:, None] / np.maximum(big, 1e-300))
            Qn, resn, JFn, lcn, gradn, margn = project_aligned(robot, Qn, p, t, 4)
            better = (resn < 1e-10) & (lcn > lc)
            Q[better], res[better], JF[better], lc[better] = Qn[better], resn[better], JFn[better], lcn[better]
            grad[better], marg[better] = gradn[better], margn[better]
            alpha[~better] *= 0.5
        good = (res < 1e-10) & (marg >= 0)
        stats = {"samples": samples, "converged": int(good.sum())}
        aset = measured_set(robot, p, t, list(Q[good]), True, stats)
        if len(aset) == 0:
            aset = measured_set(robot, p, t, list(Q[np.argsort(res)[:3]]), False, stats)
        out.append(aset)
        carried = aset.q[rng.permutation(len(aset))] if len(aset) else np.zeros((0, n))
    return out
