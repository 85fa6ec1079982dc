"""The clearance check on the shipped UR5 seam: a workpiece under the seam, the table under the arm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dynshape as ds
from dynshape.errors import ProblemError
from dynshape.evaluate.clearance import clearance
from dynshape.model.geometry import Capsule, capsule_distance
from dynshape.task.cell import check_path_clear, read_cell

ROOT = Path(__file__).resolve().parent.parent / "problems"
# The seam runs along y at x = 0.45, z = 0.10: the workpiece's top face carries it.
WORKPIECE = {"kind": "box", "center": [0.45, 0.0, 0.05], "size": [0.30, 0.50, 0.10], "name": "workpiece"}
TABLE = {"kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "name": "table",
         "ignore_links": ["shoulder_link", "upper_arm_link"]}


@pytest.fixture(scope="module")
def ur5():
    return ds.load_problem(ROOT / "ur5_seam.toml")


def _cell(problem, obstacles, margin=0.02, tool=None):
    data = {"obstacle": obstacles, "cell": {"margin": margin}, "tool": tool or {"radius": 0.015, "contact": 0.03}}
    return read_cell(data, problem.robot, ROOT / "robots" / "ur5.urdf", "tool0")


def _skeleton_least(problem, q, box):
    # The independent check: joint origins joined by segments, against the workpiece.
    robot = problem.robot
    import pinocchio as pin

    least = np.inf
    for qk in q[::10]:
        pin.forwardKinematics(robot.model, robot.data, qk)
        origins = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
        for a, b in zip(origins[:-1], origins[1:]):
            least = min(least, capsule_distance(Capsule(a, b, 0.0), box))
    return least


def test_quintic_plan_on_the_ur5_seam_puts_a_link_into_the_workpiece(ur5):
    cell = _cell(ur5, [WORKPIECE, TABLE])
    res = ds.plan(ur5, planner="quintic", check=False)
    traj = res.trajectory
    t = traj.grid()
    report = clearance(ur5.robot, cell, t, traj(t))
    assert not report.ok
    assert report.other == "workpiece" and report.distance < 0
    assert "breaks the 20.0 mm margin" in report.message and report.link in report.message
    # The skeleton (no link thickness) agrees that the arm reaches into the part.
    assert _skeleton_least(ur5, traj(t), cell.obstacles[0]) < report.distance + 0.1


def test_a_motion_far_above_everything_keeps_the_margin(ur5):
    cell = _cell(ur5, [WORKPIECE, TABLE])
    q = np.tile([0.0, -1.57, 0.0, -1.57, 0.0, 0.0], (5, 1))  # the arm straight up
    report = clearance(ur5.robot, cell, np.linspace(0, 1, 5), q)
    assert report.ok and report.distance > 0.03
    assert np.isfinite(report.distance)


def test_self_collision_is_found():
    problem = ds.load_problem(ROOT / "ur5_seam.toml")
    cell = _cell(problem, [])
    # Elbow folded flat: the forearm lies on the upper arm.
    q = np.array([[0.0, -1.57, 3.1, 0.0, 0.0, 0.0]])
    report = clearance(problem.robot, cell, np.zeros(1), q)
    assert not report.ok
    assert {report.link, report.other} <= {c.link for c in cell.capsules}


def test_cell_errors_name_the_key(ur5):
    with pytest.raises(ProblemError, match=r"cell.margin = 0.05 m cannot be kept at the TCP"):
        _cell(ur5, [WORKPIECE], margin=0.05, tool={"radius": 0.015, "contact": 0.01})
    with pytest.raises(ProblemError, match=r"obstacle\[1\]\.ignore_links: 'elbow' is not a link"):
        _cell(ur5, [WORKPIECE, dict(TABLE, ignore_links=["elbow"])])
    with pytest.raises(ProblemError, match="'workpiece' is used twice"):
        _cell(ur5, [WORKPIECE, WORKPIECE])
    with pytest.raises(ProblemError, match="tool.contact needs tool.radius"):
        _cell(ur5, [WORKPIECE], tool={"contact": 0.01})
    cell = _cell(ur5, [WORKPIECE, TABLE])
    check_path_clear(cell, ur5.path.points)  # on the top face: allowed
    with pytest.raises(ProblemError, match=r"path point 0 .* inside obstacle 'workpiece' \(20.0 mm deep\)"):
        check_path_clear(cell, ur5.path.points - [0, 0, 0.02])


def test_tool_capsule_stops_contact_short_of_the_tcp(ur5):
    cell = _cell(ur5, [WORKPIECE], tool={"radius": 0.015, "contact": 0.03})
    tool = cell.capsules[-1]
    assert tool.link == "tool"
    robot = ur5.robot
    frame = robot.model.frames[robot.frame_id]
    tip = frame.placement.translation
    # The capsule's far cap ends 3 cm before the TCP.
    assert np.linalg.norm(tip - tool.capsule.b) - tool.capsule.radius == pytest.approx(0.03)


def test_problem_file_cell_and_post_check(tmp_path):
    # The UR5 seam with its workpiece and table declared: the quintic plan fails the post-check,
    # naming the link, the obstacle and the time; the loader rejects a seam inside the part.
    text = (ROOT / "ur5_seam.toml").read_text().replace('urdf = "robots/ur5.urdf"',
                                                        f'urdf = "{(ROOT / "robots" / "ur5.urdf").as_posix()}"')
    text = text.replace("[tool]\n", "[tool]\nradius = 0.015\ncontact = 0.03\n")
    cell = """
[[obstacle]]
name = "workpiece"
kind = "box"
center = [0.45, 0.0, 0.05]
size = [0.30, 0.50, 0.10]

[[obstacle]]
name = "table"
kind = "plane"
point = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
ignore_links = ["shoulder_link", "upper_arm_link"]

[cell]
margin = 0.02
"""
    path = tmp_path / "cell.toml"
    path.write_text(text + cell)
    problem = ds.load_problem(path)
    assert [o.name for o in problem.cell.obstacles] == ["workpiece", "table"]
    assert problem.fingerprint != ds.load_problem(ROOT / "ur5_seam.toml").fingerprint
    res = ds.plan(problem, planner="quintic")
    assert not res.check.passed
    failure = next(f for f in res.check.failures if "margin" in f)
    assert "workpiece" in failure and "link" in failure and "t = " in failure
    assert res.check.figures["clearance"]["distance_m"] < 0
    sunk = text.replace("start = [0.45, -0.15, 0.10]", "start = [0.45, -0.15, 0.05]")
    path.write_text(sunk + cell)
    with pytest.raises(ProblemError, match=r"path point 0 .* inside obstacle 'workpiece'"):
        ds.load_problem(path)
