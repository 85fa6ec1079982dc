"""The paper's randomized planner (Sec. III): postures at the path points, then a cubic spline.

Phase 1 (Sec. III-A), initial posture at path point 0, for each IK branch of the solved joints:

1. global step: the free joint(s) drawn uniformly in ``global_range_deg`` (default: their
   position limits, at most one turn); the solved joints by IK on the branch;
2. local step: the free joints moved by ``{-eps, 0, +eps}`` with ``eps = eps_factor * q``
   (paper: ``eps_theta = q / 25`` deg), ``q`` the deviation angle of the posture the step is
   taken around; IK for the solved joints seeded from that posture (same branch, continuous);
3. deviation angle ``q = angle(u_max, u_t)`` of each posture (``u_max`` of the output
   controllability matrix N, ``u_t`` the path tangent); if the smallest beats the best so far,
   it becomes the candidate and the local search continues around it, otherwise back to step 1;
4. stop when ``q < epsilon_deg`` (paper: 0.001 deg);
5. give up after ``i_max`` iterations (a global draw whose IK fails also counts as one).

Each branch gets ``phase1_candidates`` searches; among the converged postures the one with the
largest condition number is kept (paper: "choose the arm posture which has the largest condition
number"). A branch is a key of signs (:func:`dynshape.model.redundancy.branch_key`): ``det J_s``
of the solved joints (the paper's elbow up / down of a 2R remainder), and for a 3-joint
positioning remainder the elbow factor (up to four shoulder x elbow solutions); there the
branches searched are those :func:`ik_branches` finds at a few draws of the free joints.

Phase 2 (Sec. III-B), points k = 1..K-1: the same search, the global step drawing
``theta_1,k = theta_1,k-1 + U(-dtheta_max, +dtheta_max)`` and IK seeded from point k-1's posture
(the same branch, never a 2 pi jump); ``dtheta_max``: each free joint's velocity limit times the
time between the points (option ``dtheta_max_deg``). ``candidates`` searches per point, the
converged one with the largest condition number kept. Option ``bound_joint_steps`` (default on,
an addition to the paper): no joint may move further from point k-1's posture than its velocity
limit times that time (with r > 1 the search could walk along the aligned set out of reach).

Redundancy r > 1: the r free joints are the search coordinates (2r + 1 local moves), IK solves
the rest (square Newton). Which are free: ``free_joints``, else
:func:`dynshape.model.free_joints.choose_free_joints` (the paper's first r where the others'
Jacobian is well conditioned, else the best-conditioned subset: on a 6-7 joint arm the first r
would leave the wrist to place the tool). Joints beyond one turn (UR: +-2 pi) are drawn over one
turn and solved modulo 2 pi nearest the posture they continue.

Phase 3 (Sec. III-C, :mod:`~dynshape.planners.randomized_phase3`): a clamped cubic spline in joint
space through the knots at the times ``problem.point_times()`` of the time law, zero end velocity;
RNEA torques, torque, velocity and position limits on the 1 ms grid. It leaves the path between
the points (``path_error_max_m``).

**Held tool axis** (``problem.orientation``: a torch held down, its roll free): m + 2 equations,
so m + 2 joints are solved (:class:`dynshape.model.free_joints.AxisEquations`, every solution
screened against the reversed axis) and r = n - m - 2 are free, chosen and branch-keyed on the
augmented Jacobian; the measure stays on the position's m rows (the sensitivity output is the
tool position). A cone (``tolerance_deg > 0``) is held as an equality at its axis (it is then
met, its freedom unused). Phase 3 keeps the axis between the points too: on a 5 ms grid the
postures that hold the task (tool on the path under the time law, axis along) nearest the
paper's spline (:func:`dynshape.model.redundancy.held_motion`), joined by a cubic spline
(the paper's spline alone tilts the axis between the knots); ``claims_path`` is then true.

**Least deviation.** u_max's direction has m - 1 angles: exact alignment needs r >= m - 1. With
fewer (UR5 with the torch axis held: r = 1 on a 3-D task) the deviation generically cannot vanish
and the planner looks for the least deviation on the self-motion instead: phase-1 searches stop
when the deviation stops improving (0.1 % within ``_STALL_WINDOW`` iterations) and are polished
to a local minimum along the self-motion, as are the full-IK postures that gave the branches;
phase 2 follows each such minimum along the path (:mod:`dynshape.planners.randomized_search`)
and the chain whose largest deviation is least is kept. ``SOLVED`` when every point reached its
local minimum and the limits hold, the status saying "least deviation on the self-motion" with
the figures. With r >= m - 1 the paper's search runs unchanged; on spatial tasks a point that
misses ``epsilon`` is then aligned by Gauss-Newton along the self-motion (else polished) and,
k >= 1, point k-1's posture followed too, the better kept; points before a chain's first converged
one are searched again backwards from it (:mod:`~dynshape.planners.randomized_phase2`); if a
point still misses, the aligned postures a scan finds at each point missed
(:func:`~dynshape.planners.randomized_phase1.scan_aligned`: also where the self-motion folds over
the free joints, out of their random draws' reach) are followed along their curves both ways, then
phase 2 also runs from phase 1's other searches (an aligned curve can end at a joint limit); the
chain missing fewest points kept. ``NOT_CONVERGED`` names the points missed, their best deviation
and the joint limits holding them back (planar tasks: the paper's search, bit for bit).

The measure: :class:`dynshape.measure.numeric.PostureMeasure` (one SVD per posture); with gravity
the knots' figures are recomputed by :func:`dynshape.measure.numeric.sensitivity` (the post-check's
reference: its rounding grows with the condition number).
"""

from __future__ import annotations

import time

import numpy as np

from dynshape.errors import ProblemError
from dynshape.measure.numeric import PostureMeasure
from dynshape.model.free_joints import AxisEquations, FreeJointChoice, choose_free_joints
from dynshape.model.ik import solved_joints
from dynshape.model.orientation import Orientation
from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.model.redundancy import elbow_pair, one_turn_range, wide_joints
from dynshape.model.robot import Robot
from dynshape.model.task_space import task_rows
from dynshape.planners.randomized_phase1 import branches_to_search, least_starts, other_starts, phase1, scan_aligned
from dynshape.planners.randomized_phase2 import best_chain
from dynshape.planners.randomized_phase3 import knots_of, phase3
from dynshape.planners.randomized_search import Key, Search, SearchContext, held_back, pick
from dynshape.planners.result import PlanResult, Status
from dynshape.task.options import check_options, default_options
from dynshape.task.problem import Problem

__all__ = ["plan_randomized"]

# Phase 2's step bounds (bound_joint_steps), as fractions of velocity limit x time between the
# points: the paper's full bound first; while the spline through converged knots exceeds a velocity
# limit (and nothing else), phase 2 runs again with the tighter ones. A cubic through the knots
# peaks at up to 1.5 times a segment's mean slope (zero slopes at its ends), so a search that moves
# every joint by its full bound per point (a 7-joint arm wandering along its aligned postures)
# gives a spline 1.1-1.4 times too fast; 2/3 removes that factor. Plans that pass never retry.
_STEP_FRACTIONS = (1.0, 2.0 / 3.0, 4.0 / 9.0)
# rad inside the position limits: the cubic through knots at a limit (Panda's joint 6 at -1 deg)
# overshoots them by up to a degree. The planar tasks' postures never come near it.
_LIMIT_MARGIN = float(np.deg2rad(1.0))
# Least deviation: a search stops after this many iterations without a 0.1 % improvement.
_STALL_WINDOW = 200


# --- options -------------------------------------------------------------------------------------

def _resolve_options(robot: Robot, options: dict, orientation: Orientation | None = None) -> dict:
    """The options with defaults filled in and the robot-dependent ones resolved (rad, indices)."""
    opts = {**default_options("randomized"), **check_options("randomized", options)}
    out = {k: opts[k] for k in ("epsilon_deg", "eps_factor", "i_max", "phase1_candidates", "candidates",
                                "bound_joint_steps")}
    free = opts["free_joints"]
    rows = task_rows(robot, orientation)
    r = robot.n - rows
    if r <= 0:
        held = f" + 2 for the tool {orientation.axis} axis held by [orientation]" if orientation else ""
        raise ProblemError(f"planner randomized needs a redundant arm: robot '{robot.name}' has {robot.n} joints and "
                           f"the task {rows} equations ({robot.m} position{held}), so no joint is left free "
                           f"(planner.randomized.free_joints)")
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
        if len(set(idx)) != len(idx) or len(idx) != r:
            held = " - 2 (held tool axis)" if orientation else ""
            raise ProblemError(f"planner.randomized.free_joints must name {r} distinct joints (n - m{held} "
                               f"for robot '{robot.name}'), got {free!r}")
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
    return out


# --- messages ----------------------------------------------------------------------------------------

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
        joints' limits, at most one turn), ``free_joints`` (default: :func:`choose_free_joints`),
        ``bound_joint_steps`` (True: in phase 2 no joint moves further than its velocity limit
        times the time between the points).

    Returns
    -------
    PlanResult
        ``success`` when every path point converged (deviation < ``epsilon_deg``; least
        deviation: a local minimum) and the motion respects the limits; otherwise ``status``
        names the path points (0-based) or the joint and time; unreachable points: no knots or
        trajectory. ``iterations``: ``phase1_trials`` / ``phase1_iterations`` (the chosen
        chain's search at point 0: draws and i), ``phase1_trials_total``, ``phase2_trials`` /
        ``phase2_iterations`` (per point but the chain's start), ``posture_evaluations``, ``ik_failures``,
        ``step_rejections``, ``branch_enumerations`` (held axis or least deviation also
        ``axis_reversals``, ``polish_evaluations``). ``info``: the options, ``free_joint_choice``
        (:meth:`FreeJointChoice.summary`), ``free_joints_s``, ``branch_scan``, ``branch`` (the
        phase-1 key), ``phase1_searches``, ``chain_start_point`` (0, or the point whose aligned
        scan started the chain), ``aligned_scan`` (per point scanned: postures found, s),
        ``dtheta_max_deg`` per point, ``phase1_s`` /
        ``phase2_s`` / ``phase3_s`` (wall time), ``max_abs_torque``, ``max_abs_velocity``,
        ``torque_limits``, ``path_error_max_m``; held axis: ``orientation``; held axis or least
        deviation: ``alignment_dof`` (degrees of freedom needed and free, the search run), least
        deviation: ``least_starts`` (the local minima followed along the path).

    Raises
    ------
    ProblemError
        Unknown option (``planner.randomized.<key>``), an option of the wrong type, or no joint
        left free (n <= m, or n <= m + 2 with a held axis).
    """
    robot = problem.robot
    orient = problem.orientation
    opts = _resolve_options(robot, options, orient)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ProblemError(f"seed must be an integer, got {seed!r}")
    record = dict(planner="randomized", claims_path=False, starts=2 * opts["phase1_candidates"])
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

    if orient is not None:
        info["orientation"] = {**orient.to_dict(),
                               "held_as": "equality" + ("" if orient.equality else " at the cone's axis")}
    bad = check_reachable(robot, points, seed=int(seed), orientation=orient)
    if bad:
        return PlanResult(**record, status=Status.UNREACHABLE, message=unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info,
                          iterations={"unreachable_points": bad})
    t0 = time.perf_counter()  # the free joints: given, or chosen for a well-conditioned remainder
    eqs = None if orient is None else AxisEquations(robot, points, orient)
    choice = choose_free_joints(robot, points, seed=int(seed), equations=eqs, free=opts["free_joints"])
    free = choice.free
    info["free_joints_s"] = time.perf_counter() - t0
    info["options"]["free_joints"] = [robot.joint_names[j] for j in free]
    info["free_joint_choice"] = choice.summary(robot)
    ranges = opts["global_range"] if opts["global_range"] is not None else one_turn_range(robot, free)
    info["global_range_deg"] = np.rad2deg(ranges).tolist()
    solved = solved_joints(robot, free)
    if choice.singular:
        return PlanResult(**record, status=Status.NOT_CONVERGED, message=_cannot_start(robot, choice, (
            f"the solved joints' Jacobian {_names(robot, solved)} is singular at every sampled posture "
            f"reaching the path ({choice.samples} samples)")),
            solve_time_s=time.perf_counter() - t_start, info=info,
            iterations={"phase1_trials": 0, "phase1_iterations": 0, "phase1_trials_total": 0,
                        "phase2_trials": [], "phase2_iterations": [], "posture_evaluations": 0})
    ctx = SearchContext(robot=robot, measure=PostureMeasure(robot), free=free,
                        solved=solved, epsilon=np.deg2rad(opts["epsilon_deg"]),
                        eps_factor=opts["eps_factor"], i_max=opts["i_max"], pair=elbow_pair(robot, solved),
                        wide=[j for j in wide_joints(robot) if j in solved], limit_margin=_LIMIT_MARGIN,
                        equations=eqs)
    # u_max's direction has m - 1 angles: with fewer free joints it generically cannot be aligned.
    least = len(free) < robot.m - 1
    ctx.stall_window = _STALL_WINDOW if least else None
    ctx.fallback = not least and robot.m == 3  # the paper's planar tasks keep its search exactly
    if least or eqs is not None:
        info["alignment_dof"] = {"needed": robot.m - 1, "free": len(free),
                                 "search": "least deviation" if least else "threshold"}
    rng = np.random.default_rng(int(seed))

    # Phase 1.
    t1 = time.perf_counter()
    keys, info["branch_scan"], banks = branches_to_search(ctx, points[0], ranges, int(seed))
    searches1 = phase1(ctx, points[0], tangents[0], ranges, opts["phase1_candidates"], rng, keys, banks)
    chosen1 = pick(searches1)
    if chosen1 is not None and ctx.fallback and not chosen1.converged:
        ctx.fall_back(chosen1, points[0], tangents[0])
    phase1_s = time.perf_counter() - t1
    info["phase1_searches"] = [
        {"branch": _branch_label(s.branch), "trials": s.trials, "iterations": s.iterations,
         "converged": s.converged, "deviation_deg": None if s.best is None else float(np.rad2deg(s.best.dev)),
         "condition_number": None if s.best is None else s.best.cond} for s in searches1]
    iterations: dict = {"phase1_trials": 0, "phase1_iterations": 0,
                        "phase1_trials_total": sum(s.trials for s in searches1),
                        "phase2_trials": [], "phase2_iterations": []}
    if chosen1 is None:
        iterations.update(posture_evaluations=ctx.evaluations, ik_failures=ctx.ik_failures,
                          branch_enumerations=ctx.branch_enumerations)
        info["phase1_s"] = phase1_s
        where = "on the IK branch searched" if len(keys) == 1 else f"on any of the {len(keys)} IK branches searched"
        why = (f"no draw of them gave a posture reaching path point 0 {where} "
               f"({iterations['phase1_trials_total']} draws, i_max = {opts['i_max']} per branch)")
        if not keys:  # held axis: no branch to search (the free joints do not matter then)
            scan = info["branch_scan"]
            return PlanResult(**record, status=Status.NOT_CONVERGED, message=(
                f"phase 1 cannot start: of {scan['starts']} full-IK solves at path point 0, {scan['reached']} "
                f"reached it and none inside the joint limits (less {np.rad2deg(_LIMIT_MARGIN):g} deg) with the "
                f"tool {orient.axis} axis along its direction and a regular Jacobian of the solved joints"),
                solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
        return PlanResult(**record, status=Status.NOT_CONVERGED, message=_cannot_start(robot, choice, why),
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
    # Least deviation: every branch's start is followed along the path, the best chain kept.
    starts = least_starts(ctx, points[0], tangents[0], searches1, banks) if least else [chosen1]
    if ctx.fallback:
        starts += other_starts(ctx, points[0], tangents[0], searches1, chosen1)
    info.update({"least_starts": len(starts)} if least else {})

    # Phases 2 and 3; again with tighter step bounds while only the spline's speed is wrong.
    ctx.det_only = bool(opts["bound_joint_steps"])
    scanned: dict[int, list[Search]] = {}  # aligned postures by point, found once for every attempt

    def scan(k: int) -> list[Search]:
        if k not in scanned:
            t = time.perf_counter()
            scanned[k] = scan_aligned(ctx, points, tangents, k, ranges, int(seed))
            info.setdefault("aligned_scan", {})[str(k)] = {"found": len(scanned[k]), "s": time.perf_counter() - t}
        return scanned[k]

    fractions = _STEP_FRACTIONS if opts["bound_joint_steps"] else _STEP_FRACTIONS[:1]
    attempts = []
    phase2_s = 0.0
    kept = None  # the last attempt whose phase 2 found a chain: a tighter one that fails is dropped
    for attempt, fraction in enumerate(fractions):
        t2 = time.perf_counter()
        chosen, failure, trials2, iters2, dmax_used, start = best_chain(
            ctx, problem, starts, opts, fraction, rng, scan if ctx.fallback else None)
        phase2_s += time.perf_counter() - t2
        if failure and kept is not None:
            attempts.append({"step_fraction": fraction, "outcome": failure})
            failure = ""
            chosen, trials2, iters2, dmax_used, start, knots, traj, violations, record["claims_path"] = kept
            break
        iterations["phase2_trials"], iterations["phase2_iterations"] = trials2, iters2
        info["chain_start_point"] = start
        knots = knots_of(ctx, chosen, t_pts, points, tangents, least)
        if failure:
            attempts.append({"step_fraction": fraction, "outcome": failure})
            break
        t3 = time.perf_counter()
        traj, violations, record["claims_path"] = phase3(problem, ctx, t_pts, knots)
        info["phase3_s"] = info.get("phase3_s", 0.0) + time.perf_counter() - t3
        kept = (chosen, trials2, iters2, dmax_used, start, knots, traj, violations, record["claims_path"])
        attempts.append({"step_fraction": fraction, "outcome": "; ".join(violations) or "limits respected"})
        speed_only = bool(violations) and all(v.startswith("velocity limit") for v in violations)
        if not (speed_only and all(k.converged for k in knots)) or attempt + 1 == len(fractions):
            break
    chosen1 = chosen[0]
    # The transition of the candidate posture over the search (paper Fig. 6a).
    record["search_history"] = np.array(chosen1.history)
    iterations.update(phase1_trials=chosen1.trials, phase1_iterations=chosen1.iterations)
    iterations.update(posture_evaluations=ctx.evaluations, ik_failures=ctx.ik_failures,
                      step_rejections=ctx.step_rejections, branch_enumerations=ctx.branch_enumerations)
    if eqs is not None or least:
        iterations.update(axis_reversals=ctx.axis_reversals, polish_evaluations=ctx.polish_evaluations)
    info.update(dtheta_max_deg=dmax_used, branch=_branch_label(chosen1.branch), phase1_s=phase1_s, phase2_s=phase2_s)
    if len(attempts) > 1:
        info["phase2_attempts"] = attempts
    if failure:
        return PlanResult(**record, status=Status.NOT_CONVERGED, message=failure, knots=knots,
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)

    _, dist = problem.path.project(traj.tool_positions())
    info.update(max_abs_torque=np.abs(traj.tau).max(axis=0).tolist(), torque_limits=robot.torque_limits.tolist(),
                max_abs_velocity=np.abs(traj.qd).max(axis=0).tolist(), path_error_max_m=float(dist.max()))
    solve_time = time.perf_counter() - t_start
    unconverged = [k for k in knots if not k.converged]
    parts = []
    if unconverged:
        idx = ", ".join(str(k.index) for k in unconverged)
        best = ", ".join(f"{k.deviation_deg:.3g}" for k in unconverged)
        word = "points" if len(unconverged) > 1 else "point"
        parts.append(f"path {word} {idx} did not reach a local minimum of the deviation (best {best} deg)" if least
                     else f"path {word} {idx} did not reach {opts['epsilon_deg']:g} deg in i_max = "
                     f"{opts['i_max']} iterations (best {best} deg" + (
                         " after a descent along the self-motion" + held_back(ctx, unconverged) + ")"
                         if ctx.fallback else ")"))
    parts.extend(violations)
    if least:
        parts.insert(0, f"least deviation on the self-motion: max {max(k.deviation_deg for k in knots):.3g} deg "
                        f"over the {K} path points (exact alignment needs {robot.m - 1} redundant degrees of "
                        f"freedom, this task has {len(free)}{' with the tool axis held' if eqs else ''}); "
                        f"min condition number {min(k.condition_number for k in knots):.3g}")
        code = (Status.NOT_CONVERGED if unconverged else Status.LIMIT_VIOLATED) if len(parts) > 1 else Status.SOLVED
        status = "; ".join(parts if len(parts) > 1 else parts + ["limits respected"])
    elif not parts:
        code = Status.SOLVED
        status = (f"converged at all {K} path points (max deviation {max(k.deviation_deg for k in knots):.2g} deg, "
                  f"min condition number {min(k.condition_number for k in knots):.3g}); limits respected")
    else:
        code = Status.NOT_CONVERGED if unconverged else Status.LIMIT_VIOLATED
        status = "; ".join(parts)
    return PlanResult(**record, status=code, message=status, knots=knots, trajectory=traj, solve_time_s=solve_time,
                      iterations=iterations, info=info)
