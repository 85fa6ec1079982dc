"""The self-motion sampled on a free-joint grid: every IK branch on every slice, and its edges.

A *slice* is one path point with all free joints but the scanned one held: its self-motion is a
set of closed curves, sampled at every value of a grid of the scanned joint on each branch sheet
of the solved joints (the m joints IK solves for). :func:`solve_slices` finds every branch at every
grid value (batched square Newton from a seed grid, then seeded from neighbours, then a flood fill);
:func:`edges` joins neighbouring samples along the self-motion, across the grid (same sheet) and
across *folds* of the parametrization (where the solved Jacobian is singular two sheets meet: the
two sheets' last samples before the fold are bridged), so that the alignment residual can be
bracketed between any two neighbours (:mod:`.roots`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dynshape.model.angles import wrap_angle
from dynshape.model.newton import BatchMinNormStep, newton_batch
from dynshape.model.robot import Robot
from dynshape.planners.nlp.aligned.common import DUP_TOL, joint_dist, kinematics, revolute, scan_range

__all__ = ["Slices", "square_newton_batch", "solve_slices", "edges", "grid"]

_IK_TOL = 1e-12  # m: Newton convergence of the tool position (machine precision is ~1e-16 m)
# Damping 1e-14 tr(J J^T): exact Newton where J_s is regular, a bounded step at a fold.
_FOLD_SAFE = BatchMinNormStep(damping=1e-300, relative=1e-14)


@dataclass
class Slices:
    """1-D self-motion scans: slice ``l`` is target ``targets[l]`` with the held joints of ``base[l]``.

    ``Q`` (L, G, K, n): the K IK solutions (NaN-padded) at each of the G grid values of joint
    ``free``; ``valid`` (L, G, K) marks the solutions, ``sign`` (L, G, K) their ``sign det J_s``.
    """

    targets: np.ndarray
    tangents: np.ndarray
    base: np.ndarray
    free: int
    solved: list
    grid: np.ndarray
    periodic: bool
    Q: np.ndarray | None = None
    valid: np.ndarray | None = None
    sign: np.ndarray | None = None


def grid(robot: Robot, j: int, count: int) -> tuple[np.ndarray, bool]:
    """``count`` values of joint ``j`` over its scan range (:func:`.common.scan_range`), and periodicity."""
    lo, hi, periodic = scan_range(robot, j)
    return np.linspace(lo, hi, count, endpoint=not periodic), periodic


def square_newton_batch(robot: Robot, Q: np.ndarray, targets: np.ndarray, solved: Sequence[int],
                        max_iter: int = 30, max_step: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched square Newton on the ``solved`` joints (exactly m) towards per-row ``targets``.

    :func:`dynshape.model.newton.newton_batch` for many postures with different targets at once
    (:func:`dynshape.model.ik.solve_ik_batch` is the minimum-norm rule for one target), on the
    CasADi mirror mapped over the batch; steps of at most ``max_step`` (rad), each taken as it is.

    Parameters
    ----------
    Q : ndarray (S, n)
        Start postures, rad; the other joints stay fixed.
    targets : ndarray (S, m)
        Tool positions, m.

    Returns
    -------
    Q : ndarray (S, n)
        Final postures (revolute angles in (-pi, pi]).
    ok : ndarray (S,) bool
        Converged to 1e-12 m.
    sign : ndarray (S,)
        ``sign det J_s`` at the converged posture: the branch label, which changes only where
        ``J_s`` is singular (a fold of the free-joint parametrization).
    """
    solved = list(solved)

    def task(Qs: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        P, J = kinematics(robot, Qs)
        return targets[rows] - P, J

    # Far from a solution after 12 steps: unreachable for this free-joint value.
    Q, error, J = newton_batch(task, Q, _FOLD_SAFE, solved, stop_tol=_IK_TOL, max_iter=max_iter, max_step=max_step,
                               give_up=(12, 1e-4))
    ok = error < _IK_TOL
    sign = np.zeros(len(Q))
    if ok.any():
        sign[ok] = np.sign(np.linalg.det(J[ok][:, :, solved]))
    rev = revolute(robot)
    Q[:, rev] = wrap_angle(Q[:, rev])
    return Q, ok, sign


def _seed_grid(robot: Robot, joints: Sequence[int], per_joint: int) -> np.ndarray:
    """Deterministic seeds over the joints' scan ranges, (per_joint^len, len)."""
    axes = []
    for j in joints:
        lo, hi, _ = scan_range(robot, j)
        axes.append(lo + (hi - lo) * (np.arange(per_joint) + 0.5) / per_joint)
    grids = np.meshgrid(*axes, indexing="ij")
    return np.column_stack([g.ravel() for g in grids])


def _compact(Q: np.ndarray, valid: np.ndarray, extra: Sequence[np.ndarray] = ()) -> tuple:
    """Move the valid entries of the solution axis (-2 of ``Q``) first and drop empty slots."""
    order = np.argsort(~valid, axis=-1, kind="stable")
    K = max(int(valid.sum(axis=-1).max(initial=0)), 1)
    order = order[..., :K]
    Q = np.take_along_axis(Q, order[..., None], axis=-2)
    valid = np.take_along_axis(valid, order, axis=-1)
    Q[~valid] = np.nan
    return (Q, valid, *[np.take_along_axis(x, order, axis=-1) for x in extra])


def _dedupe(Q: np.ndarray, valid: np.ndarray, rev: np.ndarray, cols: Sequence[int]) -> np.ndarray:
    """``valid`` without duplicates (within ``DUP_TOL`` of an earlier valid solution of the group).

    ``Q`` (..., K, n): the solutions of each group along axis -2 (they share the free joints, so
    only the solved joints ``cols`` are compared).
    """
    K = Q.shape[-2]
    if K < 2:
        return valid
    D = joint_dist(Q[..., :, None, :], Q[..., None, :, :], rev, cols)  # (..., K, K)
    earlier = np.tril(np.ones((K, K), bool), -1)
    with np.errstate(invalid="ignore"):
        dup = ((D < DUP_TOL) & earlier & valid[..., None, :]).any(axis=-1)
    return valid & ~dup


def _neighbour(g: np.ndarray, G: int, periodic: bool) -> tuple[np.ndarray, np.ndarray]:
    """Grid index ``g`` brought into range (wrapped when periodic), and whether it exists."""
    if periodic:
        return np.mod(g, G), np.ones_like(g, bool)
    return np.clip(g, 0, G - 1), (g >= 0) & (g < G)


def _match(sl: Slices, rev: np.ndarray, tol: float) -> np.ndarray:
    """Forward neighbour of every sample on its branch sheet: index k' at g + 1, or -1, (L, G, K).

    Mutual nearest neighbours with the same branch sign, within ``tol`` (rad, max-abs).
    """
    Q, valid, sign = sl.Q, sl.valid, sl.sign
    _, G, K, _ = Q.shape
    nxt = np.roll(np.arange(G), -1)
    # The free and held joints are common to a grid value's samples: compare the solved ones.
    D = joint_dist(Q[:, :, :, None, :], Q[:, nxt][:, :, None, :, :], rev, sl.solved)  # (L, G, K, K')
    ok = valid[:, :, :, None] & valid[:, nxt][:, :, None, :] & (sign[:, :, :, None] == sign[:, nxt][:, :, None, :])
    D = np.where(ok, D, np.inf)
    fwd = np.argmin(D, axis=3)
    bwd = np.argmin(D, axis=2)
    dmin = np.take_along_axis(D, fwd[..., None], axis=3)[..., 0]
    mutual = np.take_along_axis(bwd, fwd, axis=2) == np.arange(K)
    out = np.where(mutual & (dmin < tol), fwd, -1)
    if not sl.periodic:
        out[:, -1] = -1
    return out


def _grow(a: np.ndarray, fill) -> np.ndarray:
    """``a`` (L, G, K, ...) with one more solution slot (axis 2) filled with ``fill``."""
    return np.concatenate([a, np.full(a.shape[:2] + (1,) + a.shape[3:], fill, dtype=a.dtype)], axis=2)


def _lonely(sl: Slices, fwd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples without a sheet neighbour towards g + 1, and towards g - 1, (L, G, K) each."""
    G = sl.Q.shape[1]
    has_prev = np.zeros_like(sl.valid)
    l_i, g_i, k_i = np.nonzero(fwd >= 0)
    has_prev[l_i, (g_i + 1) % G, fwd[l_i, g_i, k_i]] = True
    return sl.valid & (fwd < 0), sl.valid & ~has_prev


def solve_slices(robot: Robot, sl: Slices, coarse_every: int, seeds_per_joint: int, match_tol: float) -> None:
    """Fill ``sl.Q``: every IK branch at every grid value of every slice.

    1. coarse grid (every ``coarse_every``-th value): Newton from a seed grid over the solved
       joints (``seeds_per_joint ** m`` seeds), duplicates removed;
    2. fine grid: Newton from the solutions at the nearest coarse value;
    3. flood fill: a solution with no neighbour on its sheet at the next (previous) grid value
       seeds Newton there, until nothing new appears (this catches branches a coarse value
       missed and the steep stretches next to folds).
    """
    rev = revolute(robot)
    L, G, n, m = len(sl.targets), len(sl.grid), robot.n, robot.m
    f, solved = sl.free, sl.solved

    # 1. coarse
    gc = np.arange(0, G, coarse_every)
    seeds = _seed_grid(robot, solved, seeds_per_joint)
    Ks = len(seeds)
    Q0 = np.broadcast_to(sl.base[:, None, None, :], (L, len(gc), Ks, n)).copy()
    Q0[..., f] = sl.grid[gc][None, :, None]
    Q0[..., solved] = seeds[None, None]
    tg = np.broadcast_to(sl.targets[:, None, None, :], (L, len(gc), Ks, m)).reshape(-1, m)
    Qc, okc, sc = square_newton_batch(robot, Q0.reshape(-1, n), tg, solved)
    Qc, okc, sc = Qc.reshape(L, len(gc), Ks, n), okc.reshape(L, len(gc), Ks), sc.reshape(L, len(gc), Ks)
    okc = _dedupe(Qc, okc, rev, solved)
    Qc, okc, sc = _compact(Qc, okc, [sc])

    # 2. fine, seeded from the nearest coarse value (the flood fill repairs what this misses)
    near_c = np.rint(np.arange(G) / coarse_every).astype(int)
    near_c = np.mod(near_c, len(gc)) if sl.periodic else np.minimum(near_c, len(gc) - 1)
    seeds_q, seeds_ok = Qc[:, near_c].copy(), okc[:, near_c]  # (L, G, Kc, n)
    seeds_q[..., f] = sl.grid[None, :, None]
    idx = np.flatnonzero(seeds_ok.ravel())
    flatQ = seeds_q.reshape(-1, n)
    tg = np.broadcast_to(sl.targets[:, None, None, :], seeds_ok.shape + (m,)).reshape(-1, m)
    Qf, okf, sf = square_newton_batch(robot, flatQ[idx], tg[idx], solved)
    Q = np.full_like(flatQ, np.nan)
    ok = np.zeros(len(flatQ), bool)
    sg = np.zeros(len(flatQ))
    Q[idx], ok[idx], sg[idx] = Qf, okf, sf
    Q, ok, sg = Q.reshape(seeds_q.shape), ok.reshape(seeds_ok.shape), sg.reshape(seeds_ok.shape)
    ok = _dedupe(Q, ok, rev, solved)
    sl.Q, sl.valid, sl.sign = _compact(Q, ok, [sg])

    # 3. flood fill along the grid: every sample without a neighbour on its sheet towards
    # g + step seeds Newton at g + step; a new solution there carries the front on in the same
    # direction, a solution already known stops it (that stretch of the sheet is covered).
    fronts = []
    for step, lonely in zip((1, -1), _lonely(sl, _match(sl, rev, match_tol))):
        l_i, g_i, k_i = np.nonzero(lonely)
        fronts.append((l_i, g_i, sl.Q[l_i, g_i, k_i], np.full(l_i.size, step)))
    jl, jg, jq, js = (np.concatenate(x) for x in zip(*fronts))
    for _ in range(G):
        h, exists = _neighbour(jg + js, G, sl.periodic)
        jl, jg, jq, js = jl[exists], h[exists], jq[exists].copy(), js[exists]
        if jl.size == 0:
            break
        jq[:, f] = sl.grid[jg]
        Qn, okn, sn = square_newton_batch(robot, jq, sl.targets[jl], solved)
        existing = sl.Q[jl, jg]  # (J, K, n)
        new = okn & ~np.any(joint_dist(existing, Qn[:, None, :], rev, solved) < DUP_TOL, axis=1)
        carried = []
        seen: dict = {}
        for i in np.flatnonzero(new):
            key = (int(jl[i]), int(jg[i]))
            if any(joint_dist(Qn[i], q, rev, solved) < DUP_TOL for q in seen.get(key, [])):
                continue  # two fronts found the same new solution
            seen.setdefault(key, []).append(Qn[i])
            slots = np.flatnonzero(~sl.valid[key])
            if slots.size == 0:
                sl.Q, sl.valid, sl.sign = _grow(sl.Q, np.nan), _grow(sl.valid, False), _grow(sl.sign, 0.0)
                slots = np.array([sl.Q.shape[2] - 1])
            k = int(slots[0])
            sl.Q[key][k], sl.valid[key][k], sl.sign[key][k] = Qn[i], True, sn[i]
            carried.append(i)
        if not carried:
            break
        carried = np.array(carried)
        jl, jg, jq, js = jl[carried], jg[carried], Qn[carried], js[carried]


def edges(sl: Slices, rev: np.ndarray, match_tol: float, fold_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of neighbouring samples along the self-motion, as flat indices into ``sl.Q``.

    Sheet edges join a sample to its match at the next grid value; fold bridges join the two
    samples of opposite branch sign at one grid value that both lose their sheet towards the
    same neighbour: the self-motion turns back between them through a fold.
    """
    _, G, K, _ = sl.Q.shape
    fwd = _match(sl, rev, match_tol)
    l_i, g_i, k_i = np.nonzero(fwd >= 0)

    def flat(l: np.ndarray, g: np.ndarray, k: np.ndarray) -> np.ndarray:
        return (l * G + g) * K + k

    ea = [flat(l_i, g_i, k_i)]
    eb = [flat(l_i, (g_i + 1) % G, fwd[l_i, g_i, k_i])]
    D = joint_dist(sl.Q[:, :, :, None, :], sl.Q[:, :, None, :, :], rev, sl.solved)
    opposite = sl.sign[..., :, None] != sl.sign[..., None, :]
    for step, lonely in zip((1, -1), _lonely(sl, fwd)):
        _, exists = _neighbour(np.arange(G) + step, G, sl.periodic)
        lonely = lonely & exists[None, :, None]
        pair = lonely[..., :, None] & lonely[..., None, :] & opposite
        Dp = np.where(pair, D, np.inf)
        near = np.argmin(Dp, axis=3)
        dmin = np.take_along_axis(Dp, near[..., None], axis=3)[..., 0]
        mutual = np.take_along_axis(near, near, axis=2) == np.arange(K)
        l_b, g_b, k_b = np.nonzero(mutual & (dmin < fold_tol) & (np.arange(K) < near))
        ea.append(flat(l_b, g_b, k_b))
        eb.append(flat(l_b, g_b, near[l_b, g_b, k_b]))
    return np.concatenate(ea), np.concatenate(eb)
