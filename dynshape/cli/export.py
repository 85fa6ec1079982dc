"""``dynshape export RESULT.json --format csv|jointtrajectory|urscript --rate HZ --out FILE``.

Rebuilds the planned motion from the knot data in ``result.json`` (no re-planning) and writes it
for a robot controller (:mod:`dynshape.trajectory.export`). The robot (joint names, dynamics for the
torques) comes from the problem file the result names, or from ``--problem``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dynshape.errors import DynshapeError
from dynshape.trajectory.export import FORMATS, export_trajectory
from dynshape.task import load_problem
from dynshape.trajectory import Trajectory

NAME = "export"
HELP = "write a solved plan's joint trajectory for a robot controller (CSV, ROS JointTrajectory, URScript)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("result", help="result.json written by 'dynshape solve'")
    parser.add_argument("--format", required=True, choices=FORMATS)
    parser.add_argument("--rate", type=float, default=500.0, help="controller rate, Hz (default 500)")
    parser.add_argument("--out", required=True, help="file to write")
    parser.add_argument("--problem", help="problem file (default: the one the result names)")


def load_trajectory(result: str | Path, problem: str | Path | None = None) -> Trajectory:
    """The planned motion of a ``result.json``, rebuilt from its knot data."""
    path = Path(result)
    if not path.is_file():
        raise DynshapeError(f"result file not found: {path}")
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DynshapeError(f"{path} is not a result file (not JSON: {exc})") from None
    traj = rec.get("trajectory") if isinstance(rec, dict) else None
    if not traj:
        raise DynshapeError(f"{path} holds no trajectory (the plan failed: {rec.get('status', '?')})")
    if not traj.get("knots"):
        raise DynshapeError(f"{path} has no knot data to rebuild the trajectory from (written by an older dynshape)")
    source = problem or (rec.get("problem") or {}).get("source")
    if not source:
        raise DynshapeError(f"{path} names no problem file: give --problem")
    robot = load_problem(source).robot
    names = (rec.get("problem") or {}).get("robot", {}).get("joints")
    if names is not None and list(names) != list(robot.joint_names):
        raise DynshapeError(f"the problem's robot has joints {robot.joint_names}, the result's {names}")
    return Trajectory.from_knots(robot, traj["knots"])


def run(args: argparse.Namespace) -> int:
    traj = load_trajectory(args.result, args.problem)
    out = export_trajectory(traj, args.out, args.format, args.rate)
    print(f"wrote {out} ({args.format}, {args.rate:g} Hz, {traj.duration:.6g} s)")
    return 0
