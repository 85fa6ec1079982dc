"""The randomized planner's entry point: phases 1-3 of the paper in turn, the plan's status and figures.

:func:`plan_randomized` resolves the options, chooses the free joints, runs phase 1 at path point
0 (:mod:`~dynshape.planners.randomized.initial`), phase 2 along the path
(:mod:`~dynshape.planners.randomized.walk`, again with tighter step bounds while only the
spline's speed is wrong) and phase 3 (:mod:`~dynshape.planners.randomized.spline`), and words the
outcome. The method is described in :mod:`dynshape.planners.randomized`.
"""

from __future__ import annotations

import time

import numpy as np

from dynshape.errors import ProblemError
from dynshape.measure.numeric import PostureMeasure
from dynshape.model.free_joints import FreeJointChoice, choose_free_joints
from dynshape.model.ik import solved_joints
from dynshape.model.reach import check_reachable, unreachable_message
from dynshape.model.redundancy import elbow_pair, one_turn_range, wide_joints
from dynshape.model.robot import Robot
from dynshape.planners.randomized.aligned_scan import scan_aligned
from dynshape.planners.randomized.branches import branches_to_search
from dynshape.planners.randomized.following import axis_equations
from dynshape.planners.randomized.initial import initial_searches, least_deviation_starts, other_initial_starts
from dynshape.planners.randomized.options import LIMIT_MARGIN, resolve_options
from dynshape.planners.randomized.point_search import Key, Search, SearchContext, paper_choice
from dynshape.planners.randomized.spline import chain_knots, motion_through_knots
from dynshape.planners.randomized.walk import best_chain
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.task.problem import Problem

__all__ = ["plan_randomized", "limits_holding_back"]

# Phase 2's step bounds (bound_joint_steps), as fractions of velocity limit x time between the
# points: the paper's full bound first; while the spline through converged knots exceeds a velocity
# limit (and nothing else), phase 2 runs again with the tighter ones. A cubic through the knots
# peaks at up to 1.5 times a segment's mean slope (zero slopes at its ends), so a search that moves
# every joint by its full bound per point (a 7-joint arm wandering along its aligned postures)
# gives a spline 1.1-1.4 times too fast; 2/3 removes that factor. Plans that pass never retry.
_STEP_FRACTIONS = (1.0, 2.0 / 3.0, 4.0 / 9.0)
# Least deviation: a search stops after this many iterations without a 0.1 % improvement.
_STALL_WINDOW = 200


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


def limits_holding_back(ctx: SearchContext, knots: list[Knot], tol: float = 1e-4) -> str:
    """Why the descent stopped short, as a status suffix: the points whose posture is within ``tol``
    (rad) of the search's bounds (position limits less ``limit_margin``; the descent's last steps
    are ``POLISH_STEP``), by joint; empty when none is."""
    held: dict[str, list[int]] = {}
    for k in knots:
        for j in np.flatnonzero((k.q - ctx.lo < tol) | (ctx.hi - k.q < tol)):
            held.setdefault(ctx.robot.joint_names[j], []).append(k.index)
    return "".join(f"; point{'s' if len(v) > 1 else ''} {', '.join(map(str, v))} held back by the "
                   f"limit of {name}" for name, v in held.items())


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
        joints' limits, at most one turn), ``free_joints`` (default:
        :func:`~dynshape.model.free_joints.choose_free_joints`),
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
        (:meth:`~dynshape.model.free_joints.FreeJointChoice.summary`), ``free_joints_s``,
        ``branch_scan``, ``branch`` (the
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
    opts = resolve_options(robot, options, orient)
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
    held = problem.time_law.held_orientations(t_pts, orient) if orient is not None and orient.follow else orient
    bad = check_reachable(robot, points, seed=int(seed), orientation=held)
    if bad:
        return PlanResult(**record, status=Status.UNREACHABLE, message=unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info,
                          iterations={"unreachable_points": bad})
    t0 = time.perf_counter()  # the free joints: given, or chosen for a well-conditioned remainder
    eqs = axis_equations(robot, problem)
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
                        wide=[j for j in wide_joints(robot) if j in solved], limit_margin=LIMIT_MARGIN,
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
    searches1 = initial_searches(ctx, points[0], tangents[0], ranges, opts["phase1_candidates"], rng, keys, banks)
    chosen1 = paper_choice(searches1)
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
                f"reached it and none inside the joint limits (less {np.rad2deg(LIMIT_MARGIN):g} deg) with the "
                f"tool {orient.axis} axis along its direction and a regular Jacobian of the solved joints"),
                solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
        return PlanResult(**record, status=Status.NOT_CONVERGED, message=_cannot_start(robot, choice, why),
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
    # Least deviation: every branch's start is followed along the path, the best chain kept.
    starts = least_deviation_starts(ctx, points[0], tangents[0], searches1, banks) if least else [chosen1]
    if ctx.fallback:
        starts += other_initial_starts(ctx, points[0], tangents[0], searches1, chosen1)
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
        knots = chain_knots(ctx, chosen, t_pts, points, tangents, least)
        if failure:
            attempts.append({"step_fraction": fraction, "outcome": failure})
            break
        t3 = time.perf_counter()
        traj, violations, record["claims_path"] = motion_through_knots(problem, ctx, t_pts, knots)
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
                         " after a descent along the self-motion" + limits_holding_back(ctx, unconverged) + ")"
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
