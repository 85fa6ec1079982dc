"""CasADi functions of the posture for the sensitivity measure (closed forms on N's rows).

Built once per robot (:meth:`dynshape.Robot.cached`); the closed forms are in
:mod:`dynshape.measure.closed_form`. The non-zero blocks ``J K^j M^-1`` of N (j = 0..n-1 with
gravity, j = 0 without) are formed as an ``m x n n_blocks`` matrix of rows and reduced by
Gram-Schmidt to the m x m factor ``L`` (``L L^T = W = N N^T``) that the closed forms take: the
condition number is then accurate to ``eps cond(N)`` rather than ``eps cond(N)^2``
(:mod:`~dynshape.measure.closed_form`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from dynshape.model.robot import Robot
from dynshape.model.casadi_robot import cholesky_solve
from dynshape.measure.closed_form import (alignment_margin, alignment_residual, gram_spectrum, log_condition,
                                          row_factor, sin2_deviation)
from dynshape.measure.numeric import gravity_acts

__all__ = ["SymbolicMeasure", "symbolic_measure", "n_rows"]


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
    singular_values : casadi.Function
        ``q -> sigma (m,)``, N's singular values, descending (accurate to ``eps cond`` relative).
    point_measure : casadi.Function
        ``(q, t) -> (sin^2(deviation), log c)`` in one graph (shared subexpressions), what the
        NLP's pointwise costs evaluate.
    """

    jminv: ca.Function
    gram: ca.Function
    log_condition: ca.Function
    sin2_deviation: ca.Function
    alignment: ca.Function
    gravity_acts: bool
    singular_values: ca.Function
    point_measure: ca.Function


def symbolic_measure(robot: Robot) -> SymbolicMeasure:
    """The closed-form symbolic measure for ``robot`` (m = 2 or 3), built once per robot."""
    return robot.cached("symbolic_measure", lambda: _build(robot))


def n_rows(robot: Robot, q, gravity: bool):
    """The non-zero blocks of N side by side, ``[J M^-1, J K M^-1, ..., J K^(n-1) M^-1]`` (m, n b).

    ``J K^j M^-1 = J K^(j-1) M^-1 (-G M^-1)``, so each block is one solve with ``M`` for ``m``
    right-hand sides, ``X_j^T = M^-1 (-G^T X_(j-1)^T)`` (M symmetric), instead of the ``n x n``
    products ``K^j M^-1``: about ``n / m`` times less work and graph. Without gravity only the
    first block (the others are zero).
    """
    sym = robot.symbolic
    M = sym.mass_matrix(q)
    J = sym.jacobian(q)
    Xt = cholesky_solve(M, J.T)  # (J M^-1)^T
    blocks = [Xt.T]
    if gravity:
        G = sym.gravity_derivative(q)
        for _ in range(1, robot.n):
            Xt = cholesky_solve(M, -(G.T @ Xt))
            blocks.append(Xt.T)
    return ca.horzcat(*blocks)


def _build(robot: Robot) -> SymbolicMeasure:
    n, m = robot.n, robot.m
    q = ca.SX.sym("q", n)
    t = ca.SX.sym("t", m)
    normals = ca.SX.sym("normals", m, m - 1)
    acts = gravity_acts(robot)
    R = n_rows(robot, q, acts)
    JY = R[:, :n]
    W = R @ R.T
    # The measure works on the m x m factor L (L L^T = W, from Gram-Schmidt on N's rows, accurate
    # to eps cond): L is "rows" of a matrix with N's left singular structure, so the closed forms
    # take it in place of the long rows (their factor of L is L itself, a few operations), and
    # W = L L^T costs m^3 instead of m^2 n^2. W for gram and alignment (no small eigenvalues
    # there) is formed directly from the rows.
    L = row_factor(R)
    WL = L @ L.T
    sigma = ca.sqrt(ca.vertcat(*gram_spectrum(WL, L)))
    logc = log_condition(WL, L)
    s2 = sin2_deviation(WL, t)
    opts = {"cse": True}
    return SymbolicMeasure(
        jminv=ca.Function("jminv", [q], [JY], ["q"], ["JMinv"], opts),
        gram=ca.Function("gram", [q], [W], ["q"], ["W"], opts),
        log_condition=ca.Function("log_condition", [q], [logc], ["q"], ["logc"], opts),
        sin2_deviation=ca.Function("sin2_deviation", [q, t], [s2], ["q", "t"], ["s2"], opts),
        alignment=ca.Function("alignment", [q, t, normals],
                              [alignment_residual(W, t, normals), alignment_margin(W, t, normals)],
                              ["q", "t", "normals"], ["residual", "margin"], opts),
        gravity_acts=acts,
        singular_values=ca.Function("singular_values", [q], [sigma], ["q"], ["sigma"], opts),
        point_measure=ca.Function("point_measure", [q, t], [s2, logc], ["q", "t"], ["s2", "logc"], opts),
    )
