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
posture which has the largest condition number").

Phase 2 (Sec. III-B), path points k = 1..K-1 in order: the same search, except that the global
step draws ``theta_1,k = theta_1,k-1 + U(-dtheta_max, +dtheta_max)`` and IK is seeded from the
posture at point k-1 (continuity of the joint angles: the same branch, never a 2 pi jump).
``dtheta_max`` comes from the motor's performance: by default each free joint's velocity
limit times the time between the two path points under the problem's time law (option
``dtheta_max_deg`` to set one value for all points). ``candidates`` independent searches per
point; the converged one with the largest condition number is kept.

Redundancy r = n - m > 1 (the planar 4R on an xy path, a 7-joint arm on an xyz path): the
first r joints (or ``free_joints``) are the search coordinates. The global step draws all r,
the local step tries the 2r + 1 coordinate moves ``{0, +-eps on each free joint}``, and IK solves
the remaining m joints (a square Newton solve).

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
from dynshape.model.redundancy import default_free_joints, ik_branches
from dynshape.model.robot import Robot
from dynshape.planners.randomized_search import Posture, Search, SearchContext, det_sign, pick
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.task.options import check_options, default_options
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["plan_randomized"]

# Phase-2 range when a free joint has no velocity limit in the URDF, deg.
_FALLBACK_DTHETA_DEG = 20.0


# --- options -------------------------------------------------------------------------------------

def _resolve_options(robot: Robot, options: dict) -> dict:
    """The options with defaults filled in and the robot-dependent ones resolved (rad, indices)."""
    opts = {**default_options("randomized"), **check_options("randomized", options)}
    out = {k: opts[k] for k in ("epsilon_deg", "eps_factor", "i_max", "phase1_candidates", "candidates",
                                "bound_joint_steps")}
    free = opts["free_joints"]
    if free is None:
        free = default_free_joints(robot)
    else:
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
    out["free_joints"] = free
    r = len(free)

    rng_opt = opts["global_range_deg"]
    if rng_opt is None:
        lo, hi = robot.sampling_range()
        ranges = np.column_stack([lo[free], hi[free]])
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

def _phase1(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, ranges: np.ndarray, n_cand: int,
            rng: np.random.Generator) -> list[Search]:
    robot = ctx.robot
    searches = []
    for sign in (1, -1):
        rep: list[np.ndarray] = []  # last posture found on this branch: a cheap seed for Newton

        def sample(sign=sign, rep=rep) -> Posture | None:
            z = rng.uniform(ranges[:, 0], ranges[:, 1])
            if rep:
                cand = ctx.evaluate(z, rep[0], p, u_t, sign)
                if cand is not None:
                    rep[:] = [cand.q]
                    return cand
            # Newton from the branch's last posture missed: enumerate the branches at z.
            ctx.branch_enumerations += 1
            qz = robot.mid_configuration()
            qz[ctx.free] = z
            sols = [q for q in ik_branches(robot, p, qz, ctx.free)
                    if det_sign(robot.jacobian(q)[:, ctx.solved]) == sign]
            if not sols:
                return None
            q = sols[int(rng.integers(len(sols)))] if len(sols) > 1 else sols[0]
            rep[:] = [q]
            return ctx.evaluate(z, q, p, u_t, sign)

        for _ in range(n_cand):
            searches.append(ctx.search(p, u_t, sign, sample))
    return searches


def _phase2_point(ctx: SearchContext, p: np.ndarray, u_t: np.ndarray, prev: np.ndarray, sign: int,
                  dmax: np.ndarray, n_cand: int, rng: np.random.Generator) -> list[Search]:
    z_prev = prev[ctx.free]

    def sample() -> Posture | None:
        z = z_prev + rng.uniform(-dmax, dmax)
        return ctx.evaluate(z, prev, p, u_t, sign)

    return [ctx.search(p, u_t, sign, sample) for _ in range(n_cand)]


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
        joints' limits), ``free_joints`` (default: the first n - m joints),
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
        ``branch_enumerations``. ``info``: the options used, ``phase1_searches``,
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
    info: dict = {"options": {k: v for k, v in opts.items() if k != "global_range"},
                  "global_range_deg": np.rad2deg(opts["global_range"]).tolist(), "seed": int(seed)}
    info["options"]["free_joints"] = [robot.joint_names[j] for j in opts["free_joints"]]

    bad = check_reachable(robot, points, seed=int(seed))
    if bad:
        return PlanResult(**record, code=Status.UNREACHABLE, status=unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info,
                          iterations={"unreachable_points": bad})

    free = opts["free_joints"]
    ctx = SearchContext(robot=robot, measure=PostureMeasure(robot), free=free,
                   solved=solved_joints(robot, free), epsilon=np.deg2rad(opts["epsilon_deg"]),
                   eps_factor=opts["eps_factor"], i_max=opts["i_max"])
    rng = np.random.default_rng(int(seed))

    # Phase 1.
    t1 = time.perf_counter()
    searches1 = _phase1(ctx, points[0], tangents[0], opts["global_range"], opts["phase1_candidates"], rng)
    chosen1 = pick(searches1)
    phase1_s = time.perf_counter() - t1
    info["phase1_searches"] = [
        {"branch": s.branch, "trials": s.trials, "iterations": s.iterations, "converged": s.converged,
         "deviation_deg": None if s.best is None else float(np.rad2deg(s.best.dev)),
         "condition_number": None if s.best is None else s.best.cond} for s in searches1]
    iterations: dict = {"phase1_trials": 0, "phase1_iterations": 0,
                        "phase1_trials_total": sum(s.trials for s in searches1),
                        "phase2_trials": [], "phase2_iterations": []}
    if chosen1 is None:
        iterations["posture_evaluations"] = ctx.evaluations
        return PlanResult(**record, code=Status.NOT_CONVERGED, status=(
            f"phase 1 found no posture on either IK branch at path point 0 in {opts['i_max']} iterations"),
            solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
    # The transition of the candidate posture over the search (paper Fig. 6a).
    record["search_history"] = np.array(chosen1.history)
    iterations["phase1_trials"] = chosen1.trials
    iterations["phase1_iterations"] = chosen1.iterations
    chosen = [chosen1]

    # Phase 2.
    t2 = time.perf_counter()
    vlim = robot.velocity_limits[free]
    dmax_used = []
    failure = ""
    for k in range(1, K):
        prev = chosen[-1].best.q
        if opts["dtheta_max_deg"] is not None:
            dmax = np.full(len(free), np.deg2rad(opts["dtheta_max_deg"]))
        else:
            dt = t_pts[k] - t_pts[k - 1]
            dmax = np.where(np.isfinite(vlim), vlim * dt, np.deg2rad(_FALLBACK_DTHETA_DEG))
        dmax_used.append(np.rad2deg(dmax).tolist())
        if opts["bound_joint_steps"]:
            ctx.step_bound = (prev, robot.velocity_limits * (t_pts[k] - t_pts[k - 1]))
        searches = _phase2_point(ctx, points[k], tangents[k], prev, chosen1.branch, dmax,
                                 opts["candidates"], rng)
        best = pick(searches)
        iterations["phase2_trials"].append(sum(s.trials for s in searches) if best is None else best.trials)
        iterations["phase2_iterations"].append(sum(s.iterations for s in searches) if best is None
                                               else best.iterations)
        if best is None:
            # No draw produced a posture: keep the free joints of point k-1 (continuation).
            held = ctx.evaluate(prev[free], prev, points[k], tangents[k], chosen1.branch)
            if held is None:
                failure = (f"path point {k}: no posture on the IK branch of point {k - 1} found in "
                           f"{opts['i_max']} iterations (the branch may not reach it within the joint "
                           f"and velocity limits)")
                break
            best = Search(best=held, branch=chosen1.branch)
        chosen.append(best)
    phase2_s = time.perf_counter() - t2
    iterations["posture_evaluations"] = ctx.evaluations
    iterations["ik_failures"] = ctx.ik_failures
    iterations["step_rejections"] = ctx.step_rejections
    iterations["branch_enumerations"] = ctx.branch_enumerations
    info["dtheta_max_deg"] = dmax_used
    info["branch"] = chosen1.branch
    info["phase1_s"] = phase1_s
    info["phase2_s"] = phase2_s

    knots = [Knot(index=k, t=float(t_pts[k]), point=points[k].copy(), q=s.best.q.copy(),
                  deviation_deg=float(np.rad2deg(s.best.dev)), condition_number=float(s.best.cond),
                  converged=bool(s.converged)) for k, s in enumerate(chosen)]
    if failure:
        return PlanResult(**record, code=Status.NOT_CONVERGED, status=failure, knots=knots,
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)

    # Phase 3.
    t3 = time.perf_counter()
    traj = Trajectory.cubic_spline(robot, t_pts, np.array([k.q for k in knots]))
    violations = motion_violations(robot, traj.t, traj.q, traj.qd, traj.tau)
    info["phase3_s"] = time.perf_counter() - t3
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
