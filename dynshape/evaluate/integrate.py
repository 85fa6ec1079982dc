"""Fixed-step RK4 over all Monte Carlo trials at once, the tracking controller inside the step.

The disturbance is a sequence of samples, each held constant for one period ``h``; every period is
integrated with ``substeps`` RK4 steps of ``h / substeps`` (default 1: the step equals the
period), so the noise is constant over every step and the integrator never straddles a jump of
the input. The nominal torque is evaluated at the RK4 stage times (step start, midpoint, end).
When the duration is not a multiple of ``h`` the last period is shortened to end at the duration.

The forward dynamics are the CasADi mirror ``robot.symbolic.forward_dynamics`` (checked against
Pinocchio's ABA to 1e-12) driven by the controller's torque (:mod:`dynshape.model.control`,
saturated at the torque limits; open loop is the controller ``"none"``): one RK4 step is a
``casadi.Function`` mapped over all trials, so each time step costs one call for the whole
batch. Long runs compile the step to C, once per machine, into the per-user cache directory
(:mod:`dynshape.cache`), from where every later process loads it in milliseconds.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.cache import code_version, compiled_function, compiler, content_key, is_compiled
from dynshape.errors import DynshapeError
from dynshape.model.control import ControlLaw, closed_loop_field
from dynshape.model.robot import Robot

__all__ = ["integrate", "stage_times", "tool_positions", "reference_samples", "Run"]

# trials x RK4 steps above which a progress bar is shown (when stderr is a terminal).
_PROGRESS_WORK = 200_000

# trials x RK4 steps above which the RK4 step is compiled to C when it is not in the disk cache yet
# (once per robot, controller and machine; then several times faster than CasADi's virtual machine,
# and every later run loads it, however short: the 50 default trials of the paper task compile it).
_JIT_WORK = 50_000
# The code the compiled step depends on (the robot's CasADi mirror, the controllers, this module).
_STEP_CODE = ("__init__.py", "cache", "errors.py", "model", "evaluate/integrate.py")


def stage_times(t: np.ndarray, substeps: int) -> np.ndarray:
    """RK4 stage times: (K, substeps, 3) = start, midpoint and end of every step, s."""
    frac = np.arange(substeps + 1) / substeps
    edges = t[:-1, None] + np.diff(t)[:, None] * frac  # (K, S + 1)
    start, end = edges[:, :-1], edges[:, 1:]
    return np.stack([start, 0.5 * (start + end), end], axis=-1)



def _rk4_step(robot: Robot, kind: str, jit: bool) -> ca.Function:
    """One RK4 step of the arm under controller ``kind``, built once per robot, controller, jit.

    ``(x, r0, rm, r1, d, h, kp, kd, lim) -> (x_next, p_next, sat)``: ``r0, rm, r1`` the reference
    samples ``[q_ref, qd_ref, qdd_ref, tau_ff]`` (4n,) at the step's start, midpoint and end;
    ``d`` (n,) the held noise; ``sat`` (n,) how many of the four stages clipped each joint's
    command at its torque limit. Outputs are dense: the buffer interface exchanges nonzeros only.

    With ``jit`` the step is compiled to C once per machine (robot, controller and code) into the
    disk cache (:func:`dynshape.cache.compiled_function`) and loaded from there by every later
    process, instead of CasADi's JIT compiling it again in every process.
    """
    def build() -> ca.Function:
        if not jit:
            return _build_rk4_step(robot, kind)
        return compiled_function("rk4_step", "jit", _step_key(robot, kind), lambda: _build_rk4_step(robot, kind))

    return robot.cached(("rk4_step", kind, bool(jit)), build)


def _build_rk4_step(robot: Robot, kind: str) -> ca.Function:
    n = robot.n
    x, r0, d, kp, kd, lim, field = closed_loop_field(robot, kind)
    rm, r1 = ca.SX.sym("rm", 4 * n), ca.SX.sym("r1", 4 * n)
    h = ca.SX.sym("h")

    def f(xs, rs):
        fx, _, sat = field(xs, rs)
        return fx, sat

    k1, s1 = f(x, r0)
    k2, s2 = f(x + 0.5 * h * k1, rm)
    k3, s3 = f(x + 0.5 * h * k2, rm)
    k4, s4 = f(x + h * k3, r1)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    outs = [ca.densify(o) for o in (x_next, robot.symbolic.position(x_next[:n]), s1 + s2 + s3 + s4)]
    return ca.Function("rk4_step", [x, r0, rm, r1, d, h, kp, kd, lim], outs,
                       ["x", "r0", "rm", "r1", "d", "h", "kp", "kd", "lim"], ["x_next", "p", "sat"], {"cse": True})


def _step_key(robot: Robot, kind: str) -> str:
    """The cache key of the compiled step: robot content, controller, code."""
    return content_key("rk4-step", robot.fingerprint, kind, code_version(*_STEP_CODE))


def _use_jit(jit: bool | None, work: int, robot: Robot, kind: str) -> bool:
    """Whether to run the compiled step: asked for, already in the cache (loading it costs
    milliseconds, so even a short run gains), or a run long enough to pay for compiling it."""
    if jit is None:
        return is_compiled("jit", _step_key(robot, kind)) or (work >= _JIT_WORK and compiler() is not None)
    if jit and compiler() is None and not is_compiled("jit", _step_key(robot, kind)):
        raise DynshapeError("jit=True needs a C compiler (gcc, cc or clang) on PATH")
    return bool(jit)


def _show_progress(progress, work: int) -> bool:
    if progress is None:
        return work >= _PROGRESS_WORK and sys.stderr.isatty()
    return bool(progress)


@dataclass
class Run:
    """Integrated states and tool positions at the period boundaries."""

    q: np.ndarray  # (B, K + 1, n) rad
    v: np.ndarray  # (B, K + 1, n) rad/s
    p: np.ndarray  # (B, K + 1, m) m
    saturated: np.ndarray  # (B, n): fraction of RK4 stages at which each joint's command was clipped
    backend: str


def reference_samples(robot: Robot, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """``[q_ref, qd_ref, qdd_ref, tau_ff]`` (T, 4n) for reference samples (T, n) each.

    ``tau_ff`` is the inverse dynamics along the reference (the CasADi RNEA, equal to Pinocchio's
    to ~1e-12), one mapped call.
    """
    T = q.shape[0]
    tau = np.asarray(robot.mapped("inverse_dynamics", T)(q.T, qd.T, qdd.T)).T
    return np.hstack([q, qd, qdd, tau])


def integrate(robot: Robot, law: ControlLaw, x0: np.ndarray, t: np.ndarray, stage_ref: np.ndarray,
              noise: np.ndarray, progress=None, jit: bool | None = None, desc: str = "simulate") -> Run:
    """RK4 over all trials at once, the controller inside the step.

    Parameters
    ----------
    law : ControlLaw
        Controller and gains (``"none"``: open loop, the reference's ``tau_ff`` only).
    x0 : (2n,)
        Initial state ``[q; v]`` shared by all trials.
    t : (K + 1,)
        Noise-period boundaries, s.
    stage_ref : (K, S, 3, 4n)
        Reference samples (:func:`reference_samples`) at the stage times of every substep
        (start, midpoint, end).
    noise : (B, K, n)
        Held disturbance of every trial and period, N m.
    """
    B, K, n = noise.shape
    S = stage_ref.shape[1]
    work = B * K * S
    use_jit = _use_jit(jit, work, robot, law.kind)
    try:
        step = _rk4_step(robot, law.kind, use_jit)
    except Exception:  # noqa: BLE001 - a broken compiler set-up only costs speed
        if jit:
            raise
        use_jit, step = False, _rk4_step(robot, law.kind, False)
    # Reference, step length, gains and limits are shared by the whole batch (not mapped).
    batch = step.map("rk4_batch", "serial", B, [1, 2, 3, 5, 6, 7, 8], [])
    buf, evaluate = batch.buffer()
    # CasADi matrices are column-major: a C-ordered (B, k) array is the (k, B) matrix it expects.
    # The buffers pass raw bytes: every array must be float64 and C-contiguous.
    X = np.empty((B, 2 * n))
    X[:] = x0
    X_next = np.empty_like(X)
    P = np.empty((B, robot.m))
    SAT = np.empty((B, n))
    ref = [np.empty(4 * n) for _ in range(3)]
    D = np.empty((B, n))
    h = np.empty(1)
    lim = robot.torque_limits if law.saturate else np.full(n, np.inf)
    fixed = [np.array(law.kp, dtype=float), np.array(law.kd, dtype=float),
             np.where(np.isfinite(lim), lim, 1e300).astype(float)]
    for i, arg in enumerate([X, *ref, D, h, *fixed]):
        buf.set_arg(i, memoryview(arg))
    for i, res in enumerate((X_next, P, SAT)):
        buf.set_res(i, memoryview(res))

    states = np.empty((B, K + 1, 2 * n))
    positions = np.empty((B, K + 1, robot.m))
    saturated = np.zeros((B, n))
    states[:, 0] = X
    positions[:, 0] = tool_positions(robot, x0[None, :n])[0]
    h_all = np.diff(t) / S
    steps = range(K)
    if _show_progress(progress, work):
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc=desc, unit="period", leave=False, file=sys.stderr)
    for k in steps:
        D[:] = noise[:, k]
        h[0] = h_all[k]
        for s in range(S):
            for j in range(3):
                ref[j][:] = stage_ref[k, s, j]
            evaluate()
            X[:] = X_next
            saturated += SAT
        states[:, k + 1] = X
        positions[:, k + 1] = P
    finite = np.all(np.isfinite(states[:, -1]), axis=1)
    if not np.all(finite):
        raise DynshapeError(f"numerical failure: the simulation diverged (non-finite state) in trial "
                            f"{int(np.flatnonzero(~finite)[0])}")
    return Run(q=states[..., :n], v=states[..., n:], p=positions, saturated=saturated / (4.0 * K * S),
               backend="casadi-jit" if use_jit else "casadi")


def tool_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool positions for joint positions ``q`` (..., n) via the CasADi mirror, m (..., m)."""
    flat = q.reshape(-1, robot.n)
    p = robot.symbolic.position.map(flat.shape[0])(flat.T).full().T
    return p.reshape(*q.shape[:-1], robot.m)


