"""The closed-loop measure: the stationary tool-error covariance of the arm held by its controller.

At a posture ``q`` held still by a tracking controller (:mod:`dynshape.model.control`), the error
``dx = [dq; dqd]`` under white-noise torques of intensity ``S = variance * period`` (N^2 m^2 s)
settles to the covariance ``P`` of ``A P + P A^T + B S B^T = 0`` with::

    PD:               A = [[0, I], [-M^-1 (Kp + G), -M^-1 Kd]]     (G = dg/dq)
    computed torque:  A = [[0, I], [-Kp, -Kd]]
    B = [0; M^-1]

and the tool error ``J dq`` has covariance ``J P_qq J^T``: its across-path part (the plane normal
to the path) is what the planner wants small. Unlike the paper's ``N`` it is unit consistent and
well posed with gravity, and it accounts for the controller. Open loop there is no stationary
covariance (``A`` is not Hurwitz): the finite-horizon Gramian (:mod:`.gramian`) is the measure.

:func:`stationary_covariance` is the numeric reference (``scipy.linalg.solve_continuous_lyapunov``);
:func:`stationary_covariance_function` its smooth CasADi counterpart, from an exact reduction of
the Lyapunov equation to ``n^2`` unknowns (module function docstring).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
from scipy.linalg import expm, solve_continuous_lyapunov, solve_discrete_lyapunov

from dynshape.errors import DynshapeError
from dynshape.measure.numeric import normal_basis
from dynshape.model.control import ControlLaw
from dynshape.model.robot import Robot
from dynshape.model.casadi_robot import cholesky_solve

__all__ = ["ClosedLoopMeasure", "rest_matrices", "stationary_covariance", "closed_loop_measure",
           "stationary_covariance_function", "feedback_gain", "sampled_transition", "sampled_rest_matrices",
           "sampled_stationary_covariance"]


def rest_matrices(robot: Robot, q, law: ControlLaw) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop ``(A, B)`` of the arm held still at ``q`` (n,) by ``law``, (2n, 2n) and (2n, n)."""
    q = np.asarray(q, dtype=float).reshape(-1)
    n = robot.n
    M = robot.mass_matrix(q)
    Minv = np.linalg.solve(M, np.eye(n))
    if law.kind == "pd":
        Ka, Da = Minv @ (np.diag(law.kp) + robot.gravity_derivative(q)), Minv @ np.diag(law.kd)
    elif law.kind == "computed-torque":
        Ka, Da = np.diag(law.kp), np.diag(law.kd)
    else:
        raise DynshapeError("an open-loop arm has no stationary covariance (A is not Hurwitz): "
                            "use a tracking controller, or the finite-horizon Gramian")
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Ka, -Da]])
    return A, np.vstack([np.zeros((n, n)), Minv])


def stationary_covariance(robot: Robot, q, law: ControlLaw, intensity) -> np.ndarray:
    """``P`` (2n, 2n) of ``A P + P A^T + B S B^T = 0`` at ``q``; ``S = diag(intensity)`` (N^2 m^2 s).

    Raises
    ------
    DynshapeError
        Open loop, or a closed loop that is not asymptotically stable at ``q`` (e.g. gravity
        stiffer than the position gains).
    """
    A, B = rest_matrices(robot, q, law)
    if np.max(np.linalg.eigvals(A).real) >= 0:
        raise DynshapeError("the closed loop is not asymptotically stable at this posture: no stationary "
                            "covariance (raise the gains)")
    s = np.broadcast_to(np.asarray(intensity, float), (robot.n,))
    P = solve_continuous_lyapunov(A, -(B * s) @ B.T)
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class ClosedLoopMeasure:
    """The stationary closed-loop tool-error covariance at a posture, next to :class:`Sensitivity`.

    Attributes
    ----------
    q : ndarray (n,)
    P : ndarray (2n, 2n)
        State covariance, rad^2 (rad^2/s, rad^2/s^2).
    tool_cov : ndarray (m, m)
        ``J P_qq J^T``, m^2.
    """

    q: np.ndarray
    P: np.ndarray
    tool_cov: np.ndarray

    @property
    def principal_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Directions (m, m) as columns and standard deviations (m,), m, descending."""
        w, V = np.linalg.eigh(self.tool_cov)
        return V[:, ::-1], np.sqrt(np.clip(w[::-1], 0.0, None))

    def across_std(self, tangent: np.ndarray) -> float:
        """Standard deviation of the tool error across ``tangent`` (the normal plane), m."""
        Nb = normal_basis(tangent)
        return float(np.sqrt(max(np.trace(Nb.T @ self.tool_cov @ Nb), 0.0)))

    def along_std(self, tangent: np.ndarray) -> float:
        """Standard deviation of the tool error along ``tangent``, m."""
        t = np.asarray(tangent, float) / np.linalg.norm(tangent)
        return float(np.sqrt(max(t @ self.tool_cov @ t, 0.0)))


# --- the sampled loop: a digital controller holding its torque for one period ---------------------
#
# With the controller sampling every T seconds and the plant holding the torque (zero-order hold),
# the linearized error ``dx`` obeys, period to period, ``dx_{k+1} = Phi dx_k + Gamma du_k`` with
# ``[[Phi, Gamma], [0, I]] = expm([[A_p, B_p], [0, 0]] T)`` (``A_p`` the plant with the torque held,
# ``B_p = [0; M^-1]``) and ``du_k = K dx_{k-delay}``. With a delay the state is augmented by the
# commands still in the pipeline. The loop is stable where the spectral radius of that transition
# matrix is below 1: a continuous loop stable at every posture can be unstable sampled, where a
# light inertia direction makes ``M^-1 Kd T`` large.

def feedback_gain(robot: Robot, q, qd, qdd, law: ControlLaw) -> np.ndarray:
    """``K = d tau / d [q; qd]`` of the controller's command at the reference, (n, 2n).

    PD: ``[-Kp, -Kd]``; computed torque: the state dependence of
    ``M(q) (qdd_ref + Kp e + Kd e') + h(q, qd)`` at ``e = 0`` (Pinocchio's RNEA derivatives);
    open loop: zero.
    """
    n = robot.n
    if law.kind == "pd":
        return np.hstack([-np.diag(law.kp), -np.diag(law.kd)])
    if law.kind == "none":
        return np.zeros((n, 2 * n))
    model, data = robot.model, robot.model.createData()
    dq, dv, _ = pin.computeRNEADerivatives(model, data, np.asarray(q, float), np.asarray(qd, float),
                                           np.asarray(qdd, float))
    M = np.array(data.M)
    M = np.triu(M) + np.triu(M, 1).T
    return np.hstack([np.array(dq) - M @ np.diag(law.kp), np.array(dv) - M @ np.diag(law.kd)])


def sampled_transition(A_p: np.ndarray, B_p: np.ndarray, K: np.ndarray, period: float,
                       delay: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """One controller period of the linearized sampled loop: ``(F, E)``.

    ``F`` ((2n + delay n) square) maps the augmented state ``[dx_k; du_{k-1}; ...; du_{k-delay}]``
    (commands computed but not yet applied) to the next one; ``E`` (same rows, n) the held input
    of one period, ``Gamma`` in the ``dx`` rows (a torque disturbance held over the period).
    ``A_p`` (2n, 2n), ``B_p`` (2n, n): the plant's linearization with the torque held;
    ``K`` (n, 2n): :func:`feedback_gain`; ``period``: ``1 / rate_hz``, s.
    """
    N, n = B_p.shape
    aug = np.zeros((N + n, N + n))
    aug[:N, :N], aug[:N, N:] = A_p, B_p
    e = expm(aug * float(period))
    Phi, Gamma = e[:N, :N], e[:N, N:]
    size = N + delay * n
    F = np.zeros((size, size))
    if delay == 0:
        F[:N, :N] = Phi + Gamma @ K
    else:
        F[:N, :N] = Phi
        F[:N, size - n:] = Gamma          # the oldest command is applied now
        F[N:N + n, :N] = K                # the command computed now enters the pipeline
        for i in range(1, delay):
            F[N + i * n:N + (i + 1) * n, N + (i - 1) * n:N + i * n] = np.eye(n)
    E = np.zeros((size, n))
    E[:N] = Gamma
    return F, E


def sampled_rest_matrices(robot: Robot, q, law: ControlLaw, period: float, delay: int = 0):
    """:func:`sampled_transition` of the arm held still at ``q`` by ``law`` sampled every ``period``."""
    q = np.asarray(q, dtype=float).reshape(-1)
    n = robot.n
    Minv = np.linalg.solve(robot.mass_matrix(q), np.eye(n))
    # Held torque at rest: only gravity's stiffness acts on the plant (velocity terms vanish at qd = 0).
    A_p = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ robot.gravity_derivative(q), np.zeros((n, n))]])
    B_p = np.vstack([np.zeros((n, n)), Minv])
    zero = np.zeros(n)
    return sampled_transition(A_p, B_p, feedback_gain(robot, q, zero, zero, law), period, delay)


def sampled_stationary_covariance(robot: Robot, q, law: ControlLaw, intensity, period: float,
                                  delay: int = 0) -> np.ndarray:
    """Stationary ``P`` (2n, 2n) of the sampled loop at ``q``, white-noise intensity ``S`` (N^2 m^2 s).

    The noise is taken as held over each controller period with variance ``S / period`` (the
    same intensity as the continuous measure): ``P = F P F^T + E (S / T) E^T`` (discrete
    Lyapunov), its ``dx`` block returned. As ``period -> 0`` it tends to
    :func:`stationary_covariance`.

    Raises
    ------
    DynshapeError
        Open loop, or a sampled loop that is not stable at ``q`` (spectral radius >= 1).
    """
    if not law.closed_loop:
        raise DynshapeError("an open-loop arm has no stationary covariance: use a tracking controller")
    F, E = sampled_rest_matrices(robot, q, law, period, delay)
    rho = float(np.max(np.abs(np.linalg.eigvals(F))))
    if rho >= 1.0:
        raise DynshapeError(f"the sampled closed loop is unstable at this posture (spectral radius {rho:.4g} "
                            f"at rate_hz = {1.0 / period:g}): no stationary covariance")
    s = np.broadcast_to(np.asarray(intensity, float), (robot.n,)) / float(period)
    P = solve_discrete_lyapunov(F, (E * s) @ E.T)
    N = 2 * robot.n
    return 0.5 * (P[:N, :N] + P[:N, :N].T)


def closed_loop_measure(robot: Robot, q, law: ControlLaw, intensity, period: float | None = None,
                        delay: int = 0) -> ClosedLoopMeasure:
    """The stationary closed-loop measure of ``robot`` held at ``q`` by ``law`` (numeric);
    with a controller ``period`` (``1 / rate_hz``, s) the sampled loop's (and its ``delay``)."""
    q = np.asarray(q, dtype=float).reshape(-1)
    P = (stationary_covariance(robot, q, law, intensity) if period is None
         else sampled_stationary_covariance(robot, q, law, intensity, period, delay))
    J = robot.jacobian(q)
    return ClosedLoopMeasure(q=q, P=P, tool_cov=J @ P[:robot.n, :robot.n] @ J.T)


def _index(n: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    lower = [(i, j) for j in range(n) for i in range(j, n)]  # X: diagonal and below
    strict = [(i, j) for j in range(n) for i in range(j + 1, n)]  # Y: strictly below
    return lower, strict


def _numeric_form(robot: Robot, kind: str, linsol: str, fname: str, names: tuple) -> ca.Function:
    """The reduced system with its posture-dependent matrices computed numerically (MX).

    ``Ka``, ``Da`` and ``W`` come from one pivoted numeric solve with ``M`` instead of a symbolic
    Cholesky factor inside an SX graph: the small SX function left (the operator ``L`` as a
    function of ``Ka`` and ``Da``) builds in a small fraction of the symbolic form's time for
    7 joints (the first covariance roadmap of a process paid it), and evaluates no slower.
    """
    n, sym = robot.n, robot.symbolic
    Ks, Dsx = ca.SX.sym("Ka", n, n), ca.SX.sym("Da", n, n)
    lower, strict = _index(n)
    z = ca.SX.sym("z", len(lower) + len(strict))
    X, Y = _xy(z, n, lower, strict)
    E1 = Ks @ X @ Dsx.T + Dsx @ X @ Ks.T + Ks @ Y - Y @ Ks.T
    E2 = X @ Ks.T - Ks @ X + Y @ Dsx.T + Dsx @ Y
    res = ca.vertcat(*[E1[i, j] for (i, j) in lower], *[E2[i, j] for (i, j) in strict])
    # The residual is L z - [lower(W); 0]; L depends on (Ka, Da) only.
    operator = ca.Function("reduced_operator", [Ks, Dsx], [ca.jacobian(res, z)], {"cse": True})
    Zs = X @ Ks.T + Y @ Dsx.T
    P = ca.vertcat(ca.horzcat(X, Y), ca.horzcat(Y.T, 0.5 * (Zs + Zs.T)))
    assemble = ca.Function("assemble", [z, Ks, Dsx], [P], {"cse": True})
    q, kp, kd, s = (ca.MX.sym(nm, n) for nm in ("q", "kp", "kd", "s"))
    M = sym.mass_matrix(q)
    Minv = ca.solve(M, ca.DM.eye(n), linsol)
    if kind == "pd":
        Ka, Da = Minv @ (ca.diag(kp) + sym.gravity_derivative(q)), Minv @ ca.diag(kd)
    else:
        Ka, Da = ca.diag(kp), ca.diag(kd)
    W = Minv @ ca.diag(s) @ Minv.T
    rhs = ca.vertcat(*[W[i, j] for (i, j) in lower], ca.MX(len(strict), 1))
    # A pivoted numeric solve is accurate to rounding (1e-13 against scipy on 7 joints): no
    # refinement, which would double the factorizations and their derivatives.
    zm = ca.solve(operator(Ka, Da), rhs, linsol)
    Pm = assemble(zm, Ka, Da)
    return ca.Function(fname, [q, kp, kd, s], [Pm, Pm[:n, :n]], *names)


def _xy(z, n: int, lower: list, strict: list):
    """``(X, Y)`` (n, n) SX, symmetric and skew, from the unknowns ``z``."""
    X, Y = ca.SX.zeros(n, n), ca.SX.zeros(n, n)
    for k, (i, j) in enumerate(lower):
        X[i, j] = X[j, i] = z[k]
    for k, (i, j) in enumerate(strict):
        Y[i, j] = z[len(lower) + k]
        Y[j, i] = -z[len(lower) + k]
    return X, Y


def stationary_covariance_function(robot: Robot, kind: str, linsol: str | None = None) -> ca.Function:
    """Smooth CasADi stationary covariance: ``(q, kp, kd, s) -> (P, X)``, built once per robot.

    ``q`` (n,) posture; ``kp``, ``kd`` (n,) gains; ``s`` (n,) noise intensity, N^2 m^2 s. Outputs
    ``P`` (2n, 2n) and its position block ``X = P_qq`` (n, n), rad^2.

    Exact reduced formulation. With ``A = [[0, I], [-Ka, -Da]]`` and ``B S B^T = [[0, 0], [0, W]]``,
    ``W = M^-1 S M^-1``, write ``P = [[X, Y], [Y^T, Z]]``. The blocks of the Lyapunov equation give
    (1,1) ``Y + Y^T = 0`` (Y skew), (1,2) ``Z = X Ka^T + Y Da^T``, and, with Z eliminated, two
    equations in ``X`` (symmetric) and ``Y`` (skew) only::

        Ka X Da^T + Da X Ka^T + Ka Y - Y Ka^T = W          (symmetric: n(n+1)/2 equations)
        X Ka^T - Ka X + Y Da^T + Da Y = 0                  (skew, Z = Z^T: n(n-1)/2 equations)

    an ``n^2 x n^2`` linear system (9 for n = 3, 49 for n = 7) instead of ``(2n)^2`` for the
    Kronecker form ``(I kron A + A kron I) vec P = -vec(B S B^T)``. It is non-singular exactly when
    no two eigenvalues of ``A`` sum to zero, e.g. whenever the closed loop is stable. One step of
    iterative refinement follows the symbolic solve (unpivoted, it loses ~3 digits near
    instability; refined, it agrees with scipy to ~1e-13); the pivoted numeric solve of a plugin
    needs none.

    Parameters
    ----------
    kind : {"pd", "computed-torque"}
    linsol : str, optional
        ``None``: one SX graph with CasADi's symbolic ``solve`` (for SX programs; ~2e3 nodes for
        n = 3, ~2.5e5 for n = 7). A linear-solver plugin (``"lapacklu"``, ``"qr"``...): an MX
        function solving ``M`` and the ``n^2`` system numerically, differentiated through the
        solver (a small graph for 7 joints; MX programs only; :func:`_numeric_form`).
    """
    if kind not in ("pd", "computed-torque"):
        raise DynshapeError("an open-loop arm has no stationary covariance")

    def build() -> ca.Function:
        n = robot.n
        names = (["q", "kp", "kd", "s"], ["P", "X"])
        fname = "stationary_" + kind.replace("-", "_")
        if linsol is not None:
            return _numeric_form(robot, kind, linsol, fname, names)
        sym = robot.symbolic
        q, kp, kd, s = (ca.SX.sym(nm, n) for nm in ("q", "kp", "kd", "s"))
        M = sym.mass_matrix(q)
        if kind == "pd":
            Ka = cholesky_solve(M, ca.diag(kp) + sym.gravity_derivative(q))
            Da = cholesky_solve(M, ca.diag(kd))
        else:
            Ka, Da = ca.diag(kp), ca.diag(kd)
        Minv = cholesky_solve(M, ca.SX.eye(n))
        W = Minv @ ca.diag(s) @ Minv
        lower, strict = _index(n)
        z = ca.SX.sym("z", len(lower) + len(strict))
        X, Y = _xy(z, n, lower, strict)
        E1 = Ka @ X @ Da.T + Da @ X @ Ka.T + Ka @ Y - Y @ Ka.T - W
        E2 = X @ Ka.T - Ka @ X + Y @ Da.T + Da @ Y
        res = ca.vertcat(*[E1[i, j] for (i, j) in lower], *[E2[i, j] for (i, j) in strict])
        L = ca.jacobian(res, z)  # the residual is affine in z: res = L z + r0
        r0 = ca.substitute(res, z, ca.SX.zeros(z.shape[0]))
        Zs = X @ Ka.T + Y @ Da.T
        P = ca.vertcat(ca.horzcat(X, Y), ca.horzcat(Y.T, 0.5 * (Zs + Zs.T)))
        zs = ca.solve(L, -r0)
        zs = zs + ca.solve(L, -r0 - L @ zs)
        Ps = ca.substitute(P, z, zs)
        return ca.Function(fname, [q, kp, kd, s], [Ps, Ps[:n, :n]], *names, {"cse": True})

    return robot.cached(("stationary_covariance", kind, linsol), build)
