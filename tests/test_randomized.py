"""The paper's randomized planner (phases 1-3) on the paper's task, the planar 4R, bad input."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import dynshape
from dynshape.errors import DynshapeError, ProblemError
from dynshape.planners import PlanResult, plan
from dynshape.measure.numeric import PostureMeasure
from dynshape.planners.randomized import plan_randomized
from dynshape.task import problem_from_dict
from dynshape.measure.numeric import sensitivity
from dynshape.model.ik import newton_ik
from dynshape.model.free_joints import PositionEquations, TaskEquations, choose_free_joints
from dynshape.model.redundancy import branch_key, elbow_pair, ik_branches, nearest_turn, one_turn_range, wide_joints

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


# --- higher redundancy: free joints, branches, wide joints (issue 10, item 6) ----------------------


def _ur5() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "ur5.urdf", frame="tool0", task="xyz")


def _seam(urdf: str, frame: str | None, start, end, points: int = 4, **randomized) -> dynshape.Problem:
    robot = {"urdf": str(ROBOTS / urdf), "task": "xyz"}
    if frame:
        robot["frame"] = frame
    return problem_from_dict({
        "robot": robot, "path": {"kind": "line", "start": start, "end": end, "points": points},
        "timing": {"duration": 2.0}, "planner": {"randomized": randomized}}, name="seam")


def test_free_joint_choice_keeps_the_paper_default():
    """Planar arms: the first n - m joints stay free (the paper's plans are unchanged)."""
    for toml in ("paper_3r.toml", "planar_4r_arc.toml"):
        problem = dynshape.load_problem(ROBOTS.parent / toml)
        robot = problem.robot
        for seed in (0, 1, 2):
            choice = choose_free_joints(robot, problem.path.points, seed=seed)
            assert choice.reason == "default" and choice.free == list(range(robot.n - robot.m))
            assert not choice.singular


def test_free_joint_choice_on_a_7_joint_arm(arm7):
    """xyz task: the first four joints would leave the wrist to place the tool (singular)."""
    points = dynshape.Path.line([0.5, -0.15, 0.4], [0.5, 0.15, 0.4], 6).points
    choice = choose_free_joints(arm7, points, seed=0)
    assert choice.reason == "chosen" and len(choice.free) == 4 and not choice.singular
    wrist = (4, 5, 6)
    assert choice.sigma_median[wrist] < 1e-12  # the default's solved joints: singular everywhere
    assert choice.sigma_median[tuple(choice.solved)] > 0.05  # m/rad
    # The shoulder-yaw / shoulder-pitch / elbow remainder (exact branch labels), within a factor
    # of the best draw score.
    assert choice.solved == [0, 1, 3] and choice.free == [2, 4, 5, 6]
    assert choice.draw_score[(0, 1, 3)] >= 0.5 * max(choice.draw_score.values()) > 0.05
    again = choose_free_joints(arm7, points, seed=0)  # deterministic
    assert again.free == choice.free and again.draw_score == choice.draw_score
    # Given free joints win (and are only assessed).
    given = choose_free_joints(arm7, points, seed=0, free=[2, 4, 5, 6])
    assert given.reason == "explicit" and given.free == [2, 4, 5, 6] and not given.singular


def test_singular_free_joints_stop_phase_1_with_a_message():
    problem = _seam("arm7.urdf", None, [0.5, -0.15, 0.4], [0.5, 0.15, 0.4], free_joints=[0, 1, 2, 3])
    res = plan(problem, "randomized", seed=0)
    assert res.code is dynshape.Status.NOT_CONVERGED
    assert res.status.startswith("phase 1 cannot start: with free joints [joint1, joint2, joint3, joint4]")
    assert "singular at every sampled posture" in res.status
    assert "set planner.randomized.free_joints" in res.status and "e.g. [" in res.status
    assert res.iterations["posture_evaluations"] == 0 and res.solve_time_s < 10.0


def test_ik_branches_finds_all_four_on_a_ur5():
    """A 3-joint positioning remainder (UR5, wrist free): up to four solutions, four distinct keys."""
    robot = _ur5()
    free, solved = [3, 4, 5], [0, 1, 2]
    assert elbow_pair(robot, solved) == (1, 2)
    rng = np.random.default_rng(4)
    box = one_turn_range(robot, range(robot.n))
    fours = 0
    for _ in range(6):
        q = rng.uniform(box[:, 0], box[:, 1])
        p = robot.position(q)
        sols = ik_branches(robot, p, q, free)
        dense = ik_branches(robot, p, q, free, seeds_per_joint=7)
        assert len(sols) == len(dense) <= 4
        keys = [branch_key(robot, s, solved) for s in sols]
        assert len(set(keys)) == len(keys) and 0 not in {k for key in keys for k in key}
        assert keys == sorted(keys, reverse=True)
        assert any(branch_key(robot, q, solved) == k for k in keys)
        for s in sols:
            np.testing.assert_allclose(robot.position(s), p, atol=1e-10)
            np.testing.assert_array_equal(s[free], q[free])
            assert np.all(np.abs(s[[0, 1]]) <= np.pi + 1e-9)  # wide joints at the turn nearest mid (0)
        fours += len(sols) == 4
    assert fours >= 4


def test_branch_key_constant_along_a_self_motion():
    """The key changes only through a singularity: tracked by small Newton steps, it never flips."""
    robot = _ur5()
    free, solved = [3, 4, 5], [0, 1, 2]
    rng = np.random.default_rng(5)
    steps = 0
    for _ in range(3):
        q = rng.uniform(-2.0, 2.0, robot.n)
        p = robot.position(q)
        for s in ik_branches(robot, p, q, free):
            key = branch_key(robot, s, solved)
            d = rng.normal(size=3)
            d *= 0.01 / np.linalg.norm(d)
            for _ in range(100):
                q0 = s.copy()
                q0[free] += d
                new, err, _, J, _ = newton_ik(robot, p, q0, solved)
                if err > 1e-10 or np.abs(new - s).max() > 0.2:
                    break  # the branch ends here (the point leaves its workspace)
                s = new
                steps += 1
                assert branch_key(robot, s, solved, J) == key
    assert steps > 500


def test_wide_joints_taken_nearest_the_previous_turn():
    robot = _ur5()
    assert wide_joints(robot) == [0, 1, 3, 4, 5]  # +-2 pi; the elbow has +-pi
    box = one_turn_range(robot, [0, 2])
    np.testing.assert_allclose(box, [[-np.pi, np.pi], [-np.pi, np.pi]])
    q = np.array([3.0, 0.2, 0.1, -3.0, 0.0, 6.0])
    ref = np.array([-3.0, 0.2, 0.1, 3.0, 0.0, 0.0])
    out = nearest_turn(q, ref, [0, 3, 5])
    np.testing.assert_allclose(out, [3.0 - 2 * np.pi, 0.2, 0.1, 2 * np.pi - 3.0, 0.0, 6.0 - 2 * np.pi])
    assert wide_joints(dynshape.load_problem(ROBOTS.parent / "paper_3r.toml").robot) == []  # +-3.141592654


def test_ur5_postures_stay_within_a_turn():
    """UR5, tool0 on a seam: the wrist is free, phase 1 within a turn of mid, no 2 pi jumps.

    The plan does not converge (with the tool point on the flange axis no posture aligns u_max
    with the seam: the best deviation over the whole self-motion is ~50 deg), but its postures
    must still be continuous.
    """
    problem = _seam("ur5.urdf", "tool0", [0.45, -0.15, 0.2], [0.45, 0.15, 0.2], i_max=15)
    res = plan(problem, "randomized", seed=0)
    assert res.info["options"]["free_joints"] == ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    assert res.code is dynshape.Status.NOT_CONVERGED and "did not reach" in res.status
    q = np.array([k.q for k in res.knots])
    assert len(q) == 4
    assert np.all(np.abs(q[0]) <= np.pi + 1e-9)  # phase 1 starts within one turn of mid (0)
    steps = np.abs(np.diff(q, axis=0))
    assert np.all(steps <= problem.robot.velocity_limits * np.diff(problem.point_times())[:, None] + 1e-9)
    lo, hi = problem.robot.position_limits.T
    assert np.all(res.trajectory.q >= lo) and np.all(res.trajectory.q <= hi)


class _PositionAndAxis(TaskEquations):
    """Tool position and its z axis along ``d`` (two equations): m_eff = 5, as a torch constraint."""

    def __init__(self, robot, points, d):
        self.robot, self.pos = robot, PositionEquations(robot, points)
        self.d = np.asarray(d, float) / np.linalg.norm(d)
        e = np.eye(3)[int(np.argmin(np.abs(self.d)))]
        b1 = np.cross(self.d, e)
        self.b = np.array([b1 / np.linalg.norm(b1), np.cross(self.d, b1 / np.linalg.norm(b1))])
        self.m, self.n_points = 5, self.pos.n_points

    def __call__(self, q, k):
        e, Jp = self.pos(q, k)
        r = self.robot
        Jw = pin.computeFrameJacobian(r.model, r.data, q, r.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[3:]
        a = r.data.oMf[r.frame_id].rotation[:, 2]
        # residual target - f: f_i = b_i . a (target 0); df_i/dq = (a x b_i) . J_w
        return (np.concatenate([e, -self.b @ a]),
                np.vstack([Jp, np.cross(a, self.b) @ Jw]))


def test_free_joint_choice_with_a_task_jacobian():
    """m_eff = 5 (position + tool axis) on the UR5: one free joint, a non-singular 5 x 5 remainder."""
    robot = _ur5()
    points = dynshape.Path.line([0.45, -0.15, 0.2], [0.45, 0.15, 0.2], 4).points
    eqs = _PositionAndAxis(robot, points, [0.0, 0.0, -1.0])
    choice = choose_free_joints(robot, points, seed=0, equations=eqs, per_point=8)
    assert len(choice.free) == 1 and len(choice.solved) == 5 and not choice.singular
    assert choice.samples > 0
    # branch_key takes the augmented Jacobian (det of the 5 x 5 remainder, elbow of joints 2-3).
    q = robot.mid_configuration()
    _, J = eqs(q, 0)
    key = branch_key(robot, q, choice.solved, J)
    assert len(key) == 2 and key[0] == int(np.sign(np.linalg.det(J[:, choice.solved])))


def test_phase_1_without_any_posture_names_free_joints(paper_problem):
    """No draw of the free joint reaches point 0 (a range pointing away): the status says what to set."""
    res = plan(paper_problem, "randomized", seed=0, global_range_deg=[-90.0, -80.0], i_max=5)
    assert res.code is dynshape.Status.NOT_CONVERGED
    name = paper_problem.robot.joint_names[0]
    assert res.status.startswith(f"phase 1 cannot start: with free joints [{name}] no draw of them gave a "
                                 "posture reaching path point 0 on any of the 2 IK branches searched")
    assert "set planner.randomized.free_joints" in res.status
