"""Open-loop disturbance simulation (paper Secs. II-C and IV-A).

The arm is driven by a nominal torque plus zero-mean white-noise joint torques and integrated
with its full nonlinear forward dynamics, open loop (no feedback), as in the paper:

* :func:`simulate` runs a planned :class:`~dynshape.trajectory.Trajectory` (nominal torque from
  Pinocchio's RNEA along it) under the problem's disturbance and measures how far the tool strays
  across and along the desired path;
* :func:`simulate_at_rest` holds the arm at a posture with its static torque ``g(q)`` and collects
  the cloud of final tool displacements (the paper's Figs. 3 and 4);
* :func:`predicted_covariance` is the linearized prediction of that cloud.

Integrator
----------
Fixed-step classical Runge-Kutta (RK4). The disturbance is a sequence of samples, each held
constant for one period ``h``; every period is integrated with ``substeps`` RK4 steps of
``h / substeps`` (default 1: the step equals the period), so the noise is constant over every
step and the integrator never straddles a jump of the input. The nominal torque is evaluated at
the RK4 stage times (step start, midpoint, end). When the duration is not a multiple of ``h`` the
last period is shortened to end at the duration.

The forward dynamics are the CasADi mirror ``robot.symbolic.forward_dynamics`` (checked against
Pinocchio's ABA to 1e-12): one RK4 step is a ``casadi.Function`` mapped over all trials, so each
time step costs one call for the whole batch (the noise-free run rides along as an extra column).

Noise
-----
Trial ``i`` draws its samples from its own stream, ``SeedSequence(seed).spawn(trials)[i]``, so a
trial's noise does not depend on how many trials run, and two trajectories with the same number
of joints and duration meet the same disturbance draws for the same seed.
"""

from __future__ import annotations

import math
import shutil
import sys
import weakref
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.linalg import expm

from dynshape.errors import DynshapeError
from dynshape.task.problem import Problem
from dynshape.model.robot import Robot
from dynshape.measure.sensitivity import output_gramian, sensitivity
from dynshape.trajectory import Trajectory

__all__ = [
    "SimulationResult",
    "AtRestResult",
    "simulate",
    "simulate_at_rest",
    "predicted_covariance",
    "principal_axes",
    "noise_samples",
    "time_grid",
]

# trials x RK4 steps above which a progress bar is shown (when stderr is a terminal).
_PROGRESS_WORK = 200_000

# trials x RK4 steps above which the RK4 step is compiled to C (CasADi JIT, ~0.2-0.5 s once per
# robot, then ~4x faster than CasADi's virtual machine).
_JIT_WORK = 100_000

_STEP_FUNCTIONS: "weakref.WeakKeyDictionary[Robot, dict]" = weakref.WeakKeyDictionary()


# --- inputs -----------------------------------------------------------------------------------

def _check_trials(trials) -> int:
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise DynshapeError(f"trials must be an integer >= 1, got {trials!r}")
    return int(trials)


def _check_substeps(substeps) -> int:
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise DynshapeError(f"substeps must be an integer >= 1, got {substeps!r}")
    return int(substeps)


def _check_positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise DynshapeError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise DynshapeError(f"{name} must be a positive number, got {value!r}")
    return value


def _variance_vector(variance, n: int) -> np.ndarray:
    """Per-joint variance (n,) from a scalar or a length-n sequence, N^2 m^2."""
    v = np.asarray(variance, dtype=float)
    if v.ndim == 0:
        v = np.full(n, float(v))
    if v.shape != (n,):
        raise DynshapeError(f"variance must be a number or {n} per-joint values, got shape {v.shape}")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise DynshapeError(f"variance must be finite and >= 0, got {v.tolist()}")
    return v


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        # A fresh copy: spawn() advances the caller's sequence, which would change the draws.
        return np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size)
    if isinstance(seed, np.random.Generator):
        # Draw the root entropy from the caller's generator: reproducible for a seeded generator.
        return np.random.SeedSequence(int(seed.integers(2 ** 63)))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise DynshapeError(f"seed must be a non-negative integer or a numpy Generator, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def noise_samples(variance, steps: int, trials: int, seed=0) -> np.ndarray:
    """Held white-noise torque samples, N m, shape (trials, steps, n).

    Sample ``[i, k, j]`` acts on joint ``j`` during noise period ``k`` of trial ``i``: zero-mean
    Gaussian with variance ``variance[j]`` (N^2 m^2). Trial ``i`` uses the stream
    ``SeedSequence(seed).spawn(trials)[i]``, so its samples do not depend on ``trials``.
    """
    variance = np.asarray(variance, dtype=float).reshape(-1)
    std = np.sqrt(variance)
    children = _seed_sequence(seed).spawn(_check_trials(trials))
    out = np.empty((len(children), int(steps), variance.size))
    for i, child in enumerate(children):
        out[i] = np.random.default_rng(child).standard_normal((int(steps), variance.size))
    return out * std


def time_grid(duration: float, period: float) -> np.ndarray:
    """Noise-period boundaries from 0 to ``duration``, s (K + 1,); the last period may be short."""
    duration = _check_positive("duration", duration)
    period = _check_positive("period", period)
    # The tolerance keeps 1.2 / 0.001 = 1199.9999... at 1200 periods instead of 1201.
    steps = max(1, math.ceil(duration / period - 1e-9))
    t = np.minimum(np.arange(steps + 1) * period, duration)
    t[-1] = duration
    return t


def _stage_times(t: np.ndarray, substeps: int) -> np.ndarray:
    """RK4 stage times: (K, substeps, 3) = start, midpoint and end of every step, s."""
    frac = np.arange(substeps + 1) / substeps
    edges = t[:-1, None] + np.diff(t)[:, None] * frac  # (K, S + 1)
    start, end = edges[:, :-1], edges[:, 1:]
    return np.stack([start, 0.5 * (start + end), end], axis=-1)


# --- integration ------------------------------------------------------------------------------

def _compiler() -> str | None:
    """A C compiler for CasADi's JIT, or None."""
    for name in ("gcc", "cc", "clang"):
        if shutil.which(name):
            return name
    return None


def _rk4_step(robot: Robot, jit: bool) -> ca.Function:
    """``(x, tau0, tau_mid, tau1, d, h) -> (x(t + h), p(t + h))``: one RK4 step of ``x = [q; v]``.

    ``p`` is the tool position at the new state. Built once per robot (and per ``jit``).
    """
    cache = _STEP_FUNCTIONS.setdefault(robot, {})
    if jit in cache:
        return cache[jit]
    n = robot.n
    sym = robot.symbolic
    fd = sym.forward_dynamics
    x = ca.SX.sym("x", 2 * n)
    tau0, tau_mid, tau1 = ca.SX.sym("tau0", n), ca.SX.sym("tau_mid", n), ca.SX.sym("tau1", n)
    d = ca.SX.sym("d", n)
    h = ca.SX.sym("h")

    def f(xs, tau):
        return ca.vertcat(xs[n:], fd(xs[:n], xs[n:], tau + d))

    k1 = f(x, tau0)
    k2 = f(x + 0.5 * h * k1, tau_mid)
    k3 = f(x + 0.5 * h * k2, tau_mid)
    k4 = f(x + h * k3, tau1)
    x_next = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    opts = {"cse": True}
    if jit:
        opts.update(jit=True, compiler="shell",
                    jit_options={"compiler": _compiler(), "flags": ["-O1"], "verbose": False})
    fun = ca.Function("rk4_step", [x, tau0, tau_mid, tau1, d, h], [x_next, sym.position(x_next[:n])],
                      ["x", "tau0", "tau_mid", "tau1", "d", "h"], ["x_next", "p"], opts)
    cache[jit] = fun
    return fun


def _use_jit(jit: bool | None, work: int) -> bool:
    if jit is None:
        return work >= _JIT_WORK and _compiler() is not None
    if jit and _compiler() is None:
        raise DynshapeError("jit=True needs a C compiler (gcc, cc or clang) on PATH")
    return bool(jit)


def _show_progress(progress, work: int) -> bool:
    if progress is None:
        return work >= _PROGRESS_WORK and sys.stderr.isatty()
    return bool(progress)


@dataclass
class _Run:
    """Integrated states and tool positions at the period boundaries."""

    q: np.ndarray  # (B, K + 1, n) rad
    v: np.ndarray  # (B, K + 1, n) rad/s
    p: np.ndarray  # (B, K + 1, m) m
    backend: str


def _integrate(robot: Robot, x0: np.ndarray, t: np.ndarray, stage_tau: np.ndarray,
               noise: np.ndarray, progress=None, jit: bool | None = None,
               desc: str = "simulate") -> _Run:
    """RK4 over all trials at once.

    Parameters
    ----------
    x0 : (2n,)
        Initial state ``[q; v]`` shared by all trials.
    t : (K + 1,)
        Noise-period boundaries, s.
    stage_tau : (K, S, 3, n)
        Nominal torque at the stage times of every substep (start, midpoint, end), N m.
    noise : (B, K, n)
        Held disturbance of every trial and period, N m.
    """
    B, K, n = noise.shape
    S = stage_tau.shape[1]
    work = B * K * S
    use_jit = _use_jit(jit, work)
    try:
        step = _rk4_step(robot, use_jit)
    except Exception:  # noqa: BLE001 - a broken compiler set-up only costs speed
        if jit:
            raise
        use_jit, step = False, _rk4_step(robot, False)
    # The nominal torque and the step length are shared by the whole batch (not mapped).
    batch = step.map("rk4_batch", "serial", B, [1, 2, 3, 5], [])
    buf, evaluate = batch.buffer()
    # CasADi matrices are column-major: a C-ordered (B, k) array is the (k, B) matrix it expects.
    X = np.empty((B, 2 * n))
    X[:] = x0
    X_next = np.empty_like(X)
    P = np.empty((B, robot.m))
    tau = [np.empty(n) for _ in range(3)]
    D = np.empty((B, n))
    h = np.empty(1)
    for i, arg in enumerate([X, *tau, D, h]):
        buf.set_arg(i, memoryview(arg))
    buf.set_res(0, memoryview(X_next))
    buf.set_res(1, memoryview(P))

    states = np.empty((B, K + 1, 2 * n))
    positions = np.empty((B, K + 1, robot.m))
    states[:, 0] = X
    positions[:, 0] = _tool_positions(robot, x0[None, :n])[0]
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
                tau[j][:] = stage_tau[k, s, j]
            evaluate()
            X[:] = X_next
        states[:, k + 1] = X
        positions[:, k + 1] = P
    finite = np.all(np.isfinite(states[:, -1]), axis=1)
    if not np.all(finite):
        raise DynshapeError(f"simulation diverged (non-finite state) in trial {int(np.flatnonzero(~finite)[0])}")
    return _Run(q=states[..., :n], v=states[..., n:], p=positions,
                backend="casadi-jit" if use_jit else "casadi")


def _tool_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool positions for joint positions ``q`` (..., n) via the CasADi mirror, m (..., m)."""
    flat = q.reshape(-1, robot.n)
    p = robot.symbolic.position.map(flat.shape[0])(flat.T).full().T
    return p.reshape(*q.shape[:-1], robot.m)


# --- principal axes ---------------------------------------------------------------------------

def principal_axes(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal directions and standard deviations of a covariance (m, m), descending.

    Returns
    -------
    directions : ndarray (m, m)
        Unit eigenvectors as columns, each signed so that its largest-magnitude entry is positive.
    std : ndarray (m,)
        Square roots of the eigenvalues (m for a position covariance in m^2), descending.
    """
    cov = np.asarray(cov, dtype=float)
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    order = np.argsort(w)[::-1]
    w, V = w[order], V[:, order]
    signs = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(V.shape[1])])
    return V * signs, np.sqrt(np.clip(w, 0.0, None))


# --- trajectory simulation --------------------------------------------------------------------

def _same_robot(a: Robot, b: Robot) -> bool:
    if a is b:
        return True
    if (a.n, a.m, a.frame, a.joint_names) != (b.n, b.m, b.frame, b.joint_names):
        return False
    q = a.mid_configuration()
    return (np.allclose(a.position(q), b.position(q), atol=1e-12)
            and np.allclose(a.mass_matrix(q), b.mass_matrix(q), rtol=1e-9, atol=1e-12)
            and np.allclose(a.gravity(q), b.gravity(q), rtol=1e-9, atol=1e-12))


@dataclass(eq=False)
class SimulationResult:
    """Monte Carlo runs of a trajectory under white-noise joint torques.

    Attributes
    ----------
    t : ndarray (T,)
        Noise-period boundaries, s (T = K + 1 for K periods).
    positions : ndarray (trials, T, m)
        Tool loci (task rows of the tool frame), m.
    nominal : ndarray (T, m)
        Tool locus of the noise-free run (same integrator), m.
    desired : ndarray (T, m)
        ``problem.time_law.position(t)``, m.
    across : ndarray (trials, T)
        Distance of each tool position from the path geometry (``problem.path.project``), m.
    along : ndarray (trials, T)
        Component of ``p - desired(t)`` along the path tangent at ``desired(t)``, m (signed).
    nominal_across, nominal_along : ndarray (T,)
        The same for the noise-free run, m.
    q : ndarray (trials, T, n)
        Joint positions, rad.
    nominal_q : ndarray (T, n)
        Joint positions of the noise-free run, rad.
    torque : ndarray (T, n)
        Nominal torque at ``t`` (Pinocchio RNEA along the trajectory), N m.
    noise : ndarray (trials, K, n)
        Held disturbance samples, N m; sample k acts on ``[t[k], t[k+1])``.
    period : float
        Noise period, s.
    substeps : int
        RK4 steps per noise period.
    backend : str
        ``"casadi"`` (CasADi virtual machine) or ``"casadi-jit"`` (compiled).
    """

    t: np.ndarray
    positions: np.ndarray
    nominal: np.ndarray
    desired: np.ndarray
    across: np.ndarray
    along: np.ndarray
    nominal_across: np.ndarray
    nominal_along: np.ndarray
    q: np.ndarray
    nominal_q: np.ndarray
    torque: np.ndarray
    noise: np.ndarray = field(repr=False)
    period: float = 1e-3
    substeps: int = 1
    backend: str = "casadi"

    @property
    def trials(self) -> int:
        return int(self.positions.shape[0])

    @property
    def across_rms_m(self) -> float:
        """RMS distance from the path over all trials and times, m."""
        return float(np.sqrt(np.mean(self.across ** 2)))

    @property
    def across_max_m(self) -> float:
        """Largest distance from the path over all trials and times, m."""
        return float(np.max(self.across))

    @property
    def along_rms_m(self) -> float:
        """RMS along-path lag/lead over all trials and times, m."""
        return float(np.sqrt(np.mean(self.along ** 2)))

    @property
    def nominal_across_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.nominal_across ** 2)))

    @property
    def nominal_across_max_m(self) -> float:
        return float(np.max(self.nominal_across))

    @property
    def nominal_along_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.nominal_along ** 2)))

    @property
    def final_errors(self) -> np.ndarray:
        """Final tool error ``p(T) - desired(T)`` of every trial, m (trials, m)."""
        return self.positions[:, -1] - self.desired[-1]

    @property
    def final_error_rms_m(self) -> float:
        """RMS norm of the final tool errors, m."""
        return float(np.sqrt(np.mean(np.sum(self.final_errors ** 2, axis=1))))

    def to_dict(self, arrays: bool = False) -> dict:
        """Statistics (m) and settings; with ``arrays`` also t, desired, nominal and the loci."""
        d = {
            "trials": self.trials,
            "duration_s": float(self.t[-1]),
            "period_s": self.period,
            "steps": int(self.t.size - 1),
            "substeps": self.substeps,
            "integrator": "fixed-step RK4, open loop, noise held per period",
            "backend": self.backend,
            "across_rms_m": self.across_rms_m,
            "across_max_m": self.across_max_m,
            "along_rms_m": self.along_rms_m,
            "nominal_across_rms_m": self.nominal_across_rms_m,
            "nominal_across_max_m": self.nominal_across_max_m,
            "nominal_along_rms_m": self.nominal_along_rms_m,
            "final_error_rms_m": self.final_error_rms_m,
        }
        if arrays:
            d.update(t=self.t.tolist(), desired=self.desired.tolist(),
                     nominal=self.nominal.tolist(), positions=self.positions.tolist())
        return d


def simulate(problem: Problem, trajectory: Trajectory, trials: int | None = None, seed=0,
             progress: bool | None = None, substeps: int = 1,
             jit: bool | None = None) -> SimulationResult:
    """Run ``trajectory`` open loop under the problem's white-noise torque disturbance.

    The input torque is the nominal ``tau(t)`` of the trajectory (Pinocchio RNEA, evaluated at
    the RK4 stage times) plus held Gaussian samples of variance ``problem.disturbance.variance``
    (N^2 m^2), one per period ``problem.disturbance.period``; no feedback. Every trial starts at
    the trajectory's initial state ``(q(0), qd(0))`` and is integrated with fixed-step RK4,
    ``substeps`` steps per noise period (the noise is constant over each step).

    Parameters
    ----------
    problem : Problem
        Gives the robot, the desired path and time law, and the disturbance.
    trajectory : Trajectory
        For ``problem.robot`` and lasting ``problem.duration``.
    trials : int, optional
        Defaults to ``problem.disturbance.trials``.
    seed : int, numpy.random.Generator or numpy.random.SeedSequence
        Root of the per-trial noise streams (see :func:`noise_samples`); a Generator gives one
        draw of root entropy (reproducible when it is seeded).
    progress : bool, optional
        Progress bar on stderr; ``None`` shows it only for long runs on a terminal.
    substeps : int
        RK4 steps per noise period.
    jit : bool, optional
        Compile the RK4 step to C with CasADi's JIT (needs a C compiler); ``None`` does so for
        long runs when a compiler is found. Both evaluate the same expression graph (results
        agree to rounding, ~1e-15).

    Raises
    ------
    DynshapeError
        For ``trials < 1``, a trajectory of another robot or of another duration.
    """
    robot = problem.robot
    trials = problem.disturbance.trials if trials is None else trials
    trials = _check_trials(trials)
    substeps = _check_substeps(substeps)
    if not isinstance(trajectory, Trajectory):
        raise DynshapeError(f"trajectory must be a dynshape Trajectory, got {type(trajectory).__name__}")
    if not _same_robot(trajectory.robot, robot):
        raise DynshapeError(f"trajectory is for robot '{trajectory.robot.name}' ({trajectory.robot.n} joints) "
                            f"but the problem's robot is '{robot.name}' ({robot.n} joints)")
    if abs(trajectory.duration - problem.duration) > 1e-9 * max(1.0, problem.duration):
        raise DynshapeError(f"trajectory lasts {trajectory.duration:g} s but the problem's duration is "
                            f"{problem.duration:g} s")
    dist = problem.disturbance
    variance = _variance_vector(dist.variance, robot.n)
    t = time_grid(problem.duration, dist.period)
    K = t.size - 1

    stages = _stage_times(t, substeps)  # (K, S, 3)
    stage_tau = trajectory.torques(stages.reshape(-1)).reshape(K, substeps, 3, robot.n)
    noise = noise_samples(variance, K, trials, seed)
    x0 = np.concatenate([trajectory(0.0, 0), trajectory(0.0, 1)])
    # The noise-free run is one more column of the same batch.
    batch = np.concatenate([noise, np.zeros((1, K, robot.n))], axis=0)
    run = _integrate(robot, x0, t, stage_tau, batch, progress, jit)
    q_all, p_all = run.q, run.p  # (B + 1, T, n), (B + 1, T, m)

    law = problem.time_law
    desired = law.position(t)
    tangent = problem.path.tangent(law.s(t))
    _, dist_all = problem.path.project(p_all.reshape(-1, robot.m))
    across_all = dist_all.reshape(p_all.shape[:2])
    along_all = np.einsum("btm,tm->bt", p_all - desired, tangent)
    torque = np.concatenate([stage_tau[:, 0, 0], stage_tau[-1:, -1, 2]], axis=0)
    return SimulationResult(
        t=t, positions=p_all[:-1], nominal=p_all[-1], desired=desired,
        across=across_all[:-1], along=along_all[:-1],
        nominal_across=across_all[-1], nominal_along=along_all[-1],
        q=q_all[:-1], nominal_q=q_all[-1], torque=torque, noise=noise,
        period=dist.period, substeps=substeps, backend=run.backend,
    )


# --- at rest (Sec. II-C) ----------------------------------------------------------------------

def _weighted_gramian(robot: Robot, q: np.ndarray, horizon: float, intensity: np.ndarray) -> np.ndarray:
    """``C W_S(T) C^T`` with ``W_S = int e^(As) B S B^T e^(A^T s) ds``, S = diag(intensity)."""
    sens = sensitivity(robot, q)
    A, Bm, C = sens.A, sens.B, sens.C
    k = A.shape[0]
    H = np.zeros((2 * k, 2 * k))
    H[:k, :k] = -A
    H[:k, k:] = (Bm * intensity) @ Bm.T
    H[k:, k:] = A.T
    E = expm(H * horizon)
    W = E[k:, k:].T @ E[:k, k:]
    W = 0.5 * (W + W.T)
    return C @ W @ C.T


def predicted_covariance(robot: Robot, q, duration: float = 0.2, variance=4.0,
                         period: float = 0.001) -> np.ndarray:
    """Linearized covariance of the tool displacement after ``duration`` s at rest, m^2 (m, m).

    Held samples of variance ``s^2`` (N^2 m^2) and period ``h`` (s) approximate continuous white
    noise of intensity ``s^2 h`` (N^2 m^2 s), so the prediction is ``s^2 h C W(T) C^T`` with the
    finite-horizon output Gramian (:func:`dynshape.measure.output_gramian`); a per-joint
    variance (n,) weights the inputs, ``C W_S(T) C^T`` with ``S = diag(s^2 h)``. The held-sample
    discretization changes it by O((h / T)^2) only.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"q must have {robot.n} joint values, got {q.size}")
    duration = _check_positive("duration", duration)
    period = _check_positive("period", period)
    var = _variance_vector(variance, robot.n)
    if np.all(var == var[0]):
        return var[0] * period * output_gramian(robot, q, duration)
    return _weighted_gramian(robot, q, duration, var * period)


@dataclass(eq=False)
class AtRestResult:
    """Tool displacements of the arm disturbed at rest (paper Sec. II-C, Figs. 3-4).

    What to compare with the sensitivity measure: the cloud's covariance is predicted by the
    linearized model as ``s^2 h C W(T) C^T`` (:attr:`predicted`). When gravity does no work
    (``G = 0``, a horizontal arm) ``C W(T) C^T = (T^3 / 3) J M^-1 M^-T J^T``: its principal axis
    is ``u_max`` of ``N = [0, J M^-1, 0, ...]`` and the ratio of its principal standard deviations
    is the condition number of ``J M^-1``, i.e. of ``N``. The Monte Carlo cloud matches that up to
    sampling error and the nonlinearity of the kinematics. The latter is not small at the paper's
    settings: 4 N^2 m^2 held for 1 ms moves a light arm's tool by centimetres in 0.2 s, and the
    curvature of the tool's arcs bends the cloud and widens its minor axis (the ratio of standard
    deviations falls below the condition number, while the principal axis stays near ``u_max``);
    with a standard deviation of a few hundredths of N m the match is within sampling error. With
    gravity the Gramian weights the blocks ``J K^j M^-1`` of ``N`` by powers of ``T``, so its
    axes differ from ``N``'s.

    Attributes
    ----------
    q : ndarray (n,)
        Posture, rad.
    position : ndarray (m,)
        Tool position at rest, m.
    errors : ndarray (trials, m)
        Final tool displacement of every trial, m.
    predicted : ndarray (m, m)
        Linearized covariance (:func:`predicted_covariance`), m^2.
    duration : float
        s.
    variance : ndarray (n,)
        N^2 m^2.
    period : float
        s.
    """

    q: np.ndarray
    position: np.ndarray
    errors: np.ndarray
    predicted: np.ndarray
    duration: float
    variance: np.ndarray
    period: float

    @property
    def trials(self) -> int:
        return int(self.errors.shape[0])

    def covariance(self) -> np.ndarray:
        """Sample covariance of the displacements (about their mean), m^2 (m, m)."""
        return np.atleast_2d(np.cov(self.errors.T, ddof=1))

    def principal_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Directions (m, m) as columns and standard deviations (m,) in m, descending."""
        return principal_axes(self.covariance())

    def to_dict(self) -> dict:
        dirs, std = self.principal_axes()
        pdirs, pstd = principal_axes(self.predicted)
        return {
            "q_rad": self.q.tolist(), "position_m": self.position.tolist(),
            "trials": self.trials, "duration_s": self.duration,
            "variance": self.variance.tolist(), "period_s": self.period,
            "std_m": std.tolist(), "axes": dirs.T.tolist(),
            "predicted_std_m": pstd.tolist(), "predicted_axes": pdirs.T.tolist(),
            "errors_m": self.errors.tolist(),
        }


def simulate_at_rest(robot: Robot, q, duration: float = 0.2, trials: int = 50, variance=4.0,
                     period: float = 0.001, seed=0, progress: bool | None = None,
                     substeps: int = 1, jit: bool | None = None) -> AtRestResult:
    """Disturb the arm at rest at ``q`` for ``duration`` s and record the tool displacements.

    The arm starts at rest at ``q`` (n,, rad) and is driven by its static torque ``g(q)``
    (zero for a horizontal arm) plus held white noise of ``variance`` (scalar or (n,), N^2 m^2)
    and ``period`` (s), open loop, with the same RK4 integrator as :func:`simulate`.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"q must have {robot.n} joint values, got {q.size}")
    trials = _check_trials(trials)
    substeps = _check_substeps(substeps)
    var = _variance_vector(variance, robot.n)
    t = time_grid(duration, period)
    K = t.size - 1
    stage_tau = np.broadcast_to(robot.gravity(q), (K, substeps, 3, robot.n))
    noise = noise_samples(var, K, trials, seed)
    x0 = np.concatenate([q, np.zeros(robot.n)])
    run = _integrate(robot, x0, t, stage_tau, noise, progress, jit, desc="at rest")
    p0 = run.p[0, 0]
    errors = run.p[:, -1] - p0
    return AtRestResult(q=q, position=p0, errors=errors,
                        predicted=predicted_covariance(robot, q, t[-1], var, period),
                        duration=float(t[-1]), variance=var, period=float(period))
