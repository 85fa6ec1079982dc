"""The paper's randomized planner (phases 1-3) on the paper's task, the planar 4R, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.errors import DynshapeError, ProblemError
from dynshape.planners import PlanResult, plan
from dynshape.measure.numeric import PostureMeasure
from dynshape.planners.randomized import plan_randomized
from dynshape.task import problem_from_dict
from dynshape.measure.numeric import sensitivity

from conftest import ROBOTS, random_states


@pytest.fixture(scope="module")
def result(paper_problem) -> PlanResult:
    return plan(paper_problem, "randomized", seed=0)


def test_every_point_converges(result, paper_problem):
    assert result.success, result.status
    assert result.planner == "randomized"
    assert len(result.knots) == paper_problem.path.n_points
    for k in result.knots:
        assert k.converged
        assert k.deviation_deg <= 0.001
    assert result.max_deviation_deg <= 0.001
    it = result.iterations
    assert it["phase1_trials"] >= 1 and it["phase1_iterations"] >= it["phase1_trials"]
    assert len(it["phase2_trials"]) == paper_problem.path.n_points - 1
    assert it["posture_evaluations"] > 0
    # Both elbow branches were searched in phase 1.
    assert {s["branch"] for s in result.info["phase1_searches"]} == {1, -1}


def test_knots_reach_the_path_points(result, paper_problem):
    robot = paper_problem.robot
    np.testing.assert_allclose(result.info["global_range_deg"], np.rad2deg(robot.position_limits[:1]))
    for k, p in zip(result.knots, paper_problem.path.points):
        np.testing.assert_allclose(robot.position(k.q), p, atol=1e-9)
        np.testing.assert_allclose(k.point, p)


def test_reported_measure_equals_sensitivity(result, paper_problem):
    tangents = paper_problem.path.tangent(paper_problem.path.point_s())
    for k, u_t in zip(result.knots, tangents):
        sens = sensitivity(paper_problem.robot, k.q)
        assert k.condition_number == pytest.approx(sens.condition_number, rel=1e-10)
        assert k.deviation_deg == pytest.approx(np.rad2deg(sens.deviation_angle(u_t)), abs=1e-9)


def test_fast_measure_equals_sensitivity(paper_robot, arm7):
    t2 = np.array([0.6, -0.8])
    t3 = np.array([0.0, 0.6, -0.8])
    for robot, t in ((paper_robot, t2), (arm7, t3)):
        measure = PostureMeasure(robot)
        for q, *_ in random_states(robot, 8, seed=21):
            dev, cond = measure(q, t)
            sens = sensitivity(robot, q)
            assert dev == pytest.approx(sens.deviation_angle(t), abs=1e-10)
            assert cond == pytest.approx(sens.condition_number, rel=1e-9)


def test_spline_through_the_knots(result, paper_problem):
    traj = result.trajectory
    t = paper_problem.point_times()
    assert traj.duration == pytest.approx(paper_problem.duration)
    for k, tk in zip(result.knots, t):
        assert k.t == pytest.approx(tk)
        np.testing.assert_allclose(traj(tk), k.q, atol=1e-12)
    np.testing.assert_allclose(traj(0.0, 1), 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(traj.duration, 1), 0.0, atol=1e-12)


def test_torques_within_limits(result, paper_problem):
    robot = paper_problem.robot
    tau = result.trajectory.tau
    assert np.all(np.abs(tau) <= robot.torque_limits)
    np.testing.assert_allclose(result.info["max_abs_torque"], np.abs(tau).max(axis=0))
    # Independent check of one sample: RNEA at the spline's state.
    tk = 0.5
    traj = result.trajectory
    np.testing.assert_allclose(traj.torques(np.array([tk]))[0],
                               robot.inverse_dynamics(traj(tk), traj(tk, 1), traj(tk, 2)))


def test_same_seed_same_result(result, paper_problem):
    again = plan(paper_problem, "randomized", seed=0)
    np.testing.assert_array_equal(again.knot_q, result.knot_q)
    assert again.iterations == result.iterations


def test_other_seed_converges(result, paper_problem):
    other = plan(paper_problem, "randomized", seed=7)
    assert other.success, other.status
    assert other.max_deviation_deg <= 0.001


def test_i_max_stops_the_search(paper_problem):
    res = plan(paper_problem, "randomized", seed=0, i_max=3, candidates=1)
    assert not res.success
    assert "did not reach 0.001 deg" in res.status
    assert all(it <= 3 for it in res.iterations["phase2_iterations"])
    assert "path point" in res.status


def test_planar_4r_two_free_joints():
    """r = n - m = 2: both free joints searched (5 local moves), IK for the last two."""
    data = {
        "name": "planar4_short",
        "robot": {"urdf": str(ROBOTS / "planar_4r.urdf")},
        "path": {"kind": "line", "start": [0.30, 0.30], "end": [0.26, 0.32], "points": 4},
        "timing": {"duration": 1.0},
    }
    problem = problem_from_dict(data)
    robot = problem.robot
    assert robot.n == 4 and robot.m == 2
    res = plan_randomized(problem, seed=0)
    assert len(res.knots) == 4
    tangents = problem.path.tangent(problem.path.point_s())
    for k, p, u_t in zip(res.knots, problem.path.points, tangents):
        assert k.converged and k.deviation_deg <= 0.001
        np.testing.assert_allclose(robot.position(k.q), p, atol=1e-9)
        sens = sensitivity(robot, k.q)
        assert k.condition_number == pytest.approx(sens.condition_number, rel=1e-10)
    assert res.info["options"]["free_joints"] == robot.joint_names[:2]


def test_unreachable_path_point(tmp_path):
    toml = tmp_path / "far.toml"
    toml.write_text(f"""
name = "far"
[robot]
urdf = "{ROBOTS / 'paper_3r.urdf'}"
[path]
kind = "line"
start = [0.15, 0.45]
end = [0.15, 0.95]
points = 6
[timing]
duration = 1.0
""")
    problem = dynshape.load_problem(toml)
    # Points at y = 0.45 + 0.1 k; reach is l1 + l2 + l3 = 0.6 m, so points 2..5 are out.
    far = [i for i, p in enumerate(problem.path.points) if np.linalg.norm(p) > 0.6]
    assert far[0] == 2
    res = plan(problem, "randomized", seed=0)
    assert not res.success
    assert "path point 2" in res.status and "out of reach" in res.status
    assert res.trajectory is None


def test_options_are_validated(paper_problem):
    with pytest.raises(ProblemError, match=r"planner\.randomized\.bogus"):
        plan(paper_problem, "randomized", bogus=1)
    with pytest.raises(ProblemError, match=r"planner\.randomized\.i_max"):
        plan(paper_problem, "randomized", i_max="100")
    with pytest.raises(ProblemError, match=r"planner\.randomized\.epsilon_deg"):
        plan(paper_problem, "randomized", epsilon_deg=-1.0)
    with pytest.raises(ProblemError, match=r"planner\.randomized\.free_joints"):
        plan(paper_problem, "randomized", free_joints=[0, 1])
    with pytest.raises(ProblemError, match=r"planner\.randomized\.global_range_deg"):
        plan(paper_problem, "randomized", global_range_deg=[10, -10])


def test_problem_file_options_used(paper_problem):
    """[planner.randomized] of the problem file reaches the planner; keyword options win."""
    assert paper_problem.options("randomized")["epsilon_deg"] == 0.001
    changed = paper_problem.with_changes(planner={"randomized": {"i_max": 2, "candidates": 1}})
    res = plan(changed, "randomized", seed=0)
    assert res.info["options"]["i_max"] == 2 and not res.success
    res = plan(changed, "randomized", seed=0, i_max=2000)
    assert res.info["options"]["i_max"] == 2000


def test_unknown_planner(paper_problem):
    with pytest.raises(DynshapeError, match="randomized, quintic, nlp"):
        plan(paper_problem, "simplex")
