"""The terms of the NLP and how a program picks them.

Constraint terms are in :mod:`.constraints`, cost terms in :mod:`.costs`. Adding a constraint or a
cost (an orientation constraint, a closed-loop covariance cost) is one new class there and one line
in :func:`select_terms`.
"""

from __future__ import annotations

from dynshape.planners.nlp.constraints import (AlignmentConstraint, Block, ConstraintTerm, OrientationConstraint,
                                               PathConstraint, PositionLimit, RestToRest, SymmetricLimit,
                                               TorqueLimit, VelocityLimit)
from dynshape.planners.nlp.clearance import ClearanceConstraint
from dynshape.planners.nlp.costs import (AcrossCost, ConditionCost, CostTerm, CovarianceCost, DeviationCost,
                                         RobustCost, Smoothness)

__all__ = ["Block", "ConstraintTerm", "CostTerm", "SymmetricLimit", "select_terms"]


def select_terms(objective: str, alignment: str, midpoints: bool,
                 torque_margin: float) -> tuple[list[ConstraintTerm], list[CostTerm]]:
    """The constraint and cost terms of a program with these structural options.

    The orientation term adds rows only when the problem holds a tool axis (``[orientation]``), the
    clearance term only when it declares a cell (``[[obstacle]]``, ``[tool] radius``).
    """
    constraints = [PathConstraint(), RestToRest(), TorqueLimit(torque_margin, interior=midpoints),
                   VelocityLimit(interior=midpoints), PositionLimit(interior=midpoints), OrientationConstraint()]
    if alignment == "constraint" and objective == "paper":
        constraints.append(AlignmentConstraint())
    constraints.append(ClearanceConstraint())  # rows only for a problem with a cell
    costs: list[CostTerm] = [Smoothness()]
    if objective == "paper":
        if alignment == "penalty":
            costs.append(DeviationCost())
        costs.append(ConditionCost())
    elif objective == "across":
        costs.append(AcrossCost())
    elif objective == "robust":
        costs.append(RobustCost())
    else:
        costs.append(CovarianceCost())
    return constraints, costs
