"""The comparison trajectory: min-norm resolved-rate IK along the path under the quintic time law."""

from __future__ import annotations

import numpy as np
import pytest

from dynshape.errors import ProblemError
from dynshape.planners import PlanResult, run_planner as plan
from dynshape.measure.numeric import sensitivity

from conftest import random_states


@pytest.fixture(scope="module")
def result(paper_problem) -> PlanResult:
    return plan(paper_problem, "quintic")


def test_tool_stays_on_the_path(result, paper_problem):
    assert result.success, result.message
    traj = result.trajectory
    t = traj.grid(1e-3)
    tool = traj.tool_positions(t)
    _, dist = paper_problem.path.project(tool)
    assert dist.max() < 1e-6
    # ... and follows the time law, not just the curve.
    np.testing.assert_allclose(tool, paper_problem.time_law.position(t), atol=1e-6)


def test_rest_to_rest_same_end_points(result, paper_problem):
    traj = result.trajectory
    robot = paper_problem.robot
    assert traj.duration == pytest.approx(paper_problem.duration)
    for tk in (0.0, traj.duration):
        np.testing.assert_allclose(traj(tk, 1), 0.0, atol=1e-12)
        np.testing.assert_allclose(traj(tk, 2), 0.0, atol=1e-12)
    np.testing.assert_allclose(robot.position(traj(0.0)), paper_problem.path.start, atol=1e-10)
    np.testing.assert_allclose(robot.position(traj(traj.duration)), paper_problem.path.end, atol=1e-10)


def test_minimum_norm_velocities(result, paper_problem):
    """qd = J^+ v_des at the grid samples: no null-space motion."""
    robot = paper_problem.robot
    traj = result.trajectory
    for tk in np.linspace(0.1, 1.1, 6):
        q, qd = traj(tk), traj(tk, 1)
        J = robot.jacobian(q)
        v = paper_problem.time_law.velocity(tk)[0]
        np.testing.assert_allclose(J @ qd, v, atol=1e-6)
        null = np.eye(robot.n) - np.linalg.pinv(J) @ J
        assert np.linalg.norm(null @ qd) < 1e-5 * max(1.0, np.linalg.norm(qd))


def test_accelerations_consistent_with_positions(result):
    traj = result.trajectory
    t = traj.t
    qd_fd = np.gradient(traj.q, t, axis=0)
    qdd_fd = np.gradient(traj.qd, t, axis=0)
    np.testing.assert_allclose(qd_fd[2:-2], traj.qd[2:-2], atol=1e-4)
    np.testing.assert_allclose(qdd_fd[2:-2], traj.qdd[2:-2], atol=1e-3)


def test_start_posture_closest_to_reference(result, paper_problem):
    robot = paper_problem.robot
    q0 = result.trajectory(0.0)
    q_ref = robot.mid_configuration()
    J = robot.jacobian(q0)
    null = np.eye(robot.n) - np.linalg.pinv(J) @ J
    assert np.linalg.norm(null @ (q0 - q_ref)) < 1e-6


def test_knots_carry_the_measure(result, paper_problem):
    tangents = paper_problem.path.tangent(paper_problem.path.point_s())
    assert len(result.knots) == paper_problem.path.n_points
    for k, u_t, tk in zip(result.knots, tangents, paper_problem.point_times()):
        sens = sensitivity(paper_problem.robot, k.q)
        assert k.t == pytest.approx(tk)
        assert k.condition_number == pytest.approx(sens.condition_number, rel=1e-12)
        assert k.deviation_deg == pytest.approx(np.rad2deg(sens.deviation_angle(u_t)), abs=1e-9)


def test_torques_within_limits(result, paper_problem):
    assert np.all(np.abs(result.trajectory.tau) <= paper_problem.robot.torque_limits)


def test_jacobian_derivative_matches_finite_differences(paper_robot, arm7):
    for robot in (paper_robot, arm7):
        for q, v, *_ in random_states(robot, 3, seed=31):
            h = 1e-6
            fd = (robot.jacobian(q + h * v) - robot.jacobian(q - h * v)) / (2 * h)
            np.testing.assert_allclose(robot.jacobian_derivative(q, v), fd, atol=1e-7)


def test_reference_option(paper_problem):
    q_ref_deg = [127.3, -73.9, -12.6]
    res = plan(paper_problem, "quintic", q0_deg=q_ref_deg)
    assert res.success, res.message
    # The start posture of the paper's Fig. 3 reaches (0.15, 0.45) m to 5e-4 m: the closest IK
    # posture is within a degree of it.
    assert np.abs(np.rad2deg(res.trajectory(0.0)) - q_ref_deg).max() < 1.0
    with pytest.raises(ProblemError, match=r"planner\.quintic\.q0_deg"):
        plan(paper_problem, "quintic", q0_deg=[1.0, 2.0])
    with pytest.raises(ProblemError, match=r"planner\.quintic\.nope"):
        plan(paper_problem, "quintic", nope=True)
