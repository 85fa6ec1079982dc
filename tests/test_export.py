"""Export for robot controllers: CSV rows, ROS JointTrajectory JSON, URScript, from result.json."""

from __future__ import annotations

import json
from pathlib import Path as FsPath

import numpy as np
import pytest

import dynshape
from dynshape.cli import main
from dynshape.errors import DynshapeError
from dynshape.trajectory.export import UR_JOINTS, controller_times, render
from dynshape.task import load_problem
from dynshape.trajectory import Trajectory

ROOT = FsPath(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    out = tmp_path_factory.mktemp("solve")
    code = main(["solve", str(ROOT / "problems" / "paper_3r.toml"), "--planner", "quintic",
                 "--out", str(out), "--no-figures", "--trials", "2"])
    assert code == 0
    return out / "result.json"


def _read_csv(path):
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.loadtxt(path, delimiter=",", skiprows=1)


def test_csv_rows_match_rate_and_duration_and_resample_the_plan(solved, tmp_path):
    out = tmp_path / "traj.csv"
    assert main(["export", str(solved), "--format", "csv", "--rate", "250", "--out", str(out)]) == 0
    header, rows = _read_csv(out)
    rec = json.loads(solved.read_text())
    T = rec["trajectory"]["duration_s"]
    n = rec["problem"]["robot"]["n"]
    assert header == ["t"] + [f"{k}{j}" for k in ("q", "qd", "qdd", "tau") for j in range(1, n + 1)]
    assert rows.shape == (int(np.ceil(T * 250 - 1e-9)) + 1, 1 + 4 * n)
    assert np.allclose(np.diff(rows[:, 0]), 1 / 250, rtol=0, atol=1e-12) and rows[-1, 0] >= T
    # Re-sampling: quintic Hermite pieces through the rows against the plan (re-planned with the same seed).
    problem = load_problem(ROOT / "problems" / "paper_3r.toml")
    plan = dynshape.plan(problem, planner="quintic")
    t_rows = np.minimum(rows[:, 0], T)
    keep = np.concatenate([[True], np.diff(t_rows) > 0])
    table = Trajectory.hermite(problem.robot, t_rows[keep], rows[keep, 1:1 + n], rows[keep, 1 + n:1 + 2 * n],
                               rows[keep, 1 + 2 * n:1 + 3 * n])
    t = np.linspace(0, T, 1777)
    assert np.abs(table(t) - plan.trajectory(t)).max() < 1e-9
    assert np.abs(rows[:, 1:1 + n] - plan.trajectory(t_rows)).max() < 1e-12


def test_result_knots_rebuild_the_trajectory_exactly(solved):
    from dynshape.cli.export import load_trajectory
    traj = load_trajectory(solved)
    rec = json.loads(solved.read_text())["trajectory"]
    t = np.asarray(rec["t"])
    assert np.abs(traj(t) - np.asarray(rec["q"])).max() < 1e-12
    assert np.abs(traj(t, 1) - np.asarray(rec["qd"])).max() < 1e-12


def test_joint_trajectory_has_the_message_fields(solved, tmp_path):
    out = tmp_path / "traj.json"
    assert main(["export", str(solved), "--format", "jointtrajectory", "--rate", "100", "--out", str(out)]) == 0
    msg = json.loads(out.read_text())
    assert set(msg) == {"header", "joint_names", "points"}
    assert msg["header"]["stamp"] == {"sec": 0, "nanosec": 0} and msg["header"]["frame_id"] == ""
    n = len(msg["joint_names"])
    assert all(isinstance(j, str) for j in msg["joint_names"])
    for k, pt in enumerate(msg["points"]):
        assert set(pt) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
        assert all(len(pt[f]) == n and all(isinstance(v, float) for v in pt[f])
                   for f in ("positions", "velocities", "accelerations", "effort"))
        tf = pt["time_from_start"]
        assert set(tf) == {"sec", "nanosec"} and isinstance(tf["sec"], int) and 0 <= tf["nanosec"] < 10 ** 9
        assert tf["sec"] * 10 ** 9 + tf["nanosec"] == k * 10 ** 7


def test_urscript_streams_servoj_in_controller_order():
    problem = load_problem(ROOT / "problems" / "ur5_seam.toml")
    robot = problem.robot
    t = np.array([0.0, 0.5, 1.0])
    q = np.array([[0.1, -1.0, 1.2, -1.5, -1.6, 0.2], [0.2, -1.1, 1.3, -1.4, -1.5, 0.3], [0.3, -1.2, 1.4, -1.3, -1.4, 0.4]])
    traj = Trajectory.hermite(robot, t, q, np.zeros_like(q), np.zeros_like(q))
    text = render(traj, "urscript", 125)
    servo = [ln for ln in text.splitlines() if ln.strip().startswith("servoj(")]
    assert len(servo) == controller_times(1.0, 125).size == 126
    order = [robot.joint_names.index(j) for j in UR_JOINTS]
    first = np.array(json.loads(servo[0].split("servoj(")[1].split("]")[0] + "]"))
    assert np.array_equal(first, q[0, order]) and "t=0.008," in servo[0]
    assert text.splitlines()[0] == "def dynshape_trajectory():" and "movej(" in text


def test_errors_are_one_line(solved, tmp_path, capsys):
    with pytest.raises(DynshapeError, match="needs a Universal Robots arm"):
        render(Trajectory.hermite(load_problem(ROOT / "problems" / "paper_3r.toml").robot, [0, 1],
                                  np.zeros((2, 3)), np.zeros((2, 3))), "urscript", 125)
    assert main(["export", str(solved), "--format", "csv", "--rate", "0", "--out", str(tmp_path / "x.csv")]) == 2
    assert main(["export", str(tmp_path / "missing.json"), "--format", "csv", "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-2].startswith("dynshape: error: export rate must be a positive")
    assert err[-1].startswith("dynshape: error: result file not found")
