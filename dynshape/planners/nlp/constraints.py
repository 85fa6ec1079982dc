"""Constraint terms of the NLP: one small class per constraint (as toppra's constraint classes).

Every constraint term samples the motion on its own grid and returns :class:`Block` s (an
expression, its bounds, and for every row the knot and joint it belongs to), and may tighten
variable bounds; :meth:`ConstraintTerm.explain` words a violated row, so the planner's diagnosis
names the binding term, joint and time. :class:`ConstraintRows` is the program's constraint
vector: the blocks stacked in order, their bounds, and where every row sits (:meth:`~ConstraintRows.locate`,
:meth:`~ConstraintRows.rows_of`), shared by the diagnosis and the dense-grid limit refinement.

The terms: the tool on the path (:class:`PathConstraint`), rest to rest, torque, velocity and
position limits, the paper's alignment as an equality (:class:`AlignmentConstraint`) and a held
tool axis (:class:`OrientationConstraint`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.planners.nlp.local import Local, segment_weights
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["Block", "Bounds", "ConstraintRows", "RowPlace", "ConstraintTerm", "SymmetricLimit", "PathConstraint",
           "RestToRest", "TorqueLimit", "VelocityLimit", "PositionLimit", "AlignmentConstraint",
           "OrientationConstraint", "TORQUE_FRACTIONS", "LIMIT_FRACTIONS", "CONE_FRACTIONS"]

# Interior samples of every segment: torques, joint positions and velocities at the midpoint.
# Between the samples the dense-grid refinement of the program (:mod:`.dense_limits`, the
# post-check's 1 ms grid) re-establishes every limit; more samples only make each Ipopt
# iteration dearer (7 per segment: 1973 rows on the paper task against 677 with 1, and a slower
# warm re-solve) for motions that rarely ride a position or velocity limit inside a segment.
TORQUE_FRACTIONS = (0.5,)
LIMIT_FRACTIONS = (0.5,)
# Interior samples of the orientation cone (a held tool axis within a tolerance).
CONE_FRACTIONS = (0.25, 0.5, 0.75)


@dataclass
class Block:
    """Rows of the constraint vector added by one term on one grid.

    Attributes
    ----------
    label : str
        What is constrained (``"torque limit"``), used in messages.
    expr : casadi (rows, cols)
        Flattened column by column (grid-point major).
    lb, ub : ndarray (size,)
    knot : ndarray (size,) int
        Knot (or segment) index of every row.
    joint : ndarray (size,) int
        Joint index of every row (-1 when not joint-specific).
    interior : bool
        Rows sit inside segments (at ``knot`` + ``frac``), not at knots.
    frac : float
        Fraction of the segment for interior rows.
    term : ConstraintTerm
        The term that made the block (its :meth:`~ConstraintTerm.explain` words a violation).
    local : Local or None
        The rows as one function of each grid point's sample (:mod:`.local`): rows ``local_row``
        on of its output; blocks sharing one ``local`` get one per-point Hessian.
    """

    label: str
    expr: object
    lb: np.ndarray
    ub: np.ndarray
    knot: np.ndarray
    joint: np.ndarray
    term: "ConstraintTerm"
    interior: bool = False
    frac: float = 0.0
    local: Local | None = None
    local_row: int = 0

    @property
    def size(self) -> int:
        return int(self.lb.size)


class Bounds(NamedTuple):
    """The bounds of one Ipopt run: variables ``lbx``, ``ubx`` (N,) and rows ``lbg``, ``ubg`` (M,)."""

    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray


@dataclass(frozen=True)
class RowPlace:
    """Where one row of the constraint vector sits.

    Attributes
    ----------
    block : Block
        The block holding the row.
    row : int
        The row's index within the block.
    knot : int
        Its knot (or, for interior rows, its segment).
    joint : int
        Its joint (-1 when not joint-specific).
    time_s : float
        The time it samples, s.
    """

    block: Block
    row: int
    knot: int
    joint: int
    time_s: float


class ConstraintRows:
    """The constraint vector of a program: its blocks stacked in order, their bounds, their places.

    Parameters
    ----------
    blocks : list of Block
        In the order of the constraint vector.
    t : ndarray (K,)
        Knot times, s (the blocks' ``knot`` indices refer to them).

    Attributes
    ----------
    blocks : list of Block
    starts : ndarray (B,) int
        The first row of every block.
    lbg, ubg : ndarray (M,)
        The rows' bounds, in order.
    """

    def __init__(self, blocks: list[Block], t: np.ndarray):
        self.blocks = list(blocks)
        self.t = t
        offsets = np.cumsum([0] + [b.size for b in self.blocks])
        self.starts = offsets[:-1]
        self.lbg = np.concatenate([b.lb for b in self.blocks]) if self.blocks else np.zeros(0)
        self.ubg = np.concatenate([b.ub for b in self.blocks]) if self.blocks else np.zeros(0)

    @property
    def size(self) -> int:
        """Number of rows M."""
        return int(self.lbg.size)

    def locate(self, i: int) -> RowPlace:
        """The block, knot (segment), joint and time of row ``i``."""
        b = int(np.searchsorted(self.starts, i, side="right") - 1)
        block, row = self.blocks[b], int(i - self.starts[b])
        t = self.t
        k = int(block.knot[row])
        tk = t[k] + (block.frac * (t[k + 1] - t[k]) if block.interior else 0.0)
        return RowPlace(block=block, row=row, knot=k, joint=int(block.joint[row]), time_s=tk)

    def rows_of(self, term: ConstraintTerm) -> Iterator[tuple[slice, Block]]:
        """``(rows, block)`` for every block of ``term``: its rows of the constraint vector."""
        for start, block in zip(self.starts, self.blocks):
            if block.term is term:
                yield slice(start, start + block.size), block

    def violation(self, g: np.ndarray, lbg: np.ndarray | None = None, ubg: np.ndarray | None = None) -> float:
        """The largest violation of row values ``g`` (M,) beyond ``lbg``, ``ubg`` (default: the rows' own)."""
        lbg = self.lbg if lbg is None else lbg
        ubg = self.ubg if ubg is None else ubg
        return float(max(np.max(np.maximum(lbg - g, 0.0), initial=0.0),
                         np.max(np.maximum(g - ubg, 0.0), initial=0.0)))


def _grid_rows(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid-point and row-within-point index of every entry of a flattened (rows, cols) block."""
    return np.repeat(np.arange(cols), rows), np.tile(np.arange(rows), cols)


def _block(term, label, expr, lo, hi, rows, cols, joint_rows: bool, **kw) -> Block:
    size = rows * cols
    knot, row = _grid_rows(rows, cols)
    return Block(label=label, expr=ca.reshape(expr, size, 1),
                 lb=np.broadcast_to(np.asarray(lo, float), (size,)).astype(float) if np.ndim(lo) == 0
                 else np.asarray(lo, float).reshape(-1),
                 ub=np.broadcast_to(np.asarray(hi, float), (size,)).astype(float) if np.ndim(hi) == 0
                 else np.asarray(hi, float).reshape(-1),
                 knot=knot, joint=row if joint_rows else np.full(size, -1), term=term, **kw)


class ConstraintTerm:
    """A constraint of the program: blocks of rows and, optionally, variable bounds."""

    name = "constraint"

    def blocks(self, tr: Transcription) -> list[Block]:
        """The rows this term adds."""
        return []

    def bounds(self, tr: Transcription, lbx: np.ndarray, ubx: np.ndarray) -> None:
        """Tighten the variable bounds in place (default: nothing)."""

    def explain(self, block: Block, value: float, excess: float, bound: float) -> str:
        """Words for a violated row: ``value`` of the row, ``excess`` beyond its bound."""
        return f": residual {excess:.3g}"


class SymmetricLimit(ConstraintTerm):
    """``|value| <= limit`` per joint, sampled on a grid; checked again on a dense grid.

    A limit sampled at a few points of every segment can still be exceeded between the samples.
    :meth:`dense_ratio` measures the motion on the post-check's dense grid, and the planner
    tightens the rows of the joints that exceed and re-solves (adaptive constraint sampling),
    so that a plan the NLP calls solved also passes the independent check.
    """

    def limit(self, tr: Transcription) -> np.ndarray:
        raise NotImplementedError

    def dense_values(self, samples) -> np.ndarray:
        """The limited quantity on the dense grid, (T, n)."""
        raise NotImplementedError

    def scale_bounds(self, tr: Transcription, lbx: np.ndarray, ubx: np.ndarray, scale: np.ndarray) -> None:
        """Scale the variable bounds this term set by ``scale`` (n,) per joint (default: none)."""

    def dense_ratio(self, tr: Transcription, samples) -> np.ndarray:
        """``max |value| / limit`` per joint over the dense grid, (n,): the worst overshoot of each
        joint (the refinement scales its bounds by it, whichever segment it is in)."""
        return np.max(np.abs(self.dense_values(samples)) / self.limit(tr), axis=0, initial=0.0)


# --- constraints ---------------------------------------------------------------------------------

class PathConstraint(ConstraintTerm):
    """The tool on the path at every knot, to second order.

    ``p(q_k) = p_des(t_k)``, ``J qd_k = v_des(t_k)`` and ``J qdd_k + Jdot qd_k = a_des(t_k)``:
    matching three orders makes the tool's departure from the path between knots ``O(h^6)``.
    """

    name = "path"

    def blocks(self, tr):
        n, m, K = tr.n, tr.m, tr.K
        sym = tr.robot.symbolic
        qs, vs, as_ = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
        pd, vd, ad = ca.SX.sym("pd", m), ca.SX.sym("vd", m), ca.SX.sym("ad", m)
        J = sym.jacobian(qs)
        jv = J @ vs
        acc = J @ as_ + ca.jtimes(jv, qs, vs)
        kin = ca.Function("kin", [qs, vs, as_, pd, vd, ad],
                          [ca.vertcat(sym.position(qs) - pd, jv - vd, acc - ad)])
        res = kin.map(K)(tr.Q, tr.V, tr.A, tr.p_des.T, tr.v_des.T, tr.a_des.T)  # (3m, K)
        local = Local(kin, (tr.Q, tr.V, tr.A), (tr.p_des.T, tr.v_des.T, tr.a_des.T))
        return [_block(self, label, res[i * m:(i + 1) * m, :], 0.0, 0.0, m, K, joint_rows=False,
                       local=local, local_row=i * m)
                for i, label in enumerate(("path position", "path velocity", "path acceleration"))]


class RestToRest(ConstraintTerm):
    """Zero joint velocity and acceleration at both ends (variable bounds)."""

    name = "rest to rest"

    def bounds(self, tr, lbx, ubx):
        for k in (0, tr.K - 1):
            _, sv, sa = tr.layout.slices(k)
            lbx[sv] = ubx[sv] = 0.0
            lbx[sa] = ubx[sa] = 0.0


class TorqueLimit(SymmetricLimit):
    """``|rnea(q, qd, qdd)| <= (1 - margin) tau_max`` at every knot and segment midpoint."""

    name = "torque limit"

    def __init__(self, margin: float = 0.0, interior: bool = True):
        self.margin = float(margin)
        self.interior = interior

    def limit(self, tr):
        return tr.robot.torque_limits * (1.0 - self.margin)

    def dense_values(self, samples):
        return samples.tau

    def blocks(self, tr):
        robot, n, K = tr.robot, tr.n, tr.K
        lim = self.limit(tr)
        if not np.any(np.isfinite(lim)):
            return []
        rnea = robot.symbolic.inverse_dynamics
        out = [_block(self, self.name, rnea.map(K)(tr.Q, tr.V, tr.A), np.tile(-lim, K), np.tile(lim, K),
                      n, K, joint_rows=True, local=Local(rnea, (tr.Q, tr.V, tr.A)))]
        if self.interior and K > 1:
            for frac in TORQUE_FRACTIONS:
                q, v, a = tr.interior(frac)
                out.append(_block(self, self.name, rnea.map(K - 1)(q, v, a), np.tile(-lim, K - 1),
                                  np.tile(lim, K - 1), n, K - 1, joint_rows=True, interior=True, frac=frac,
                                  local=Local(rnea, (q, v, a), weights=segment_weights(tr.t, frac))))
        return out

    def explain(self, block, value, excess, bound):
        return f": needs |tau| = {abs(value):.3g} N m > limit {abs(bound):.3g} N m"


class VelocityLimit(SymmetricLimit):
    """``|qd| <= qd_max``: bounds at the knots, linear rows at every eighth of a segment."""

    name = "velocity limit"

    def __init__(self, interior: bool = True):
        self.interior = interior

    def limit(self, tr):
        return tr.robot.velocity_limits

    def dense_values(self, samples):
        return samples.qd

    def scale_bounds(self, tr, lbx, ubx, scale):
        for k in range(tr.K):
            _, sv, _ = tr.layout.slices(k)
            lbx[sv] *= scale
            ubx[sv] *= scale

    def bounds(self, tr, lbx, ubx):
        vel = tr.robot.velocity_limits
        for k in range(tr.K):
            _, sv, _ = tr.layout.slices(k)
            lbx[sv], ubx[sv] = np.maximum(lbx[sv], -vel), np.minimum(ubx[sv], vel)

    def blocks(self, tr):
        vel, n, K = tr.robot.velocity_limits, tr.n, tr.K
        if not (self.interior and K > 1 and np.any(np.isfinite(vel))):
            return []
        return [_block(self, self.name, tr.interior(frac)[1], np.tile(-vel, K - 1), np.tile(vel, K - 1),
                       n, K - 1, joint_rows=True, interior=True, frac=frac) for frac in LIMIT_FRACTIONS]

    def explain(self, block, value, excess, bound):
        return f": needs |qd| = {abs(value):.3g} rad/s > limit {abs(bound):.3g} rad/s"


class PositionLimit(ConstraintTerm):
    """Joint position limits: bounds at the knots, linear rows at every eighth of a segment."""

    name = "position limit"

    def __init__(self, interior: bool = True):
        self.interior = interior

    def bounds(self, tr, lbx, ubx):
        lo, hi = tr.robot.position_limits.T
        for k in range(tr.K):
            sq, _, _ = tr.layout.slices(k)
            lbx[sq], ubx[sq] = np.maximum(lbx[sq], lo), np.minimum(ubx[sq], hi)

    def blocks(self, tr):
        lo, hi = tr.robot.position_limits.T
        n, K = tr.n, tr.K
        if not (self.interior and K > 1 and (np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))):
            return []
        return [_block(self, self.name, tr.interior(frac)[0], np.tile(lo, K - 1), np.tile(hi, K - 1),
                       n, K - 1, joint_rows=True, interior=True, frac=frac) for frac in LIMIT_FRACTIONS]


class AlignmentConstraint(ConstraintTerm):
    """``u_max`` along the path tangent at every path point (paper's phase-2 criterion, exactly).

    The regular equations ``Nb^T W t / tr W = 0`` plus the margin ``>= 0`` that selects ``u_max``
    rather than another eigenvector (:mod:`dynshape.measure.closed_form`).
    """

    name = "alignment"

    def blocks(self, tr):
        n, m, P = tr.n, tr.m, tr.P
        meas = symbolic_measure(tr.robot)
        qv, tv, nb = ca.SX.sym("q", n), ca.SX.sym("t", m), ca.SX.sym("nb", m, m - 1)
        r, margin = meas.alignment(qv, tv, nb)
        tr_w = ca.trace(meas.gram(qv))
        al = ca.Function("align", [qv, tv, nb], [r / tr_w, margin / tr_w])
        rr, mm = al.map(P)(tr.Qp, ca.DM(tr.point_tangents.T), ca.DM(tr.normals(tr.point_tangents)))
        pk = np.asarray(tr.point_index)
        res = _block(self, "alignment", rr, 0.0, 0.0, m - 1, P, joint_rows=False)
        mar = _block(self, "alignment margin", mm, 0.0, np.inf, 1, P, joint_rows=False)
        res.knot, mar.knot = pk[res.knot], pk[mar.knot]
        return [res, mar]


class OrientationConstraint(ConstraintTerm):
    """The problem's ``[orientation]``: a tool axis held along a world direction at every knot.

    Equality (``tolerance_deg = 0``): at every knot the axis ``a(q)`` satisfies ``Nd^T a = 0``
    (``Nd`` a basis of the plane orthogonal to the direction) to second order, as the path does:
    value, rate ``Nd^T (J_a qd)`` and acceleration, so that the axis stays on the direction between
    knots to ``O(h^6)``; one more row ``d^T a >= 0`` picks the axis along, not against, the direction.
    Cone (``tolerance_deg > 0``): ``d^T a >= cos(tolerance)`` at the knots and at
    :data:`CONE_FRACTIONS` of every segment. No rows without a held axis.
    """

    name = "orientation"

    def blocks(self, tr: Transcription):
        orient = tr.problem.orientation
        if orient is None:
            return []
        n, K = tr.n, tr.K
        q, v, a = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
        axis = orient.symbolic_axis(tr.robot.symbolic.rotation(q))
        d = ca.DM(orient.direction)
        if orient.follow and orient.equality:
            return self._following(tr, q, v, a, axis)
        if orient.equality:
            Nd = ca.DM(orient.normals())
            value = Nd.T @ axis
            rate = ca.jtimes(value, q, v)
            acc = ca.jtimes(value, q, a) + ca.jtimes(rate, q, v)
            fn = ca.Function("orientation", [q, v, a], [ca.vertcat(value, rate, acc), ca.dot(d, axis)])
            res, sign = fn.map(K)(tr.Q, tr.V, tr.A)
            local = Local(ca.Function("orientation_rows", [q, v, a], [ca.vertcat(*fn(q, v, a))]), (tr.Q, tr.V, tr.A))
            out = [_block(self, label, res[2 * i:2 * i + 2, :], 0.0, 0.0, 2, K, joint_rows=False,
                          local=local, local_row=2 * i)
                   for i, label in enumerate(("orientation", "orientation rate", "orientation acceleration"))]
            out.append(_block(self, "orientation sign", sign, 0.0, np.inf, 1, K, joint_rows=False,
                              local=local, local_row=6))
            return out
        cos_tol = float(np.cos(np.radians(orient.tolerance_deg)))
        fn = ca.Function("orientation_cone", [q], [ca.dot(d, axis)])
        row = ca.Function("orientation_cone_row", [q, v, a], [ca.dot(d, axis)])
        out = [_block(self, "orientation cone", fn.map(K)(tr.Q), cos_tol, np.inf, 1, K, joint_rows=False,
                      local=Local(row, (tr.Q, tr.V, tr.A)))]
        for frac in CONE_FRACTIONS:
            z = tr.interior(frac)
            out.append(_block(self, "orientation cone", fn.map(K - 1)(z[0]), cos_tol, np.inf,
                              1, K - 1, joint_rows=False, interior=True, frac=frac,
                              local=Local(row, z, weights=segment_weights(tr.t, frac))))
        return out

    def _following(self, tr: Transcription, q, v, a, axis):
        """The axis along the path's normals: ``N(t)^T a = 0`` with ``N`` the basis orthogonal to
        the direction at each knot (:meth:`~dynshape.task.timelaw.TimeLaw.held_frames`), its rate
        ``N'^T a + N^T a'`` and acceleration ``N''^T a + 2 N'^T a' + N^T a''``, and ``d^T a >= 0``."""
        K = tr.K
        d, N, N1, N2 = tr.problem.time_law.held_frames(tr.t, tr.problem.orientation.follow)
        dk, Nk, N1k, N2k = (ca.SX.sym(name, 3, c) for name, c in (("d", 1), ("N", 2), ("N1", 2), ("N2", 2)))
        rate_axis = ca.jtimes(axis, q, v)
        acc_axis = ca.jtimes(axis, q, a) + ca.jtimes(rate_axis, q, v)
        rows = ca.vertcat(Nk.T @ axis, N1k.T @ axis + Nk.T @ rate_axis,
                          N2k.T @ axis + 2 * N1k.T @ rate_axis + Nk.T @ acc_axis, ca.dot(dk, axis))
        fn = ca.Function("orientation_following", [q, v, a, dk, Nk, N1k, N2k], [rows])
        # A (3, 2) input mapped over K knots is their (3, 2 K) side by side.
        data = (d.T, *(np.transpose(M, (1, 0, 2)).reshape(3, 2 * K) for M in (N, N1, N2)))
        res = fn.map(K)(tr.Q, tr.V, tr.A, *data)
        local = Local(fn, (tr.Q, tr.V, tr.A), data)
        out = [_block(self, label, res[2 * i:2 * i + 2, :], 0.0, 0.0, 2, K, joint_rows=False,
                      local=local, local_row=2 * i)
               for i, label in enumerate(("orientation", "orientation rate", "orientation acceleration"))]
        out.append(_block(self, "orientation sign", res[6, :], 0.0, np.inf, 1, K, joint_rows=False,
                          local=local, local_row=6))
        return out

    def explain(self, block, value, excess, bound):
        if block.label == "orientation cone":
            return (f": the tool axis is {np.degrees(np.arccos(np.clip(value, -1, 1))):.3g} deg from its direction "
                    f"(cone {np.degrees(np.arccos(np.clip(bound, -1, 1))):.3g} deg)")
        return f": residual {excess:.3g}"
