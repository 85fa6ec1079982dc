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
:func:`dynshape.measure.sensitivity` itself.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from dynshape.errors import ProblemError
from dynshape.model.ik import (check_reachable, default_free_joints, ik_branches, newton_ik, solved_joints,
                          unreachable_message)
from dynshape.task.problem import Problem
from dynshape.model.robot import Robot
from dynshape.measure.sensitivity import gravity_acts, sensitivity
from dynshape.trajectory import Trajectory
from dynshape.planners.result import Knot, PlanResult

__all__ = ["plan_randomized", "DEFAULT_OPTIONS", "PostureMeasure", "check_limits"]

DEFAULT_OPTIONS: dict = {
    "epsilon_deg": 0.001,        # stop when the deviation angle is below this, deg (paper: 0.001)
    "eps_factor": 1.0 / 25.0,    # local step = eps_factor * deviation (paper: q / 25)
    "i_max": 2000,               # iterations per search (steps 2-5)
    "phase1_candidates": 1,      # independent phase-1 searches per IK branch
    "candidates": 2,             # independent phase-2 searches per path point
    "dtheta_max_deg": None,      # phase-2 global range; None: velocity limit x time between points
    "global_range_deg": None,    # phase-1 range of the free joints; None: their position limits
    "free_joints": None,         # the search coordinates (indices or names); None: first n - m
    "bound_joint_steps": True,   # phase 2: |q_k - q_k-1| <= velocity limit x time between points
}

# Phase-2 range when a free joint has no velocity limit in the URDF, deg.
_FALLBACK_DTHETA_DEG = 20.0


# --- the measure of one posture ----------------------------------------------------------------

class PostureMeasure:
    """Deviation angle and condition number of postures of one robot (Pinocchio + one SVD).

    Equal to :func:`dynshape.measure.sensitivity` (``u_max``, ``condition_number``), built
    once per plan: whether gravity acts is decided here, not per posture. With ``G = 0`` the
    SVD is that of ``J M^-1`` (m, n) (LAPACK called directly: the NumPy wrappers' overhead is
    larger than the work for these sizes).
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.gravity = gravity_acts(robot)
        self._lower = np.tril_indices(robot.n, -1)

    def __call__(self, q: np.ndarray, u_t: np.ndarray, J: np.ndarray | None = None) -> tuple[float, float]:
        """``(deviation angle rad, condition number)`` at ``q`` (n,) for the unit tangent ``u_t`` (m,).

        ``J`` (m, n), the tool Jacobian at ``q``, may be passed when already known.
        """
        robot = self.robot
        if self.gravity:
            sens = sensitivity(robot, q)
            u, s = sens.u_max, sens.singular_values
        else:
            if J is None:
                J = robot.jacobian(q)
            M = pin.crba(robot.model, robot.data, q).copy()
            M[self._lower] = M.T[self._lower]  # CRBA guarantees the upper triangle only
            _, XT, info = lapack.dposv(M, J.T)  # M^-1 J^T = (J M^-1)^T
            if info != 0:
                sens = sensitivity(robot, q)
                u, s = sens.u_max, sens.singular_values
            else:
                U, s, _, info = lapack.dgesdd(XT.T, compute_uv=1, full_matrices=0)
                if info != 0:
                    U, s, _ = np.linalg.svd(XT.T, full_matrices=False)
                u = U[:, 0]
        cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
        # Angle between the lines of u and u_t (both unit), as in sensitivity.deviation_angle.
        c = float(u @ u_t)
        d = u - c * u_t
        return math.atan2(math.sqrt(float(d @ d)), abs(c)), cond


# --- options -------------------------------------------------------------------------------------

def _option_error(key: str, what: str, value) -> ProblemError:
    return ProblemError(f"planner.randomized.{key} must be {what}, got {type(value).__name__} {value!r}")


def _number(key: str, value, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _option_error(key, "a number", value)
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0):
        raise _option_error(key, "a positive finite number", value)
    return value


def _integer(key: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _option_error(key, "an integer", value)
    if value < minimum:
        raise _option_error(key, f"an integer >= {minimum}", value)
    return int(value)


def _resolve_options(robot: Robot, options: dict) -> dict:
    for key in options:
        if key not in DEFAULT_OPTIONS:
            raise ProblemError(f"unknown option 'planner.randomized.{key}' "
                               f"(allowed: {', '.join(DEFAULT_OPTIONS)})")
    opts = {**DEFAULT_OPTIONS, **{k: v for k, v in options.items() if v is not None}}
    out = {
        "epsilon_deg": _number("epsilon_deg", opts["epsilon_deg"]),
        "eps_factor": _number("eps_factor", opts["eps_factor"]),
        "i_max": _integer("i_max", opts["i_max"]),
        "phase1_candidates": _integer("phase1_candidates", opts["phase1_candidates"]),
        "candidates": _integer("candidates", opts["candidates"]),
    }
    if not isinstance(opts["bound_joint_steps"], bool):
        raise _option_error("bound_joint_steps", "true or false", opts["bound_joint_steps"])
    out["bound_joint_steps"] = opts["bound_joint_steps"]
    free = opts["free_joints"]
    if free is None:
        free = default_free_joints(robot)
    else:
        if not isinstance(free, (list, tuple)):
            raise _option_error("free_joints", "a list of joint indices or names", free)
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
        lim = robot.position_limits[free]
        lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
        hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
        ranges = np.column_stack([lo, hi])
    else:
        if not isinstance(rng_opt, (list, tuple)):
            raise _option_error("global_range_deg", "[lo, hi] or one [lo, hi] per free joint", rng_opt)
        arr = rng_opt
        if len(arr) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr):
            arr = [arr] * r
        try:
            ranges = np.deg2rad(np.array(arr, dtype=float))
        except (TypeError, ValueError):
            raise _option_error("global_range_deg", "[lo, hi] or one [lo, hi] per free joint", rng_opt) from None
        if ranges.shape != (r, 2) or not np.all(np.isfinite(ranges)) or np.any(ranges[:, 1] <= ranges[:, 0]):
            raise _option_error("global_range_deg", f"[lo, hi] (lo < hi) or {r} such pairs", rng_opt)
    out["global_range"] = ranges
    dmax = opts["dtheta_max_deg"]
    out["dtheta_max_deg"] = None if dmax is None else _number("dtheta_max_deg", dmax)
    if r == 0:
        raise ProblemError(f"planner randomized needs a redundant arm: robot '{robot.name}' has n = m = {robot.n}")
    return out


# --- the search ----------------------------------------------------------------------------------

def _det_sign(A: np.ndarray) -> int:
    if A.shape == (2, 2):
        d = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    else:
        d = np.linalg.det(A)
    return 1 if d > 0 else (-1 if d < 0 else 0)


@dataclass
class _Posture:
    q: np.ndarray
    dev: float  # rad
    cond: float


@dataclass
class _Search:
    best: _Posture | None = None
    converged: bool = False
    trials: int = 0       # global draws (step 1)
    iterations: int = 0   # passes through steps 2-5 (the paper's i)
    branch: int = 0
    history: list = field(default_factory=list)  # every candidate update, postures (n,)


@dataclass
class _Context:
    robot: Robot
    measure: PostureMeasure
    free: list[int]
    solved: list[int]
    epsilon: float  # rad
    eps_factor: float
    i_max: int
    evaluations: int = 0
    ik_failures: int = 0
    step_rejections: int = 0
    step_bound: tuple[np.ndarray, np.ndarray] | None = None  # (previous posture, max |dq| per joint)
    branch_enumerations: int = 0
    log: list = field(default_factory=list)

    def __post_init__(self):
        self.lo, self.hi = self.robot.position_limits.T.copy()
        self.lo -= 1e-12  # rounding slack, as in kinematics.limit_violation
        self.hi += 1e-12

    def evaluate(self, z: np.ndarray, seed_q: np.ndarray, p: np.ndarray, u_t: np.ndarray,
                 sign: int) -> _Posture | None:
        """IK for the solved joints with the free joints at ``z``, seeded from ``seed_q``.

        None when IK fails, leaves the joint limits, lands on another branch than ``sign`` or
        (phase 2) moves a joint further from the previous point's posture than ``step_bound``.
        """
        self.evaluations += 1
        q0 = seed_q.copy()
        q0[self.free] = z
        q, err, _, J, _ = newton_ik(self.robot, p, q0, self.solved)
        if err > 1e-10 or ((q < self.lo) | (q > self.hi)).any():
            self.ik_failures += 1
            return None
        if self.step_bound is not None and np.any(np.abs(q - self.step_bound[0]) > self.step_bound[1]):
            self.step_rejections += 1
            return None
        if _det_sign(J[:, self.solved]) != sign:
            self.ik_failures += 1  # Newton jumped to another branch: not continuous with the seed
            return None
        dev, cond = self.measure(q, u_t, J)
        return _Posture(q, dev, cond)

    def search(self, p: np.ndarray, u_t: np.ndarray, sign: int,
               sample: Callable[[], _Posture | None]) -> _Search:
        """Steps 1-5 of the paper's search at one path point."""
        out = _Search(branch=sign)
        r = len(self.free)
        while out.iterations < self.i_max:
            out.trials += 1
            center = sample()  # step 1
            if center is None:
                out.iterations += 1
                continue
            while out.iterations < self.i_max:
                out.iterations += 1
                eps = self.eps_factor * center.dev  # step 2
                trial = [center]
                z0 = center.q[self.free]
                for j in range(r):
                    for sgn in (-1.0, 1.0):
                        z = z0.copy()
                        z[j] += sgn * eps
                        cand = self.evaluate(z, center.q, p, u_t, sign)
                        if cand is not None:
                            trial.append(cand)
                m = min(trial, key=lambda c: c.dev)  # step 3
                if out.best is None or m.dev < out.best.dev:
                    out.best = center = m
                    out.history.append(m.q)
                    if m.dev < self.epsilon:  # step 4
                        out.converged = True
                        return out
                else:
                    break  # back to step 1
        return out  # step 5: i > i_max


def _pick(searches: list[_Search]) -> _Search | None:
    """The converged search with the largest condition number, else the smallest deviation."""
    done = [s for s in searches if s.converged]
    if done:
        return max(done, key=lambda s: s.best.cond)
    found = [s for s in searches if s.best is not None]
    return min(found, key=lambda s: s.best.dev) if found else None


def _phase1(ctx: _Context, p: np.ndarray, u_t: np.ndarray, ranges: np.ndarray, n_cand: int,
            rng: np.random.Generator) -> list[_Search]:
    robot = ctx.robot
    searches = []
    for sign in (1, -1):
        rep: list[np.ndarray] = []  # last posture found on this branch: a cheap seed for Newton

        def sample(sign=sign, rep=rep) -> _Posture | None:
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
                    if _det_sign(robot.jacobian(q)[:, ctx.solved]) == sign]
            if not sols:
                return None
            q = sols[int(rng.integers(len(sols)))] if len(sols) > 1 else sols[0]
            rep[:] = [q]
            return ctx.evaluate(z, q, p, u_t, sign)

        for _ in range(n_cand):
            searches.append(ctx.search(p, u_t, sign, sample))
    return searches


def _phase2_point(ctx: _Context, p: np.ndarray, u_t: np.ndarray, prev: np.ndarray, sign: int,
                  dmax: np.ndarray, n_cand: int, rng: np.random.Generator) -> list[_Search]:
    z_prev = prev[ctx.free]

    def sample() -> _Posture | None:
        z = z_prev + rng.uniform(-dmax, dmax)
        return ctx.evaluate(z, prev, p, u_t, sign)

    return [ctx.search(p, u_t, sign, sample) for _ in range(n_cand)]


# --- phase 3 ---------------------------------------------------------------------------------------

def check_limits(robot: Robot, traj: Trajectory, rtol: float = 1e-9) -> list[str]:
    """One line per violated limit along ``traj`` on its sampling grid (torque, velocity, position).

    Each names the joint, the worst value, its time and the limit.
    """
    problems = []
    t = traj.t
    checks = [("torque", traj.tau, robot.torque_limits, "N m"),
              ("velocity", traj.qd, robot.velocity_limits, "rad/s")]
    for what, values, limits, unit in checks:
        ratio = np.abs(values) / limits
        if np.any(ratio > 1 + rtol):
            k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
            problems.append(f"{what} limit exceeded: joint '{robot.joint_names[j]}' reaches "
                            f"{abs(values[k, j]):.4g} {unit} at t = {t[k]:.3f} s (limit {limits[j]:.4g} {unit})")
    lo, hi = robot.position_limits.T
    over = np.maximum(traj.q - hi, lo - traj.q)
    if np.any(over > 1e-9):
        k, j = np.unravel_index(int(np.argmax(over)), over.shape)
        problems.append(f"position limit exceeded: joint '{robot.joint_names[j]}' at "
                        f"{np.rad2deg(traj.q[k, j]):.2f} deg at t = {t[k]:.3f} s "
                        f"(limits [{np.rad2deg(lo[j]):.1f}, {np.rad2deg(hi[j]):.1f}] deg)")
    return problems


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
        ``phase1_history`` (candidate postures (S, n), rad), ``dtheta_max_deg`` per point,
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
        return PlanResult("randomized", False, unreachable_message(robot, points, bad),
                          solve_time_s=time.perf_counter() - t_start, info=info,
                          iterations={"unreachable_points": bad})

    free = opts["free_joints"]
    ctx = _Context(robot=robot, measure=PostureMeasure(robot), free=free,
                   solved=solved_joints(robot, free), epsilon=np.deg2rad(opts["epsilon_deg"]),
                   eps_factor=opts["eps_factor"], i_max=opts["i_max"])
    rng = np.random.default_rng(int(seed))

    # Phase 1.
    t1 = time.perf_counter()
    searches1 = _phase1(ctx, points[0], tangents[0], opts["global_range"], opts["phase1_candidates"], rng)
    chosen1 = _pick(searches1)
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
        return PlanResult("randomized", False,
                          f"phase 1 found no posture on either IK branch at path point 0 in {opts['i_max']} iterations",
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)
    # The transition of the candidate posture over the search (paper Fig. 6a).
    info["phase1_history"] = np.array(chosen1.history)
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
        pick = _pick(searches)
        iterations["phase2_trials"].append(sum(s.trials for s in searches) if pick is None else pick.trials)
        iterations["phase2_iterations"].append(sum(s.iterations for s in searches) if pick is None
                                               else pick.iterations)
        if pick is None:
            # No draw produced a posture: keep the free joints of point k-1 (continuation).
            held = ctx.evaluate(prev[free], prev, points[k], tangents[k], chosen1.branch)
            if held is None:
                failure = (f"path point {k}: no posture on the IK branch of point {k - 1} found in "
                           f"{opts['i_max']} iterations (the branch may not reach it within the joint "
                           f"and velocity limits)")
                break
            pick = _Search(best=held, branch=chosen1.branch)
        chosen.append(pick)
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
        return PlanResult("randomized", False, failure, knots=knots,
                          solve_time_s=time.perf_counter() - t_start, iterations=iterations, info=info)

    # Phase 3.
    t3 = time.perf_counter()
    traj = Trajectory.cubic_spline(robot, t_pts, np.array([k.q for k in knots]))
    violations = check_limits(robot, traj)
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
    success = not parts
    if success:
        status = (f"converged at all {K} path points (max deviation {max(k.deviation_deg for k in knots):.2g} deg, "
                  f"min condition number {min(k.condition_number for k in knots):.3g}); limits respected")
    else:
        status = "; ".join(parts)
    return PlanResult("randomized", success, status, knots=knots, trajectory=traj, solve_time_s=solve_time,
                      iterations=iterations, info=info)
