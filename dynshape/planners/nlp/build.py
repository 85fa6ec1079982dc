"""What a program is made of (:class:`ProgramParts`) and building it in this process.

A program's parts come from one of two places: :func:`build_program` assembles them from the
terms on a transcription (the expression graph, Ipopt's derivative functions, the solver), and
:func:`.program_cache.load_program` reads them back compiled from the disk cache. The planner
(:class:`~.program.NLPPlanner`) solves with either, and the diagnosis and the dense-grid limit
refinement read the constraint vector's rows (:class:`~.constraints.ConstraintRows`) of either.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from dynshape.planners.nlp.constraints import Bounds, ConstraintRows, ConstraintTerm
from dynshape.planners.nlp.costs import CostTerm
from dynshape.planners.nlp.derivatives import build_cost, oracle_functions
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["ProgramParts", "build_program", "G_NAME", "COST_NAME", "TERMS_NAME", "TAU_NAME"]

#: Names of a program's functions (also in a compiled program's library).
G_NAME, COST_NAME, TERMS_NAME, TAU_NAME = "dynshape_g", "dynshape_cost", "dynshape_terms", "dynshape_dense_tau"


@dataclass
class ProgramParts:
    """The functions, bounds and rows of one program, built or loaded.

    Attributes
    ----------
    rows : ConstraintRows
        The constraint vector: blocks, row bounds, where every row sits.
    lbx, ubx : ndarray (N,)
        Variable bounds (:class:`~.hermite.Layout`: rad, rad/s, rad/s^2).
    solver : casadi.Function
        Ipopt through ``nlpsol`` (cold-start options).
    g : casadi.Function
        ``x -> g`` (M,), the constraint rows.
    cost : casadi.Function
        ``(x, p) -> f``, the weighted cost at parameters ``p`` (:meth:`.Transcription.parameters`).
    terms : casadi.Function
        ``x -> (value of every cost term)``, unweighted, in the order of ``term_names``.
    term_names : list of str
    nlp : dict or None
        The expression graph ``{"x", "p", "f", "g"}`` (a program built in this process; None loaded).
    oracle_options : dict
        ``nlpsol`` options giving Ipopt the structured derivatives (:mod:`.derivatives`) of a built
        program ({} loaded: the library holds them).
    library : Path or None
        The compiled library a loaded program's functions come from (None built).
    dense_tau : casadi.Function or None
        The inverse dynamics over the dense grid, compiled (a loaded program; None built: the
        refinement maps the robot's).
    """

    rows: ConstraintRows
    lbx: np.ndarray
    ubx: np.ndarray
    solver: ca.Function
    g: ca.Function
    cost: ca.Function
    terms: ca.Function
    term_names: list[str]
    nlp: dict | None = None
    oracle_options: dict = field(default_factory=dict)
    library: Path | None = None
    dense_tau: ca.Function | None = None

    @property
    def bounds(self) -> Bounds:
        """The program's own bounds (before any refinement)."""
        return Bounds(self.lbx, self.ubx, self.rows.lbg, self.rows.ubg)


def build_program(tr: Transcription, constraints: list[ConstraintTerm], costs: list[CostTerm],
                  derivatives: str, solver_options: dict) -> ProgramParts:
    """The parts of the program of these terms on ``tr``: expression graph, functions and solver.

    ``derivatives``: :data:`.derivatives.DERIVATIVES`; ``solver_options``: ``nlpsol``'s options
    (Ipopt's settings), to which the structured derivatives' are added.
    """
    blocks = [b for term in constraints for b in term.blocks(tr)]
    rows = ConstraintRows(blocks, tr.t)
    g = ca.vertcat(*[b.expr for b in blocks])
    lbx, ubx = np.full(tr.layout.size, -np.inf), np.full(tr.layout.size, np.inf)
    for term in constraints:
        term.bounds(tr, lbx, ubx)
    cost = build_cost(tr, costs, derivatives)
    x, params = tr.x, tr.parameters()
    nlp = {"x": x, "p": params, "f": cost.total, "g": g}
    oracle = oracle_functions(tr, cost, g, rows)  # separable terms, per-knot rows
    solver = ca.nlpsol("dynshape_nlp", "ipopt", nlp, {**solver_options, **oracle})
    return ProgramParts(rows=rows, lbx=lbx, ubx=ubx, solver=solver,
                        g=ca.Function(G_NAME, [x], [g]),
                        cost=ca.Function(COST_NAME, [x, params], [cost.total]),
                        terms=ca.Function(TERMS_NAME, [x], list(cost.values.values())),
                        term_names=list(cost.values), nlp=nlp, oracle_options=oracle)
