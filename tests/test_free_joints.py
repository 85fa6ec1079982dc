"""Free joints (dynshape.model.free_joints): the choice of the free joints, task equations, full IK."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import dynshape
from dynshape.model.free_joints import (AxisEquations, PositionEquations, TaskEquations, choose_free_joints,
                                        newton_on, reaching_postures)
from dynshape.model.orientation import Orientation
from dynshape.model.redundancy import branch_key
from dynshape.model.task_space import task_and_jacobian

from conftest import ROBOTS


def _ur5() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "ur5.urdf", frame="tool0", task="xyz")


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


def test_axis_equations_are_the_task_rows():
    """The lean position + held-axis rows equal task_space's (the same equations, evaluated faster)."""
    robot = _ur5()
    orient = Orientation("z", [0.0, 0.3, -1.0])
    rng = np.random.default_rng(6)
    points = rng.uniform(-0.4, 0.4, size=(3, 3))
    eqs = AxisEquations(robot, points, orient)
    for k in range(3):
        q = rng.uniform(-2.0, 2.0, robot.n)
        e, J = eqs(q, k)
        e_ref, J_ref = task_and_jacobian(robot, q, points[k], orient)
        np.testing.assert_allclose(e, e_ref, atol=1e-14)
        np.testing.assert_allclose(J, J_ref, atol=1e-13)


def test_full_ik_stays_inside_the_limits_and_newton_on_completes_a_draw():
    """reaching_postures: every posture reaches the point inside the limits; fixing its free joints,
    Newton on the solved joints from a perturbed seed returns to the same task (limits unchecked)."""
    robot = _ur5()
    q_true = np.array([0.3, -1.2, 1.4, -0.8, 1.1, 0.2])
    p = robot.position(q_true)
    eqs = PositionEquations(robot, p[None])
    found = reaching_postures(robot, eqs, [0], 8, np.random.default_rng(3))[0]
    assert len(found) >= 4
    lo, hi = robot.position_limits.T
    for q in found:
        np.testing.assert_allclose(robot.position(q), p, atol=1e-10)
        assert np.all((q >= lo) & (q <= hi))
    solved = [0, 1, 2]
    seed = found[0].copy()
    seed[solved] += 0.05
    q, J = newton_on(lambda x: eqs.at(x, p), seed, solved)
    np.testing.assert_allclose(robot.position(q), p, atol=1e-10)
    np.testing.assert_array_equal(q[3:], seed[3:])
    np.testing.assert_array_equal(J, robot.jacobian(q))
    assert newton_on(lambda x: eqs.at(x, 3.0 * p), seed, solved) is None  # out of reach: None, not a posture
