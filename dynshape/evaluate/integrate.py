"""Fixed-step RK4 over all Monte Carlo trials at once, the tracking controller inside the step.

The disturbance is a sequence of samples, each held constant for one period ``h``; every period is
integrated with ``substeps`` RK4 steps of ``h / substeps`` (default 1: the step equals the
period), so the noise is constant over every step and the integrator never straddles a jump of
the input. The nominal torque is evaluated at the RK4 stage times (step start, midpoint, end).
When the duration is not a multiple of ``h`` the last period is shortened to end at the duration.

The forward dynamics are the CasADi mirror ``robot.symbolic.forward_dynamics`` (checked against
Pinocchio's ABA to 1e-12) driven by the controller's torque (:mod:`dynshape.model.control`,
saturated at the torque limits; open loop is the controller ``"none"``): one RK4 step is a
``casadi.Function``. The reference evaluation is a loop over the periods, one call of the step
mapped over all trials per time step (CasADi's virtual machine, or its compiled C). Long runs
compile instead, once per machine, into the per-user cache directory (:mod:`dynshape.cache`,
from where every later process loads it in milliseconds), the whole run to C
(:func:`dynshape.evaluate.vector_kernel.run_kernel`): every block of trials in SIMD lanes,
integrated over all periods with the same operations in the same order, so bit-identical to the
reference loop.

The plant (:class:`dynshape.model.control.Plant`) may differ per trial: friction coefficients
and link dynamic parameters are mapped inputs of the step (:class:`PlantInputs`). A digital
controller (:class:`Digital`) is evaluated on its own at its samples, and the plant step then
integrates the held torque.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.cache import code_version, compiled_function, compiler, content_key, is_compiled
from dynshape.errors import DynshapeError
from dynshape.evaluate.vector_kernel import is_kernel_compiled, run_kernel
from dynshape.model.control import ControlLaw, Plant, closed_loop_field, saturated_control
from dynshape.model.robot import Robot

__all__ = ["integrate", "stage_times", "tool_positions", "reference_samples", "Run", "PlantInputs", "Digital"]

# trials x RK4 steps above which a progress bar is shown (when stderr is a terminal).
_PROGRESS_WORK = 200_000

# trials x RK4 steps above which the RK4 step is compiled to C when it is not in the disk cache yet
# (once per robot, controller and machine; then several times faster than CasADi's virtual machine,
# and every later run loads it, however short: the 50 default trials of the paper task compile it).
_JIT_WORK = 50_000
# The code the compiled step depends on (the robot's CasADi mirror, the controllers, this module).
_STEP_CODE = ("__init__.py", "cache", "errors.py", "model", "evaluate/integrate.py", "evaluate/vector_kernel.py")


def stage_times(t: np.ndarray, substeps: int) -> np.ndarray:
    """RK4 stage times: (K, substeps, 3) = start, midpoint and end of every step, s."""
    frac = np.arange(substeps + 1) / substeps
    edges = t[:-1, None] + np.diff(t)[:, None] * frac  # (K, S + 1)
    start, end = edges[:, :-1], edges[:, 1:]
    return np.stack([start, 0.5 * (start + end), end], axis=-1)



def _rk4_step(robot: Robot, kind: str, jit: bool, plant: tuple = (False, False)) -> ca.Function:
    """One RK4 step of the arm under controller ``kind``, built once per robot, controller, plant, jit.

    ``(x, r0, rm, r1, d, h, kp, kd, lim, *plant) -> (x_next, p_next, sat)``: ``r0, rm, r1`` the
    reference samples ``[q_ref, qd_ref, qdd_ref, tau_ff]`` (4n,) at the step's start, midpoint
    and end; ``d`` (n,) the held noise; ``plant`` the per-trial plant inputs
    (:class:`dynshape.model.control.Plant`: friction ``b, c``, dynamic parameters ``pi``; none
    for the planning model); ``sat`` (n,) how many of the four stages clipped each joint's
    command at its torque limit. Outputs are dense: the buffer interface exchanges nonzeros only.

    With ``jit`` the step is compiled to C once per machine (robot, controller and code) into the
    disk cache (:func:`dynshape.cache.compiled_function`) and loaded from there by every later
    process, instead of CasADi's JIT compiling it again in every process.
    """
    plant = tuple(bool(p) for p in plant)
    def build() -> ca.Function:
        if not jit:
            return _build_rk4_step(robot, kind, plant)
        return compiled_function("rk4_step", "jit", _step_key(robot, kind, plant),
                                 lambda: _build_rk4_step(robot, kind, plant))

    return robot.cached(("rk4_step", kind, bool(jit)) + (() if plant == (False, False) else plant), build)


def _build_rk4_step(robot: Robot, kind: str, plant_flags: tuple = (False, False)) -> ca.Function:
    n = robot.n
    plant = Plant(robot, *plant_flags)
    x, r0, d, kp, kd, lim, field = closed_loop_field(robot, kind, plant)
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
    return ca.Function("rk4_step", [x, r0, rm, r1, d, h, kp, kd, lim, *plant.inputs], outs,
                       ["x", "r0", "rm", "r1", "d", "h", "kp", "kd", "lim", *plant.names],
                       ["x_next", "p", "sat"], {"cse": True})


def _plant_step(robot: Robot, jit: bool, plant: tuple) -> ca.Function:
    """One RK4 step of the plant under a held torque (a digital controller's zero-order hold).

    ``(x, u, d, h, *plant) -> (x_next, p_next)``: ``u`` (n,) the held command, ``d`` (n,) the
    held noise, ``plant`` as for :func:`_rk4_step`.
    """
    plant = tuple(bool(p) for p in plant)

    def build_step() -> ca.Function:
        n = robot.n
        pl = Plant(robot, *plant)
        x, u, d, h = ca.SX.sym("x", 2 * n), ca.SX.sym("u", n), ca.SX.sym("d", n), ca.SX.sym("h")

        def f(xs):
            return ca.vertcat(xs[n:], pl.acceleration(xs[:n], xs[n:], u + d))

        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        outs = [ca.densify(o) for o in (x_next, robot.symbolic.position(x_next[:n]))]
        return ca.Function("plant_step", [x, u, d, h, *pl.inputs], outs, ["x", "u", "d", "h", *pl.names],
                           ["x_next", "p"], {"cse": True})

    def build() -> ca.Function:
        if not jit:
            return build_step()
        return compiled_function("plant_step", "jit", _step_key(robot, "plant", plant), build_step)

    return robot.cached(("plant_step", bool(jit)) + plant, build)


def _kernel_key(robot: Robot, kind: str, digital: bool, plant: tuple) -> str:
    return content_key("run-kernel", robot.fingerprint, kind, digital, tuple(plant), code_version(*_STEP_CODE))


def _run_kernel(robot: Robot, kind: str, digital: bool, plant: tuple):
    """The SIMD run kernel of the RK4 step (continuous) or the controller and plant step
    (digital), or None."""
    def build() -> tuple[ca.Function, ca.Function | None]:
        if digital:
            return _plant_step(robot, False, plant), _controller(robot, kind)
        return _rk4_step(robot, kind, False, plant), None

    return run_kernel(build, _kernel_key(robot, kind, digital, plant))


def _controller(robot: Robot, kind: str) -> ca.Function:
    """A digital controller's sample: ``(x, r, kp, kd, lim) -> (u_sat, sat)``, built once."""
    def build() -> ca.Function:
        n = robot.n
        x, r = ca.SX.sym("x", 2 * n), ca.SX.sym("r", 4 * n)
        kp, kd, lim = ca.SX.sym("kp", n), ca.SX.sym("kd", n), ca.SX.sym("lim", n)
        u, sat = saturated_control(robot, kind, x, r, kp, kd, lim)
        return ca.Function("controller", [x, r, kp, kd, lim], [ca.densify(u), ca.densify(sat)],
                           ["x", "r", "kp", "kd", "lim"], ["u", "sat"], {"cse": True})

    return robot.cached(("controller", kind), build)


def _step_key(robot: Robot, kind: str, plant: tuple = (False, False)) -> str:
    """The cache key of the compiled step: robot content, controller, plant, code."""
    extra = () if tuple(plant) == (False, False) else (tuple(plant),)
    return content_key("rk4-step", robot.fingerprint, kind, *extra, code_version(*_STEP_CODE))


def _use_jit(jit: bool | None, work: int, robot: Robot, kind: str, plant: tuple = (False, False),
             digital: bool = False) -> bool:
    """Whether to run a compiled step: asked for, already in the cache (loading it costs
    milliseconds, so even a short run gains), or a run long enough to pay for compiling it."""
    cached = (is_kernel_compiled(_kernel_key(robot, kind, digital, plant))
              or is_compiled("jit", _step_key(robot, "plant" if digital else kind, plant)))
    if jit is None:
        return cached or (work >= _JIT_WORK and compiler() is not None)
    if jit and compiler() is None and not cached:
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
    p: np.ndarray  # (B, K + 1, m) m
    x_end: np.ndarray  # (B, 2n) the final states [q; v], rad, rad/s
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


@dataclass(frozen=True)
class PlantInputs:
    """Per-trial inputs of the plant (:class:`dynshape.model.control.Plant`), one row per trial.

    Attributes
    ----------
    viscous, coulomb : ndarray (B, n) or None
        Friction coefficients, N m s/rad and N m (None: a plant without friction).
    params : ndarray (B, 10 n_links) or None
        Dynamic parameters of the links (None: the planning model's).
    """

    viscous: np.ndarray | None = None
    coulomb: np.ndarray | None = None
    params: np.ndarray | None = None

    @property
    def flags(self) -> tuple[bool, bool]:
        return (self.viscous is not None, self.params is not None)

    def arrays(self) -> list[np.ndarray]:
        out = [] if self.viscous is None else [self.viscous, self.coulomb]
        return out + ([] if self.params is None else [self.params])


@dataclass(frozen=True)
class Digital:
    """A digital controller on the integration grid.

    Attributes
    ----------
    every : int
        RK4 substeps per controller period: the state is sampled at the start of every
        ``every``-th substep (counted over the whole run) and the torque held until the next.
    delay : int
        Controller periods between sampling and applying a torque; before the first delayed
        torque arrives the command computed at ``t = 0`` is held.
    """

    every: int
    delay: int = 0


def _buffers(fn: ca.Function, B: int, shared: list[int]):
    batch = fn.map(fn.name() + "_batch", "serial", B, shared, [])
    return batch.buffer()


BACKENDS = ("simd", "casadi-jit", "casadi")


def integrate(robot: Robot, law: ControlLaw, x0: np.ndarray, t: np.ndarray, stage_ref: np.ndarray,
              noise: np.ndarray, progress=None, jit: bool | None = None, desc: str = "simulate",
              plant: PlantInputs | None = None, digital: Digital | None = None, backend: str | None = None) -> Run:
    """RK4 over all trials at once, the controller inside the step (or sampled and held).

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
    plant : PlantInputs, optional
        Every trial's plant (default: the planning model for all).
    digital : Digital, optional
        Sample and hold the controller (default: continuous, inside every RK4 stage).
    backend : {"simd", "casadi-jit", "casadi"}, optional
        Force an evaluation (default: the SIMD run kernel when compiling, else CasADi's
        virtual machine; ``jit`` decides). ``"casadi-jit"`` is the reference loop over
        CasADi's compiled step; all three give the same numbers.
    """
    B, K, n = noise.shape
    S = stage_ref.shape[1]
    work = B * K * S
    plant = PlantInputs() if plant is None else plant
    flags = plant.flags
    if backend is not None and backend not in BACKENDS:
        raise DynshapeError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend is None:
        use_jit = _use_jit(jit, work, robot, law.kind, flags, digital is not None)
    else:
        use_jit = backend != "casadi"
    kernel = None
    if use_jit and backend != "casadi-jit":
        try:
            kernel = _run_kernel(robot, law.kind, digital is not None, flags)
        except Exception:  # noqa: BLE001 - a broken compiler set-up only costs speed
            if jit or backend == "simd":
                raise
        if kernel is None and backend == "simd":
            raise DynshapeError("backend 'simd' needs a C compiler and a private cache directory")
    extra = [np.ascontiguousarray(a, dtype=float) for a in plant.arrays()]
    lim = robot.torque_limits if law.saturate else np.full(n, np.inf)
    fixed = [np.array(law.kp, dtype=float), np.array(law.kd, dtype=float),
             np.where(np.isfinite(lim), lim, 1e300).astype(float)]
    x0 = np.ascontiguousarray(x0, dtype=float)
    h_all = np.diff(t) / S
    if kernel is not None:
        q, positions, x_end, saturated = _run_simd(kernel, robot, x0, noise, stage_ref, h_all, fixed, extra,
                                                   digital, _show_progress(progress, work), desc)
        backend = "simd"
    else:
        q, positions, x_end, saturated, use_jit = _run_casadi(robot, law, flags, use_jit,
                                                            bool(jit) or backend == "casadi-jit", x0, noise,
                                                            stage_ref, h_all, fixed, extra, digital,
                                                            _show_progress(progress, work), desc)
        backend = "casadi-jit" if use_jit else "casadi"
    finite = np.all(np.isfinite(x_end), axis=1)
    if not np.all(finite):
        raise DynshapeError(f"numerical failure: the simulation diverged (non-finite state) in trial "
                            f"{int(np.flatnonzero(~finite)[0])}")
    samples = -(-K * S // digital.every) if digital is not None else 0  # the controller's samples
    fraction = saturated / (4.0 * K * S) if digital is None else saturated / max(samples, 1)
    return Run(q=q, p=positions, x_end=x_end, saturated=fraction, backend=backend)


# Trials per call of the run kernel when a progress bar is shown.
_PROGRESS_TRIALS = 64


def _run_simd(kernel, robot: Robot, x0: np.ndarray, noise: np.ndarray, stage_ref: np.ndarray, h_all: np.ndarray,
              fixed: list[np.ndarray], extra: list[np.ndarray], digital: Digital | None, progress: bool, desc: str):
    """The run in the SIMD kernel: joint positions (B, K + 1, n), tool positions (B, K + 1, m),
    final states (B, 2n), saturation sums (B, n)."""
    B, K, n = noise.shape
    q = np.empty((B, K + 1, n))
    positions = np.empty((B, K + 1, robot.m))
    x_end, saturated = np.empty((B, 2 * n)), np.empty((B, n))
    q[:, 0] = x0[:n]
    positions[:, 0] = tool_positions(robot, x0[None, :n])[0]
    noise = np.ascontiguousarray(noise, dtype=float)
    stage_ref = np.ascontiguousarray(stage_ref, dtype=float)
    every, delay = (1, 0) if digital is None else (digital.every, digital.delay)
    chunks = [range(0, B)]
    if progress:
        from tqdm.auto import tqdm

        chunks = tqdm([range(b, min(b + _PROGRESS_TRIALS, B)) for b in range(0, B, _PROGRESS_TRIALS)],
                      desc=desc, unit="block", leave=False, file=sys.stderr)
    for trials in chunks:
        kernel(trials, x0, noise, stage_ref, h_all, *fixed, extra, every, delay, q, positions, x_end, saturated)
    return q, positions, x_end, saturated


def _run_casadi(robot: Robot, law: ControlLaw, flags: tuple, use_jit: bool, strict: bool, x0: np.ndarray,
                noise: np.ndarray,
                stage_ref: np.ndarray, h_all: np.ndarray, fixed: list[np.ndarray], extra: list[np.ndarray],
                digital: Digital | None, progress: bool, desc: str):
    """The reference: a Python loop over the periods, one call of the CasADi step (mapped over
    the batch) per RK4 step. Returns as :func:`_run_simd`, and whether the step is compiled."""
    B, K, n = noise.shape
    S = stage_ref.shape[1]

    def make(jit_: bool) -> ca.Function:
        return _plant_step(robot, jit_, flags) if digital is not None else _rk4_step(robot, law.kind, jit_, flags)

    try:
        step = make(use_jit)
    except Exception:  # noqa: BLE001 - a broken compiler set-up only costs speed
        if strict:
            raise
        use_jit, step = False, make(False)
    # CasADi matrices are column-major: a C-ordered (B, k) array is the (k, B) matrix it expects.
    # The buffers pass raw bytes: every array must be float64 and C-contiguous.
    X = np.empty((B, 2 * n))
    X[:] = x0
    X_next = np.empty_like(X)
    P = np.empty((B, robot.m))
    D = np.empty((B, n))
    h = np.empty(1)
    ref = [np.empty(4 * n) for _ in range(3)]
    SAT = np.empty((B, n))
    if digital is None:
        args, results = [X, *ref, D, h, *fixed, *extra], (X_next, P, SAT)
    else:
        U, U_new = np.empty((B, n)), np.empty((B, n))
        args, results = [X, U, D, h, *extra], (X_next, P)
        cbuf, control = _buffers(_controller(robot, law.kind), B, [1, 2, 3, 4])
        for i, arg in enumerate([X, ref[0], *fixed]):
            cbuf.set_arg(i, memoryview(arg))
        for i, res in enumerate((U_new, SAT)):
            cbuf.set_res(i, memoryview(res))
        pending: list[np.ndarray] = []
    # Reference, step length, gains and limits are shared by the whole batch (not mapped).
    buf, evaluate = _buffers(step, B, [1, 2, 3, 5, 6, 7, 8] if digital is None else [3])
    for i, arg in enumerate(args):
        buf.set_arg(i, memoryview(arg))
    for i, res in enumerate(results):
        buf.set_res(i, memoryview(res))

    # Time-major buffers: each period writes one contiguous block (trial-major strides would
    # touch one cache line per trial per period); returned as transposed views.
    states = np.empty((K + 1, B, 2 * n))
    positions = np.empty((K + 1, B, robot.m))
    saturated = np.zeros((B, n))
    states[0] = X
    positions[0] = tool_positions(robot, x0[None, :n])[0]
    steps = range(K)
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc=desc, unit="period", leave=False, file=sys.stderr)
    for k in steps:
        D[:] = noise[:, k]
        h[0] = h_all[k]
        for s in range(S):
            if digital is None:
                for j in range(3):
                    ref[j][:] = stage_ref[k, s, j]
            elif (k * S + s) % digital.every == 0:
                ref[0][:] = stage_ref[k, s, 0]
                control()
                saturated += SAT
                pending.append(U_new.copy())
                # The torque sampled `delay` periods ago is applied now; until then the first one.
                U[:] = pending.pop(0) if len(pending) > digital.delay else pending[0]
            evaluate()
            X[:] = X_next
            if digital is None:
                saturated += SAT
        states[k + 1] = X
        positions[k + 1] = P
    return (states[..., :n].transpose(1, 0, 2), np.ascontiguousarray(positions.transpose(1, 0, 2)), states[-1].copy(),
            saturated, use_jit)


def tool_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool positions for joint positions ``q`` (..., n) via the CasADi mirror, m (..., m)."""
    flat = q.reshape(-1, robot.n)
    p = robot.symbolic.position.map(flat.shape[0])(flat.T).full().T
    return p.reshape(*q.shape[:-1], robot.m)


