"""Command line: outputs, exit codes, one-line errors, atomic output directories."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import dynshape
from dynshape.cli import main
from dynshape.task import default_problem_path
from dynshape.measure.selfmotion import self_motion

from conftest import PAPER_POSTURE_A, ROBOTS, one_error_line


def _snapshot(d):
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


# --- sensitivity -----------------------------------------------------------------------------------

def test_sensitivity_at_the_paper_posture(capsys):
    assert main(["sensitivity", "--q", "127.3", "-73.9", "-12.6"]) == 0
    out = capsys.readouterr().out
    assert "condition number: 5.76" in out
    assert "posture q: (127.30, -73.90, -12.60) deg" in out
    sens = dynshape.sensitivity(dynshape.load_problem(default_problem_path()).robot, PAPER_POSTURE_A)
    assert f"u_max: ({sens.u_max[0]:.4f}, {sens.u_max[1]:.4f})" in out
    dev = np.rad2deg(sens.deviation_angle([-1.0, 0.0]))
    assert f"deviation of u_max from the path direction: {dev:.3f} deg" in out


def test_sensitivity_radians_and_fig4_posture(capsys):
    assert main(["sensitivity", "--rad", "--q", *map(repr, PAPER_POSTURE_A.tolist())]) == 0
    assert "condition number: 5.76" in capsys.readouterr().out
    assert main(["sensitivity", "--deg", "--q", "73.1", "43.9", "-93.3"]) == 0
    assert "condition number: 3.30" in capsys.readouterr().out


def test_sensitivity_report_at_path_start(capsys):
    assert main(["sensitivity", "--samples", "360"]) == 0
    out = capsys.readouterr().out
    assert "best aligned postures" in out
    problem = dynshape.load_problem(default_problem_path())
    best = self_motion(problem.robot, problem.path.start, samples=360, direction=problem.path.tangent(0.0),
                       refine=True)
    aligned = best.deviation_deg < 1e-3
    assert aligned.any()
    c = best.condition_number[aligned].max()
    m = re.search(r"paper's choice \(aligned, largest c\): .* c = ([0-9.]+)", out)
    assert m and m.group(1) == f"{c:.2f}"


def test_sensitivity_writes_figures(tmp_path, capsys):
    out = tmp_path / "figs" / "arm.png"
    assert main(["sensitivity", "--q", "127.3", "-73.9", "-12.6", "--out", str(out), "--sweep",
                 "--samples", "90"]) == 0
    for p in (out, tmp_path / "figs" / "arm-sweep.png"):
        assert p.read_bytes()[:4] == b"\x89PNG"
    assert f"wrote {out}" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["sensitivity", "--problem", "no/such/problem.toml"], "problem file not found"),
    (["sensitivity", "--q", "127.3", "-73.9"], "--q has 2 values but robot"),
    (["sensitivity", "--sweep"], "--sweep"),
    (["sensitivity", "--out", "fig.txt"], "expected a .png"),
    (["sensitivity", "--q", "1", "x"], "invalid float value"),
    (["solve", "no/such/problem.toml", "--planner", "quintic", "--out", "o"], "problem file not found"),
    (["solve", str(default_problem_path()), "--planner", "magic", "--out", "o"], "invalid choice"),
])
def test_bad_input_one_line_exit_2(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert match in one_error_line(captured.err)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_unknown_toml_key_exit_2(tmp_path, capsys):
    text = default_problem_path().read_text()
    text = text.replace('urdf = "robots/paper_3r.urdf"', f'urdf = "{ROBOTS / "paper_3r.urdf"}"')
    text = text.replace("[timing]\n", "[timing]\nspeed = 2.0\n")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert main(["sensitivity", "--problem", str(bad)]) == 2
    assert "timing.speed" in one_error_line(capsys.readouterr().err)
    assert main(["solve", str(bad), "--planner", "randomized", "--out", str(tmp_path / "o")]) == 2
    assert "timing.speed" in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "o").exists()


def test_help_via_python_m():
    proc = subprocess.run([sys.executable, "-m", "dynshape", "--help"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "sensitivity" in proc.stdout and "solve" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "dynshape", "solve", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and "--planner" in proc.stdout


def test_no_command_prints_help_exit_2(capsys):
    assert main([]) == 2
    assert "usage: dynshape" in capsys.readouterr().err


# --- solve ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("planner", ["randomized", "quintic"])
def test_solve_writes_result_and_figures(planner, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["solve", str(default_problem_path()), "--planner", planner, "--trials", "3", "--seed", "1",
               "--out", str(out)])
    data = json.loads((out / "result.json").read_text())
    assert rc == (0 if data["success"] else 1)
    assert data["planner"] == planner and data["seed"] == 1 and data["trials"] == 3
    assert data["simulation"]["trials"] == 3
    assert data["problem"]["name"] == "paper_3r_pd"
    assert len(data["knots"]) == 10
    for name in ("postures", "joints", "tool_x", "torque", "loci", "knot_measures"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert f"planner {planner}:" in printed and "across-path RMS" in printed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temp dir left


def test_solve_failure_midway_leaves_previous_result(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    argv = ["solve", str(default_problem_path()), "--planner", "quintic", "--trials", "2", "--out", str(out)]
    assert main(argv + ["--no-figures"]) in (0, 1)
    assert [p.name for p in out.iterdir()] == ["result.json"]
    before = _snapshot(out)

    import dynshape.output.plot

    def boom(*args, **kwargs):
        raise RuntimeError("figure crashed")

    monkeypatch.setattr(dynshape.output.plot, "loci", boom)  # fails after result.json was written to the temp dir
    with pytest.raises(RuntimeError, match="figure crashed"):
        main(argv + ["--seed", "5"])
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]

    import dynshape.evaluate

    def bad_sim(*args, **kwargs):
        raise dynshape.DynshapeError("simulation diverged (non-finite state) in trial 0")

    monkeypatch.setattr(dynshape.evaluate, "simulate", bad_sim)
    capsys.readouterr()
    assert main(argv) == 2
    assert "diverged" in one_error_line(capsys.readouterr().err)
    assert _snapshot(out) == before


def test_solve_failed_plan_never_replaces_a_result(tmp_path, monkeypatch, capsys):
    import dynshape.evaluate

    out = tmp_path / "run"
    argv = ["solve", str(default_problem_path()), "--planner", "quintic", "--trials", "2", "--out", str(out),
            "--no-figures"]
    assert main(argv) == 0
    before = _snapshot(out)
    real = dynshape.evaluate.plan

    def failing(*args, **kwargs):
        res = real(*args, **kwargs)
        res.fail(dynshape.Status.INFEASIBLE, "path point 3: synthetic failure")
        return res

    monkeypatch.setattr(dynshape.evaluate, "plan", failing)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "path point 3: synthetic failure" in err and "Traceback" not in err and "left as it was" in err
    failed = json.loads((out / "result.failed.json").read_text())
    assert failed["success"] is False and failed["status"] == "path point 3: synthetic failure"
    after = _snapshot(out)
    assert after["result.json"] == before["result.json"]  # the earlier success is untouched
    # The next success removes the stale failure.
    monkeypatch.setattr(dynshape.evaluate, "plan", real)
    assert main(argv) == 0 and not (out / "result.failed.json").exists()


def test_solve_without_planner_uses_the_nlp(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["solve", str(default_problem_path()), "--trials", "2", "--out", str(out), "--no-figures"]) == 0
    data = json.loads((out / "result.json").read_text())
    assert data["planner"] == "nlp" and data["prediction"]["across_rms_m"] > 0
    assert data["simulation"]["tracking"]["controller"] == "pd"
