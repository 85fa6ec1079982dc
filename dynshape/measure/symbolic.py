"""CasADi functions of the posture for the sensitivity measure (closed forms on ``W = N N^T``).

Built once per robot (:meth:`dynshape.Robot.cached`); the closed forms are in
:mod:`dynshape.measure.closed_form`.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from dynshape.model.robot import Robot
from dynshape.model.symbolic import cholesky_solve
from dynshape.measure.closed_form import alignment_margin, alignment_residual, log_condition, sin2_deviation
from dynshape.measure.numeric import gravity_acts

__all__ = ["SymbolicMeasure", "symbolic_measure"]


@dataclass(frozen=True)
class SymbolicMeasure:
    """CasADi functions of the posture for the sensitivity measure.

    Attributes
    ----------
    jminv : casadi.Function
        ``q -> J M^-1`` (m, n).
    gram : casadi.Function
        ``q -> W = N N^T`` (m, m).
    log_condition : casadi.Function
        ``q -> log c``.
    sin2_deviation : casadi.Function
        ``(q, t) -> sin^2(deviation)``, t (m,) the path direction.
    alignment : casadi.Function
        ``(q, t, normals) -> (residual (m-1,), margin)``, see :func:`alignment_residual`.
    gravity_acts : bool
        False when ``G = 0`` (then ``N`` has the single block ``J M^-1``).
    """

    jminv: ca.Function
    gram: ca.Function
    log_condition: ca.Function
    sin2_deviation: ca.Function
    alignment: ca.Function
    gravity_acts: bool




def symbolic_measure(robot: Robot) -> SymbolicMeasure:
    """The closed-form symbolic measure for ``robot`` (m = 2 or 3), built once per robot."""
    return robot.cached("symbolic_measure", lambda: _build(robot))


def _build(robot: Robot) -> SymbolicMeasure:
    sym = robot.symbolic
    n, m = robot.n, robot.m
    q = ca.SX.sym("q", n)
    t = ca.SX.sym("t", m)
    normals = ca.SX.sym("normals", m, m - 1)
    M = sym.mass_matrix(q)
    J = sym.jacobian(q)
    Y = cholesky_solve(M, ca.SX.eye(n))  # M^-1, symmetric
    JY = J @ Y
    W = JY @ JY.T
    acts = gravity_acts(robot)
    if acts:
        G = sym.gravity_derivative(q)
        Yj = Y
        for _ in range(1, n):
            Yj = cholesky_solve(M, -G @ Yj)
            B = J @ Yj
            W = W + B @ B.T
    opts = {"cse": True}
    res = SymbolicMeasure(
        jminv=ca.Function("jminv", [q], [JY], ["q"], ["JMinv"], opts),
        gram=ca.Function("gram", [q], [W], ["q"], ["W"], opts),
        log_condition=ca.Function("log_condition", [q], [log_condition(W)], ["q"], ["logc"], opts),
        sin2_deviation=ca.Function("sin2_deviation", [q, t], [sin2_deviation(W, t)], ["q", "t"],
                                   ["s2"], opts),
        alignment=ca.Function("alignment", [q, t, normals],
                              [alignment_residual(W, t, normals), alignment_margin(W, t, normals)],
                              ["q", "t", "normals"], ["residual", "margin"], opts),
        gravity_acts=acts,
    )
    return res
