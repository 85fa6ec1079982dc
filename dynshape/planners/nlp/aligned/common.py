"""Shared pieces of the aligned-posture search: batched evaluation, joint distances, the result sets.

The scans evaluate the tool kinematics and ``W = N N^T`` of the CasADi mirror (checked against
Pinocchio to 1e-9) at thousands of postures per call. :class:`Buffered` is such a mapped function
evaluated through a CasADi ``FunctionBuffer`` on preallocated arrays: several times faster than a call
that converts to and from ``DM`` (what :mod:`dynshape.measure.batch` does, fine for its sizes), which
matters here because the batched Newton iterations call it tens of times per scan.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from dynshape.measure.numeric import PostureMeasure, normal_basis
from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.model.angles import TWO_PI, shift_into_limits, wrap_angle
from dynshape.model.limits import within_position_limits
from dynshape.model.redundancy import one_turn_range
from dynshape.model.robot import Robot

__all__ = ["AlignedSet", "Buffered", "kinematics", "gram", "joint_diff", "joint_dist", "revolute",
           "scan_range", "alignment_terms", "measured_set", "ALIGNED_DEG", "DUP_TOL"]

DUP_TOL = 1e-6       # rad: two solutions closer than this (max-abs) are the same posture
ALIGNED_DEG = 1e-6   # deg: a refined root must be this aligned (the refinement gives ~1e-12 deg)


@dataclass(frozen=True)
class AlignedSet:
    """Aligned postures at one path point.

    Attributes
    ----------
    point : ndarray (m,)
        Tool point, m.
    tangent : ndarray (m,)
        Unit path tangent at the point.
    q : ndarray (K, n)
        Postures, rad, inside the joint limits, largest condition number first.
    condition_number : ndarray (K,)
        ``sigma_max / sigma_min`` of N.
    deviation_deg : ndarray (K,)
        Angle between ``u_max`` and the tangent, deg.
    exact : bool
        True when the postures are exactly aligned; False when no aligned posture was found at
        this point and ``q`` holds the least-deviation postures instead.
    stats : dict
        Counts: samples scanned, brackets refined, roots found, roots outside the limits...
    """

    point: np.ndarray
    tangent: np.ndarray
    q: np.ndarray
    condition_number: np.ndarray
    deviation_deg: np.ndarray
    exact: bool = True
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.q.shape[0])


class Buffered:
    """A CasADi function evaluated over many samples through preallocated buffers.

    ``self(X_1, ..., X_k)`` with ``X_i`` (S, numel_i) (each row one sample's i-th input, ``vec``
    order) returns one array (S, numel_o) per output, likewise ``vec``-ed: a mapped function's
    arguments are the samples side by side, i.e. column-major exactly these rows, so no conversion
    is needed. Samples go in chunks of at most ``chunk``, sizes rounded up to powers of two (few
    maps, each built once, about 30 us). A lock makes a call atomic: the buffers are shared.
    """

    def __init__(self, fn: ca.Function, chunk: int = 2048):
        self.fn = fn
        self.chunk = chunk
        self.n_in = [fn.numel_in(i) for i in range(fn.n_in())]
        self.n_out = [fn.numel_out(i) for i in range(fn.n_out())]
        self._maps: dict = {}
        self._lock = threading.Lock()

    def _entry(self, size: int):
        entry = self._maps.get(size)
        if entry is None:
            buf, trigger = self.fn.map(size).buffer()
            args = [np.zeros(size * k) for k in self.n_in]
            ress = [np.zeros(size * k) for k in self.n_out]
            for i, a in enumerate(args):
                buf.set_arg(i, memoryview(a))
            for i, r in enumerate(ress):
                buf.set_res(i, memoryview(r))
            entry = self._maps[size] = (buf, trigger, args, ress)
        return entry

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        S = inputs[0].shape[0]
        outs = [np.empty((S, k)) for k in self.n_out]
        with self._lock:
            for start in range(0, S, self.chunk):
                k = min(self.chunk, S - start)
                size = min(self.chunk, 1 << max(4, (k - 1).bit_length()))
                _, trigger, args, ress = self._entry(size)
                for a, X, w in zip(args, inputs, self.n_in):
                    part = X[start:start + k]
                    a[: k * w] = part.reshape(-1)
                    a[k * w:] = np.tile(part[-1], size - k)  # padding: repeat a valid sample
                trigger()
                for o, r, w in zip(outs, ress, self.n_out):
                    o[start:start + k] = r[: k * w].reshape(k, w)
        return outs


def _kin_fn(robot: Robot) -> Buffered:
    sym = robot.symbolic
    q = ca.SX.sym("q", robot.n)
    return Buffered(ca.Function("aligned_kin", [q], [sym.position(q), sym.jacobian(q)], {"cse": True}))


def kinematics(robot: Robot, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool positions (S, m), m, and Jacobians (S, m, n) at postures ``Q`` (S, n), rad."""
    p, J = robot.cached(("aligned", "kinematics"), lambda: _kin_fn(robot))(Q)
    # vec is column-major: entry (i, j) of J sits at j m + i.
    return p, J.reshape(-1, robot.n, robot.m).transpose(0, 2, 1)


def gram(robot: Robot, Q: np.ndarray) -> np.ndarray:
    """``W = N N^T`` (S, m, m) at postures ``Q`` (S, n) (with the gravity blocks when G != 0)."""
    fn = robot.cached(("aligned", "gram"), lambda: Buffered(symbolic_measure(robot).gram))
    return fn(Q)[0].reshape(-1, robot.m, robot.m).transpose(0, 2, 1)


# --- joint angles ----------------------------------------------------------------------------

def revolute(robot: Robot) -> np.ndarray:
    """Mask (n,) of the revolute joints."""
    return np.array([k == "R" for k in robot.kinds])


def joint_diff(a: np.ndarray, b: np.ndarray, rev: np.ndarray) -> np.ndarray:
    """``a - b`` with revolute components wrapped into (-pi, pi] (the shortest way round)."""
    d = a - b
    d[..., rev] = wrap_angle(d[..., rev])
    return d


def joint_dist(a: np.ndarray, b: np.ndarray, rev: np.ndarray, cols: Sequence[int] | None = None) -> np.ndarray:
    """Max-abs joint distance, revolute joints modulo 2 pi, rad; NaN inputs give NaN.

    ``cols``: compare only these joints (e.g. the solved joints of samples that share the free
    joints), which makes the large pairwise comparisons of the scan cheaper.
    """
    if cols is not None:
        cols = list(cols)
        a, b, rev = a[..., cols], b[..., cols], rev[cols]
    return np.abs(joint_diff(a, b, rev)).max(axis=-1)


def scan_range(robot: Robot, j: int) -> tuple[float, float, bool]:
    """Scan range of joint ``j``, rad (m), and whether it is periodic (a full turn of a revolute joint).

    :func:`~dynshape.model.redundancy.one_turn_range` (the sampling range, at most one turn); a
    full turn repeats the posture, so it is scanned as one period (the 2 pi copies of wide joints
    come back in the chain, :func:`~.chain.best_chain`).
    """
    lo, hi = one_turn_range(robot, [j])[0]
    periodic = robot.kinds[j] == "R" and hi - lo >= TWO_PI - 1e-9
    if robot.kinds[j] == "R" and not periodic:
        lo, hi = max(lo, -np.pi), min(hi, np.pi)
    return float(lo), float(lo + TWO_PI if periodic else hi), bool(periodic)


# --- alignment -------------------------------------------------------------------------------

def alignment_terms(W: np.ndarray, t: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Alignment figures of ``W`` (..., 2, 2) for unit tangents ``t`` and normals ``nrm`` ((2,) or (..., 2)).

    Returns the residual ``rho = n^T W t / tr W``, the margin ``(t^T W t - n^T W n) / tr W`` and
    the deviation of ``u_max`` from ``t``, rad in [0, pi/2].

    In the basis (t, n), ``W = [[a, b], [b, c]]`` and ``u_max`` makes the angle
    ``atan2(2 b, a - c) / 2`` with ``t``: ``b`` vanishes exactly at alignment (``a > c``, margin
    > 0) and at anti-alignment (``u_min`` along ``t``, ``a < c``); the residual changes sign at
    both, and the margin tells them apart. (The NLP's constraint is the same residual.)
    """
    t = np.broadcast_to(t, W.shape[:-1])
    nrm = np.broadcast_to(nrm, W.shape[:-1])
    Wt = np.einsum("...ij,...j->...i", W, t)
    a = np.einsum("...i,...i->...", Wt, t)
    b = np.einsum("...i,...i->...", Wt, nrm)
    c = np.einsum("...i,...ij,...j->...", nrm, W, nrm)
    tr = a + c
    return b / tr, (a - c) / tr, 0.5 * np.abs(np.arctan2(2.0 * b, a - c))


def unit_frame(tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangent and unit normal (m = 2)."""
    t = np.asarray(tangent, float) / np.linalg.norm(tangent)
    return t, normal_basis(t)[:, 0]


def measured_set(robot: Robot, point: np.ndarray, tangent: np.ndarray, postures: Sequence[np.ndarray],
                 exact: bool, stats: dict, aligned_deg: float = ALIGNED_DEG) -> AlignedSet:
    """Measure ``postures`` (:class:`~dynshape.measure.numeric.PostureMeasure`: the SVD of N).

    Revolute angles are shifted by 2 pi into the limits where possible; postures outside the
    limits, duplicates and (if ``exact``) postures less aligned than ``aligned_deg`` are dropped;
    the rest are sorted by condition number, largest first.
    """
    tangent = np.asarray(tangent, float) / np.linalg.norm(tangent)
    rev = revolute(robot)
    Q = shift_into_limits(robot, np.array(list(postures), dtype=float).reshape(-1, robot.n))
    inside = within_position_limits(robot, Q)
    outside = int((~inside).sum())
    Q = Q[inside]
    if len(Q) > 1:
        D = joint_dist(Q[:, None, :], Q[None, :, :], rev)
        Q = Q[~np.tril(D < 1e-7, k=-1).any(axis=1)]
    measure = PostureMeasure(robot)
    keep, conds, devs = [], [], []
    for q in Q:
        dev_rad, cond = measure(q, tangent)
        dev = float(np.rad2deg(dev_rad))
        if exact and dev > aligned_deg:
            continue
        keep.append(q)
        conds.append(cond)
        devs.append(dev)
    order = np.argsort(-np.array(conds)) if conds else np.zeros(0, int)
    return AlignedSet(point=np.asarray(point, float), tangent=tangent,
                      q=np.array(keep).reshape(-1, robot.n)[order],
                      condition_number=np.array(conds)[order], deviation_deg=np.array(devs)[order],
                      exact=exact, stats={**stats, "roots_outside_limits": outside, "aligned": len(order)})
