"""The cell's clearance in the NLP: every link and the tool stay ``margin`` away from the obstacles.

Rows per (capsule, obstacle) pair, chosen so that each is a closed form of the capsule's segment
ends (the symbolic joint placements, :attr:`dynshape.model.casadi_robot.SymbolicRobot.joint_placements`)
with exact derivatives, and so that there are few:

* a **plane**: the least signed distance of a segment to a half-space is at one of its ends, so two
  linear rows (one for a ball) are the capsule's distance exactly;
* a **sphere** or a **capsule** obstacle, and **self-collision** pairs: the segment-point or
  segment-segment distance in closed form (:func:`dynshape.model.geometry.casadi_segment_distance`),
  one row each, exact (covering the shorter capsule by balls instead gives more rows at no
  smaller Hessian: a segment-point row through the kinematics costs about a third of a
  segment-segment one);
* a **box**: the segment-box distance has no closed form (the closest point on the segment moves
  with the posture), so the capsule is covered by a chain of balls
  (:func:`dynshape.model.geometry.sphere_chain`, spacing such that the balls are at most
  :data:`BALL_EXCESS` larger than the capsule) and each ball's centre keeps its radius clear of the
  box (the box's signed distance, smooth outside it): conservative by at most ``BALL_EXCESS``.
  One row per ball, not a soft minimum over them: the rows stay simple (their Hessians are a
  few hundred operations each), and only the balls near the box bind.

Pairs that cannot come near are left out, by bounds that hold for every posture on the path:
a point of a capsule on joint ``j`` lies within the chain's length (from the capsule through the
joints to the TCP) of the TCP, which is on the path (:func:`tcp_reach`), and within the chain's
length from the first joint's origin, which does not move (:func:`base_reach`); so a pair's
distance is at least the obstacle's least distance to the path (or to that origin) less the
chain's length and the radius, and a self pair's at least the path's least distance to the
origin less both lengths and radii (:func:`pair_rows`: on the UR5 seam 35 pairs remain; the
shoulder against the workpiece is among those left out).

Of the pairs that remain, a program carries the rows of those its start brings within
:data:`SCREEN_DISTANCE` of their bound (:class:`ClearanceConstraint` ``pairs``, chosen by
:class:`PairScreen`; on the UR5 seam 6 of the 35): each row is one more inequality in every
factorization of Ipopt's KKT system, and most pairs stay far from any motion near the start.
Correctness does not rest on that choice: after the solve :class:`PairScreen` evaluates the
rows of the other pairs at the same samples, and a solution that breaks one is solved again by
the program with its rows (:meth:`dynshape.planners.nlp.program.NLPPlanner.solve`). A solution
that keeps them all is feasible for the program with every pair, with those rows inactive, so
it is a local optimum of that program too.

The rows hold at every knot and at the torque grid's interior points
(:data:`~.constraints.TORQUE_FRACTIONS`) with :data:`CUSHION` over the margin: between samples
the post-check's 1 ms grid decides, and a distance riding its bound at the samples dips between
them by a little (the cushion's worth, measured on the shipped cells).
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from dynshape.model.geometry import casadi_segment_distance, sphere_chain
from dynshape.model.obstacles import Box, CapsuleObstacle, Plane, Sphere
from dynshape.planners.nlp.constraints import TORQUE_FRACTIONS, Block, ConstraintTerm
from dynshape.planners.nlp.local import Local, segment_weights
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["ClearanceConstraint", "PairRows", "PairScreen", "pair_rows", "BALL_EXCESS", "CUSHION", "SCREEN_DISTANCE",
           "tcp_reach", "base_reach"]

#: m: a box's rows cover a capsule with balls at most this much larger than its radius.
BALL_EXCESS = 0.01
#: m: the rows keep this much more than the margin at their samples (the dip between them).
CUSHION = 1e-3
#: m: a program gets the rows of the pairs its start brings this close to their bound.
SCREEN_DISTANCE = 0.05


def _revolute(model, joint: int) -> bool:
    return model.joints[joint].shortname().startswith("JointModelR")


def _ancestors(model, joint: int) -> list[int]:
    """The joints from the first moving one down to ``joint`` (empty for the base)."""
    chain = []
    while joint != 0:
        chain.append(joint)
        joint = int(model.parents[joint])
    return chain[::-1]


def tcp_reach(model, tcp_frame: int, joint: int, points: np.ndarray) -> np.ndarray | None:
    """Upper bounds of the distance from points riding on ``joint`` to the TCP, any posture, m (k,).

    ``points`` (k, 3) in the joint's frame. The distance from a point to the next joint's origin
    is fixed (one rigid body), each revolute joint's origin keeps its distance to the next, and
    the TCP its distance to the last joint's origin: their sum bounds it (triangle inequality).
    None when the TCP does not ride on ``joint`` or a descendant through revolute joints only.
    """
    frame = model.frames[tcp_frame]
    line = _ancestors(model, int(frame.parentJoint))
    if joint != 0 and joint not in line:
        return None
    chain = line[line.index(joint) + 1:] if joint != 0 else line
    if not all(_revolute(model, k) for k in chain):
        return None
    tcp = frame.placement.translation
    if not chain:
        return np.linalg.norm(points - tcp, axis=1)
    first = model.jointPlacements[chain[0]].translation
    rest = sum(float(np.linalg.norm(model.jointPlacements[k].translation)) for k in chain[1:])
    return np.linalg.norm(points - first, axis=1) + rest + float(np.linalg.norm(tcp))


def base_reach(model, joint: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A fixed centre (3,) and upper bounds (k,) of the distance from it to points riding on ``joint``, m.

    The centre is the first joint's origin, which a revolute first joint never moves; the bound
    sums the joint offsets down to ``joint`` as :func:`tcp_reach` does. None when a joint on the
    way is not revolute.
    """
    chain = _ancestors(model, joint)
    if not chain:  # the base: the points are where they are
        return np.zeros(3), np.linalg.norm(points, axis=1)
    if not all(_revolute(model, k) for k in chain):
        return None
    centre = model.jointPlacements[chain[0]].translation.copy()
    rest = sum(float(np.linalg.norm(model.jointPlacements[k].translation)) for k in chain[1:])
    return centre, np.linalg.norm(points, axis=1) + rest


def _path_points(tr: Transcription) -> np.ndarray | None:
    """The TCP's prescribed positions on a fine grid, world (T, 3) m; None for a planar task."""
    if tr.m != 3:
        return None
    law = tr.problem.time_law
    return law.position(np.linspace(float(tr.t[0]), float(tr.t[-1]), 1001))


class PairRows(NamedTuple):
    """The rows of one pair.

    Attributes
    ----------
    key : tuple
        ``("obstacle", obstacle index, capsule index)`` or ``("self", capsule index, capsule index)``
        (indices into the cell's ``obstacles`` and ``capsules``).
    label : str
        ``"clearance <link> / <obstacle or link>"``.
    expressions : list
        Its rows, CasADi expressions, each ``>= margin`` where the pair keeps it.
    """

    key: tuple
    label: str
    expressions: list


def pair_rows(tr: Transcription, X) -> list[PairRows]:
    """The rows of every pair that can come near, as CasADi expressions of the placements ``X``
    (3, 4 njoints) (:attr:`~dynshape.model.casadi_robot.SymbolicRobot.joint_placements`); the
    module docstring says which pairs and what rows. Empty without a cell."""
    if getattr(tr.problem, "cell", None) is None:
        return []
    cell = tr.problem.cell
    robot = tr.robot
    path = _path_points(tr)
    lower = cell.margin + CUSHION  # a pair bounded above this has no rows

    def placed(lc, local):
        j = lc.joint
        return X[:, 4 * j:4 * j + 3] @ ca.DM(local) + X[:, 4 * j + 3]

    def near(lc, obstacle, local, radius):
        """Which of the points ``local`` (k, 3) on ``lc``'s joint can come within reach of ``obstacle``."""
        keep = np.ones(len(local), dtype=bool)
        anchor = base_reach(robot.model, lc.joint, local)
        if anchor is not None:  # about the first joint's fixed origin
            keep &= float(obstacle.signed_distance(anchor[0])[0]) - anchor[1] - radius < lower
        reach = None if path is None else tcp_reach(robot.model, robot.frame_id, lc.joint, local)
        if reach is not None:  # about the TCP, on the path
            keep &= float(np.min(obstacle.signed_distance(path))) - reach - radius < lower
        return keep

    def apart(fixed, moving):
        """Whether ``fixed`` (bounded about the first joint) cannot come near ``moving`` (about the TCP)."""
        ends = np.array([fixed.capsule.a, fixed.capsule.b])
        anchor = base_reach(robot.model, fixed.joint, ends)
        reach = tcp_reach(robot.model, robot.frame_id, moving.joint,
                          np.array([moving.capsule.a, moving.capsule.b]))
        if anchor is None or reach is None:
            return False
        gap = np.min(np.linalg.norm(path - anchor[0], axis=1)) - anchor[1].max() - reach.max()
        return gap - fixed.capsule.radius - moving.capsule.radius >= lower

    out: list[PairRows] = []
    for m, obstacle in enumerate(cell.obstacles):
        for i, lc in enumerate(cell.capsules):
            if not cell.checked(m, i):
                continue
            cap = lc.capsule
            label = f"clearance {lc.link} / {obstacle.name}"
            if isinstance(obstacle, Plane):
                ends = np.array([cap.a] if cap.length < 1e-9 else [cap.a, cap.b])
                rows = [obstacle.casadi_distance(placed(lc, e)) - cap.radius
                        for e in ends[near(lc, obstacle, ends, cap.radius)]]
            elif isinstance(obstacle, Box):
                centres, radius = sphere_chain(cap, _spacing(cap.radius))
                rows = [obstacle.casadi_distance(placed(lc, c)) - radius
                        for c in centres[near(lc, obstacle, centres, radius)]]
            elif isinstance(obstacle, (Sphere, CapsuleObstacle)):
                ends = np.array([cap.a, cap.b])
                if not near(lc, obstacle, ends, cap.radius).any():
                    continue
                a, b = placed(lc, cap.a), placed(lc, cap.b)
                if isinstance(obstacle, Sphere):
                    c = ca.DM(obstacle.center)
                    d = casadi_segment_distance(a, b, c, c, cap.length, 0.0)
                else:
                    d = casadi_segment_distance(a, b, ca.DM(obstacle.a), ca.DM(obstacle.b), cap.length,
                                                float(np.linalg.norm(obstacle.b - obstacle.a)))
                rows = [d - cap.radius - obstacle.radius]
            else:  # a new obstacle kind needs its rows here
                raise TypeError(f"no clearance rows for a {type(obstacle).__name__}")
            if rows:
                out.append(PairRows(("obstacle", m, i), label, rows))
    for i, j in cell.self_pairs:
        ci, cj = cell.capsules[i], cell.capsules[j]
        if path is not None and (apart(ci, cj) or apart(cj, ci)):
            continue
        d = casadi_segment_distance(placed(ci, ci.capsule.a), placed(ci, ci.capsule.b),
                                    placed(cj, cj.capsule.a), placed(cj, cj.capsule.b),
                                    ci.capsule.length, cj.capsule.length)
        out.append(PairRows(("self", i, j), f"clearance {ci.link} / {cj.link}",
                            [d - ci.capsule.radius - cj.capsule.radius]))
    return out


class ClearanceConstraint(ConstraintTerm):
    """The problem's cell (``[[obstacle]]``, ``[cell] margin``): signed distances ``>= margin``.

    One block per pair (:func:`pair_rows`; its label names the two) on the knots and the torque
    grid's interior points. No rows without a cell or without a pair that can come near.

    Parameters
    ----------
    pairs : frozenset of tuple, optional
        The keys (:attr:`PairRows.key`) of the pairs that get rows; default every pair. A program
        with fewer is checked against the others after its solve (:class:`PairScreen`).
    """

    name = "clearance"

    def __init__(self, pairs: frozenset | None = None):
        self.pairs = pairs

    def blocks(self, tr: Transcription):
        cell = getattr(tr.problem, "cell", None)
        if cell is None:
            return []
        n = tr.n
        q, v, a = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
        pairs = [p for p in pair_rows(tr, tr.robot.symbolic.joint_placements(q))
                 if self.pairs is None or p.key in self.pairs]
        if not pairs:
            return []
        value = ca.vertcat(*[r for p in pairs for r in p.expressions])
        fn = ca.Function("clearance", [q], [value], {"cse": True})
        row = ca.Function("clearance_rows", [q, v, a], [value], {"cse": True})
        lo = cell.margin + CUSHION
        out = []
        for Qg, Vg, Ag, count, interior, frac, weights in _grids(tr):
            res = fn.map(count)(Qg)
            local = Local(row, (Qg, Vg, Ag), weights=weights)
            start = 0
            for _, label, rows in pairs:
                size = len(rows)
                total = size * count
                out.append(Block(label=label, expr=ca.reshape(res[start:start + size, :], total, 1),
                                 lb=np.full(total, lo), ub=np.full(total, np.inf),
                                 knot=np.repeat(np.arange(count), size), joint=np.full(total, -1), term=self,
                                 interior=interior, frac=frac, local=local, local_row=start))
                start += size
        return out

    def explain(self, block, value, excess, bound):
        return f": {value * 1e3:.1f} mm of clearance, {bound * 1e3:.1f} mm asked"


def _spacing(radius: float) -> float:
    """Ball spacing along a capsule of ``radius`` such that the balls exceed it by :data:`BALL_EXCESS`."""
    return 2.0 * np.sqrt((radius + BALL_EXCESS) ** 2 - radius ** 2)


def _grids(tr: Transcription) -> list[tuple]:
    """The samples the rows hold at: ``(Q, V, A, count, interior, frac, weights)`` of the knots and
    of every torque-grid fraction inside the segments (:class:`~.local.Local`'s weights)."""
    grids = [(tr.Q, tr.V, tr.A, tr.K, False, 0.0, None)]
    if tr.K > 1:
        grids += [(*tr.interior(frac), tr.K - 1, True, frac, segment_weights(tr.t, frac)) for frac in TORQUE_FRACTIONS]
    return grids


class PairScreen:
    """Every pair's rows (:func:`pair_rows`) at a program's samples, evaluated for a decision vector.

    A program may carry rows for some pairs only (:class:`ClearanceConstraint`); this tells which
    pairs a motion brings near (:meth:`near`: the rows a program needs for a start) and whether a
    solution keeps the pairs it has no rows for (:meth:`violation`): the same rows, at the same
    samples, with the same bound, as a program with every pair would have.

    Parameters
    ----------
    tr : Transcription
        With a cell (else no pairs).

    Attributes
    ----------
    keys : tuple of tuple
        :attr:`PairRows.key` of every pair, in :func:`pair_rows`' order.
    labels : tuple of str
    """

    def __init__(self, tr: Transcription):
        q = ca.SX.sym("q", tr.n)
        pairs = pair_rows(tr, tr.robot.symbolic.joint_placements(q))
        self.keys = tuple(p.key for p in pairs)
        self.labels = tuple(p.label for p in pairs)
        self.lower = tr.problem.cell.margin + CUSHION if pairs else 0.0
        self._fn = None
        if pairs:
            point = ca.Function("clearance_screen_point", [q], [ca.vertcat(*[r for p in pairs for r in p.expressions])],
                                {"cse": True})
            Q = ca.horzcat(*[g[0] for g in _grids(tr)])
            self._fn = ca.Function("clearance_screen", [tr.x], [point.map(int(Q.shape[1]))(Q)])
            sizes = np.array([len(p.expressions) for p in pairs])
            self._first = np.concatenate([[0], np.cumsum(sizes)[:-1]])  # each pair's first row

    def least(self, x: np.ndarray) -> np.ndarray:
        """Every pair's least row value above its bound over the samples of ``x`` (N,), m (pairs,)."""
        if self._fn is None:
            return np.zeros(0)
        rows = np.asarray(self._fn(x), dtype=float).min(axis=1)
        return np.minimum.reduceat(rows, self._first) - self.lower

    def near(self, x: np.ndarray, within: float = None) -> frozenset:
        """The keys of the pairs whose rows come within ``within`` m (default :data:`SCREEN_DISTANCE`)
        of their bound at a sample of ``x``."""
        within = SCREEN_DISTANCE if within is None else float(within)
        return frozenset(k for k, v in zip(self.keys, self.least(x)) if v < within)

    def violation(self, x: np.ndarray, pairs: frozenset | None) -> float:
        """The largest violation at ``x`` of a row of a pair not in ``pairs`` (keys; None: every
        pair has rows, nothing to check), m."""
        if pairs is None:
            return 0.0
        gaps = [-v for k, v in zip(self.keys, self.least(x)) if k not in pairs]
        return max(0.0, *gaps) if gaps else 0.0
