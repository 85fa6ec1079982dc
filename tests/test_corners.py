"""Blended polyline corners: constant speed through them, the reported deviation, corners = "stop"."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np
import pytest

import dynshape
from dynshape.errors import ProblemError
from dynshape.task.loader import problem_from_dict, read_toml

ROOT = FsPath(__file__).resolve().parent.parent / "problems"


def _problem(path, timing):
    data = read_toml(ROOT / "paper_3r.toml", "problem file", ProblemError)
    data["path"], data["timing"] = path, timing
    return problem_from_dict(data, base_dir=ROOT)


VERTS = [[0.15, 0.45], [0.0, 0.52], [-0.15, 0.45]]


def test_blended_polyline_keeps_its_speed_through_the_corner():
    problem = _problem({"kind": "polyline", "vertices": VERTS, "blend_radius": 0.05, "points": 12},
                       {"speed": 0.2, "lead_in": 0.01, "lead_out": 0.01})
    (corner,) = problem.path.blend_corners
    assert corner.vertex == 1 and 0 < corner.deviation < 0.05
    assert problem.path.to_dict()["corners"][0]["deviation_m"] == corner.deviation
    plan = dynshape.plan(problem, planner="quintic", check_baseline=False)
    assert plan.success, plan.message
    traj = plan.trajectory
    t = traj.t
    v = np.array([np.linalg.norm(problem.robot.jacobian(q) @ qd) for q, qd in zip(traj.q, traj.qd)])
    s = problem.time_law.s(t)
    lo, hi = problem.path.seam_range
    on = (s >= lo) & (s <= hi)
    assert np.abs(v[on] / 0.2 - 1).max() < 0.01
    through = (s >= corner.s_start) & (s <= corner.s_end)
    assert through.sum() > 50 and np.abs(v[through] / 0.2 - 1).max() < 0.01


def test_stop_corners_are_todays_polyline():
    path = {"kind": "polyline", "vertices": VERTS, "corners": "stop", "points": 12}
    problem = _problem(path, {"duration": 1.5})
    assert problem.path.stops_at_corners and not problem.path.pieces
    law = problem.time_law
    assert law.s(law.segment_times[1], 1) == 0.0  # at rest at the corner
    with pytest.raises(ProblemError, match="cannot run at a constant speed: set path.blend_radius"):
        _problem(path, {"speed": 0.1})
    with pytest.raises(ProblemError, match="blend_radius does not apply"):
        _problem(dict(path, blend_radius=0.02), {"duration": 1.5})
