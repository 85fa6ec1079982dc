"""The robot model: Pinocchio numerics, the CasADi mirror, limits, IK and redundancy."""

from dynshape.model.robot import TASK_ROWS, Robot

__all__ = ["Robot", "TASK_ROWS"]
