"""Global initial guesses for the NLP: dynamic programming over sampled self-motion postures.

Ipopt finds a local optimum; on a redundant arm the objective has several basins (the
self-motion's branches, and for the across-path objective pointwise optima that switch branch
along the path). The roadmap here gives the NLP a globally good start:

1. at every path point, sample postures that put the tool on the point: random joint vectors
   (seeded) pulled onto the point by minimum-norm Newton steps (:func:`solve_ik_batch`), plus the
   previous point's postures carried over (so that continuous families are represented);
2. score every posture with the pointwise objective (:mod:`dynshape.measure.batch`);
3. choose one posture per point by dynamic programming (Viterbi): node cost plus a joint-motion
   cost between consecutive points, with transitions faster than the joint velocity limits allow
   forbidden.

For the paper objective the first start is instead the best chain of exactly aligned postures
(:mod:`dynshape.planners.nlp.aligned`: enumerated for one or two redundant joints, a budgeted
multi-start otherwise), which is the global optimum of the constrained problem up to the NLP's
refinement; the roadmap is the fallback when no such chain can be formed.

IK tracks (:func:`ik_track`) are the alternative starts: a random start posture carried along the
knots by minimum-norm IK.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Protocol

import numpy as np

from dynshape.errors import DynshapeError, InfeasibleError
from dynshape.measure.batch import across_variance, closed_loop_across_variance, deviation_and_condition
from dynshape.model.ik import closest_ik, solve_ik, solve_ik_batch
from dynshape.model.task_space import pseudo_inverse_rates, task_acceleration_rhs, task_jacobian
from dynshape.model.limits import within_position_limits
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot
from dynshape.planners.nlp.aligned import can_search, cached_chain
from dynshape.planners.nlp.aligned.chain import cheapest_chain, step_bounds
from dynshape.planners.nlp.transcription import Transcription
from dynshape.planners.result import GlobalStart, PlanResult
from dynshape.task.problem import Problem

__all__ = ["Guesses", "GuessedProgram", "initial_guesses", "aligned_guess", "ranked_ik_tracks", "roadmap_guess",
           "roadmap_pool", "clear_starts", "CLEAR_STARTS", "ik_tracks", "sample_postures", "clear_postures",
           "roadmap_chain", "pointwise_cost", "chain_to_knots", "ik_track", "path_rates", "mid_track", "prepare"]


class GuessedProgram(Protocol):
    """What the guesses use of a program (:class:`~dynshape.planners.nlp.program.NLPPlanner`).

    Attributes
    ----------
    tr : Transcription
        Its transcription (problem, knots, prescribed motion).
    objective : str
        ``"paper"``, ``"across"`` or ``"covariance"``.
    """

    tr: Transcription
    objective: str

    def pack(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Knot data (K, n) each -> the decision vector, inside the variable bounds."""

    def scale_values(self, x0: np.ndarray, given: float | None = None) -> dict[str, float]:
        """The normalization parameters' values at the start ``x0`` (or ``given``)."""

    def rank(self, x: np.ndarray, scales: dict[str, float] | None = None) -> float:
        """The score of a start ``x`` under normalizations ``scales`` (lower is better)."""


def _onto(robot: Robot, p: np.ndarray, q: np.ndarray, orientation: Orientation | None = None
          ) -> tuple[np.ndarray, bool]:
    """Minimum-norm IK onto ``p`` (and the held tool axis) from ``q``: the least self-motion."""
    res = solve_ik(robot, p, q, tol=1e-12, limits=False, orientation=orientation)
    return res.q, res.error_m < 1e-10


def _dedupe(Q: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Drop postures within ``tol`` (max-abs, rad) of an earlier one."""
    if len(Q) < 2:
        return Q
    D = np.abs(Q[:, None, :] - Q[None, :, :]).max(axis=2)
    dup = np.tril(D < tol, k=-1).any(axis=1)
    return Q[~dup]


def sample_postures(robot: Robot, points: np.ndarray, samples: int, rng: np.random.Generator,
                    orientation: Orientation | None = None, freeze: bool = False,
                    keep: Callable[[np.ndarray], np.ndarray] | None = None) -> list[np.ndarray]:
    """Postures reaching each path point (with the held tool axis), (S_j, n) per point.

    ``keep``: the postures at a point that may be used (:func:`clear_postures`); only those are
    returned and carried on to the next point, so a family of usable postures is followed.

    ``freeze``: :func:`solve_ik_batch` stops stepping the postures that have converged (a third
    fewer task evaluations on a 7-joint arm; the postures differ from lockstep Newton in their last
    bits, below 1e-11 m of task error).
    """
    lo_s, hi_s = robot.sampling_range()
    out = []
    prev = np.zeros((0, robot.n))
    for p in points:
        fresh = rng.uniform(lo_s, hi_s, size=(samples - min(len(prev), samples // 2), robot.n))
        carried = prev[: samples // 2]
        Q = np.vstack([carried, fresh])
        Q, ok = solve_ik_batch(robot, p, Q, orientation=orientation, freeze=freeze)
        Q = Q[ok & within_position_limits(robot, Q, tol=1e-9)]
        Q = _dedupe(Q)
        if keep is not None:
            Q = keep(Q)
        out.append(Q)
        prev = Q[rng.permutation(len(Q))] if len(Q) else Q
    return out


def clear_postures(problem: Problem, Q: np.ndarray, margin: float | None = None) -> np.ndarray:
    """The postures of ``Q`` (S, n) that keep the cell's margin (all of them without a cell).

    ``margin`` (m): keep this distance instead of the cell's (0: postures that do not touch).
    When none at a point does, all are kept: the program's clearance rows then have to move the
    arm clear, and its ranking of the starts (the constraint violation) prefers the least deep.
    """
    if problem.cell is None or not len(Q):
        return Q
    cell = problem.cell if margin is None else replace(problem.cell, margin=float(margin))
    keep = cell.keeps_margin(problem.robot, Q)
    return Q[keep] if keep.any() else Q


def pointwise_cost(problem: Problem, Q: np.ndarray, tangent: np.ndarray, objective: str,
                   weights: dict) -> np.ndarray:
    """The NLP's per-point objective for postures ``Q`` (S, n) at a path point with ``tangent``."""
    robot, dist = problem.robot, problem.disturbance
    if objective == "robust":  # its per-point counterpart: the stationary (or short-horizon) variance
        objective = "covariance" if problem.tracking.closed_loop else "across"
    if objective == "across":
        return across_variance(robot, Q, tangent, dist.variance)
    if objective == "covariance":
        return closed_loop_across_variance(robot, Q, tangent, problem.tracking.law(robot),
                                           dist.variance * dist.period)
    sin2, logc = deviation_and_condition(robot, Q, tangent)
    return weights["w_dev"] * sin2 - weights["w_cond"] * logc


def roadmap_chain(robot: Robot, samples_per_point: list[np.ndarray], costs: list[np.ndarray],
                  times: np.ndarray, motion_weight: float = 1e-3, speed_factor: float = 0.8,
                  rest_factor: float = 0.5) -> np.ndarray | None:
    """Viterbi over the sampled postures: one posture per point, (P, n), or None if no chain.

    A transition between consecutive points is allowed when no joint moves faster, on average,
    than ``speed_factor`` times its velocity limit (times ``rest_factor`` more on the first and
    last interval: the motion starts and ends at rest, so it cannot cover a full-speed step
    there); its cost is ``motion_weight * |dq|^2 / dt``.
    """
    if any(len(s) == 0 for s in samples_per_point):
        return None
    bounds = step_bounds(robot, times, speed_factor, rest_factor)
    found = cheapest_chain(samples_per_point, costs, times, bounds, motion_weight)
    if found is None:
        return None
    return np.array([samples_per_point[j][i] for j, i in enumerate(found[0])])


def path_rates(robot: Robot, Q: np.ndarray, t: np.ndarray, v_des: np.ndarray, a_des: np.ndarray,
               self_motion: bool, orientation: Orientation | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocities and accelerations (K, n) for postures ``Q`` (K, n) on the path.

    The path's own motion by the pseudo-inverse (:func:`pseudo_inverse_rates`); with
    ``self_motion`` also the motion the postures make along the self-motion (finite differences
    of ``Q`` projected onto the null space). Zero at both ends (rest to rest).
    """
    K, n = Q.shape
    QD = np.empty_like(Q)
    QDD = np.empty_like(Q)
    qd_fd = np.gradient(Q, t, axis=0) if self_motion else np.zeros_like(Q)
    pinvs, nulls = [], []
    for k in range(K):
        qd, _, J_pinv, _ = pseudo_inverse_rates(robot, Q[k], v_des[k], orientation=orientation)
        pinvs.append(J_pinv)
        nulls.append(np.eye(n) - J_pinv @ task_jacobian(robot, Q[k], orientation))
        QD[k] = qd + nulls[k] @ qd_fd[k]
    QD[0] = QD[-1] = 0.0
    qdd_fd = np.gradient(QD, t, axis=0) if self_motion else np.zeros_like(Q)
    for k in range(K):
        # The minimum-norm acceleration for the motion QD[k] (its drift terms), plus the self-motion.
        QDD[k] = pinvs[k] @ task_acceleration_rhs(robot, Q[k], QD[k], a_des[k], orientation) + nulls[k] @ qdd_fd[k]
    QDD[0] = QDD[-1] = 0.0
    return QD, QDD


def ik_track(robot: Robot, rng: np.random.Generator | None, t: np.ndarray, p_des: np.ndarray,
             v_des: np.ndarray, a_des: np.ndarray, orientation: Orientation | None = None,
             start: np.ndarray | None = None):
    """One IK track of the motion from a random start posture (or ``start``): ``(q, qd, qdd)`` each (K, n),
    or None when the start is unreachable or the track leaves the joint limits."""
    lo_s, hi_s = robot.sampling_range()
    q, ok = _onto(robot, p_des[0], rng.uniform(lo_s, hi_s) if start is None else start, orientation)
    if not ok:
        return None
    Q = np.empty((len(t), robot.n))
    for k in range(len(t)):
        if k > 0:
            q, ok = _onto(robot, p_des[k], q, orientation)
            if not ok:
                return None
        if not within_position_limits(robot, q, tol=1e-9):
            return None
        Q[k] = q
    return (Q, *path_rates(robot, Q, t, v_des, a_des, self_motion=False, orientation=orientation))


def chain_to_knots(robot: Robot, chain: np.ndarray, point_index: np.ndarray, t: np.ndarray,
                   p_des: np.ndarray, v_des: np.ndarray, a_des: np.ndarray,
                   orientation: Orientation | None = None):
    """Fill the knots between chained path-point postures: interpolate, project onto the path.

    Returns ``(q, qd, qdd)`` each (K, n), or None when a projection fails.
    """
    K = len(t)
    Q = np.empty((K, robot.n))
    for j in range(len(point_index) - 1):
        a, b = point_index[j], point_index[j + 1]
        for k in range(a, b + 1):
            r = (t[k] - t[a]) / (t[b] - t[a])
            q, ok = _onto(robot, p_des[k], (1 - r) * chain[j] + r * chain[j + 1], orientation)
            if not ok:
                return None
            Q[k] = q
    return (Q, *path_rates(robot, Q, t, v_des, a_des, self_motion=True, orientation=orientation))


def roadmap_pool(tr: Transcription, objective: str, weights: dict, seed: int, samples: int = 256,
                 draw: int = 0, margin: float | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The roadmap's postures at each path point and their costs: ``(postures, costs)``, (S_j, n)
    and (S_j,) per point.

    Postures sampled at every path point (seeded by ``seed`` and, when not 0, ``draw``: another
    sample set), those keeping the cell's margin (or ``margin``, m: :func:`clear_postures`),
    scored with the program's pointwise ``objective`` at ``weights`` (dimensionless for the
    variance objectives, as in the program).
    """
    robot, problem = tr.robot, tr.problem
    rng = np.random.default_rng([seed, 7] if draw == 0 else [seed, 7, draw])
    # Spatial tasks only freeze converged samples: planar guesses (and plans) stay bit for bit as they were.
    postures = sample_postures(robot, problem.path.points, samples, rng, problem.orientation, freeze=robot.m == 3,
                               keep=lambda Q: clear_postures(problem, Q, margin))
    costs = [pointwise_cost(problem, Q, tr.point_tangents[j], objective, weights)
             if len(Q) else Q[:, 0] for j, Q in enumerate(postures)]
    if objective in ("across", "covariance", "robust") and any(len(c) for c in costs):  # dimensionless, as in the program
        scale = np.median(np.concatenate([c for c in costs if len(c)]))
        costs = [c / scale for c in costs]
    return postures, costs


def roadmap_guess(tr: Transcription, objective: str, weights: dict, seed: int, samples: int = 256):
    """The roadmap initial guess of a program: ``(q, qd, qdd)`` at its knots, or None.

    :func:`roadmap_pool`'s postures chained by dynamic programming (:func:`roadmap_chain`),
    filled in between the points (:func:`chain_to_knots`).
    """
    postures, costs = roadmap_pool(tr, objective, weights, seed, samples)
    chain = roadmap_chain(tr.robot, postures, costs, tr.point_times)
    if chain is None:
        return None
    return chain_to_knots(tr.robot, chain, tr.point_index, tr.t, tr.p_des, tr.v_des, tr.a_des, tr.problem.orientation)


def prepare(tr: Transcription, objective: str, weights: dict) -> None:
    """Build, with the program, what every cold solve's guess uses and that depends on the program
    alone: the mid track (not for the paper objective, whose guesses do not use it) and the
    per-point cost's functions (cached on the robot: the closed-loop covariance's numeric
    Lyapunov map is slow to build on 7 joints)."""
    if objective != "paper":
        mid_track(tr)
    pointwise_cost(tr.problem, tr.robot.mid_configuration()[None, :], tr.point_tangents[0], objective, weights)


def mid_track(tr: Transcription):
    """The minimum-norm IK track of the motion from the posture nearest the mid configuration:
    ``(q, qd, qdd)`` each (K, n), or None.

    It depends on the transcription alone (no seed, no weights), so it is computed once per
    program (:meth:`Transcription.memo`; a built program computes it with the build), which spares
    every cold solve on a 7-joint arm that IK.
    """
    return tr.memo("mid_track", lambda: _mid_track(tr))


def _mid_track(tr: Transcription):
    robot, orientation = tr.robot, tr.problem.orientation
    start = closest_ik(robot, tr.p_des[0], robot.mid_configuration(), orientation=orientation)
    if not start.success:
        return None
    return ik_track(robot, None, tr.t, tr.p_des, tr.v_des, tr.a_des, orientation, start=start.q)


def ik_tracks(tr: Transcription, tries: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Up to ``tries`` IK tracks of a program's motion from seeded random start postures."""
    rng = np.random.default_rng(seed)
    tracks = (ik_track(tr.robot, rng, tr.t, tr.p_des, tr.v_des, tr.a_des, tr.problem.orientation)
              for _ in range(tries))
    return [tk for tk in tracks if tk is not None]


class Guesses(list):
    """Initial decision vectors (a list, best first) and how they were found.

    Attributes
    ----------
    record : GlobalStart
        Method, chains and starts tried, the best chain's objective (for
        :attr:`dynshape.planners.result.PlanResult.global_start`).
    """

    def __init__(self, items=(), record: GlobalStart | None = None):
        super().__init__(items)
        self.record = record if record is not None else GlobalStart()


def aligned_guess(program: GuessedProgram) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, GlobalStart]:
    """The best aligned chain of ``program``'s problem filled in at its knots, and its record.

    The search is :func:`dynshape.planners.nlp.aligned.cached_chain` (shared with
    :func:`~dynshape.planners.nlp.aligned.resolve_alignment`, so it runs once per problem);
    the knots between path points are filled as the roadmap's are (:func:`chain_to_knots`).
    Returns ``(None, record)`` with the reason in ``record.note`` when no chain can be formed.
    """
    tr = program.tr
    outcome = cached_chain(tr.problem)
    record = GlobalStart(method=f"aligned chain ({outcome.method})", time_s=outcome.time_s)
    chain = outcome.chain
    if chain is None:
        record.note = f"no aligned chain: {outcome.reason}"
        return None, record
    record.chains, record.postures, record.best_objective = chain.chains, chain.postures, chain.sum_log_condition
    knots = chain_to_knots(tr.robot, chain.q, tr.point_index, tr.t, tr.p_des, tr.v_des, tr.a_des,
                           tr.problem.orientation)
    if knots is None:
        record.note = "no aligned chain: its interpolated knots could not be projected onto the path"
    return knots, record


def initial_guesses(program: GuessedProgram, initial: PlanResult | None, starts: int, seed: int,
                    weights: dict) -> Guesses:
    """Initial decision vectors of ``program`` (an :class:`~.program.NLPPlanner`).

    A previous plan's trajectory (``initial``), or ``starts`` global guesses:

    * paper objective: the best chain of exactly aligned postures (:func:`aligned_guess`) first
      when it can be formed, else the roadmap guess; with more starts the roadmap follows it;
    * other objectives: the roadmap guess (dynamic programming over sampled self-motion postures
      for the program's objective and ``weights``) and the minimum-norm track from the mid
      configuration, the better first;

    with more starts, in a cell that declares obstacles further roadmap starts first
    (:func:`clear_starts`); then IK tracks spread over the self-motion (:func:`ranked_ik_tracks`).
    Each is solved and the best solution kept.

    Returns
    -------
    Guesses
        A list of decision vectors; ``.record`` (:class:`GlobalStart`) says how they were found.

    Raises
    ------
    InfeasibleError
        No guess at all (no IK path along the whole motion).
    """
    if initial is not None:
        if initial.trajectory is None:
            raise DynshapeError(f"initial plan ({initial.planner}) has no trajectory to start from")
        traj, t = initial.trajectory, program.tr.t
        return Guesses([program.pack(traj(t, 0), traj(t, 1), traj(t, 2))],
                       GlobalStart(method="initial plan", starts=1))
    guesses = []
    record = GlobalStart(method="roadmap")
    if program.objective == "paper" and can_search(program.tr.problem):
        knots, record = aligned_guess(program)
        if knots is not None:
            guesses.append(program.pack(*knots))
        else:
            record.method = "roadmap"
    if not guesses or starts > len(guesses):
        roadmap = roadmap_guess(program.tr, program.objective, weights, seed)
        if roadmap is not None:
            guesses.append(program.pack(*roadmap))
            if record.method != "roadmap":
                record.method += " + roadmap"
    if program.objective != "paper":
        # Without an enumerated optimum of the pointwise objective, the roadmap's chain can lead
        # Ipopt into a poor basin; the minimum-norm track from the mid configuration (what the
        # comparison trajectory does) is a second, independent start. The better of the two by
        # the program's own objective goes first (and alone, with one start).
        track = mid_track(program.tr)
        if track is not None:
            guesses.append(program.pack(*track))
        if guesses:
            scales = program.scale_values(guesses[0])  # one normalization: the costs compare
            guesses.sort(key=lambda x: program.rank(x, scales))
    # In a cell the further roadmaps come before the second of the two (they cover the basins
    # the clearance rows make, which the mid track does not: clear_starts).
    first, rest = (guesses, []) if program.objective == "paper" else (guesses[:1], guesses[1:])
    room = max(starts - len(first), 0)
    clear = clear_starts(program, weights, seed, guesses)[:room] if room else []
    guesses = first + clear + rest[:max(room - len(clear), 0)]
    if clear:
        record.method += " + clear roadmaps"
    tracks = ranked_ik_tracks(program, max(starts - len(guesses), 0), seed)
    for q, qd, qdd in tracks:
        guesses.append(program.pack(q, qd, qdd))
    if tracks:
        record.method += " + IK tracks"
    if not guesses:
        raise InfeasibleError("no inverse-kinematics path found along the whole motion for an initial guess")
    record.starts = len(guesses)
    return Guesses(guesses, record)


#: A cell's extra roadmap starts: (sample set, the margin its postures keep, m: None for the cell's).
CLEAR_STARTS = ((0, 0.0), (1, None), (2, None))


def clear_starts(program: GuessedProgram, weights: dict, seed: int, taken: list[np.ndarray]) -> list[np.ndarray]:
    """Extra roadmap starts of a program whose cell declares obstacles (none without), each a
    decision vector not already in ``taken``.

    The clearance rows split the self-motion into more basins than the objective alone (an elbow
    above or below the workpiece, a wrist turned past a link); the pointwise cost the roadmap
    chains by, and the program's cost at the start, do not tell in which basin Ipopt ends best;
    and the posture filter thins the samples, so one sample set covers few of the basins. With
    more than one start a cell's program is therefore solved from several roadmaps before any IK
    track, and the best solution kept (:data:`CLEAR_STARTS`): further sample sets (:func:`roadmap_pool`'s ``draw``), and the first
    set with postures that need only not touch (margin 0): a family of postures that comes within
    the margin at a few points is dropped whole by the strict filter, while the NLP moves it the
    last centimetres cheaply.
    """
    tr = program.tr
    cell = tr.problem.cell
    if cell is None or not cell.obstacles:
        return []
    out: list[np.ndarray] = []
    for draw, margin in CLEAR_STARTS:
        postures, costs = roadmap_pool(tr, program.objective, weights, seed, draw=draw, margin=margin)
        chain = roadmap_chain(tr.robot, postures, costs, tr.point_times)
        if chain is None:
            continue
        knots = chain_to_knots(tr.robot, chain, tr.point_index, tr.t, tr.p_des, tr.v_des, tr.a_des,
                               tr.problem.orientation)
        if knots is None:
            continue
        x = program.pack(*knots)
        if not any(np.array_equal(x, y) for y in (*taken, *out)):
            out.append(x)
    return out


def ranked_ik_tracks(program: GuessedProgram, starts: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Multi-start: IK tracks of the path from random start postures, best ``starts`` first.

    Start postures are random joint vectors (seeded) pulled onto the path start, so they spread
    over the self-motion manifold and its branches; each is carried along the knots by
    minimum-norm IK. Tracks are ranked by the program's own objective at the default weights
    (plus a penalty on constraint violation); then the best, and greedily the track farthest (in
    joint space, over the whole motion) from those chosen: starts spread over the self-motion and
    its branches, where the local optima are, instead of crowding around one.
    """
    if starts <= 0:
        return []
    tracks = ik_tracks(program.tr, 4 * starts + 4, seed)
    if not tracks:
        return []
    packed = [program.pack(q, qd, qdd) for q, qd, qdd in tracks]
    scales = program.scale_values(packed[0])  # one normalization for all: the costs compare
    scored = sorted(((program.rank(x, scales), q, qd, qdd) for x, (q, qd, qdd) in zip(packed, tracks)),
                    key=lambda item: item[0])
    chosen, rest = [scored[0]], scored[1:]
    while rest and len(chosen) < starts:
        gaps = [min(np.abs(item[1] - c[1]).max() for c in chosen) for item in rest]
        i = int(np.argmax(gaps))
        if gaps[i] < 1e-2:
            break
        chosen.append(rest.pop(i))
    return [(q, qd, qdd) for _, q, qd, qdd in chosen]

