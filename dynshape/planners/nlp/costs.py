"""Cost terms of the NLP: named, weighted, switchable (as crocoddyl's cost sum).

Every cost term returns an unweighted scalar; the program multiplies it by its weight parameter
(:data:`dynshape.task.options.NLP_WEIGHTS`), so changing a weight re-solves without rebuilding,
and divides it by a scale parameter when ``normalize`` is set (its value at a reference motion, so
that the weight is dimensionless).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynshape.errors import ProblemError
from dynshape.measure.closed_loop import stationary_covariance_function
from dynshape.measure.symbolic import symbolic_measure
from dynshape.planners.nlp.hermite import smoothness_gram
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["CostTerm", "Smoothness", "DeviationCost", "ConditionCost", "AcrossCost", "CovarianceCost",
           "time_weights"]


class CostTerm:
    """A cost of the program: an unweighted scalar, multiplied by its weight parameter.

    ``normalize``: the scalar is divided by a scale parameter (its value at a reference motion,
    :meth:`Transcription.scale`), so that the weight is dimensionless.
    """

    name = "cost"
    weight = ""
    normalize = False

    def expression(self, tr: Transcription):
        raise NotImplementedError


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

    def expression(self, tr):
        problem, robot = tr.problem, tr.robot
        law = problem.tracking.law(robot)
        if not law.closed_loop:
            raise ProblemError("planner.nlp.objective = 'covariance' needs a tracking controller "
                               "([tracking] controller = 'pd' or 'computed-torque'); open loop, use 'across'")
        n, m, K = tr.n, tr.m, tr.K
        intensity = problem.disturbance.variance * problem.disturbance.period
        F = stationary_covariance_function(robot, law.kind, None if tr.graph == "sx" else "lapacklu")
        kind = ca.SX if tr.graph == "sx" else ca.MX
        qv, nb = kind.sym("q", n), kind.sym("nb", m, m - 1)
        J = robot.symbolic.jacobian(qv)
        X = F(qv, ca.DM(law.kp), ca.DM(law.kd), ca.DM(intensity))[1]
        knot = ca.Function("covariance_knot", [qv, nb], [ca.trace(nb.T @ J @ X @ J.T @ nb)])
        vals = knot.map(K)(tr.Q, ca.DM(tr.normals(tr.knot_tangents)))
        return ca.dot(ca.DM(time_weights(tr.t)), vals.T)


