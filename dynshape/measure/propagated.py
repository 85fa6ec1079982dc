"""The tool error propagated along a motion: white noise, friction and model error, to first order.

About the reference ``x_ref(t) = [q_ref; qd_ref]`` the tracking error ``dx`` obeys
``dx' = A(t) dx + B(t) (d + g(t) theta)`` (:func:`dynshape.model.control.linearization`, the
linearization :func:`dynshape.predict` uses): ``d`` white noise of intensity ``W = variance *
period`` (N^2 m^2 s), ``theta`` the drawn coefficients (joint viscous and dry friction, link mass
factors, payload) and ``g(t)`` the torque per unit coefficient along the reference. So the error
is ``dx = z(t) theta + noise response``: its mean square across the path at time ``t`` is::

    tr(Nb^T J P_qq J^T Nb) + |sum_i a_i mu_i|^2 + sum_i |a_i|^2 sigma_i^2,   a_i = Nb^T J z_i,q

(``P`` the noise covariance, ``mu_i``, ``sigma_i^2`` the draws' mean and variance). Because ``z``
and ``P`` accumulate along the motion, a plan is judged by the whole history, not posture by
posture: friction's bias and an open loop's drift are what they are at the time, not their
stationary values.

Discretization (:func:`propagated_function`): ``substeps`` implicit-midpoint (Tustin) steps per
segment of a time grid, each with ``A``, ``B`` and ``g`` at its own midpoint::

    L = I - h A / 2,   Phi = L^-1 (I + h A / 2),   z+ = Phi z + L^-1 h B g,
    P+ = Phi P Phi^T + h L^-1 B W B^T L^-T

It is A-stable (a stiff mode, as a joint held by dry friction, cannot blow up a coarse grid), its
fixed points are exact (with ``A`` frozen the recursion's stationary ``P`` solves
``A P + P A^T + B W B^T = 0`` and the forced response settles at ``-A^-1 B g``, the quasi-static
error) and its transient error is second order in ``h``. One step per segment of an optimizer's
knot grid is not enough: ``A`` (through the motion's accelerations and postures) changes within a
segment, and a plan shaped against its midpoint samples alone can look 30 % better than it is
(open loop on the paper arm); sub-steps sample the motion where the error accumulates.

Friction along the reference: viscous ``-b qd``; dry friction as the plant's held-joint law
(:class:`dynshape.model.control.Plant`), statistically linearized by the prediction's own
formula (:func:`dynshape.measure.friction.dry_friction`: its mean torque per unit level and
its mean slope, an extra damping in ``A``, for the joint velocity spread the propagated ``P`` gives
at the segment's start, widened by the segment's own velocity sweep ``qdd h``, so that a segment
carries its mean friction rather than its midpoint's; a floor on the spread keeps the noise-free
law smooth), at the mean level; the mean viscous coefficient damps the loop too. Continuous
control (a digital controller's hold is not modelled here).

For the optimizer (:meth:`Propagation.gauss_newton_function`) the mean square less its noise
part is a sum of squares of across residuals (the mean error, each coefficient's spread), whose
Jacobian along the chain is one forward sensitivity sweep.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from dynshape.measure.friction import CASADI_OPS, FRICTION_BETA, dry_friction
from dynshape.model.control import linearization, reference_inverse_inertia
from dynshape.model.robot import Robot

#: Floor of the velocity spread in the dry friction's statistical linearization, as a fraction of
#: the velocity below which a joint is held: keeps the noise-free law (a clip) smooth.
_SMOOTH = 0.1

__all__ = ["Coefficients", "PROPAGATED_PARTS", "Propagation", "propagation", "propagated_function"]

#: Rows of :func:`propagated_function`'s output, m^2 each (:data:`dynshape.evaluate.PART_NAMES`'s order).
PROPAGATED_PARTS = ("noise", "friction_bias", "friction_spread", "model_bias", "model_spread", "cross")


@dataclass(frozen=True)
class Coefficients:
    """The drawn coefficients' statistics, as the propagation needs them.

    Attributes
    ----------
    viscous_mean, viscous_var : ndarray (n,)
        Joint viscous friction, N m s/rad and its variance.
    coulomb_mean, coulomb_var : ndarray (n,)
        Joint dry friction level, N m and its variance.
    mass_var : float
        Variance of every link's mass factor (its mean is 1).
    payload_mean, payload_var : float
        Tool point mass, kg, and its variance.
    """

    viscous_mean: np.ndarray
    viscous_var: np.ndarray
    coulomb_mean: np.ndarray
    coulomb_var: np.ndarray
    mass_var: float = 0.0
    payload_mean: float = 0.0
    payload_var: float = 0.0

    @classmethod
    def none(cls, n: int) -> "Coefficients":
        z = np.zeros(n)
        return cls(z, z, z, z)


def _inputs(robot: Robot, coef: Coefficients, q, v, a, minv, sigma):
    """Torque per unit coefficient (n, p) at a reference sample, its means, variances, groups,
    and the dry friction's damping (n,). ``sigma`` (n): the joint velocities' standard deviation
    about the reference (the dry friction's statistical linearization)."""
    n = robot.n
    minv0 = reference_inverse_inertia(robot)
    cols, mean, var, group = [], [], [], []
    slope = ca.SX.zeros(n)
    for j in range(n):
        if coef.viscous_mean[j] > 0 or coef.viscous_var[j] > 0:
            g = ca.SX.zeros(n)
            g[j] = -v[j]
            cols.append(g), mean.append(coef.viscous_mean[j]), var.append(coef.viscous_var[j]), group.append("friction")
    for j in range(n):
        c = coef.coulomb_mean[j]
        if c > 0:
            g = ca.SX.zeros(n)
            shape, slope[j] = dry_friction(v[j], a[j], sigma[j], minv[j], float(minv0[j]), float(c), _SMOOTH, CASADI_OPS)
            g[j] = -shape
            cols.append(g), mean.append(c), var.append(coef.coulomb_var[j]), group.append("friction")
    if coef.mass_var > 0 or coef.payload_var > 0 or coef.payload_mean > 0:
        dyn = robot.symbolic.parametric_dynamics
        base = robot.link_parameters()
        L = base.shape[0]

        def torque(pi):
            M, bias = dyn(q, v, ca.DM(pi.ravel()))
            return M @ a + bias

        if coef.mass_var > 0:
            for link in range(L):
                pi = np.zeros_like(base)
                pi[link] = base[link]
                cols.append(-torque(pi)), mean.append(0.0), var.append(coef.mass_var), group.append("model")
        if coef.payload_var > 0 or coef.payload_mean > 0:
            frame = robot.model.frames[robot.frame_id]
            pi = np.zeros_like(base)
            pi[int(frame.parentJoint) - 1] = pin.Inertia(1.0, np.asarray(frame.placement.translation),
                                                         np.zeros((3, 3))).toDynamicParameters()
            cols.append(-torque(pi)), mean.append(coef.payload_mean), var.append(coef.payload_var)
            group.append("model")
    G = ca.horzcat(*cols) if cols else ca.SX.zeros(n, 0)
    return G, np.array(mean), np.array(var), np.array(group, dtype=str), slope


@dataclass(frozen=True)
class Propagation:
    """The propagation's per-segment and per-knot functions (SX), and the chain over a grid (MX).

    Attributes
    ----------
    n, m, p : int
        Joints, task dimension, coefficients.
    t : ndarray (K,)
        Grid times, s.
    step : casadi.Function
        ``(Z (2n, p), P (2n, 2n), q, v, a (n,), h) -> (Z+, P+)``: one implicit-midpoint segment.
    sensitivity : casadi.Function
        ``(Z, P, q, v, a, h) -> (Z+, P+, Phi (2n, 2n), dZ+/du (2n p, 3n))``: the segment and the
        derivatives of ``Z+`` in ``Z`` (``I_p kron Phi``) and in ``u = [q; v; a]`` with ``P``
        held (:meth:`gauss_newton_function`).
    readout : casadi.Function
        ``(Z, P, q (n,), nb (m, m - 1)) -> parts (6,)``, m^2 (:data:`PROPAGATED_PARTS`).
    residual : casadi.Function
        ``(Z, q, nb) -> (r, dr/dvec(Z), dr/dq)``: the across residuals ``r`` ((m - 1)(1 + p),
        m): the mean error's, then each coefficient's spread (its standard deviation's response);
        ``|r|^2`` is the readout's parts' sum less the noise's.
    substeps : int
        Steps per grid segment; the motion is sampled at each step's midpoint, the fractions
        :meth:`fractions` of the segment.
    """

    n: int
    m: int
    p: int
    t: np.ndarray
    step: ca.Function
    sensitivity: ca.Function
    readout: ca.Function
    residual: ca.Function
    substeps: int = 1

    def fractions(self) -> np.ndarray:
        """The steps' midpoints as fractions of their segment, ``(2 i + 1) / (2 substeps)`` (substeps,)."""
        return (2.0 * np.arange(self.substeps) + 1.0) / (2.0 * self.substeps)

    def parts_function(self) -> ca.Function:
        """``(Q, Qm, Vm, Am, NB) -> parts (6, K)`` (:func:`propagated_function`)."""
        n, m, K, S = self.n, self.m, len(self.t), self.substeps
        Qs = ca.MX.sym("Q", n, K)
        Qm, Vm, Am = (ca.MX.sym(s, n, S * (K - 1)) for s in ("Qm", "Vm", "Am"))
        NB = ca.MX.sym("NB", m, (m - 1) * K)
        z, Pk = ca.MX.zeros(2 * n, self.p), ca.MX.zeros(2 * n, 2 * n)
        out = [self.readout(z, Pk, Qs[:, 0], NB[:, :m - 1])]
        dt = np.diff(self.t) / S
        for k in range(K - 1):
            for c in range(S * k, S * (k + 1)):
                z, Pk = self.step(z, Pk, Qm[:, c], Vm[:, c], Am[:, c], dt[k])
            out.append(self.readout(z, Pk, Qs[:, k + 1], NB[:, (m - 1) * (k + 1):(m - 1) * (k + 2)]))
        return ca.Function("propagated_across", [Qs, Qm, Vm, Am, NB], [ca.horzcat(*out)],
                           ["Q", "Qm", "Vm", "Am", "NB"], ["parts"])

    def gauss_newton_function(self, sample_maps: np.ndarray, knot_q: np.ndarray) -> ca.Function:
        """``(X (d, K), NB, w (K,)) -> (Jr (R, d K), r (R,))``: the weighted residuals and their Jacobian.

        The motion is given by a block ``x_k`` (d,) per knot, ``X = [x_0 ... x_{K-1}]``; the
        samples a step needs are linear in the two knots of its segment, ``u_{k,i} = [q; qd; qdd]
        = sample_maps[k, i] @ [x_k; x_{k+1}]``, and the knot posture is ``q_k = knot_q @ x_k``.
        ``r`` stacks ``sqrt(w_k)`` times the residuals (:attr:`residual`) of the knots ``1..K-1``
        (at the first knot, from rest, they are zero), ``Jr`` their Jacobian in ``vec(X)``, with
        the dry friction's linearization held at the propagated noise spread ``P`` (its own
        dependence on the plan is dropped). So ``2 Jr^T Jr`` is the Gauss-Newton matrix of
        ``sum_k w_k (ms_k - noise_k)``: positive semidefinite; the residuals' own curvature and the
        noise's are left out. Forward sensitivities along the chain ``Z+ = f(Z, u)`` (linear in
        ``Z``): ``dZ+/dX = Phi dZ/dX + dZ+/du du/dX``, dense and lower block-triangular in the
        knots (iterative LQR's first-order part); their width grows with the knots, not the steps.

        Parameters
        ----------
        sample_maps : ndarray (K - 1, substeps, 3 n, 2 d)
            The steps' samples in their segment's two knot blocks.
        knot_q : ndarray (n, d)
            The knot posture in its block.
        """
        n, m, p, K, S = self.n, self.m, self.p, len(self.t), self.substeps
        maps = np.asarray(sample_maps, float)
        d = maps.shape[3] // 2
        if maps.shape != (K - 1, S, 3 * n, 2 * d):
            raise ValueError(f"sample_maps has shape {maps.shape}, expected {(K - 1, S, 3 * n, 2 * d)}")
        X = ca.MX.sym("X", d, K)
        NB = ca.MX.sym("NB", m, (m - 1) * K)
        w = ca.MX.sym("w", K)
        R = (m - 1) * (1 + p)
        z, Pk = ca.MX.zeros(2 * n, p), ca.MX.zeros(2 * n, 2 * n)
        T = ca.MX.zeros(2 * n, p * d)  # dZ/dX as (2n, p d k'): column c holds reshape(dvec Z/dx_c, 2n, p)
        rows, res = [], []
        dt = np.diff(self.t) / S
        for k in range(K - 1):
            T = ca.horzcat(T, ca.MX.zeros(2 * n, p * d))  # the segment's end knot enters
            ends = ca.vertcat(X[:, k], X[:, k + 1])
            for i in range(S):
                u = ca.mtimes(ca.DM(maps[k, i]), ends)
                z, Pk, Phi, dZu = self.sensitivity(z, Pk, u[:n], u[n:2 * n], u[2 * n:], dt[k])
                new = ca.reshape(ca.mtimes(dZu, ca.DM(maps[k, i])), 2 * n, p * 2 * d)
                T = Phi @ T + ca.horzcat(ca.MX(2 * n, p * d * k), new)
            qk = ca.mtimes(ca.DM(knot_q), X[:, k + 1])
            r, drZ, drq = self.residual(z, qk, NB[:, (m - 1) * (k + 1):(m - 1) * (k + 2)])
            JX = drZ @ ca.reshape(T, 2 * n * p, d * (k + 2))
            JX = JX + ca.horzcat(ca.MX(R, d * (k + 1)), drq @ ca.DM(knot_q))
            sw = ca.sqrt(w[k + 1])
            rows.append(sw * ca.horzcat(JX, ca.MX(R, d * (K - k - 2))))
            res.append(sw * r)
        return ca.Function("propagated_gauss_newton", [X, NB, w], [ca.vertcat(*rows), ca.vertcat(*res)],
                           ["X", "NB", "w"], ["Jr", "r"])


def propagation(robot: Robot, kind: str, kp: np.ndarray, kd: np.ndarray, variance: np.ndarray,
                period: float, coef: Coefficients, t: np.ndarray, kinematic: bool = True,
                substeps: int = 1) -> Propagation:
    """The propagation's functions (:class:`Propagation`); parameters as :func:`propagated_function`."""
    n, m = robot.n, robot.m
    intensity = np.asarray(variance, float) * period
    qm, vm, am = ca.SX.sym("q", n), ca.SX.sym("v", n), ca.SX.sym("a", n)
    minv_fn = ca.Function("minv", [qm], [ca.inv(robot.symbolic.mass_matrix(qm))])
    Minv = minv_fn(qm)
    P = ca.SX.sym("P", 2 * n, 2 * n)
    # The velocity spread at the segment's start, and the held noise sample's own acceleration
    # over beta (as the prediction's statistical linearization).
    noise_acc = (Minv * Minv) @ ca.DM(variance)
    h = ca.SX.sym("h")
    # The segment's own velocity sweep, ``qdd h`` (uniform about the midpoint, variance
    # (qdd h)^2 / 12), spreads the law as the noise does: the segment's mean friction, where the
    # midpoint's alone would turn a reversal's moving instant into a step of the plan.
    sigma = ca.sqrt(ca.fmax(ca.diag(P[n:, n:]), 0.0) + noise_acc / FRICTION_BETA ** 2 + (am * h) ** 2 / 12.0)
    G, mean, var, group, slope = _inputs(robot, coef, qm, vm, am, ca.diag(Minv), sigma)
    p = G.shape[1]
    tau = robot.symbolic.inverse_dynamics(qm, vm, am)
    lin = linearization(robot, kind)
    A, B = lin(ca.vertcat(qm, vm), ca.vertcat(qm, vm, am, tau), ca.DM(kp), ca.DM(kd), ca.DM.ones(n) * 1e300)
    A21, A22 = A[n:, :n], A[n:, n:] - Minv @ ca.diag(ca.DM(coef.viscous_mean) + slope)
    Bl = B[n:, :]
    Z = ca.SX.sym("Z", 2 * n, p)
    # L = [[I, -h/2 I], [-h/2 A21, I - h/2 A22]]: its solve reduces to the n x n Schur complement
    # S = I - h/2 A22 - h^2/4 A21 (L x = r: x2 = S^-1 (r2 + h/2 A21 r1), x1 = r1 + h/2 x2).
    S = ca.SX.eye(n) - 0.5 * h * A22 - 0.25 * h * h * A21

    def solve_L(r1, r2):
        x2 = ca.solve(S, r2 + 0.5 * h * A21 @ r1)
        return ca.vertcat(r1 + 0.5 * h * x2, x2)

    def plus(M):  # (I + h A / 2) M
        return M + 0.5 * h * ca.vertcat(M[n:, :], A21 @ M[:n, :] + A22 @ M[n:, :])

    Phi = solve_L(*(lambda R: (R[:n, :], R[n:, :]))(plus(ca.SX.eye(2 * n))))
    Gam = solve_L(ca.SX.zeros(n, n), h * Bl)  # L^-1 h B
    Zn = Phi @ Z + (solve_L(ca.SX.zeros(n, p), h * Bl @ G) if p else ca.SX.zeros(2 * n, 0))
    Pn = Phi @ P @ Phi.T + (Gam @ ca.diag(ca.DM(intensity)) @ Gam.T) / h
    Pn = 0.5 * (Pn + Pn.T)
    step = ca.Function("propagate_step", [Z, P, qm, vm, am, h], [Zn, Pn], {"cse": True})
    u = ca.vertcat(qm, vm, am)
    sensitivity = ca.Function("propagate_sensitivity", [Z, P, qm, vm, am, h],
                              [Zn, Pn, Phi, ca.jacobian(ca.vec(Zn), u)], {"cse": True})

    q, nb = ca.SX.sym("q", n), ca.SX.sym("nb", m, m - 1)
    Jn = nb.T @ robot.symbolic.jacobian(q)  # (m - 1, n)
    noise = ca.trace(Jn @ P[:n, :n] @ Jn.T)
    E = Jn @ Z[:n, :]  # (m - 1, p): across error per unit coefficient
    pos = robot.symbolic.position
    sel = {g: np.flatnonzero(group == g).tolist() for g in ("friction", "model")}
    dq = {g: Z[:n, sel[g]] @ ca.DM(mean[sel[g]]) if sel[g] else ca.SX.zeros(n) for g in sel}
    if kinematic:
        # Through the tool's own kinematics: joint errors of 0.01-0.1 rad (weak gains against
        # real friction) along a direction the Jacobian barely sees still move the tool at
        # second order. The spread is the central difference about the mean error.
        def across(d):
            return nb.T @ (pos(q + d) - pos(q))

        mean_q = dq["friction"] + dq["model"]
        bias = {g: across(dq[g]) for g in sel}
        total = across(mean_q)
        sd = np.sqrt(var)
        spread = ca.horzcat(*[0.5 * (across(mean_q + sd[i] * Z[:n, i]) - across(mean_q - sd[i] * Z[:n, i]))
                              for i in range(p)]) if p else ca.SX.zeros(m - 1, 0)
    else:
        bias = {g: Jn @ dq[g] for g in sel}
        total = bias["friction"] + bias["model"]
        spread = E @ ca.diag(ca.sqrt(ca.DM(var))) if p else ca.SX.zeros(m - 1, 0)
    parts = [noise]
    for g in ("friction", "model"):
        parts += [ca.sumsqr(bias[g]), ca.sumsqr(spread[:, sel[g]]) if sel[g] else ca.SX(0)]
    parts.append(ca.sumsqr(total) - parts[1] - parts[3])
    readout = ca.Function("propagate_readout", [Z, P, q, nb], [ca.vertcat(*parts)], {"cse": True})
    r = ca.vertcat(total, ca.vec(spread))
    residual = ca.Function("propagate_residual", [Z, q, nb], [r, ca.jacobian(r, ca.vec(Z)), ca.jacobian(r, q)],
                           {"cse": True})
    return Propagation(n, m, p, np.asarray(t, float), step, sensitivity, readout, residual, int(substeps))


def propagated_function(robot: Robot, kind: str, kp: np.ndarray, kd: np.ndarray, variance: np.ndarray,
                        period: float, coef: Coefficients, t: np.ndarray,
                        kinematic: bool = True, substeps: int = 1) -> ca.Function:
    """``(Q, Qm, Vm, Am, NB) -> parts (6, K)``: the propagated across mean square's parts.

    The inputs are the reference's joint positions at the grid times (n, K), its positions,
    velocities and accelerations at the steps' midpoints (n, substeps (K - 1)) each, segment by
    segment (:meth:`Propagation.fractions` of each segment), and the path-normal
    bases at the grid times side by side (m, (m - 1) K). Output rows :data:`PROPAGATED_PARTS`,
    m^2 at each grid time; their sum is the mean square. The torque limits are not in the
    linearization (a plan inside them is not saturated).

    Parameters
    ----------
    robot : Robot
    kind : str
        The control law (:class:`dynshape.model.control.ControlLaw` kind; ``"none"``: open loop).
    kp, kd : ndarray (n,)
        Gains.
    variance : ndarray (n,)
        White-noise variance per joint of samples held ``period`` s, N^2 m^2 (intensity
        ``variance * period``).
    period : float
        s.
    coef : Coefficients
        The drawn coefficients' statistics.
    t : ndarray (K,)
        Grid times, s (from rest at ``t[0]``: ``z = 0``, ``P = 0``).
    kinematic : bool
        Pass the mean coefficients' joint error through the exact forward kinematics (default),
        else the first-order (Jacobian) response only.
    substeps : int
        Implicit-midpoint steps per grid segment.
    """
    return propagation(robot, kind, kp, kd, variance, period, coef, t, kinematic, substeps).parts_function()
