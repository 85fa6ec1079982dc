"""The program's cost and, for separable cost terms, the derivatives Ipopt gets.

By default CasADi derives Ipopt's Hessian of the Lagrangian ``lam_f f + lam_g^T g`` from the whole
expression graph: it colours the ``3 n K`` variables (the constraints couple ``q``, ``qd`` and
``qdd``, so ~``3 n`` directions per knot) and every direction runs the forward-over-reverse
derivative of every knot's cost term. For an expensive per-knot term (the closed-loop covariance,
a linear solve per knot) that makes every Hessian slow on 7 joints. A term that declares itself
separable (:meth:`.costs.CostTerm.separable`) contributes instead a block-diagonal Hessian of one
``n x n`` block per knot, each from the term's own per-knot Hessian function (mapped over the
knots), and its gradient from per-knot gradients; the constraints and the other cost terms keep
CasADi's automatic derivatives (the same factory call ``nlpsol`` makes). The Hessian is the
exact one: only its evaluation is structured.

On ``graph="mx"`` programs the constraint blocks that declare a per-point form (:class:`.local.Local`:
path, orientation, torques) likewise give their part of the Hessian from exact per-knot (per-segment)
Hessians mapped over the grid (:func:`.local.local_hessian`), and their rows of the constraint
Jacobian (``jac_g``, ``nlp_jac_g``) from exact per-point Jacobians (:func:`.local.local_jacobian`);
CasADi differentiates the other rows.
``graph="sx"`` programs keep CasADi's Hessian of the constraints.

A cost term may instead give its own approximation of its Hessian
(:meth:`.costs.CostTerm.gauss_newton`, the robust objective's Gauss-Newton matrix on 6-7 joint
arms): CasADi then differentiates its value for the gradient only, and the matrix joins the
Hessian of the Lagrangian in place of the term's exact Hessian.

:func:`build_cost` sums the cost terms; :func:`oracle_functions` makes the ``hess_lag`` and
``grad_f`` functions for ``nlpsol`` (named ``nlp_hess_l`` and ``nlp_grad_f``, so that a compiled
program's library provides them under the names Ipopt's interface loads).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from dynshape.planners.nlp.constraints import ConstraintRows
from dynshape.planners.nlp.costs import CostTerm, SeparableCost
from dynshape.planners.nlp.local import local_hessian, local_jacobian
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["CostParts", "build_cost", "oracle_functions", "DERIVATIVES"]

#: ``"structured"``: separable terms' derivatives from their per-knot functions, and on MX graphs
#: the per-point Hessians and Jacobians of constraint blocks with a :class:`.local.Local` form;
#: ``"auto"``: CasADi's automatic derivatives of the whole program (the terms' reference expressions,
#: :meth:`CostTerm.expression`) — the comparison for benchmarks and tests.
DERIVATIVES = ("structured", "auto")


@dataclass
class CostParts:
    """The program's cost, split for the derivatives.

    Attributes
    ----------
    total : casadi scalar
        ``sum_t weight_t value_t (/ scale_t)``.
    rest : casadi scalar
        The part from terms that are not separable (CasADi differentiates it).
    values : dict
        Every term's unweighted value expression, by name.
    separable : list of (SeparableCost, casadi scalar)
        The separable terms with their coefficient (weight / scale, parameters).
    approximated : list of (casadi scalar, casadi (N, N), casadi scalar)
        Terms whose Hessian is given (:meth:`.costs.CostTerm.gauss_newton`): weighted value,
        the matrix, its coefficient. CasADi differentiates their value for the gradient only.
    derivatives : str
        :data:`DERIVATIVES`.
    """

    total: object = 0
    rest: object = 0
    values: dict = field(default_factory=dict)
    separable: list = field(default_factory=list)
    approximated: list = field(default_factory=list)
    derivatives: str = "structured"


def build_cost(tr: Transcription, costs: list[CostTerm], derivatives: str = "structured") -> CostParts:
    """The cost of ``costs`` on ``tr``; separable terms through their per-knot form when structured."""
    parts = CostParts(derivatives=derivatives)
    for term in costs:
        sep = term.separable(tr) if derivatives == "structured" else None
        hess = term.gauss_newton(tr) if derivatives == "structured" and sep is None else None
        value = sep.expression(tr) if sep is not None else term.expression(tr)
        parts.values[term.name] = value
        weight = tr.weights[term.weight]
        scaled = value / tr.scale(term.name) if term.normalize else value
        parts.total = parts.total + weight * scaled
        if hess is not None:
            parts.approximated.append((weight * scaled, hess, weight / tr.scale(term.name) if term.normalize
                                       else weight))
        elif sep is None:
            parts.rest = parts.rest + weight * scaled
        else:
            parts.separable.append((sep, weight / tr.scale(term.name) if term.normalize else weight))
    return parts


def _knot_block_rows(n: int, K: int, stride: int) -> tuple[list[int], list[int], list[int]]:
    """Rows and columns of the upper triangles of ``K`` diagonal ``n x n`` blocks ``stride`` apart,
    in column-major order, and for each the index into the blocks stacked side by side (n, n K)."""
    rows, cols, index = [], [], []
    for k in range(K):
        for j in range(n):
            for i in range(j + 1):
                rows.append(stride * k + i)
                cols.append(stride * k + j)
                index.append(i + n * (n * k + j))
    return rows, cols, index


def _separable_hessian(tr: Transcription, sep: SeparableCost):
    """``sum_k w_k Hess f(q_k)`` as a sparse upper-triangular (N, N) casadi MX."""
    n, K, N = tr.n, tr.K, tr.layout.size
    Hk = sep.hessian.map(K)(tr.Q, ca.DM(sep.data))[2]  # (n, n K)
    rows, cols, index = _knot_block_rows(n, K, 3 * n)  # q_k starts at 3 n k (Layout)
    sp = ca.Sparsity.triplet(N, N, rows, cols)
    if sp.nnz() != len(index) or sp.get_triplet() != (rows, cols):
        raise AssertionError("block pattern out of column-major order")  # a programming error
    scale = np.asarray(sep.weights, float)[np.asarray(index) // (n * n)]
    return ca.MX(sp, ca.vec(Hk)[index] * ca.DM(scale))


def _separable_gradient(tr: Transcription, sep: SeparableCost):
    """``(sum_k w_k f(q_k), d/dx)``: the value and its gradient (N,) (zero outside the ``q`` blocks)."""
    n, K = tr.n, tr.K
    fk, gk = sep.gradient.map(K)(tr.Q, ca.DM(sep.data))  # (1, K), (n, K)
    w = ca.DM(np.asarray(sep.weights, float)).T
    g = ca.vertcat(gk * ca.repmat(w, n, 1), ca.MX(2 * n, K))
    return ca.dot(w, fk), ca.vec(g)


def oracle_functions(tr: Transcription, parts: CostParts, g, rows: ConstraintRows | None = None) -> dict:
    """``nlpsol`` options ``hess_lag`` and ``grad_f`` for the separable terms and the constraint
    blocks of ``rows`` (the rows of ``g``) with a per-point form, and ``jac_g`` for those blocks
    (``(x, p) -> (g, jac_g_x)``) ({} when there are none).

    ``hess_lag``: ``(x, p, lam_f, lam_g) -> triu(Hess_x (lam_f f + lam_g^T g))``; ``grad_f``:
    ``(x, p) -> (f, grad_x f)``, the signatures and sparsity of the functions ``nlpsol`` would make.
    """
    x, p = tr.x, tr.parameters()
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    local, rest_rows, jac = None, None, None
    blocks = rows.blocks if rows is not None else []
    if (blocks and tr.graph == "mx" and parts.derivatives == "structured"
            and any(b.local is not None for b in blocks)):
        local, rest_rows = local_hessian(blocks, rows.starts, lam_g, tr.n, tr.layout.size, tr.point_map)
        jac = _jacobian(x, p, g, blocks, rows.starts, tr)
    out = {} if jac is None else {"jac_g": jac}
    if not parts.separable and not parts.approximated and local is None:
        return out
    rest_value = parts.rest if isinstance(parts.rest, ca.MX) else ca.MX(float(parts.rest))
    g_rest, lam_rest = (g, lam_g) if local is None else rest_rows
    rest = ca.Function("nlp_rest", [x, p], [rest_value, g_rest], ["x", "p"], ["f", "g"])
    # The rest exactly as nlpsol would differentiate it (its own factory calls).
    hess_rest = rest.factory("nlp_rest_hess", ["x", "p", "lam:f", "lam:g"], ["triu:hess:gamma:x:x"],
                             {"gamma": ["f", "g"]})
    hess = hess_rest(x, p, lam_f, lam_rest)
    if local is not None:
        hess = hess + local
    for _, matrix, coef in parts.approximated:
        hess = hess + (lam_f * coef) * ca.triu(matrix)
    if parts.approximated:  # their gradient is CasADi's, their Hessian given
        grad_value = rest_value + sum(value for value, _, _ in parts.approximated)
        rest = ca.Function("nlp_rest_f", [x, p], [grad_value], ["x", "p"], ["f"])
    grad_rest = rest.factory("nlp_rest_grad", ["x", "p"], ["f", "grad:f:x"])
    f, grad = grad_rest(x, p)
    for sep, coef in parts.separable:
        hess = hess + (lam_f * coef) * _separable_hessian(tr, sep)
        fs, gs = _separable_gradient(tr, sep)
        f, grad = f + coef * fs, grad + coef * gs
    return {
        **out,
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                                ["triu_hess_gamma_x_x"]),
        "grad_f": ca.Function("nlp_grad_f", [x, p], [f, grad], ["x", "p"], ["f", "grad_f_x"]),
    }


def _jacobian(x, p, g, blocks: list, starts: np.ndarray, tr: Transcription) -> ca.Function | None:
    """``nlp_jac_g: (x, p) -> (g, jac_g_x)``: the rows with a per-point form from
    :func:`.local.local_jacobian`, the others as ``nlpsol`` would differentiate them (None: no
    such rows); ``starts`` the first row of every block."""
    def rest_jacobian(expr):
        rest = ca.Function("nlp_rest_g", [x, p], [expr], ["x", "p"], ["g"])
        return rest.factory("nlp_rest_jac", ["x", "p"], ["jac:g:x"])(x, p)

    jac = local_jacobian(blocks, starts, rest_jacobian, tr.n, tr.layout.size, tr.point_map)
    if jac is None:
        return None
    return ca.Function("nlp_jac_g", [x, p], [g, jac], ["x", "p"], ["g", "jac_g_x"])
