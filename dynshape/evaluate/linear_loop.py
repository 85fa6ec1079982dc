"""The linearized closed loop stepped along a plan: transitions, a digital controller's hold and
the mean runs of the drawn coefficients.

:func:`rk4_transition` is RK4 of ``dx' = A(t) dx + B(t) d`` with ``d`` held (the Monte Carlo's
own integrator), :func:`lyapunov_recursion` the covariance it carries, :class:`Hold` and
:func:`sample_map` a digital controller's sample-and-hold on the substep grid, and
:func:`propagate_runs` the mean error of one run per drawn coefficient vector, with the dry
friction statistically linearized about each run's mean motion. :func:`dynshape.predict`
assembles them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.coefficients import dry_friction
from dynshape.model.control import FRICTION_IMPEDANCE, FRICTION_IMPEDANCE_MAX, FRICTION_TIMECONST

__all__ = ["rk4_transition", "lyapunov_recursion", "Hold", "sample_map", "propagate_runs"]

# Joint error (rad) past which the propagated loop has diverged (an unstable sampled loop).
_DIVERGED_RAD = 1e3
# Gauss-Seidel sweeps of the dry friction's box QP per noise period (warm-started).
_SWEEPS = 1


def rk4_transition(A: np.ndarray, B: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RK4 step of ``dx' = A(t) dx + B(t) d`` with ``d`` held: ``(Phi, Gamma)``, batched.

    ``A`` (3, N, k, k) and ``B`` (3, N, k, n) at each step's start, midpoint and end; ``h`` (N,),
    s. The held input is an extra state with zero derivative, so only the top ``k`` rows of the
    augmented stage matrices are non-zero, ``K_i = [A_i, B_i] + c A_i K_{i-1}``, and
    ``[Phi, Gamma] = [I, 0] + h/6 (K_1 + 2 K_2 + 2 K_3 + K_4)``. Shapes (N, k, k), (N, k, n).
    """
    k = A.shape[-1]
    hh = h[:, None, None]
    AB = np.concatenate([A, B], axis=-1)  # (3, N, k, k + n)
    K1 = AB[0]
    K2 = AB[1] + 0.5 * hh * (A[1] @ K1)
    K3 = AB[1] + 0.5 * hh * (A[1] @ K2)
    K4 = AB[2] + hh * (A[2] @ K3)
    top = (hh / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
    top[:, :, :k] += np.eye(k)
    return top[:, :, :k], top[:, :, k:]


def lyapunov_recursion(Phi: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """All ``P_k`` of ``P_{k+1} = Phi_k P_k Phi_k^T + Q_k``, ``P_0 = 0``, shape (K + 1, r, r).

    A plain loop of two small products per step (a few ms for K = 1200): measured faster than a
    prefix scan of the associative maps in batched numpy and than a compiled CasADi accumulation.
    """
    K, r = Phi.shape[0], Phi.shape[1]
    P = np.zeros((K + 1, r, r))
    for k in range(K):
        P[k + 1] = Phi[k] @ P[k] @ Phi[k].T + Q[k]
    return 0.5 * (P + np.swapaxes(P, 1, 2))


@dataclass(frozen=True)
class Hold:
    """A digital controller on the prediction's substep grid.

    ``gain`` (N, n, 2n): the command's feedback gain at every substep's start
    (:func:`dynshape.measure.closed_loop.feedback_gain`); ``tau`` (3, N, n) the reference's
    torque at the substeps' stages; ``every`` substeps per controller period; ``delay``
    controller periods between sampling and applying a command.
    """

    gain: np.ndarray
    tau: np.ndarray
    every: int
    delay: int


def sample_map(hold: Hold, i: int, k2: int, n: int, ny: int) -> np.ndarray:
    """The controller's sample at substep ``i`` on ``[dx; applied; pipeline oldest..newest]``:
    the command computed now (``K dx``) enters the pipeline, its oldest is applied."""
    S = np.eye(ny)
    K = hold.gain[i]
    if hold.delay == 0:
        S[k2:k2 + n] = 0.0
        S[k2:k2 + n, :k2] = K
        return S
    S[k2:] = 0.0
    S[k2:k2 + n, k2 + n:k2 + 2 * n] = np.eye(n)  # applied <- oldest
    for j in range(1, hold.delay):
        S[k2 + j * n:k2 + (j + 1) * n, k2 + (j + 1) * n:k2 + (j + 2) * n] = np.eye(n)
    S[ny - n:, :k2] = K
    return S


def propagate_runs(A3: np.ndarray, B3: np.ndarray, h: np.ndarray, S: int, ref0: np.ndarray, G3: np.ndarray,
               theta: np.ndarray, viscous: np.ndarray | None, coulomb: np.ndarray | None, variance: np.ndarray,
               minv0: np.ndarray | None, hold: Hold | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean errors and noise covariances along the plan, one run per coefficient vector.

    The error ``dx`` about the reference obeys ``dx' = A dx + B (tau + f)``: ``tau`` the torques
    linear in the coefficients (``G3`` (3, N, n, p) per unit at the substeps' stages; the
    viscous torque ``-b qd`` taken at the joint's mean velocity, not the reference's) and the
    noise, ``f`` the dry friction, which is not linear: a joint is held (its friction is the
    torque that holds it, whatever the level) or slides (the friction is the level). For each
    run's coefficients ``theta`` (R, p) the dry friction is statistically linearized about the
    run's *mean* motion, not the reference: at each noise period's start, for the joint state's
    noise spread there (:func:`dry_friction`), its mean torque and its held fraction, whose
    slope acts through the joint's velocity and through the acceleration the other torques give
    it (a held joint absorbs the fraction ``d`` of them, the noise's too); the period is then
    stepped with that law frozen. So a joint the reference barely moves sticks, as in the
    plant, where a linearization about the reference slides it against its full level.
    ``ref0`` (K, 4n): the reference at each period's start; ``viscous``, ``coulomb`` (n,) the
    indices of each joint's coefficients in ``theta`` (or None without friction); ``minv0`` (n,)
    the soft constraint's inertia scale (:func:`dynshape.model.control.reference_inverse_inertia`).

    With ``hold`` (a digital controller) ``A3`` is the plant's linearization with the torque
    held (the closed loop's minus ``B K``) and the command is a state: sampled every
    ``hold.every`` substeps (the feedback of the sampled error and the reference torque at the
    sample, ``hold.delay`` periods late; before the first delayed command, the one of ``t = 0``)
    and held, so the mean carries the hold's own lag; the state ``[dx; command; pipeline]`` is
    the one :func:`dynshape.measure.closed_loop.sampled_transition` steps per controller period.

    The noise covariance ``P`` is the mean coefficients' run's (the first), and its spread
    dithers every run's friction.

    Returns ``(m, P)``: (R, K + 1, 2n) and (K + 1, 2n, 2n) at the period boundaries.
    """
    N, k2, n = B3.shape[1], B3.shape[2], B3.shape[3]
    K, R = N // S, theta.shape[0]
    beta = 2.0 / (FRICTION_IMPEDANCE_MAX * FRICTION_TIMECONST)
    ny = k2 + (0 if hold is None else n * (1 + hold.delay))  # [dx; applied command; pipeline]
    m, P = np.zeros((R, k2)), np.zeros((ny, ny))
    ms, Ps = [m], [P[:k2, :k2]]
    u_app, t_app, pending = np.zeros((R, n)), 0, []
    eye = np.eye(n)
    d = FRICTION_IMPEDANCE
    f, held = np.zeros((R, n)), np.zeros((R, n))
    for k in range(K):
        sl = slice(k * S, (k + 1) * S)
        A, Bk = A3[:, sl], B3[:, sl]
        Minv, Av = Bk[0, 0, n:], A[0, 0, n:]
        tau = theta @ G3[0, k * S].T  # (R, n): the coefficients' torque at the reference
        if hold is not None:
            # The held command's error: its feedback and its reference torque's age.
            u_base, t_base = u_app, t_app
            tau = tau + u_app + (hold.tau[0, t_app] - hold.tau[0, k * S])
        L = np.zeros((R, n, k2))
        if viscous is not None:
            b = theta[:, viscous]
            tau = tau - b * m[:, n:]
            # The soft constraint's matrix (Plant): the joints' frictions are coupled through M^-1.
            Gc = Minv + np.diag((1.0 - d) / d * minv0)
            gain = beta / np.diag(Gc)
            Rw = Av / beta
            Rw[:, n:] += eye
            mu = (ref0[k, 2 * n:3 * n] + m @ Av.T + tau @ Minv.T) / beta + ref0[k, n:2 * n] + m[:, n:]
            sig = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", Rw, P[:k2, :k2], Rw)
                                     + (Minv * Minv) @ variance / beta ** 2, 0.0))[None]
            c = theta[:, coulomb]
            # Gauss-Seidel sweeps of the box QP, in the mean, from the last period's frictions.
            for _ in range(_SWEEPS):
                for j in range(n):
                    w = mu[:, j] + (f @ Gc[j] - f[:, j] * Gc[j, j]) / beta
                    f[:, j], held[:, j] = dry_friction(w, sig[:, j], gain[j], c[:, j])
            # The QP solution's slope: -G_HH^-1 on the held joints H, none on the sliding ones,
            # with the held fractions between (the square roots keep a lone joint's slope linear
            # in its fraction).
            r = np.sqrt(held)
            system = r[:, :, None] * Gc * r[:, None, :] + (1.0 - held)[:, :, None] * np.diag(np.diag(Gc))
            Dm = -r[:, :, None] * np.linalg.solve(system, np.broadcast_to(eye, system.shape)) * r[:, None, :]
            C = eye + Dm @ Minv  # (R, n, n): how the torques reach the arm through the friction
            L = beta * Dm @ Rw
            L[:, :, n:] -= C * b[:, None, :]
            tau = tau + f
        else:
            C = np.broadcast_to(eye, (R, n, n))
        # The noise covariance on the mean coefficients' run: its transitions with the friction's
        # slope frozen over the period.
        Phi_sub, Gam_sub = rk4_transition(A + Bk @ L[0], Bk @ C[0], h[sl])
        if hold is None:
            Phi, Gam = Phi_sub[0], Gam_sub[0]
            for s_ in range(1, S):
                Phi, Gam = Phi_sub[s_] @ Phi, Phi_sub[s_] @ Gam + Gam_sub[s_]
        else:
            # Each substep holds the command and the noise sample: RK4 with both held, as the
            # simulation integrates the plant (sampled_transition's exponential is its exact
            # counterpart; the substeps are far inside RK4's accuracy, the plant being slow).
            Phi, Gam = np.eye(ny), np.zeros((ny, n))
            for s_ in range(S):
                i = k * S + s_
                if i % hold.every == 0:
                    sample = sample_map(hold, i, k2, n, ny)
                    Phi, Gam = sample @ Phi, sample @ Gam
                step = np.eye(ny)
                step[:k2, :k2], step[:k2, k2:k2 + n] = Phi_sub[s_], Gam_sub[s_]
                Phi, Gam = step @ Phi, step @ Gam
                Gam[:k2] += Gam_sub[s_]
        P = Phi @ P @ Phi.T + (Gam * variance) @ Gam.T
        P = 0.5 * (P + P.T)
        # Every run's mean: RK4 of dx' = A dx + B (tau + L (dx - m)), the period's law frozen
        # (torques other than the friction reach the arm through C: a held joint absorbs them).
        x = m
        for s_ in range(S):
            i = k * S + s_
            hs = h[i]
            if hold is not None:
                if i % hold.every == 0:
                    cmd = x @ hold.gain[i].T
                    if hold.delay == 0:
                        u_app, t_app = cmd, i
                    else:
                        pending.append((cmd, i))
                        u_app, t_app = pending.pop(0) if len(pending) > hold.delay else pending[0]
                # The command's change since the period's start, and the reference torque moving
                # on while the command holds its sample's.
                change = ((u_app - u_base) + (hold.tau[0, t_app] - hold.tau[0, t_base]))[None] \
                    - (hold.tau[:, i] - hold.tau[0, k * S])[:, None, :]
                held_in = np.einsum("rij,srj->sri", C, change)
            def rate(st, y):
                extra = held_in[st] if hold is not None else 0.0
                return y @ A[st, s_].T + (tau + extra + np.einsum("rij,rj->ri", L, y - m)) @ Bk[st, s_].T

            r1 = rate(0, x)
            r2 = rate(1, x + 0.5 * hs * r1)
            r3 = rate(1, x + 0.5 * hs * r2)
            x = x + (hs / 6.0) * (r1 + 2.0 * r2 + 2.0 * r3 + rate(2, x + hs * r3))
        m = x
        if not (np.all(np.abs(m[:, :n]) < _DIVERGED_RAD) and np.all(np.diagonal(P)[:n] < _DIVERGED_RAD ** 2)):
            raise DynshapeError(f"the linearized error diverges along the plan (joint error "
                                f"above {_DIVERGED_RAD:g} rad at t = {float(np.sum(h[:(k + 1) * S])):.3g} s): "
                                f"the loop is unstable there, no prediction")
        ms.append(m), Ps.append(P[:k2, :k2])
    return np.stack(ms, axis=1), np.stack(Ps)
