"""Figures along a seam's arc length (dynshape.output.plot.seam) and their place in the reports."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np
import pytest

import dynshape as ds
from dynshape.errors import DynshapeError
from dynshape.output import plot
from dynshape.output.plot.seam import seam_arc_length, seam_profile
from dynshape.output.report import solve_report
from dynshape.planners.registry import run_planner
from dynshape.planners.result import PlanResult, Status

ROOT = FsPath(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def saddle():
    problem = ds.load_problem(ROOT / "ur5_saddle.toml")
    return problem, run_planner(problem, "quintic")


def test_profile_is_along_the_seam(saddle):
    problem, plan = saddle
    prof = seam_profile(problem, plan)
    lo, hi = problem.path.seam_range
    # 0 at the seam's first point, negative on the lead-in, the seam's length at its last point.
    assert prof["s"][0] == pytest.approx(-lo) and prof["s"][-1] == pytest.approx(problem.path.length - lo)
    on = (prof["s"] >= 0) & (prof["s"] <= hi - lo)
    assert np.abs(prof["speed"][on] / problem.constant_speed.speed - 1).max() < 1e-6
    assert prof["path_error"].max() < 1e-9 and prof["axis_error"].max() < 1e-5
    assert np.allclose(seam_arc_length(problem, [0.0, problem.duration]), [-lo, problem.path.length - lo])
    with pytest.raises(DynshapeError, match="no trajectory"):
        seam_profile(problem, PlanResult(planner="quintic", status=Status.UNREACHABLE, message="x"))


def test_figure_panels_and_lines(saddle):
    problem, plan = saddle
    sim = ds.simulate(problem, plan.trajectory, trials=3, seed=0)
    fig = plot.along_seam(problem, {"quintic": plan}, {"quintic": sim})
    axes = fig.get_axes()
    assert [a.get_ylabel().split(" [")[0] for a in axes] == ["tool speed", "speed error", "path error", "axis off",
                                                             "across RMS"]
    assert [ln.get_label() for ln in axes[-1].get_lines()] == ["quintic normal", "quintic lateral"]
    x = axes[0].get_lines()[0].get_xdata()
    assert x.min() < 0 < np.diff(problem.path.seam_range)[0] < x.max()
    assert axes[-1].get_xlabel().startswith("arc length along the seam")


def test_solve_report_writes_the_seam_figure(saddle, tmp_path):
    problem, plan = saddle
    written = solve_report(problem, plan, None, tmp_path)
    assert "seam.png" in {p.name for p in written} and (tmp_path / "seam.png").stat().st_size > 0
    line = ds.load_problem(ROOT / "ur5_seam.toml")
    res = run_planner(line, "quintic")
    (tmp_path / "line").mkdir()
    names = {p.name for p in solve_report(line, res, None, tmp_path / "line")}
    assert "seam.png" not in names and "joints.png" in names


def test_compare_report_writes_the_seam_figure(saddle, tmp_path):
    from dynshape.output.report import compare_report
    from dynshape.studies.comparison import ComparisonResult
    problem, plan = saddle
    sim = ds.simulate(problem, plan.trajectory, trials=2, seed=0)
    comp = ComparisonResult(problem=problem, results={"quintic": plan}, simulations={"quintic": sim}, trials=2)
    names = {p.name for p in compare_report(comp, tmp_path)}
    assert {"compare.json", "seam.png"} <= names
