"""The paper's randomized planner (Sec. III): postures at the path points, then a cubic spline.

Phase 1 (Sec. III-A), initial posture at path point 0, for each IK branch of the solved joints:

1. global step: the free joint(s) drawn uniformly in ``global_range_deg`` (default: their
   position limits); the solved joints by IK on the branch;
2. local step: the free joints moved by ``{-eps, 0, +eps}`` with ``eps = eps_factor * q``
   (paper: ``eps_theta = q / 25`` deg), ``q`` the deviation angle of the posture the step is
   taken around (the current candidate, or the fresh global sample); IK for the solved joints
   seeded from that posture (same branch, continuous);
3. deviation angle ``q = angle(u_max, u_t)`` of each posture (``u_max`` of the output
   controllability matrix N, ``u_t`` the path tangent); if the smallest beats the best so far,
   it becomes the candidate and the local search continues around it (step 2), otherwise the
   search goes back to step 1;
4. stop when ``q < epsilon_deg`` (paper: 0.001 deg);
5. give up after ``i_max`` iterations (one iteration = one pass through steps 2-5; a global
   draw whose IK fails also counts as one).

Both branches are searched (``phase1_candidates`` independent searches each); among the
converged candidates the one with the largest condition number is kept (paper: "choose the arm
posture which has the largest condition number"). A branch is a key of signs
(:func:`dynshape.model.redundancy.branch_key`): ``det J_s`` of the solved joints (the paper's
elbow up / down of a 2R remainder; both are always searched), and for a 3-joint positioning
remainder also the elbow factor, which separates its up to four shoulder x elbow solutions;
there the branches searched are those that :func:`ik_branches` finds at a few draws of the free
joints at point 0 (a branch excluded by the joint limits would cost ``i_max`` enumerations).

Phase 2 (Sec. III-B), path points k = 1..K-1 in order: the same search, except that the global
step draws ``theta_1,k = theta_1,k-1 + U(-dtheta_max, +dtheta_max)`` and IK is seeded from the
posture at point k-1 (continuity of the joint angles: the same branch, never a 2 pi jump).
``dtheta_max`` comes from the motor's performance: by default each free joint's velocity
limit times the time between the two path points under the problem's time law (option
``dtheta_max_deg`` to set one value for all points). ``candidates`` independent searches per
point; the converged one with the largest condition number is kept.

Redundancy r = n - m > 1 (the planar 4R on an xy path, a 7-joint arm on an xyz path): r free
joints are the search coordinates. The global step draws all r, the local step tries the 2r + 1
coordinate moves ``{0, +-eps on each free joint}``, and IK solves the remaining m joints (a
square Newton solve). Which joints are free: ``free_joints`` when given; otherwise
:func:`dynshape.model.free_joints.choose_free_joints` keeps the paper's first r joints where the
remaining joints' Jacobian is well conditioned over the path (the planar arms), and otherwise
takes the subset whose solved Jacobian is best conditioned over random draws of the free joints
(on a 6-7 joint arm with a 3-D task the first r joints would leave only the wrist to place the
tool: singular everywhere). When the solved joints' Jacobian is singular at every sampled posture,
or phase 1 finds no posture at all, the status says so and names ``free_joints``.

Joints whose limits span more than one turn (UR arms: +-2 pi) are drawn over one turn about their
midpoint in phase 1, and every solved angle of such a joint is taken modulo 2 pi nearest the
posture it continues (the previous point's in phase 2): consecutive postures never differ by a
turn, and the spline stays inside the limits.

One addition to the paper's text, option ``bound_joint_steps`` (default on): a phase-2 posture
is rejected when any joint would move further from the previous point's posture than its
velocity limit times the time between the points. The paper asks for "continuity of each joint
angle" and bounds ``theta_1`` by the motor's performance; with r > 1 the local search can
otherwise walk along the aligned set to postures the motors cannot reach in time.

Phase 3 (Sec. III-C): a clamped cubic spline in joint space through the knot postures at the
times ``problem.point_times()`` at which the problem's time law (a rest-to-rest quintic in
``s``) passes the path points, zero joint velocity at both ends, duration ``t_f``. Torques come
from inverse dynamics (Pinocchio RNEA) on the 1 ms grid; torque, velocity and position limits
are checked there. The spline passes the path points exactly but leaves the path between them;
the largest departure is reported in ``info["path_error_max_m"]``.

The sensitivity measure is evaluated with Pinocchio numerics and one small SVD per posture: for
an arm with ``G = dg/dq = 0`` (horizontal plane) the SVD of ``J M^-1`` (m, n), which has the
singular values and left singular vectors of N (the other blocks of N are zero); otherwise
:func:`dynshape.measure.numeric` itself.
"""

from __future__ import annotations

import time

import numpy as np

from dynshape.errors import ProblemError
from dynshape.measure.numeric import PostureMeasure
from dynshape.model.ik import solved_joints
from dynshape.model.limits import motion_violations
from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.model.free_joints import FreeJointChoice, choose_free_joints
from dynshape.model.redundancy import (branch_key, branch_solutions, elbow_pair, ik_branches, one_turn_range,
                                       wide_joints)
from dynshape.model.robot import Robot
from dynshape.planners.randomized_search import Key, Posture, Search, SearchContext, phase2, pick, remember
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.task.options import check_options, default_options
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["plan_randomized"]

# Phase 2's step bounds (bound_joint_steps), as fractions of velocity limit x time between the
# points: the paper's full bound first; while the spline through converged knots exceeds a velocity
# limit (and nothing else), phase 2 runs again with the tighter ones. A cubic through the knots
# peaks at up to 1.5 times a segment's mean slope (zero slopes at its ends), so a search that moves
# every joint by its full bound per point (a 7-joint arm wandering along its aligned postures)
# gives a spline 1.1-1.4 times too fast; 2/3 removes that factor. Plans that pass never retry.
_STEP_FRACTIONS = (1.0, 2.0 / 3.0, 4.0 / 9.0)
# Postures stay this far inside the position limits, rad: a 7-joint search runs against a limit
# (the Panda's joint 6 at -1 deg, its joint 2 at +-101 deg) and the cubic through such knots
# overshoots them by up to a degree. The planar tasks' postures never come near it.
_LIMIT_MARGIN = float(np.deg2rad(1.0))
# Draws of the free joints at point 0 at which ik_branches looks for the branches to search
# (remainders with an elbow factor only).
_BRANCH_SCAN_DRAWS = 16


# --- options -------------------------------------------------------------------------------------

def _resolve_options(robot: Robot, options: dict) -> dict:
    """The options with defaults filled in and the robot-dependent ones resolved (rad, indices)."""
    opts = {**default_options("randomized"), **check_options("randomized", options)}
    out = {k: opts[k] for k in ("epsilon_deg", "eps_factor", "i_max", "phase1_candidates", "candidates",
                                "bound_joint_steps")}
    free = opts["free_joints"]
    r = robot.n - robot.m
    if free is not None:
        if not isinstance(free, (list, tuple)):
            raise ProblemError(f"planner.randomized.free_joints must be a list of joint indices or names, got {free!r}")
        idx = []
        for j in free:
            if isinstance(j, str):
                if j not in robot.joint_names:
                    raise ProblemError(f"planner.randomized.free_joints: no joint named {j!r} "
                                       f"(joints: {', '.join(robot.joint_names)})")
                idx.append(robot.joint_names.index(j))
            elif isinstance(j, (int, np.integer)) and not isinstance(j, bool) and 0 <= j < robot.n:
                idx.append(int(j))
            else:
                raise ProblemError(f"planner.randomized.free_joints: {j!r} is not a joint index "
                                   f"0..{robot.n - 1} or name")
        if len(set(idx)) != len(idx) or len(idx) != robot.n - robot.m:
            raise ProblemError(f"planner.randomized.free_joints must name {robot.n - robot.m} distinct joints "
                               f"(n - m for robot '{robot.name}'), got {free!r}")
        free = sorted(idx)
    out["free_joints"] = free  # None: chosen by plan_randomized (it needs the path)

    rng_opt = opts["global_range_deg"]
    if rng_opt is None:
        ranges = None  # the free joints' limits, at most one turn: once they are known
    else:
        if not isinstance(rng_opt, (list, tuple)):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] or one [lo, hi] per free "
                               f"joint, got {rng_opt!r}")
        arr = rng_opt
        if len(arr) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr):
            arr = [arr] * r
        try:
            ranges = np.deg2rad(np.array(arr, dtype=float))
        except (TypeError, ValueError):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] or one [lo, hi] per free "
                               f"joint, got {rng_opt!r}") from None
        if ranges.shape != (r, 2) or not np.all(np.isfinite(ranges)) or np.any(ranges[:, 1] <= ranges[:, 0]):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] (lo < hi) or {r} such "
                               f"pairs, got {rng_opt!r}")
    out["global_range"] = ranges
    out["dtheta_max_deg"] = opts["dtheta_max_deg"]
    if r == 0:
        raise ProblemError(f"planner randomized needs a redundant arm: robot '{robot.name}' has n = m = {robot.n}")
    return out


# --- the search ----------------------------------------------------------------------------------

def _branches_to_search(ctx: SearchContext, p: np.ndarray, ranges: np.ndarray, seed: int
                        ) -> tuple[list[Key], dict]:
    """The branch keys phase 1 searches, in order (+1 first), and the scan behind them.

    ``det J_s`` alone (a 2R remainder): both signs, as the paper does. With the elbow factor:
    :func:`ik_branches` at ``_BRANCH_SCAN_DRAWS`` draws of the free joints (a generator of its
    own, so the planner's stream is unchanged) counts the draws at which each key has a
    solution; the keys found at no fewer than a quarter of the draws that reach the point are
    searched (all four when no draw does). A rarer branch exists only over a small part of the
    free joints' range: nearly every draw on it fails, each failure costs a branch enumeration
    (27 Newton solves), and the search spends its ``i_max`` iterations that way (30 s on a
    7-joint arm) for a start that phase 2 could hardly continue along the path.
    """
    if ctx.pair is None:
        return [(1,), (-1,)], {}
    keys = [(a, b) for a in (1, -1) for b in (1, -1)]
    rng = np.random.default_rng([int(seed), 0xB4A])
    counts = dict.fromkeys(keys, 0)
    reached = 0
    robot = ctx.robot
    for _ in range(_BRANCH_SCAN_DRAWS):
        qz = robot.mid_configuration()
        qz[ctx.free] = rng.uniform(ranges[:, 0], ranges[:, 1])
        ctx.branch_enumerations += 1
        found = {branch_key(robot, q, ctx.solved, pair=ctx.pair) for q in ik_branches(robot, p, qz, ctx.free)}
        reached += bool(found)
        for k in found & set(keys):
            counts[k] += 1
    scan = {"draws": _BRANCH_SCAN_DRAWS, "reached": reached,
            "found": {str(list(k)): c for k, c in counts.items()}}
    if not reached:
        return keys, scan
    return [k for k in keys if counts[k] > 0 and 4 * counts[k] >= reached], scan


def _phase1(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, ranges: np.ndarray, n_cand: int,
            rng: np.random.Generator, keys: list[Key]) -> list[Search]:
    robot = ctx.robot
    mid = robot.mid_configuration()
    searches = []
    for key in keys:
        rep: list[np.ndarray] = []  # last postures found on this branch: cheap seeds for Newton

        def sample(key=key, rep=rep) -> Posture | None:
            z = rng.uniform(ranges[:, 0], ranges[:, 1])
            for seed_q in rep:
                # A fresh start: wide joints at the turn nearest the mid configuration.
                cand = ctx.evaluate(z, seed_q, p, u_t, key, ref=mid)
                if cand is not None:
                    remember(rep, cand.q, ctx.pair is not None)
                    return cand
            # Newton from the branch's last postures missed: enumerate the branches at z.
            ctx.branch_enumerations += 1
            qz = mid.copy()
            qz[ctx.free] = z
            if ctx.pair is None:
                # The paper's two branches: one solution each, drawn at random if more.
                sols = [q for q in ik_branches(robot, p, qz, ctx.free) if ctx.key(q, robot.jacobian(q)) == key]
                if not sols:
                    return None
                q = sols[int(rng.integers(len(sols)))] if len(sols) > 1 else sols[0]
            else:
                # Up to four branches, and this one is wanted: stop at its first solution.
                q = next((q for q in branch_solutions(robot, p, qz, ctx.solved)
                          if ctx.key(q, robot.jacobian(q)) == key), None)
                if q is None:
                    return None
            remember(rep, q, ctx.pair is not None)
            return ctx.evaluate(z, q, p, u_t, key)

        for _ in range(n_cand):
            searches.append(ctx.search(p, u_t, key, sample))
    return searches


def _branch_label(key: Key) -> int | list[int]:
    """A key as reported: the paper's elbow sign for a 2R remainder, the list of signs otherwise."""
    return int(key[0]) if len(key) == 1 else [int(k) for k in key]


def _names(robot: Robot, joints) -> str:
    return "[" + ", ".join(robot.joint_names[j] for j in joints) + "]"


def _cannot_start(robot: Robot, choice: FreeJointChoice, why: str) -> str:
    """The status when phase 1 cannot start: what failed, and the option that fixes it."""
    hint = "" if not choice.suggestion or choice.suggestion == choice.free else (
        f", e.g. {_names(robot, choice.suggestion)}")
    return (f"phase 1 cannot start: with free joints {_names(robot, choice.free)} {why}; set "
            f"planner.randomized.free_joints (the joints the search sets; the others are solved by IK){hint}")


# --- entry point ---------------------------------------------------------------------------------

def plan_randomized(problem: Problem, seed: int = 0, **options) -> PlanResult:
    """Plan with the paper's randomized search (phases 1-3, see the module docstring).

    Parameters
    ----------
    problem : Problem
    seed : int
        Seed of the one random generator used by all phases.
    **options
        ``epsilon_deg`` (0.001), ``eps_factor`` (1/25), ``i_max`` (2000), ``phase1_candidates``
        (1 per branch), ``candidates`` (2 per phase-2 point), ``dtheta_max_deg`` (default:
        velocity limit x time between path points), ``global_range_deg`` (default: the free
        joints' limits, at most one turn), ``free_joints`` (default: the first n - m joints where
        the others' Jacobian is well conditioned, else :func:`choose_free_joints`'s choice),
        ``bound_joint_steps`` (True: in phase 2 no joint may move further from the previous
        point's posture than its velocity limit times the time between the points).

    Returns
    -------
    PlanResult
        ``success`` when every path point converged (deviation < ``epsilon_deg``) and the spline
        respects the torque, velocity and position limits; otherwise ``status`` names the path
        points (0-based) or the joint and time. Unreachable path points give ``success=False``
        without knots or trajectory. ``iterations``: ``phase1_trials`` (global draws of the
        chosen phase-1 search until it converged), ``phase1_iterations`` (its i),
        ``phase1_trials_total``, ``phase2_trials`` / ``phase2_iterations`` (per point k >= 1),
        ``posture_evaluations`` (IK + measure, phases 1-2), ``ik_failures``, ``step_rejections``,
        ``branch_enumerations``. ``info``: the options used, ``free_joint_choice`` (why these
        free joints: ``reason`` "explicit" / "default" / "chosen", ``samples``,
        ``sigma_min_median`` of the solved joints' Jacobian, ``draw_score``, ``singular``,
        ``suggestion``), ``free_joints_s``, ``branch_scan`` (3-joint remainders: draws at which
        each branch key was found), ``branch`` (the phase-1 key: +-1, or [det, elbow] signs),
        ``phase1_searches``,
        ``dtheta_max_deg`` per point,
        ``phase1_s`` / ``phase2_s`` / ``phase3_s`` (wall time), ``max_abs_torque``,
        ``max_abs_velocity``, ``torque_limits``, ``path_error_max_m`` (spline vs path).

    Raises
    ------
    ProblemError
        Unknown option (``planner.randomized.<key>``) or an option of the wrong type.
    """
    robot = problem.robot
    opts = _resolve_options(robot, options)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ProblemError(f"seed must be an integer, got {seed!r}")
    record = dict(planner="randomized", claims_path=False,
                  starts=2 * opts["phase1_candidates"])
    t_start = time.perf_counter()
    points = problem.path.points
    s_pts = problem.path.point_s()
    tangents = problem.path.tangent(s_pts)
    t_pts = problem.point_times()
    K = len(points)
    info: dict = {"options": {k: v for k, v in opts.items() if k != "global_range"}, "seed": int(seed)}
    if opts["global_range"] is not None:
        info["global_range_deg"] = np.rad2deg(opts["global_range"]).tolist()
    if opts["free_joints"] is not None:
        info["options"]["free_joints"] = [robot.joint_names[j] for j in opts["free_joints"]]

    bad = check_reachable(robot, points, seed=int(seed))
    if bad:
        return PlanResult(**record, code=Status.UNREACHABLE, status=unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info,
                          iterations={"unreachable_points": bad})

    # The free joints: given, or chosen so that the solved joints' Jacobian is well conditioned.
    t0 = time.perf_counter()
    choice = choose_free_joints(robot, points, seed=int(seed), free=opts["free_joints"])
    free = choice.free
    info["free_joints_s"] = time.perf_counter() - t0
    info["options"]["free_joints"] = [robot.joint_names[j] for j in free]
    info["free_joint_choice"] = choice.summary(robot)
    ranges = opts["global_range"] if opts["global_range"] is not None else one_turn_range(robot, free)
    info["global_range_deg"] = np.rad2deg(ranges).tolist()
    solved = solved_joints(robot, free)
    if choice.singular:
        return PlanResult(**record, code=Status.NOT_CONVERGED, status=_cannot_start(robot, choice, (
            f"the solved joints' Jacobian {_names(robot, solved)} is singular at every sampled posture "
            f"reaching the path ({choice.samples} samples)")),
            solve_time_s=time.perf_counter() - t_start, info=info,
            iterations={"phase1_trials": 0, "phase1_iterations": 0, "phase1_trials_total": 0,
                        "phase2_trials": [], "phase2_iterations": [], "posture_evaluations": 0})
    ctx = SearchContext(robot=robot, measure=PostureMeasure(robot), free=free,
                        solved=solved, epsilon=np.deg2rad(opts["epsilon_deg"]),
                        eps_factor=opts["eps_factor"], i_max=opts["i_max"], pair=elbow_pair(robot, solved),
                        wide=[j for j in wide_joints(robot) if j in solved], limit_margin=_LIMIT_MARGIN)
    rng = np.random.default_rng(int(seed))

    # Phase 1.
    t1 = time.perf_counter()
    keys, info["branch_scan"] = _branches_to_search(ctx, points[0], ranges, int(seed))
    searches1 = _phase1(ctx, points[0], tangents[0], ranges, opts["phase1_candidates"], rng, keys)
    chosen1 = pick(searches1)
    phase1_s = time.perf_counter() - t1
    info["phase1_searches"] = [
        {"branch": _branch_label(s.branch), "trials": s.trials, "iterations": s.iterations,
         "converged": s.converged, "deviation_deg": None if s.best is None else float(np.rad2deg(s.best.dev)),
         "condition_number": None if s.best is None else s.best.cond} for s in searches1]
    iterations: dict = {"phase1_trials": 0, "phase1_iterations": 0,
                        "phase1_trials_total": sum(s.trials for s in searches1),
                        "phase2_trials": [], "phase2_iterations": []}
    if chosen1 is None:
        iterations["posture_evaluations"] = ctx.evaluations
        iterations["ik_failures"] = ctx.ik_failures
        iterations["branch_enumerations"] = ctx.branch_enumerations
        info["phase1_s"] = phase1_s
        where = "on the IK branch searched" if len(keys) == 1 else f"on any of the {len(keys)} IK branches searched"
        return PlanResult(**record, code=Status.NOT_CONVERGED, status=_cannot_start(robot, choice, (
            f"no draw of them gave a posture reaching path point 0 {where} "
            f"({iterations['phase1_trials_total']} draws, i_max = {opts['i_max']} per branch)")),
            solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
    # The transition of the candidate posture over the search (paper Fig. 6a).
    record["search_history"] = np.array(chosen1.history)
    iterations["phase1_trials"] = chosen1.trials
    iterations["phase1_iterations"] = chosen1.iterations
    chosen = [chosen1]

    # Phases 2 and 3; again with tighter step bounds while only the spline's speed is wrong.
    ctx.det_only = bool(opts["bound_joint_steps"])
    fractions = _STEP_FRACTIONS if opts["bound_joint_steps"] else _STEP_FRACTIONS[:1]
    attempts = []
    phase2_s = 0.0
    for attempt, fraction in enumerate(fractions):
        t2 = time.perf_counter()
        chosen, failure, trials2, iters2, dmax_used = phase2(ctx, problem, chosen1, opts, fraction, rng)
        phase2_s += time.perf_counter() - t2
        iterations["phase2_trials"], iterations["phase2_iterations"] = trials2, iters2
        knots = [Knot(index=k, t=float(t_pts[k]), point=points[k].copy(), q=s.best.q.copy(),
                      deviation_deg=float(np.rad2deg(s.best.dev)), condition_number=float(s.best.cond),
                      converged=bool(s.converged)) for k, s in enumerate(chosen)]
        if failure:
            attempts.append({"step_fraction": fraction, "outcome": failure})
            break
        # Phase 3.
        t3 = time.perf_counter()
        traj = Trajectory.cubic_spline(robot, t_pts, np.array([k.q for k in knots]))
        violations = motion_violations(robot, traj.t, traj.q, traj.qd, traj.tau)
        info["phase3_s"] = info.get("phase3_s", 0.0) + time.perf_counter() - t3
        attempts.append({"step_fraction": fraction, "outcome": "; ".join(violations) or "limits respected"})
        speed_only = bool(violations) and all(v.startswith("velocity limit") for v in violations)
        if not (speed_only and all(k.converged for k in knots)) or attempt + 1 == len(fractions):
            break
    iterations["posture_evaluations"] = ctx.evaluations
    iterations["ik_failures"] = ctx.ik_failures
    iterations["step_rejections"] = ctx.step_rejections
    iterations["branch_enumerations"] = ctx.branch_enumerations
    info["dtheta_max_deg"] = dmax_used
    info["branch"] = _branch_label(chosen1.branch)
    info["phase1_s"] = phase1_s
    info["phase2_s"] = phase2_s
    if len(attempts) > 1:
        info["phase2_attempts"] = attempts
    if failure:
        return PlanResult(**record, code=Status.NOT_CONVERGED, status=failure, knots=knots,
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)

    info["max_abs_torque"] = np.abs(traj.tau).max(axis=0).tolist()
    info["max_abs_velocity"] = np.abs(traj.qd).max(axis=0).tolist()
    info["torque_limits"] = robot.torque_limits.tolist()
    _, dist = problem.path.project(traj.tool_positions())
    info["path_error_max_m"] = float(dist.max())
    solve_time = time.perf_counter() - t_start

    unconverged = [k for k in knots if not k.converged]
    parts = []
    if unconverged:
        idx = ", ".join(str(k.index) for k in unconverged)
        best = ", ".join(f"{k.deviation_deg:.3g}" for k in unconverged)
        word = "points" if len(unconverged) > 1 else "point"
        parts.append(f"path {word} {idx} did not reach {opts['epsilon_deg']:g} deg in i_max = "
                     f"{opts['i_max']} iterations (best {best} deg)")
    parts.extend(violations)
    if not parts:
        code = Status.SOLVED
        status = (f"converged at all {K} path points (max deviation {max(k.deviation_deg for k in knots):.2g} deg, "
                  f"min condition number {min(k.condition_number for k in knots):.3g}); limits respected")
    else:
        code = Status.NOT_CONVERGED if unconverged else Status.LIMIT_VIOLATED
        status = "; ".join(parts)
    return PlanResult(**record, code=code, status=status, knots=knots, trajectory=traj, solve_time_s=solve_time,
                      iterations=iterations, info=info)
