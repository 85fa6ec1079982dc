"""Loading robots: frames, tasks, limits, bad URDFs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import dynshape
from dynshape.errors import ModelError

from conftest import DATA, ROBOTS


def test_paper_robot_attributes(paper_robot):
    assert paper_robot.n == 3 and paper_robot.m == 2
    assert paper_robot.task == "xy"
    assert paper_robot.frame == "tool"
    np.testing.assert_allclose(paper_robot.torque_limits, [70, 15, 15])
    assert paper_robot.position_limits.shape == (3, 2)
    assert np.all(paper_robot.velocity_limits > 0)


def test_paper_robot_geometry(paper_robot):
    """l1 = l2 = l3 = 0.2 m: both postures of Figs. 3-4 reach p = (0.15, 0.45) m."""
    for q in ([127.3, -73.9, -12.6], [73.1, 43.9, -93.3]):
        np.testing.assert_allclose(paper_robot.position(np.deg2rad(q)), [0.15, 0.45], atol=1e-3)  # angles printed to 0.1 deg
    np.testing.assert_allclose(paper_robot.position(np.zeros(3)), [0.6, 0.0], atol=1e-12)


def test_default_frame_and_task(arm7):
    assert arm7.frame == "tool"
    assert arm7.task == "xyz" and arm7.m == 3 and arm7.n == 7
    planar = dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf")  # frame defaults to the tip
    assert planar.frame == "tool" and planar.task == "xy"


def test_task_override(paper_robot):
    robot = dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf", task="xyz")
    assert robot.m == 3
    np.testing.assert_allclose(robot.position(np.zeros(3))[:2], paper_robot.position(np.zeros(3)))


def test_continuous_joint_becomes_revolute(mixed_robot):
    assert mixed_robot.n == 3
    assert mixed_robot.kinds == ["R", "R", "P"]
    np.testing.assert_allclose(mixed_robot.position_limits[1], [-2 * np.pi, 2 * np.pi])


def test_branch_joints_are_locked():
    """A frame on one branch of a tree: the joints of the other branches are locked."""
    model = pin.buildSampleModelManipulator()
    robot = dynshape.Robot.from_model(model, frame="elbow_body")
    assert robot.n < model.nv


@pytest.mark.parametrize("content, message", [
    ("not xml at all <", "not valid XML"),
    ("<robot name='x'><link name='a'/></robot>", "no inertia|singular|no frames|fewer"),
    ("<html/>", "expected <robot>"),
])
def test_bad_urdf(tmp_path, content, message):
    path = tmp_path / "bad.urdf"
    path.write_text(content)
    with pytest.raises(ModelError, match=message):
        dynshape.Robot.from_urdf(path)


def test_missing_urdf(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        dynshape.Robot.from_urdf(tmp_path / "nope.urdf")


def test_unknown_frame():
    with pytest.raises(ModelError, match="frame 'nope'"):
        dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf", frame="nope")


def test_massless_link_is_rejected(tmp_path):
    text = (DATA / "mixed_joints.urdf").read_text()
    # Remove every inertial element: the mass matrix becomes singular.
    import re
    text = re.sub(r"<inertial>.*?</inertial>", "", text, flags=re.S)
    path = tmp_path / "massless.urdf"
    path.write_text(text)
    with pytest.raises(ModelError, match="singular"):
        dynshape.Robot.from_urdf(path)


def test_wrong_joint_count(paper_robot):
    with pytest.raises(ValueError, match="expected 3 joint values"):
        paper_robot.position([0.0, 1.0])


def test_paper_arm_calibration(paper_robot):
    """The calibrated URDF reaches the paper's condition numbers (5.76, 3.30) within 0.01.

    The printed maximum diagonals (1.880, 0.200, 0.024) kg m^2 cannot be met together with the
    condition numbers by a plausible arm of this form (see problems/calibrate_paper_3r.py); the
    URDF keeps the values its header states, checked here so that file and comment agree.
    """
    conds = [dynshape.sensitivity(paper_robot, np.deg2rad(q)).condition_number
             for q in ([127.3, -73.9, -12.6], [73.1, 43.9, -93.3])]
    np.testing.assert_allclose(conds, [5.76, 3.30], atol=0.01)
    grid = np.linspace(-2.9, 2.9, 59)
    diag = np.max([np.diag(paper_robot.mass_matrix([0.0, a, b])) for a in grid for b in grid], axis=0)
    np.testing.assert_allclose(diag, [0.7400, 0.1955, 0.0297], rtol=2e-3)
    assert abs(diag[1] - 0.200) / 0.200 < 0.025  # M22 is the one diagonal near its target
