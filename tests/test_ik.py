"""Position IK (dynshape.model.ik): against Pinocchio's forward kinematics, branches, limits."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.errors import DynshapeError
from dynshape.model.ik import closest_ik, solve_ik
from dynshape.model.reach import check_reachable
from dynshape.model.redundancy import branch_sign, default_free_joints, ik_branches

from conftest import PAPER_POSTURE_A, ROBOTS, inner_postures, well_posed_free


@pytest.mark.parametrize("robot_name", ["paper_robot", "planar4", "arm7"])
def test_square_ik_reaches_fk_point(request, robot_name):
    """Free joints held, the other m joints solved from a perturbed seed: FK of the result is p."""
    robot = request.getfixturevalue(robot_name)
    free = default_free_joints(robot) if robot.m == 2 else well_posed_free(robot)
    solved = [j for j in range(robot.n) if j not in free]
    rng = np.random.default_rng(1)
    solved_count = same = 0
    for q in inner_postures(robot, 20, seed=3):
        p = robot.position(q)
        seed = q.copy()
        seed[solved] += rng.normal(scale=0.05, size=robot.m)
        res = solve_ik(robot, p, seed, free=free)
        if not res.success:  # a perturbed seed near a singularity may legitimately fail
            continue
        solved_count += 1
        np.testing.assert_allclose(robot.position(res.q), p, atol=1e-10)
        assert res.error_m <= 1e-10
        np.testing.assert_array_equal(res.q[free], q[free])
        # The seed is close, so Newton stays on the seed's branch: it returns q itself
        # (unless q is close to a singularity of the solved joints).
        same += bool(np.abs(res.q - q).max() < 1e-7)
    assert solved_count >= 18 and same >= 17


@pytest.mark.parametrize("robot_name", ["paper_robot", "planar4", "arm7"])
def test_full_ik_from_far_seed(request, robot_name):
    """All joints solved (damped least squares) from the mid configuration."""
    robot = request.getfixturevalue(robot_name)
    hits = 0
    for q in inner_postures(robot, 10, seed=4):
        p = robot.position(q)
        res = solve_ik(robot, p, robot.mid_configuration(), max_iter=200)
        if res.success:
            hits += 1
            np.testing.assert_allclose(robot.position(res.q), p, atol=1e-10)
            lo, hi = robot.position_limits.T
            assert np.all(res.q >= lo) and np.all(res.q <= hi)
    assert hits >= 7
    # Multi-start never misses a point that a posture inside the limits reaches.
    assert check_reachable(robot, [robot.position(q) for q in inner_postures(robot, 10, seed=5)]) == []


def test_solution_outside_limits_is_a_failure():
    robot = dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf")
    p = robot.position(PAPER_POSTURE_A)
    limits = robot.position_limits.copy()
    limits[2] = [-0.1, 0.1]  # PAPER_POSTURE_A has theta_3 = -12.6 deg
    robot = robot.with_limits(position=limits)
    res = solve_ik(robot, p, PAPER_POSTURE_A + [0.0, 0.01, 0.01], free=[0])
    assert not res.success
    assert res.error_m < 1e-10
    assert "outside its limits" in res.message and robot.joint_names[2] in res.message


def test_closest_ik_is_locally_closest(paper_robot):
    q_ref = np.deg2rad([60.0, 60.0, -30.0])
    p = np.array([0.15, 0.45])
    res = closest_ik(paper_robot, p, q_ref)
    assert res.success
    np.testing.assert_allclose(paper_robot.position(res.q), p, atol=1e-10)
    J = paper_robot.jacobian(res.q)
    null = np.eye(3) - np.linalg.pinv(J) @ J
    # Stationary distance along the self-motion: q - q_ref has no null-space component.
    assert np.linalg.norm(null @ (res.q - q_ref)) < 1e-6
    # ... and it is a minimum: nearby postures on the self-motion are farther from q_ref.
    for dz in (-0.02, 0.02):
        seed = res.q.copy()
        seed[0] += dz
        other = solve_ik(paper_robot, p, seed, free=[0])
        assert np.linalg.norm(other.q - q_ref) > np.linalg.norm(res.q - q_ref)


def test_bad_arguments(paper_robot):
    with pytest.raises(DynshapeError, match="coordinates"):
        solve_ik(paper_robot, [0.1, 0.2, 0.3], np.zeros(3))
    with pytest.raises(DynshapeError, match="free"):
        solve_ik(paper_robot, [0.1, 0.2], np.zeros(3), free=[0, 1])
    with pytest.raises(DynshapeError, match="not a joint"):
        solve_ik(paper_robot, [0.1, 0.2], np.zeros(3), free=[5])


def test_seed_decides_branch(paper_robot):
    p = paper_robot.position(PAPER_POSTURE_A)
    sols = ik_branches(paper_robot, p, PAPER_POSTURE_A[:1])
    for q in sols:
        seed = q.copy()
        seed[1:] += 0.1
        res = solve_ik(paper_robot, p, seed, free=[0])
        assert res.success
        assert branch_sign(paper_robot, res.q) == branch_sign(paper_robot, q)
        np.testing.assert_allclose(res.q, q, atol=1e-8)
