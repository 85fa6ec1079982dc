"""Cost terms of the NLP: named, weighted, switchable (as crocoddyl's cost sum).

Every cost term returns an unweighted scalar; the program multiplies it by its weight parameter
(:data:`dynshape.task.options.NLP_WEIGHTS`), so changing a weight re-solves without rebuilding,
and divides it by a scale parameter when ``normalize`` is set (its value at a reference motion, so
that the weight is dimensionless).

A term that is a weighted sum over the knots of one function of the knot's posture may declare
itself separable (:meth:`CostTerm.separable`, a :class:`SeparableCost`): its Hessian is then block
diagonal, one ``n x n`` block per knot, and the program gives Ipopt that Hessian and the gradient
from per-knot functions (:mod:`.derivatives`) instead of colouring the whole Hessian of the
Lagrangian through the term's expression graph.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.errors import DynshapeError, ProblemError
from dynshape.measure.closed_loop import stationary_covariance_function
from dynshape.measure.closed_loop_derivatives import across_variance_functions
from dynshape.measure.numeric import normal_basis
from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.measure.propagated import Coefficients, Propagation, propagation
from dynshape.planners.nlp.hermite import segment_maps, smoothness_gram
from dynshape.planners.nlp.transcription import Transcription, large_arm
from dynshape.task.problem import Problem

__all__ = ["CostTerm", "SeparableCost", "Smoothness", "DeviationCost", "ConditionCost", "AcrossCost",
           "CovarianceCost", "RobustCost", "time_weights", "robust_function", "robust_propagation", "refinement_error",
           "robust_parts", "step_samples", "REFINE_TOL"]


@dataclass(frozen=True)
class SeparableCost:
    """A cost term as ``sum_k weights[k] f(q_k, data[:, k])`` over the knots.

    One knot's term depends on that knot's posture ``q_k`` only, so the term's gradient is zero
    outside the ``q`` blocks and its Hessian block diagonal.

    Attributes
    ----------
    value : casadi.Function
        ``(q (n,), d (nd,)) -> f``, the per-knot term.
    gradient : casadi.Function
        ``(q, d) -> (f, g)``, ``g = df/dq`` (n,).
    hessian : casadi.Function
        ``(q, d) -> (f, g, H)``, ``H`` (n, n) symmetric.
    data : ndarray (nd, K)
        Per-knot data (path normals, ...).
    weights : ndarray (K,)
        Per-knot weights (e.g. :func:`time_weights`).
    """

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function
    data: np.ndarray
    weights: np.ndarray

    def expression(self, tr: Transcription):
        """The term's value on the transcription: ``weights . f(Q, data)``, a casadi scalar."""
        vals = self.value.map(tr.K)(tr.Q, ca.DM(self.data))
        return ca.dot(ca.DM(self.weights), vals.T)


class CostTerm:
    """A cost of the program: an unweighted scalar, multiplied by its weight parameter.

    ``normalize``: the scalar is divided by a scale parameter (its value at a reference motion,
    :meth:`Transcription.scale`), so that the weight is dimensionless.
    """

    name = "cost"
    weight = ""
    normalize = False
    def solver_options(self, tr: Transcription, derivatives: str = "structured") -> dict:
        """Ipopt options a program with this term needs (e.g. a Hessian approximation);
        ``derivatives`` as the program's (:data:`.derivatives.DERIVATIVES`)."""
        return {}

    def gauss_newton(self, tr: Transcription):
        """A positive semidefinite approximation of the term's Hessian in ``tr.x`` (casadi (N, N)),
        or None: the program then gives Ipopt this matrix for the term (its value and gradient
        stay exact) instead of the exact Hessian."""
        return None

    def expression(self, tr: Transcription):
        raise NotImplementedError

    def separable(self, tr: Transcription) -> SeparableCost | None:
        """The term as a sum of per-knot functions of the postures, or None (not separable).

        When it is one, the program may evaluate it and its derivatives through this instead of
        :meth:`expression`; both must give the same value.
        """
        return None


# --- costs -----------------------------------------------------------------------------------------

class Smoothness(CostTerm):
    """``int |qdd|^2 dt`` over the motion, exact for the quintic pieces (rad^2/s^3)."""

    name, weight = "smoothness", "w_smooth"

    def expression(self, tr):
        return ca.bilin(smoothness_gram(tr.t, tr.n), tr.x, tr.x)


def _point_measure(tr: Transcription):
    """``(sin^2 deviation, log condition)`` at the path points, casadi (1, P) each."""
    def build():
        # One graph for both (they share the Gram matrix and its factor).
        return symbolic_measure(tr.robot).point_measure.map(tr.P)(tr.Qp, ca.DM(tr.point_tangents.T))

    return tr.memo("point_measure", build)


class DeviationCost(CostTerm):
    """``sum_k sin^2(dev_k)`` over the path points (same minimizers as the deviation angle)."""

    name, weight = "deviation", "w_dev"

    def expression(self, tr):
        return ca.sum2(_point_measure(tr)[0])


class ConditionCost(CostTerm):
    """``-sum_k log c_k`` over the path points: rewards large condition numbers."""

    name, weight = "condition", "w_cond"

    def expression(self, tr):
        return -ca.sum2(_point_measure(tr)[1])


class AcrossCost(CostTerm):
    """Time-averaged across-path variance of the short-horizon open-loop tool error, normalized.

    ``sum_k (h_k / t_f) n_k^T J M^-1 S M^-T J^T n_k / v_ref`` over the knots (trapezoid weights),
    ``S`` the disturbance variance: the leading term ``(T^3/3) J M^-1 S M^-T J^T`` of the
    short-horizon Gramian up to its constant, ``v_ref`` (the ``"across"`` scale parameter) its
    value for the initial guess, so that the weight is dimensionless. For ``m = 3`` both normal
    directions count.
    """

    name, weight, normalize = "across", "w_across", True

    def expression(self, tr):
        n, m, K = tr.n, tr.m, tr.K
        S = np.diag(tr.problem.disturbance.variance)
        meas = symbolic_measure(tr.robot)
        qv, nb = ca.SX.sym("q", n), ca.SX.sym("nb", m, m - 1)
        JM = meas.jminv(qv)
        across_knot = ca.Function("across_knot", [qv, nb], [ca.trace(nb.T @ JM @ ca.DM(S) @ JM.T @ nb)])
        vals = across_knot.map(K)(tr.Q, ca.DM(tr.normals(tr.knot_tangents)))
        return ca.dot(ca.DM(time_weights(tr.t)), vals.T)


def time_weights(t: np.ndarray) -> np.ndarray:
    """Trapezoid weights (K,) of a time average over the knots ``t`` (K,): they sum to 1."""
    dt = np.diff(t)
    return 0.5 * (np.r_[dt, 0.0] + np.r_[0.0, dt]) / (t[-1] - t[0])


class CovarianceCost(CostTerm):
    """Time-averaged closed-loop across-path variance under the problem's controller, normalized.

    ``sum_k w_k tr(Nb_k^T J X(q_k) J^T Nb_k) / v_ref`` over the knots (trapezoid weights ``w_k``):
    ``X`` the position block of the stationary covariance of the arm held at ``q_k`` by the
    tracking controller under the problem's noise intensity (:mod:`dynshape.measure.closed_loop`),
    ``Nb_k`` the path normals at the knot. The stationary covariance at each posture predicts the
    Monte Carlo's across RMS within a few percent (it ignores the start-from-rest transient) and
    ranks plans as the time-varying prediction does; it is algebraic and per knot, so smooth and
    cheap for the optimizer. ``v_ref`` (the ``"covariance"`` scale) is its value at the initial
    guess.
    """

    name, weight, normalize = "covariance", "w_across", True

    @staticmethod
    def linsol(tr) -> str:
        """Linear solver of the separable form's solves: ``"qr"`` generates C (programs compiled
        whole); a program with kernels (:attr:`.transcription.Transcription.kernels`) never is, and
        LAPACK's LU halves its 49 x 49 solves on 7 joints."""
        return "lapacklu" if tr.kernels else "qr"

    @staticmethod
    def _law(tr):
        law = tr.problem.tracking.law(tr.robot)
        if not law.closed_loop:
            raise ProblemError("planner.nlp.objective = 'covariance' needs a tracking controller "
                               "([tracking] controller = 'pd' or 'computed-torque'); open loop, use 'across'")
        return law, np.broadcast_to(tr.problem.disturbance.variance * tr.problem.disturbance.period,
                                    (tr.n,)).astype(float)

    def separable(self, tr):
        """Per knot, the exact value, gradient and Hessian of the descriptor-form adjoint
        (:func:`dynshape.measure.closed_loop_derivatives.across_variance_functions`), MX graphs only."""
        if tr.graph != "mx":
            return None  # its numeric solves have no SX form; SX programs keep the symbolic solve

        def build():
            law, intensity = self._law(tr)
            n, m = tr.n, tr.m
            fns = across_variance_functions(tr.robot, law.kind, self.linsol(tr), compiled=tr.kernels)
            q, d = ca.MX.sym("q", n), ca.MX.sym("d", m * (m - 1))
            args = [q, ca.reshape(d, m, m - 1), ca.DM(law.kp), ca.DM(law.kd), ca.DM(intensity)]
            value, grad, hess = (ca.Function(f"covariance_{tag}", [q, d], fn.call(args), ["q", "d"], fn.name_out())
                                 for tag, fn in (("knot", fns.value), ("knot_grad", fns.gradient),
                                                 ("knot_hess", fns.hessian)))
            # One normal basis per knot, flattened column by column (the reshape above).
            data = np.stack([normal_basis(tk).ravel(order="F") for tk in tr.knot_tangents], axis=1)
            return SeparableCost(value, grad, hess, data, time_weights(tr.t))

        return tr.memo(("separable", self.name), build)

    def expression(self, tr):
        """The reference form: CasADi's reduced Lyapunov solve (symbolic for SX graphs)."""
        robot = tr.robot
        law, intensity = self._law(tr)
        n, m, K = tr.n, tr.m, tr.K
        F = stationary_covariance_function(robot, law.kind, None if tr.graph == "sx" else "lapacklu")
        kind = ca.SX if tr.graph == "sx" else ca.MX
        qv, nb = kind.sym("q", n), kind.sym("nb", m, m - 1)
        J = robot.symbolic.jacobian(qv)
        X = F(qv, ca.DM(law.kp), ca.DM(law.kd), ca.DM(intensity))[1]
        knot = ca.Function("covariance_knot", [qv, nb], [ca.trace(nb.T @ J @ X @ J.T @ nb)])
        vals = knot.map(K)(tr.Q, ca.DM(tr.normals(tr.knot_tangents)))
        return ca.dot(ca.DM(time_weights(tr.t)), vals.T)




#: The robust measure is refined until four times as many steps change its RMS by at most this
#: fraction (:func:`refinement_error`, :func:`dynshape.planners.nlp.planner.plan_nlp`).
REFINE_TOL = 0.03


def refinement_error(problem: Problem, traj, t: np.ndarray, substeps: int) -> float:
    """How far the robust measure of ``traj`` on the grid ``t`` with ``substeps`` steps per segment
    is from the one with four times as many: ``|rms_S / rms_4S - 1|``.

    The steps sample the linearization at their midpoints only; an optimized plan can put its
    error where the samples do not look (on the paper arm open loop, one step per segment read
    27 % below the motion's own error), and the finer measure sees it (the error is second
    order in the step).
    """
    t = np.asarray(t, float)
    w = time_weights(t)
    coarse, fine = (float(np.sqrt(max(float(robust_parts(problem, traj, t, substeps=s).sum(axis=0) @ w), 0.0)))
                    for s in (int(substeps), 4 * int(substeps)))
    if not np.isfinite(coarse) or not np.isfinite(fine):
        raise DynshapeError(f"{problem.name}: the robust measure of the plan is NaN (numerical failure)")
    return abs(coarse / fine - 1.0) if fine > 0 else 0.0


def robust_propagation(problem: Problem, t: np.ndarray, kinematic: bool = True,
                       substeps: int = 1) -> Propagation:
    """The propagation (:func:`dynshape.measure.propagated.propagation`) on the grid ``t`` for
    ``problem``'s controller, noise, friction and model error (``kinematic`` and ``substeps`` there)."""
    robot, dist = problem.robot, problem.disturbance
    n = robot.n
    law = problem.tracking.law(robot)
    variance = np.broadcast_to(np.asarray(dist.variance, float), (n,)).astype(float)
    coef = Coefficients.none(n)
    fr, me = dist.friction, dist.model
    if fr is not None or me is not None:
        def stats(ranges):
            lo, hi = ranges[:, 0], ranges[:, 1]
            return 0.5 * (lo + hi), (hi - lo) ** 2 / 12.0

        z = np.zeros(n)
        vm, vv = stats(fr.viscous) if fr is not None else (z, z)
        cm, cv = stats(fr.coulomb) if fr is not None else (z, z)
        mass = me.mass if me is not None else 0.0
        payload = me.payload if me is not None else 0.0
        coef = Coefficients(vm, vv, cm, cv, mass ** 2, 0.5 * payload, payload ** 2 / 12.0)
    return propagation(robot, law.kind, law.kp, law.kd, variance, dist.period, coef, np.asarray(t, float),
                       kinematic, int(substeps))


def robust_function(problem: Problem, t: np.ndarray, kinematic: bool = True,
                    substeps: int = 1) -> ca.Function:
    """The propagated across mean square's parts on the grid ``t`` for ``problem``'s controller,
    noise, friction and model error (:func:`dynshape.measure.propagated.propagated_function`,
    ``kinematic`` there; ``substeps`` as :func:`robust_propagation`):
    ``(Q, Qm, Vm, Am, NB) -> parts (6, K)``, m^2, the samples at the steps' midpoints."""
    return robust_propagation(problem, t, kinematic, substeps).parts_function()


def robust_parts(problem: Problem, traj, t: np.ndarray, kinematic: bool = True,
                 substeps: int = 1) -> np.ndarray:
    """The propagated across mean square's parts (6, K), m^2, of a trajectory ``traj`` (callable
    ``traj(t, order)``) on the grid ``t`` (:func:`robust_function`), the path normals at the
    grid's path parameters."""
    t = np.asarray(t, float)
    prop = robust_propagation(problem, t, kinematic, substeps)
    tm = (t[:-1, None] + prop.fractions()[None, :] * np.diff(t)[:, None]).ravel()
    normals = Transcription.normals(problem.path.tangent(problem.time_law.s(t)))
    return np.asarray(prop.parts_function()(traj(t, 0).T, traj(tm, 0).T, traj(tm, 1).T, traj(tm, 2).T, normals))


def step_samples(tr: Transcription, fractions: np.ndarray):
    """``(q, qd, qdd)`` at ``fractions`` of every segment, casadi (n, F (K - 1)) each, segment by
    segment (the propagation's input order)."""
    per = [tr.interior(float(f)) for f in fractions]
    if len(per) == 1:
        return per[0]
    return tuple(ca.reshape(ca.vertcat(*[p[o] for p in per]), tr.n, len(per) * (tr.K - 1)) for o in range(3))


class RobustCost(CostTerm):
    """Time-averaged across-path mean square over every disturbance, propagated along the motion.

    ``sum_k w_k ms_k / v_ref`` over the knots (trapezoid weights ``w_k``): ``ms_k`` the across
    mean square at knot ``k`` of the white noise, the friction's and the model error's bias and
    spread (:mod:`dynshape.measure.propagated`), integrated from rest along the plan under the
    problem's controller (or open loop) with ``tr.substeps`` implicit-midpoint steps per segment,
    the linearization at each step's midpoint (the Hermite pieces' exact samples there;
    :func:`dynshape.plan` refines the steps after a solve, :func:`refinement_error`).
    ``v_ref`` (the ``"robust"`` scale) is its value at the initial guess.

    The chain couples every knot, so the term's exact Hessian is dense: CasADi colours it into
    one forward-over-reverse sweep of the whole chain per decision variable (seconds on a 3-joint
    arm, where Ipopt converges on it in about a dozen iterations; minutes per evaluation on 6-7
    joints). On a 6-7 joint arm (:func:`.transcription.large_arm`) with friction or model error
    the program (``derivatives="structured"``) gives Ipopt instead the Gauss-Newton matrix
    ``2 J^T J`` of the term's across residuals (the mean error and every coefficient's spread
    response, :meth:`.propagated.Propagation.gauss_newton_function`): positive semidefinite, one
    forward sensitivity sweep along the chain; the constraints keep their exact Hessians. It
    leaves out the residuals' own curvature and the noise's (the white noise is below 1e-5 of the
    friction's mean square in the shipped cells). The exact Hessian of the measure is strongly
    indefinite (the dry friction's law), where Ipopt's inertia correction shrinks every step; the
    Gauss-Newton steps are bold, and it ends by stalling rather than by a vanishing dual
    infeasibility, so the program stops on the objective's stall with the constraints held
    (:meth:`solver_options`). ``derivatives="auto"`` is the reference: CasADi's exact Hessian,
    limited-memory on 6-7 joint arms.
    """

    name, weight, normalize = "robust", "w_across", True

    def _propagation(self, tr) -> Propagation:
        return tr.memo("robust_propagation", lambda: robust_propagation(tr.problem, tr.t, substeps=tr.substeps))

    def _gauss_newton(self, tr, derivatives="structured") -> bool:
        """Whether the program gives Ipopt the Gauss-Newton matrix (class docstring)."""
        return derivatives == "structured" and large_arm(tr.robot) and self._propagation(tr).p > 0

    def solver_options(self, tr, derivatives="structured"):
        if self._gauss_newton(tr, derivatives):
            # Gauss-Newton converges linearly where the residuals stay large (friction's bias
            # does) and, missing the residuals' curvature, ends circling within a few percent of
            # the objective: stop once five iterates in a row changed it by less than 1% of the
            # start's (the cost is normalized to 1 there), the constraints held.
            return {"ipopt.acceptable_tol": 1e20, "ipopt.acceptable_dual_inf_tol": 1e20,
                    "ipopt.acceptable_compl_inf_tol": 1e-3, "ipopt.acceptable_constr_viol_tol": 1e-6,
                    "ipopt.acceptable_obj_change_tol": 1e-2, "ipopt.acceptable_iter": 5}
        return {"ipopt.hessian_approximation": "limited-memory"} if large_arm(tr.robot) else {}

    def gauss_newton(self, tr):
        if not self._gauss_newton(tr):
            return None
        prop = self._propagation(tr)
        n = tr.n
        knot_q = np.hstack([np.eye(n), np.zeros((n, 2 * n))])
        fn = tr.memo("robust_gauss_newton", lambda: prop.gauss_newton_function(
            segment_maps(tr.t, n, prop.fractions()), knot_q))
        Jx = fn(ca.reshape(tr.x, 3 * n, tr.K), ca.DM(tr.normals(tr.knot_tangents)), ca.DM(time_weights(tr.t)))[0]
        return 2.0 * ca.mtimes(Jx.T, Jx)

    def expression(self, tr):
        fn = tr.memo("robust_function", lambda: self._propagation(tr).parts_function())
        if tr.graph == "sx":
            fn = fn.expand()
        Qm, Vm, Am = step_samples(tr, self._propagation(tr).fractions())
        parts = fn(tr.Q, Qm, Vm, Am, ca.DM(tr.normals(tr.knot_tangents)))
        return ca.dot(ca.DM(time_weights(tr.t)), ca.sum1(parts).T)
