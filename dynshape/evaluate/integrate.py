"""Fixed-step RK4 over all Monte Carlo trials at once, with the CasADi mirror's dynamics.

The disturbance is a sequence of samples, each held constant for one period ``h``; every period is
integrated with ``substeps`` RK4 steps of ``h / substeps`` (default 1: the step equals the
period), so the noise is constant over every step and the integrator never straddles a jump of
the input. The nominal torque is evaluated at the RK4 stage times (step start, midpoint, end).
When the duration is not a multiple of ``h`` the last period is shortened to end at the duration.

The forward dynamics are the CasADi mirror ``robot.symbolic.forward_dynamics`` (checked against
Pinocchio's ABA to 1e-12): one RK4 step is a ``casadi.Function`` mapped over all trials, so each
time step costs one call for the whole batch. Long runs compile the step to C (CasADi's JIT, into
the per-user cache directory, :mod:`dynshape.cache`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.cache import compiler, jit_options
from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot

__all__ = ["integrate", "stage_times", "tool_positions", "Run"]

# trials x RK4 steps above which a progress bar is shown (when stderr is a terminal).
_PROGRESS_WORK = 200_000

# trials x RK4 steps above which the RK4 step is compiled to C (CasADi JIT, ~0.2-0.5 s once per
# robot, then ~4x faster than CasADi's virtual machine).
_JIT_WORK = 100_000


def stage_times(t: np.ndarray, substeps: int) -> np.ndarray:
    """RK4 stage times: (K, substeps, 3) = start, midpoint and end of every step, s."""
    frac = np.arange(substeps + 1) / substeps
    edges = t[:-1, None] + np.diff(t)[:, None] * frac  # (K, S + 1)
    start, end = edges[:, :-1], edges[:, 1:]
    return np.stack([start, 0.5 * (start + end), end], axis=-1)



def _rk4_step(robot: Robot, jit: bool) -> ca.Function:
    """``(x, tau0, tau_mid, tau1, d, h) -> (x(t + h), p(t + h))``: one RK4 step of ``x = [q; v]``.

    ``p`` is the tool position at the new state. Built once per robot (and per ``jit``).
    """
    return robot.cached(("rk4_step", bool(jit)), lambda: _build_rk4_step(robot, jit))


def _build_rk4_step(robot: Robot, jit: bool) -> ca.Function:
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
    opts = {"cse": True, **(jit_options() if jit else {})}
    return ca.Function("rk4_step", [x, tau0, tau_mid, tau1, d, h], [x_next, sym.position(x_next[:n])],
                       ["x", "tau0", "tau_mid", "tau1", "d", "h"], ["x_next", "p"], opts)


def _use_jit(jit: bool | None, work: int) -> bool:
    if jit is None:
        return work >= _JIT_WORK and compiler() is not None
    if jit and compiler() is None:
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
    backend: str


def integrate(robot: Robot, x0: np.ndarray, t: np.ndarray, stage_tau: np.ndarray,
               noise: np.ndarray, progress=None, jit: bool | None = None,
               desc: str = "simulate") -> Run:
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
                tau[j][:] = stage_tau[k, s, j]
            evaluate()
            X[:] = X_next
        states[:, k + 1] = X
        positions[:, k + 1] = P
    finite = np.all(np.isfinite(states[:, -1]), axis=1)
    if not np.all(finite):
        raise DynshapeError(f"simulation diverged (non-finite state) in trial {int(np.flatnonzero(~finite)[0])}")
    return Run(q=states[..., :n], v=states[..., n:], p=positions,
                backend="casadi-jit" if use_jit else "casadi")



def tool_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Tool positions for joint positions ``q`` (..., n) via the CasADi mirror, m (..., m)."""
    flat = q.reshape(-1, robot.n)
    p = robot.symbolic.position.map(flat.shape[0])(flat.T).full().T
    return p.reshape(*q.shape[:-1], robot.m)


