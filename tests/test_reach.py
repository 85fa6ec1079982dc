"""Reachability (dynshape.model.reach): multi-start IK says which path points no posture reaches."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.errors import InfeasibleError
from dynshape.model.reach import check_reachable, require_reachable

from conftest import ROBOTS


def test_unreachable_point_detected(paper_robot):
    path = dynshape.Path.line([0.15, 0.45], [-0.15, 0.45], 10)
    points = path.points.copy()
    points[3] = [0.5, 0.5]  # |p| = 0.71 m > l1 + l2 + l3 = 0.6 m
    assert check_reachable(paper_robot, path.points) == []
    assert check_reachable(paper_robot, points) == [3]
    with pytest.raises(InfeasibleError, match=r"path point 3 at \(0\.5, 0\.5\) m is out of reach of robot 'paper_3r'"):
        require_reachable(paper_robot, points)
    require_reachable(paper_robot, path.points)  # no error


def test_unreachable_within_limits_detected():
    """Inside the chain's length but outside what the joint limits allow: found by the IK starts."""
    robot = dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf").with_limits(position=np.tile([-0.1, 0.1], (3, 1)))
    points = np.array([robot.position(np.full(3, 0.05)), [0.0, 0.45], robot.position(np.zeros(3))])
    assert check_reachable(robot, points) == [1]
