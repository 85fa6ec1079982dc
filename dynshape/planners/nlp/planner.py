"""The NLP planner: direct transcription over joint knots with CasADi, solved by Ipopt.

Transcription
-------------
Decision variables are joint positions, velocities and accelerations ``(q_k, qd_k, qdd_k)`` at
``K`` knots ``t_0 = 0 < ... < t_{K-1} = t_f``; the problem's path points are among the knots (the
extra knots split each interval between path points in proportion to its duration). Between
knots the motion is the unique quintic Hermite polynomial matching ``(q, qd, qdd)`` at both ends,
so position, velocity and acceleration are continuous by construction and the decision variables
are consistent with the trajectory that is executed (:meth:`Trajectory.hermite`).

Constraints
-----------
* path, at every knot, to second order: ``p(q_k) = p_des(t_k)``, ``J qd_k = v_des(t_k)`` and
  ``J qdd_k + Jdot qd_k = a_des(t_k)`` with ``p_des`` the problem's time law (a rest-to-rest
  quintic in time along the path). Matching three orders makes the tool's departure from the
  path between knots ``O(h^6)``: with the default knots it stays far below 0.1 mm;
* rest to rest: ``qd = qdd = 0`` at both ends;
* torque limits on the inverse-dynamics torques ``rnea(q, qd, qdd)`` at every knot and at every
  segment midpoint (the midpoint state is a fixed linear combination of the two knots' data);
* joint position and velocity limits: bounds at the knots, linear constraints at the
  eighths of every segment (the post-check then verifies them on a 1 ms grid);
* ``alignment="constraint"``: at each path point ``u_max`` along the tangent, as the regular
  equations ``Nb^T W t / tr W = 0`` plus the margin ``>= 0`` that selects ``u_max``
  (see :mod:`dynshape.measure`).

Objectives
----------
``"paper"``: ``w_dev * sum_k sin^2(dev_k) - w_cond * sum_k log c_k + w_smooth * int |qdd|^2 dt``
over the path points. ``sin^2`` has the same minimizers as the deviation angle and equals
``dev^2`` to fourth order; the smoothness integral is exact for the quintic pieces.

``"across"``: ``w_across * sum_k (h_k / t_f) * n_k^T J M^-1 S M^-T J^T n_k / v_ref +
w_smooth * int |qdd|^2 dt`` over all knots: the across-path variance of the linearized tool
error under white-noise torques of covariance ``S`` (the short-horizon Gramian ``(T^3/3) J M^-1 S
M^-T J^T`` of facts.md, up to the constant ``T^3/3``), time-averaged along the motion, ``v_ref``
its value for the initial guess (so the weight is dimensionless). For ``m = 3`` both normal
directions count.

Defaults: ``w_dev = 100``, ``w_cond = 1``, ``w_smooth = 1e-3`` (s^3/rad^2), ``w_across = 1``.
They are NLP parameters: changing them re-solves without rebuilding.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from dynshape.errors import DynshapeError, InfeasibleError, ProblemError
from dynshape.model.ik import check_reachable
from dynshape.task.problem import Problem
from dynshape.model.robot import Robot
from dynshape.measure.sensitivity import normal_basis, sensitivity, symbolic_measure
from dynshape.trajectory import Trajectory
from dynshape.planners.result import Knot, PlanResult
from dynshape.planners.nlp.guess import chain_to_knots, ik_track, pointwise_cost, roadmap_chain, sample_postures

__all__ = ["NLPPlanner", "plan_nlp", "DEFAULT_WEIGHTS", "knot_times"]

DEFAULT_WEIGHTS = {"w_dev": 100.0, "w_cond": 1.0, "w_smooth": 1e-3, "w_across": 1.0}
DEFAULT_STARTS = 1  # the roadmap guess (IK tracks are added when more starts are asked for)
DEFAULT_SUBDIVISIONS = 4  # knots per path interval: K = 4 (P - 1) + 1 (37 for the paper's 10 points)
_OPTIONS = {"knots", "objective", "alignment", "initial", "starts", "verbose", "max_iter", "tol",
            "midpoints", "torque_margin", "graph", *DEFAULT_WEIGHTS}
_WEIGHT_ORDER = ("w_dev", "w_cond", "w_smooth", "w_across")


# --- quintic Hermite algebra -------------------------------------------------------------------

def _quintic_basis() -> np.ndarray:
    """``H`` (6, 6): monomial coefficients on [0, 1] from ``[p0, v0 h, a0 h^2, p1, v1 h, a1 h^2]``."""
    A = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, 1, 1, 1, 1, 1],
        [0, 1, 2, 3, 4, 5],
        [0, 0, 2, 6, 12, 20],
    ], dtype=float)
    return np.linalg.inv(A)


_H = _quintic_basis()
_I = np.arange(6)
# int_0^1 p''(r)^2 dr = c^T Q2 c
_Q2 = np.zeros((6, 6))
for _i in range(2, 6):
    for _j in range(2, 6):
        _Q2[_i, _j] = _i * (_i - 1) * _j * (_j - 1) / (_i + _j - 3)
_ACC_GRAM = _H.T @ _Q2 @ _H  # in terms of the scaled data vector


def _hermite_rows(r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights on the scaled data giving value, d/dr and d^2/dr^2 of a quintic piece at ``r``."""
    val = r ** _I
    d1 = np.where(_I >= 1, _I * r ** np.maximum(_I - 1, 0), 0.0)
    d2 = np.where(_I >= 2, _I * (_I - 1) * r ** np.maximum(_I - 2, 0), 0.0)
    return val @ _H, d1 @ _H, d2 @ _H


# Interior samples of every segment: torques at the midpoint; joint positions and velocities,
# which are linear in the knot data and so cheap to constrain, at every eighth of a segment.
_TORQUE_FRACTIONS = (0.5,)
_LIMIT_FRACTIONS = tuple(np.arange(1, 8) / 8)


def knot_times(point_times: np.ndarray, knots: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Knot times including every path-point time.

    Parameters
    ----------
    point_times : ndarray (P,)
        Times of the path points, s (increasing, first 0, last t_f).
    knots : int or None
        Total number of knots ``K >= P``; ``None`` gives ``DEFAULT_SUBDIVISIONS`` per interval.

    Returns
    -------
    t : ndarray (K,)
        Knot times, s.
    point_index : ndarray (P,)
        Index of each path point among the knots.
    """
    P = len(point_times)
    if knots is None:
        knots = DEFAULT_SUBDIVISIONS * (P - 1) + 1
    if isinstance(knots, bool) or not isinstance(knots, (int, np.integer)) or knots < P:
        raise ProblemError(f"planner.nlp.knots must be an integer >= the {P} path points, got {knots!r}")
    durations = np.diff(point_times)
    extra = knots - P
    # Largest-remainder allocation of the extra knots, proportional to interval durations.
    share = extra * durations / durations.sum()
    alloc = np.floor(share).astype(int)
    for i in np.argsort(-(share - alloc))[: extra - alloc.sum()]:
        alloc[i] += 1
    t, idx = [point_times[0]], [0]
    for i in range(P - 1):
        pieces = alloc[i] + 1
        t.extend(point_times[i] + durations[i] * np.arange(1, pieces + 1) / pieces)
        idx.append(len(t) - 1)
    return np.array(t), np.array(idx)


def _sparse_dm(rows, cols, vals, nrows: int, ncols: int) -> ca.DM:
    """A sparse casadi matrix from triplets (duplicates summed)."""
    mat = sp.coo_matrix((vals, (rows, cols)), shape=(nrows, ncols)).tocsc()
    mat.sum_duplicates()
    return ca.DM(ca.Sparsity(nrows, ncols, mat.indptr.tolist(), mat.indices.tolist()), mat.data.tolist())


# --- the transcription -------------------------------------------------------------------------

@dataclass
class _Layout:
    n: int
    K: int

    def slices(self, k: int) -> tuple[slice, slice, slice]:
        base = 3 * self.n * k
        n = self.n
        return slice(base, base + n), slice(base + n, base + 2 * n), slice(base + 2 * n, base + 3 * n)

    @property
    def size(self) -> int:
        return 3 * self.n * self.K


@dataclass
class _ConstraintGroup:
    name: str
    start: int
    stop: int
    knot: np.ndarray  # knot index for each row
    joint: np.ndarray  # joint index for each row (-1 if not joint-specific)
    midpoint: bool = False


class NLPPlanner:
    """A built nonlinear program for one problem; solve it many times.

    Parameters
    ----------
    problem : Problem
    knots : int, optional
        Number of knots K (default ``4 (P - 1) + 1``).
    objective : {"paper", "across"}
    alignment : {"penalty", "constraint"}
    midpoints : bool
        Also constrain torques and velocities at segment midpoints (default True).
    torque_margin : float
        Fraction of the torque limit kept free (default 0: the post-check tolerates nothing).
    verbose : bool
        Let Ipopt print.
    max_iter, tol : Ipopt settings.
    graph : {"sx", "mx"}
        Expression graph: ``"sx"`` (default) evaluates fastest; ``"mx"`` builds several times
        faster (for many knots or joints) and evaluates about two times slower.
    """

    def __init__(self, problem: Problem, knots: int | None = None, objective: str = "paper",
                 alignment: str = "penalty", midpoints: bool = True, torque_margin: float = 0.0,
                 verbose: bool = False, max_iter: int = 1000, tol: float = 1e-8, graph: str = "sx"):
        if objective not in ("paper", "across"):
            raise ProblemError(f"planner.nlp.objective must be 'paper' or 'across', got {objective!r}")
        if alignment not in ("penalty", "constraint"):
            raise ProblemError(f"planner.nlp.alignment must be 'penalty' or 'constraint', got {alignment!r}")
        if graph not in ("sx", "mx"):
            raise ProblemError(f"planner.nlp.graph must be 'sx' or 'mx', got {graph!r}")
        self.graph = graph
        t0 = time.perf_counter()
        self.problem = problem
        self.robot: Robot = problem.robot
        self.objective = objective
        self.alignment = alignment
        self.point_times = problem.point_times()
        self.t, self.point_index = knot_times(self.point_times, knots)
        self.K = len(self.t)
        self.layout = _Layout(self.robot.n, self.K)
        law = problem.time_law
        self.p_des = law.position(self.t)
        self.v_des = law.velocity(self.t)
        self.a_des = law.acceleration(self.t)
        s_pts = problem.path.point_s()
        self.tangents = problem.path.tangent(s_pts)
        # Normals along the motion (for the across objective) at the knots' path positions.
        self.knot_tangents = problem.path.tangent(law.s(self.t))
        self.roadmap_samples = 256
        self._build(midpoints, torque_margin, verbose, max_iter, tol)
        self.build_time_s = time.perf_counter() - t0

    # ..........................................................................................
    def _build(self, midpoints: bool, torque_margin: float, verbose: bool, max_iter: int, tol: float):
        """Build the program from per-knot SX functions mapped over the knots (MX graph).

        Every per-knot function (kinematics residuals, RNEA, the measure) is built and
        differentiated once, then mapped over K knots, so building costs almost nothing per
        knot; the linear (midpoints) and quadratic (smoothness) parts are constant sparse
        matrices.
        """
        robot, lay, K, n, m = self.robot, self.layout, self.K, self.robot.n, self.robot.m
        sym = robot.symbolic
        meas = symbolic_measure(robot)
        # SX inlines the mapped per-knot functions into one expression graph: slower to build
        # (symbolic Hessian of the whole program) but the fastest to evaluate. MX keeps them as
        # mapped calls: builds in a fraction of the time, evaluates its Hessian ~2x slower.
        kind = ca.SX if self.graph == "sx" else ca.MX
        x = kind.sym("x", lay.size)
        wsym = kind.sym("w", len(_WEIGHT_ORDER))
        vref = kind.sym("vref")
        w = dict(zip(_WEIGHT_ORDER, ca.vertsplit(wsym)))
        X = ca.reshape(x, 3 * n, K)
        Q, V, A = X[:n, :], X[n:2 * n, :], X[2 * n:, :]

        qs, vs, as_ = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
        pd, vd, ad = ca.SX.sym("pd", m), ca.SX.sym("vd", m), ca.SX.sym("ad", m)
        J = sym.jacobian(qs)
        jv = J @ vs
        acc = J @ as_ + ca.jtimes(jv, qs, vs)
        kin = ca.Function("kin", [qs, vs, as_, pd, vd, ad],
                          [ca.vertcat(sym.position(qs) - pd, jv - vd, acc - ad)])

        g, lbg, ubg, groups = [], [], [], []
        offset = [0]

        def add(name, block, lo, hi, rows_knot, rows_joint, midpoint=False):
            """``block`` (rows, cols) is flattened column by column (knot-major)."""
            size = block.numel()
            g.append(ca.reshape(block, size, 1))
            lbg.append(np.broadcast_to(lo, (size,)).astype(float))
            ubg.append(np.broadcast_to(hi, (size,)).astype(float))
            groups.append(_ConstraintGroup(name, offset[0], offset[0] + size, np.asarray(rows_knot),
                                           np.asarray(rows_joint), midpoint))
            offset[0] += size

        def per_col(rows, cols):
            return np.repeat(np.arange(cols), rows), np.tile(np.arange(rows), cols)

        tau_lim = robot.torque_limits * (1.0 - torque_margin)
        vel_lim = robot.velocity_limits
        lo, hi = robot.position_limits.T
        res = kin.map(K)(Q, V, A, self.p_des.T, self.v_des.T, self.a_des.T)  # (3m, K)
        kk, ii = per_col(3 * m, K)
        for part, label in enumerate(("path position", "path velocity", "path acceleration")):
            block = res[part * m:(part + 1) * m, :]
            kk, _ = per_col(m, K)
            add(label, block, 0.0, 0.0, kk, np.full(kk.size, -1))
        tau_map = sym.inverse_dynamics.map(K)
        if np.any(np.isfinite(tau_lim)):
            kk, jj = per_col(n, K)
            add("torque limit", tau_map(Q, V, A), np.tile(-tau_lim, K), np.tile(tau_lim, K), kk, jj)
        if midpoints and K > 1:
            kk, jj = per_col(n, K - 1)
            for frac in _TORQUE_FRACTIONS:
                if np.any(np.isfinite(tau_lim)):
                    Mq, Mv, Ma = (ca.reshape(ca.mtimes(M, x), n, K - 1) for M in self._interior_maps(frac))
                    add("torque limit", sym.inverse_dynamics.map(K - 1)(Mq, Mv, Ma),
                        np.tile(-tau_lim, K - 1), np.tile(tau_lim, K - 1), kk, jj, True)
            for frac in _LIMIT_FRACTIONS:
                Mq, Mv, _ = (ca.reshape(ca.mtimes(M, x), n, K - 1) for M in self._interior_maps(frac))
                if np.any(np.isfinite(vel_lim)):
                    add("velocity limit", Mv, np.tile(-vel_lim, K - 1), np.tile(vel_lim, K - 1), kk, jj, True)
                if np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)):
                    add("position limit", Mq, np.tile(lo, K - 1), np.tile(hi, K - 1), kk, jj, True)

        cost = w["w_smooth"] * ca.bilin(self._smoothness_gram(), x, x)
        P = len(self.point_index)
        Qp = Q[:, self.point_index.tolist()]
        tangents = ca.DM(self.tangents.T)  # (m, P)
        if self.objective == "paper":
            qv, tv = ca.SX.sym("q", n), ca.SX.sym("t", m)
            pt = ca.Function("point_cost", [qv, tv], [meas.sin2_deviation(qv, tv), meas.log_condition(qv)])
            s2, logc = pt.map(P)(Qp, tangents)
            if self.alignment == "penalty":
                cost += w["w_dev"] * ca.sum2(s2)
            cost -= w["w_cond"] * ca.sum2(logc)
        else:
            S = np.diag(self.problem.disturbance.variance)
            qv, nb = ca.SX.sym("q", n), ca.SX.sym("nb", m, m - 1)
            JM = meas.jminv(qv)
            across_knot = ca.Function("across_knot", [qv, nb], [ca.trace(nb.T @ JM @ ca.DM(S) @ JM.T @ nb)])
            normals = np.hstack([normal_basis(tk) for tk in self.knot_tangents])  # (m, K (m-1))
            vals = across_knot.map(K)(Q, ca.DM(normals))
            dt = np.diff(self.t)
            hw = 0.5 * (np.r_[dt, 0.0] + np.r_[0.0, dt]) / self.t[-1]  # trapezoid weights
            across = ca.dot(ca.DM(hw), vals.T)
            self._across_fn = ca.Function("across", [x], [across])
            cost += w["w_across"] * across / vref
        if self.alignment == "constraint":
            qv, tv, nb = ca.SX.sym("q", n), ca.SX.sym("t", m), ca.SX.sym("nb", m, m - 1)
            r, margin = meas.alignment(qv, tv, nb)
            tr = ca.trace(meas.gram(qv))
            al = ca.Function("align", [qv, tv, nb], [r / tr, margin / tr])
            normals = np.hstack([normal_basis(tj) for tj in self.tangents])
            rr, mm = al.map(P)(Qp, tangents, ca.DM(normals))
            pk = np.asarray(self.point_index)
            add("alignment", rr, 0.0, 0.0, np.repeat(pk, m - 1), np.full(P * (m - 1), -1))
            add("alignment margin", mm, 0.0, np.inf, pk, np.full(P, -1))

        self.groups = groups
        self._g = ca.vertcat(*g)
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)
        lbx = np.full(lay.size, -np.inf)
        ubx = np.full(lay.size, np.inf)
        lo, hi = robot.position_limits.T
        for k in range(K):
            sq, sv, sa = lay.slices(k)
            lbx[sq], ubx[sq] = lo, hi
            lbx[sv], ubx[sv] = -vel_lim, vel_lim
        for k in (0, K - 1):  # rest to rest
            _, sv, sa = lay.slices(k)
            lbx[sv] = ubx[sv] = 0.0
            lbx[sa] = ubx[sa] = 0.0
        self._lbx, self._ubx = lbx, ubx
        self._x = x
        params = ca.vertcat(wsym, vref)
        opts = {
            "ipopt.print_level": 5 if verbose else 0,
            "print_time": bool(verbose),
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.mu_strategy": "adaptive",
            # Initial guesses are feasible (on the path, inside the limits): keep them there.
            "ipopt.bound_push": 1e-6,
            "ipopt.bound_frac": 1e-6,
            "error_on_fail": False,
        }
        self.solver = ca.nlpsol("dynshape_nlp", "ipopt", {"x": x, "p": params, "f": cost, "g": self._g}, opts)
        self._cost_fn = ca.Function("cost", [x, params], [cost])
        self._g_fn = ca.Function("g", [x], [self._g])

    # ..........................................................................................
    def _segment_coefficients(self, k: int, row: np.ndarray, order: int) -> list[tuple[int, float]]:
        """Decision-vector indices and coefficients of a quintic-piece quantity on segment k.

        ``row`` (6,) weights the scaled data ``[q0, v0 h, a0 h^2, q1, v1 h, a1 h^2]``; the
        result is divided by ``h^order`` (derivative order in time).
        """
        h = self.t[k + 1] - self.t[k]
        scale = [1.0, h, h ** 2, 1.0, h, h ** 2]
        out = []
        for r in range(6):
            knot = k if r < 3 else k + 1
            part = r % 3  # 0: q, 1: qd, 2: qdd
            out.append((knot, part, row[r] * scale[r] / h ** order))
        return out

    def _interior_maps(self, frac: float) -> tuple[ca.DM, ca.DM, ca.DM]:
        """Sparse matrices mapping the decision vector to q, qd, qdd at fraction ``frac`` of
        every segment, each (n (K-1), 3nK)."""
        n, K = self.robot.n, self.K
        mats = []
        for order, row in enumerate(_hermite_rows(frac)):
            r, c, v = [], [], []
            for k in range(K - 1):
                for knot, part, coef in self._segment_coefficients(k, row, order):
                    for j in range(n):
                        r.append(k * n + j)
                        c.append(3 * n * knot + part * n + j)
                        v.append(coef)
            mats.append(_sparse_dm(r, c, v, n * (K - 1), self.layout.size))
        return tuple(mats)

    def _smoothness_gram(self) -> ca.DM:
        """Sparse ``Qs`` with ``x^T Qs x = int |qdd|^2 dt`` exactly for the quintic pieces."""
        n, K = self.robot.n, self.K
        r, c, v = [], [], []
        for k in range(K - 1):
            h = self.t[k + 1] - self.t[k]
            scale = np.array([1.0, h, h ** 2, 1.0, h, h ** 2])
            G = _ACC_GRAM * np.outer(scale, scale) / h ** 3
            for j in range(n):
                idx = [3 * n * (k + (i >= 3)) + (i % 3) * n + j for i in range(6)]
                for a in range(6):
                    for b in range(6):
                        r.append(idx[a])
                        c.append(idx[b])
                        v.append(G[a, b])
        return _sparse_dm(r, c, v, self.layout.size, self.layout.size)

    def initial_guesses(self, initial: PlanResult | None, starts: int, seed: int,
                        weights: dict | None = None) -> list[np.ndarray]:
        """Initial decision vectors: a previous plan's trajectory, or ``starts`` global guesses.

        Without ``initial``: the roadmap guess (dynamic programming over sampled self-motion
        postures for this objective and ``weights``, see :mod:`.seeding`) first, then IK
        tracks spread over the self-motion (:meth:`_ranked_ik_tracks`).
        """
        if initial is not None:
            if initial.trajectory is None:
                raise DynshapeError(f"initial plan ({initial.planner}) has no trajectory to start from")
            traj = initial.trajectory
            return [self._pack(traj(self.t, 0), traj(self.t, 1), traj(self.t, 2))]
        guesses = []
        roadmap = self._roadmap_guess(seed, weights or DEFAULT_WEIGHTS)
        if roadmap is not None:
            guesses.append(self._pack(*roadmap))
        for q, qd, qdd in self._ranked_ik_tracks(max(starts - len(guesses), 0), seed):
            guesses.append(self._pack(q, qd, qdd))
        if not guesses:
            raise InfeasibleError("no inverse-kinematics path found along the whole motion for an initial guess")
        return guesses

    def _roadmap_guess(self, seed: int, weights: dict):
        rng = np.random.default_rng([seed, 7])
        points = self.problem.path.points
        samples = sample_postures(self.robot, points, self.roadmap_samples, rng)
        variance = self.problem.disturbance.variance
        costs = []
        for j, Q in enumerate(samples):
            c = pointwise_cost(self.robot, Q, self.tangents[j], self.objective, weights, variance) if len(Q) else Q[:, 0]
            costs.append(c)
        if self.objective.startswith("across"):  # dimensionless, as in the program
            scale = np.median(np.concatenate([c for c in costs if len(c)])) if any(len(c) for c in costs) else 1.0
            costs = [c / scale for c in costs]
        chain = roadmap_chain(self.robot, samples, costs, self.point_times)
        if chain is None:
            return None
        return chain_to_knots(self.robot, chain, self.point_index, self.t, self.p_des, self.v_des,
                              self.a_des)

    def _ranked_ik_tracks(self, starts: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Multi-start: IK tracks of the path from random start postures, best ``starts`` first.

        Start postures are random joint vectors (seeded) pulled onto the path start by damped
        Newton steps, so they spread over the self-motion manifold and its branches. Each is
        carried along the knots by minimum-norm IK (the pseudo-inverse Newton step from the
        previous knot) with velocities ``J^+ v`` and accelerations ``J^+ (a - Jdot qd)``. Tracks
        are ranked by this program's own objective evaluated with the default weights.
        """
        rng = np.random.default_rng(seed)
        tracks = []
        tries = 4 * starts + 4
        for _ in range(tries):
            track = ik_track(self.robot, rng, self.t, self.p_des, self.v_des, self.a_des)
            if track is not None:
                tracks.append(track)
        if not tracks or starts <= 0:
            return []
        pvec = np.array([DEFAULT_WEIGHTS[k] for k in _WEIGHT_ORDER] + [1.0])
        scored = []
        for q, qd, qdd in tracks:
            x0 = self._pack(q, qd, qdd)
            scored.append((float(self._cost_fn(x0, pvec)) + 1e3 * self._violation(x0), q, qd, qdd))
        scored.sort(key=lambda item: item[0])
        # The best-ranked track first, then greedily the track farthest (in joint space, over the
        # whole motion) from those chosen: starts spread over the self-motion and its branches,
        # where the local optima are, instead of crowding around one.
        chosen = [scored[0]]
        rest = scored[1:]
        while rest and len(chosen) < starts:
            gaps = [min(np.abs(item[1] - c[1]).max() for c in chosen) for item in rest]
            i = int(np.argmax(gaps))
            if gaps[i] < 1e-2:
                break
            chosen.append(rest.pop(i))
        return [(q, qd, qdd) for _, q, qd, qdd in chosen]

    def _pack(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        x = np.empty(self.layout.size)
        for k in range(self.K):
            sq, sv, sa = self.layout.slices(k)
            x[sq], x[sv], x[sa] = q[k], qd[k], qdd[k]
        return np.clip(x, self._lbx, self._ubx)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decision vector -> ``(q, qd, qdd)`` each (K, n)."""
        X = np.asarray(x, dtype=float).reshape(self.K, 3, self.robot.n)
        return X[:, 0], X[:, 1], X[:, 2]

    # ..........................................................................................
    def solve(self, initial: PlanResult | None = None, seed: int = 0, starts: int | None = None,
              v_ref: float | None = None, **weights: float) -> PlanResult:
        """Solve for the given weights (defaults: :data:`DEFAULT_WEIGHTS`) from ``initial``.

        ``v_ref`` fixes the normalization of the across objective (default: its value at the
        first initial guess); pass the same value to compare solutions from different starts.

        Returns a PlanResult whose ``success`` is Ipopt's success; :func:`plan_nlp` adds the
        post-check.
        """
        for key in weights:
            if key not in DEFAULT_WEIGHTS:
                raise ProblemError(f"unknown weight 'planner.nlp.{key}' (allowed: {', '.join(DEFAULT_WEIGHTS)})")
        wv = {**DEFAULT_WEIGHTS, **{k: float(v) for k, v in weights.items()}}
        starts = DEFAULT_STARTS if starts is None else int(starts)
        t0 = time.perf_counter()
        try:
            guesses = self.initial_guesses(initial, starts, seed, wv)
        except InfeasibleError as exc:
            return PlanResult("nlp", False, str(exc), solve_time_s=time.perf_counter() - t0,
                              build_time_s=self.build_time_s)
        best = None
        runs = []
        # One normalization for every start, so that their costs compare.
        if v_ref is not None:
            vref = float(v_ref)
        else:
            vref = max(float(self._across_fn(guesses[0])), 1e-300) if self.objective.startswith("across") else 1.0
        for x0 in guesses:
            pvec = np.array([wv[k] for k in _WEIGHT_ORDER] + [vref])
            try:
                sol = self.solver(x0=x0, p=pvec, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
            except RuntimeError as exc:  # casadi wraps Ipopt crashes (NaN evaluations...)
                runs.append({"status": f"Ipopt error: {str(exc).splitlines()[0]}", "success": False})
                continue
            stats = self.solver.stats()
            xs = np.asarray(sol["x"]).ravel()
            f = float(sol["f"])
            viol = self._violation(xs)
            ok = bool(stats.get("success", False))
            runs.append({"status": stats.get("return_status", "?"), "success": ok, "f": f,
                         "iterations": int(stats.get("iter_count", 0)), "max_violation": viol})
            key = (ok, -viol if not ok else 0.0, -f)
            if best is None or key > best[0]:
                best = (key, xs, stats, f, pvec)
        solve_time = time.perf_counter() - t0
        if best is None:
            return PlanResult("nlp", False, runs[-1]["status"] if runs else "no initial guess",
                              solve_time_s=solve_time, build_time_s=self.build_time_s,
                              info={"runs": runs})
        _, xs, stats, f, pvec = best
        q, qd, qdd = self.unpack(xs)
        traj = Trajectory.hermite(self.robot, self.t, q, qd, qdd)
        knots = self._knots(q)
        ok = bool(stats.get("success", False))
        status = "solved" if ok else self.diagnose(xs, stats.get("return_status", "failed"))
        return PlanResult(
            planner="nlp",
            success=ok,
            status=status,
            knots=knots,
            trajectory=traj,
            solve_time_s=solve_time,
            build_time_s=self.build_time_s,
            iterations={"ipopt": sum(r.get("iterations", 0) for r in runs), "starts": len(runs)},
            info={
                "objective": self.objective,
                "alignment": self.alignment,
                "knots": self.K,
                "weights": wv,
                "cost": f,
                "v_ref": vref,
                "ipopt_status": stats.get("return_status"),
                "runs": runs,
                "x": xs,
            },
        )

    def _knots(self, q: np.ndarray) -> list[Knot]:
        out = []
        points = self.problem.path.points
        for j, k in enumerate(self.point_index):
            sens = sensitivity(self.robot, q[k])
            out.append(Knot(index=j, t=float(self.t[k]), point=points[j], q=q[k].copy(),
                            deviation_deg=float(np.rad2deg(sens.deviation_angle(self.tangents[j]))),
                            condition_number=sens.condition_number))
        return out

    def _violation(self, xs: np.ndarray) -> float:
        gv = np.asarray(self._g_fn(xs)).ravel()
        return float(max(np.max(np.maximum(self._lbg - gv, 0.0), initial=0.0),
                         np.max(np.maximum(gv - self._ubg, 0.0), initial=0.0)))

    def diagnose(self, xs: np.ndarray, ipopt_status: str) -> str:
        """One line naming the most violated constraint (group, joint, knot) at ``xs``."""
        gv = np.asarray(self._g_fn(xs)).ravel()
        over = np.maximum(self._lbg - gv, 0.0) + np.maximum(gv - self._ubg, 0.0)
        scale = np.where(np.isfinite(self._ubg) & (np.abs(self._ubg) > 0), np.abs(self._ubg), 1.0)
        rel = over / scale
        if not np.any(rel > 1e-8):
            return f"Ipopt: {ipopt_status} (constraints satisfied at the last iterate)"
        i = int(np.argmax(rel))
        grp = next(gr for gr in self.groups if gr.start <= i < gr.stop)
        row = i - grp.start
        k = int(grp.knot[row])
        jnt = int(grp.joint[row])
        where = f"segment {k}-{k + 1} interior" if grp.midpoint else f"knot {k}"
        tk = self.t[k] if not grp.midpoint else 0.5 * (self.t[k] + self.t[k + 1])
        joint = f" of joint '{self.robot.joint_names[jnt]}'" if jnt >= 0 else ""
        detail = ""
        if grp.name == "torque limit":
            detail = f": needs |tau| = {abs(gv[i]):.3g} N m > limit {self._ubg[i]:.3g} N m"
        elif grp.name == "velocity limit":
            detail = f": needs |qd| = {abs(gv[i]):.3g} rad/s > limit {self._ubg[i]:.3g} rad/s"
        elif grp.name.startswith("path"):
            detail = f": residual {over[i]:.3g}"
        return (f"infeasible ({ipopt_status}): {grp.name}{joint} binds at {where} "
                f"(t = {tk:.3f} s){detail}")


# --- planner entry point -------------------------------------------------------------------------

_STRUCTURAL = ("knots", "objective", "alignment", "midpoints", "torque_margin", "verbose", "max_iter", "tol",
               "graph")
_CACHE: "weakref.WeakKeyDictionary[Problem, dict]" = weakref.WeakKeyDictionary()


def get_planner(problem: Problem, **structure) -> NLPPlanner:
    """The built NLP for ``problem`` and these structural options (built once, then cached)."""
    key = tuple(sorted(structure.items()))
    per_problem = _CACHE.setdefault(problem, {})
    if key not in per_problem:
        per_problem[key] = NLPPlanner(problem, **structure)
    return per_problem[key]


def plan_nlp(problem: Problem, seed: int = 0, objective: str = "paper", **options) -> PlanResult:
    """Plan with the NLP (see the module docstring), then post-check the result.

    Options
    -------
    knots, objective, alignment, midpoints, torque_margin, verbose, max_iter, tol, graph
        Structure of the program (a change rebuilds it).
    w_dev, w_cond, w_smooth, w_across
        Weights (re-solve without rebuilding).
    initial : PlanResult
        Warm start from another plan's trajectory (e.g. the randomized planner's).
    starts : int
        Number of initial guesses when ``initial`` is not given (default 1: the roadmap guess;
        more starts add IK tracks spread over the self-motion, and the best solution wins).

    The post-check (:func:`dynshape.check.post_check`) is applied by :func:`dynshape.plan`.
    """
    for key in options:
        if key not in _OPTIONS:
            raise ProblemError(f"unknown option 'planner.nlp.{key}' (allowed: {', '.join(sorted(_OPTIONS))})")
    structure = {k: options[k] for k in _STRUCTURAL if k in options}
    structure["objective"] = objective
    weights = {k: options[k] for k in DEFAULT_WEIGHTS if k in options}
    t0 = time.perf_counter()
    unreachable = check_reachable(problem.robot, problem.path.points, seed=seed)
    if unreachable:
        pts = ", ".join(f"{i} at {np.round(problem.path.points[i], 4).tolist()}" for i in unreachable)
        return PlanResult("nlp", False, f"path point {pts} out of reach of robot '{problem.robot.name}'",
                          solve_time_s=time.perf_counter() - t0)
    planner = get_planner(problem, **structure)
    result = planner.solve(initial=options.get("initial"), seed=seed, starts=int(options.get("starts", DEFAULT_STARTS)),
                           **weights)
    return result
