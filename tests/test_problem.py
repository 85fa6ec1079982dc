"""Problem files: the paper's task, and a robustness suite of broken files.

Each broken file must give a ProblemError whose one-line message names the key or file.
"""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.errors import ProblemError

from conftest import PROBLEMS, ROBOTS

BASE = f"""
name = "t"
[robot]
urdf = "{ROBOTS / 'paper_3r.urdf'}"
[path]
kind = "line"
start = [0.15, 0.45]
end = [-0.15, 0.45]
[timing]
duration = 1.2
"""


def test_paper_problem(paper_problem):
    pr = paper_problem
    assert pr.name == "paper_3r"
    assert pr.robot.n == 3 and pr.robot.task == "xy"
    assert pr.path.kind == "line" and pr.path.n_points == 10
    np.testing.assert_allclose(pr.path.points[[0, -1]], [[0.15, 0.45], [-0.15, 0.45]])
    assert pr.duration == 1.2
    np.testing.assert_allclose(pr.disturbance.variance, [4.0, 4.0, 4.0])
    assert pr.disturbance.period == 0.001 and pr.disturbance.trials == 50
    t = pr.point_times()
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.2) and np.all(np.diff(t) > 0)


def test_defaults_and_relative_urdf(tmp_path):
    (tmp_path / "robots").mkdir()
    (tmp_path / "robots" / "arm.urdf").write_text((ROBOTS / "paper_3r.urdf").read_text())
    text = BASE.replace(str(ROBOTS / "paper_3r.urdf"), "robots/arm.urdf")
    f = tmp_path / "p.toml"
    f.write_text(text)
    pr = dynshape.load_problem(f)
    assert pr.path.n_points == 10 and pr.disturbance.trials == 50
    assert pr.robot.frame == "tool"


def _edit(base: str, old: str, new: str) -> str:
    assert old in base
    return base.replace(old, new)


BROKEN = [
    ("unknown top-level key", "foo = 1\n" + BASE, "unknown key 'foo'"),
    ("unknown timing key", BASE + "foo = 1\n", "timing.foo"),
    ("unknown robot key", _edit(BASE, "[robot]", "[robot]\ncolour = 'red'"), "robot.colour"),
    ("points not an integer", _edit(BASE, "[path]", "[path]\npoints = 'ten'"), "path.points"),
    ("points is a bool", _edit(BASE, "[path]", "[path]\npoints = true"), "path.points"),
    ("too few points", _edit(BASE, "[path]", "[path]\npoints = 1"), "path.points"),
    ("missing path", BASE.split("[path]")[0] + "[timing]\nduration = 1.0\n", r"\[path\]"),
    ("missing urdf key", _edit(BASE, f'urdf = "{ROBOTS / "paper_3r.urdf"}"', 'frame = "tool"'), "robot.urdf"),
    ("urdf file missing", _edit(BASE, "paper_3r.urdf", "nope.urdf"), "nope.urdf"),
    ("start has 3 coords", _edit(BASE, "start = [0.15, 0.45]", "start = [0.15, 0.45, 0.0]"), "path.start"),
    ("start not numbers", _edit(BASE, "start = [0.15, 0.45]", "start = ['a', 'b']"), "path.start"),
    ("unknown path kind", _edit(BASE, 'kind = "line"', 'kind = "spline"'), "path.kind"),
    ("key of another kind", _edit(BASE, "[path]", "[path]\nvertices = [[0, 0], [1, 1]]"), "path.vertices"),
    ("missing end", _edit(BASE, "end = [-0.15, 0.45]", ""), "path.end"),
    ("coincident ends", _edit(BASE, "end = [-0.15, 0.45]", "end = [0.15, 0.45]"), "coincide"),
    ("negative duration", _edit(BASE, "duration = 1.2", "duration = -1.0"), "timing.duration"),
    ("duration a string", _edit(BASE, "duration = 1.2", "duration = 'long'"), "timing.duration"),
    ("negative variance", BASE + "[disturbance]\nvariance = -4.0\n", "disturbance.variance"),
    ("variance per joint, wrong count", BASE + "[disturbance]\nvariance = [1.0, 2.0]\n", "disturbance.variance"),
    ("zero trials", BASE + "[disturbance]\ntrials = 0\n", "disturbance.trials"),
    ("zero period", BASE + "[disturbance]\nperiod = 0.0\n", "disturbance.period"),
    ("unknown planner", BASE + "[planner.magic]\nx = 1\n", "planner.magic"),
    ("bad task", _edit(BASE, "[robot]", "[robot]\ntask = 'xz'"), "robot.task"),
    ("bad frame", _edit(BASE, "[robot]", "[robot]\nframe = 'hand'"), "frame 'hand'"),
    ("torque limits wrong count", _edit(BASE, "[robot]", "[robot]\ntorque_limits = [1.0]"), "robot.torque_limits"),
    ("polyline single vertex", _edit(BASE, 'kind = "line"\nstart = [0.15, 0.45]\nend = [-0.15, 0.45]',
                                     'kind = "polyline"\nvertices = [[0.1, 0.4]]'), "path.vertices"),
    ("arc normal in 2-D", _edit(BASE, 'kind = "line"\nstart = [0.15, 0.45]\nend = [-0.15, 0.45]',
                                'kind = "arc"\ncenter = [0.0, 0.4]\nstart = [0.1, 0.4]\nsweep_deg = 90\nnormal = [0, 0, 1]'),
     "path.normal"),
    ("not TOML", "this is [ not toml", "not valid TOML"),
    ("section is a value", BASE.replace("[timing]\nduration = 1.2", "timing = 3"), "timing"),
]


@pytest.mark.parametrize("label, text, message", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_problem_files(tmp_path, label, text, message):
    f = tmp_path / "broken.toml"
    f.write_text(text)
    with pytest.raises(ProblemError, match=message) as info:
        dynshape.load_problem(f)
    assert "\n" not in str(info.value)


def test_missing_problem_file(tmp_path):
    with pytest.raises(ProblemError, match="not found"):
        dynshape.load_problem(tmp_path / "none.toml")


def test_every_shipped_problem_loads():
    files = sorted(PROBLEMS.glob("*.toml"))
    assert files
    for f in files:
        pr = dynshape.load_problem(f)
        assert pr.path.points.shape == (pr.path.n_points, pr.robot.m)


def test_urdf_from_example_robot_data_is_resolved_or_refused_in_one_line(tmp_path, monkeypatch):
    import importlib.metadata

    from dynshape.model import urdf as urdf_mod

    text = ('[robot]\nurdf = "example-robot-data:ur_description/urdf/no_such_arm.urdf"\n'
            '[path]\nkind = "line"\nstart = [0.4, -0.1, 0.1]\nend = [0.4, 0.1, 0.1]\n[timing]\nduration = 1.0\n'
            '[disturbance]\nvariance = 1e-4\n')
    (tmp_path / "p.toml").write_text(text)

    def missing(name):
        raise importlib.metadata.PackageNotFoundError(name)

    with monkeypatch.context() as m:
        m.setattr(urdf_mod.importlib.metadata, "distribution", missing)
        with pytest.raises(ProblemError, match=r"^robot\.urdf: example-robot-data is not installed \(pip install "
                                               r"'dynshape\[robots\]'\)$"):
            dynshape.load_problem(tmp_path / "p.toml")
    # A fake installation: the package's robots folder with one description.
    site = tmp_path / "site"
    robots = site / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    (robots / "ur_description" / "urdf").mkdir(parents=True)
    (robots / "ur_description" / "urdf" / "ur5_robot.urdf").write_text((ROBOTS / "ur5.urdf").read_text())

    class Dist:
        def locate_file(self, rel):
            return site / rel

    monkeypatch.setattr(urdf_mod.importlib.metadata, "distribution", lambda name: Dist())
    with pytest.raises(ProblemError, match=r"has no ur_description/urdf/no_such_arm\.urdf \(it has: "
                                           r"ur_description/urdf/ur5_robot\.urdf\)"):
        dynshape.load_problem(tmp_path / "p.toml")
    (tmp_path / "p.toml").write_text(text.replace("no_such_arm", "ur5_robot"))
    problem = dynshape.load_problem(tmp_path / "p.toml")
    assert problem.robot.n == 6


def test_an_inclined_torch_must_keep_the_margin_beyond_its_contact(tmp_path, capsys):
    """ur5_arc's bent-neck torch leans its flange-TCP line 53 deg off the held axis: with
    tool.contact = 0.03 m (>= cell.margin, enough for a straight torch) its capsule's end comes
    (0.03 + 0.015) cos 53 deg - 0.015 = 12 mm near the workpiece's face, under the 20 mm margin;
    on a flat face it needs (0.02 + 0.015) / cos 53 deg - 0.015 = 0.044 m."""
    from dynshape.cli import main

    text = (PROBLEMS / "ur5_arc.toml").read_text()
    urdf = str(PROBLEMS / "robots" / "ur5.urdf")
    text = _edit(text, 'urdf = "robots/ur5.urdf"', f'urdf = "{urdf}"')
    shipped = tmp_path / "shipped.toml"
    shipped.write_text(text)
    assert dynshape.load_problem(shipped).cell is not None  # contact 0.06 m: 30 mm left
    short = tmp_path / "short.toml"
    short.write_text(_edit(text, "contact = 0.06", "contact = 0.03"))
    with pytest.raises(ProblemError, match=r"tool.contact = 0.03 m: .* 53 deg off the held axis, cannot keep "
                                           r"cell.margin = 0.02 m from obstacle 'workpiece' at path point 0 .*"
                                           r"set tool.contact >= 0.04\d+ m") as info:
        dynshape.load_problem(short)
    assert "\n" not in str(info.value)
    need = float(str(info.value).rsplit(">= ", 1)[1].split(" m")[0])
    assert abs(need - (0.035 / np.cos(np.radians(53.4)) - 0.015)) < 1e-3
    ok = tmp_path / "enough.toml"
    ok.write_text(_edit(text, "contact = 0.06", f"contact = {need + 1e-3:.4f}"))
    dynshape.load_problem(ok)
    # An axis free to tilt 30 deg towards the flange's side recovers the margin with contact 0.03 m.
    cone = tmp_path / "cone.toml"
    cone.write_text(_edit(_edit(text, "contact = 0.06", "contact = 0.03"),
                          'direction = "-path-normal"        # pointing down onto the workpiece\ntolerance_deg = 0.0',
                          "direction = [0.0, 0.0, -1.0]\ntolerance_deg = 30.0"))
    dynshape.load_problem(cone)
    # The CLI: one line.
    assert main(["solve", str(short), "--out", str(tmp_path / "out")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dynshape: error: tool.contact = 0.03 m")
