"""The compare and bench commands: files written, keys present, numbers consistent."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from dynshape.cache import compiler
from dynshape.cli import main
from dynshape.studies.bench import bench_end_to_end, loglog_slope
from dynshape.studies.comparison import compare

from conftest import PROBLEMS

REQUIRED = ("success", "code", "status", "solve_time_s", "max_deviation_deg", "min_condition_number",
            "nominal_path_error_m", "check", "prediction", "monte_carlo")


def test_compare_writes_json_and_figures(tmp_path, capsys):
    out = tmp_path / "cmp"
    code = main(["compare", str(PROBLEMS / "paper_3r_small_noise.toml"), "--trials", "4", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "MC across mm" in printed and "pred across mm" in printed and "randomized" in printed
    data = json.loads((out / "compare.json").read_text())
    assert set(data["planners"]) == {"nlp", "randomized", "quintic"}
    for name, rec in data["planners"].items():
        for key in REQUIRED:
            assert key in rec, (name, key)
        # Every planner succeeds on the paper task, and the independent check agrees.
        assert rec["success"] and rec["check"]["passed"], (name, rec["status"], rec["check"]["failures"])
        mc = rec["monte_carlo"]
        assert mc["trials"] == 4 and mc["tracking"]["controller"] == "none"
        assert rec["prediction"]["across_rms_m"] > 0 and rec["prediction"]["linear"]
        assert 0 < mc["across_rms_m"] <= mc["across_max_m"] < 0.05, name
        assert mc["along_rms_m"] > 0, name
    # Same draws for every planner: aligning u_max with the path (NLP) beats the quintic trajectory.
    planners = data["planners"]
    assert planners["nlp"]["monte_carlo"]["across_rms_m"] < planners["quintic"]["monte_carlo"]["across_rms_m"]
    nlp, rnd = data["planners"]["nlp"], data["planners"]["randomized"]
    # The paper's task file asks for the alignment constraint: exactly aligned and on the path,
    # where the spline through isolated postures is not.
    assert nlp["max_deviation_deg"] <= 1e-3
    assert nlp["nominal_path_error_m"] <= 1e-4 < rnd["nominal_path_error_m"]
    assert {p.name for p in out.iterdir()} >= {"compare.json", "loci.png", "knot_measures.png", "torques.png"}


def test_compare_uses_the_same_disturbance_draws(paper_problem):
    res = compare(paper_problem, trials=3, seed=4, planners=("quintic", "randomized"))
    noise = [res.simulations[name].noise for name in ("quintic", "randomized")]
    np.testing.assert_array_equal(noise[0], noise[1])


def test_compare_bad_planner_name(capsys):
    assert main(["compare", "--planners", "nlp,magic", "--trials", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "magic" in err[0]


def test_bench_writes_json(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--knots", "10,19", "--repeats", "1", "--no-end-to-end", "--out", str(out)]) == 0
    data = json.loads((out / "bench.json").read_text())
    assert data["knots"] == [10, 19] and data["success"] == [True, True]
    # Times are reported, not tested: what is printed is what is written, and the slopes are theirs.
    printed = capsys.readouterr().out
    for key in ("solve_time_s", "build_time_s"):
        assert len(data[key]) == 2 and all(isinstance(v, float) and math.isfinite(v) for v in data[key])
    for build, solve in zip(data["build_time_s"], data["solve_time_s"]):
        ratio = solve / data["randomized_time_s"]
        assert f"{build:.3f}" in printed and f"{solve:.3f}" in printed and f"{ratio:.2f}" in printed
    assert f"randomized planner: {data['randomized_time_s']:.3f} s" in printed
    assert data["solve_loglog_slope"] == loglog_slope(data["knots"], data["solve_time_s"])
    assert data["build_loglog_slope"] == loglog_slope(data["knots"], data["build_time_s"])
    assert "solve / randomized" in printed


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
def test_bench_end_to_end_cold_and_warm(tmp_path, monkeypatch):
    """Fresh processes: a cold cache builds the program, a warm one loads it and the cached baseline.

    A small program compiled without optimization keeps this quick; times are reported, not tested.
    The plans wait for their baseline (a loaded machine would leave it pending at the default budget).
    """
    monkeypatch.setenv("DYNSHAPE_CFLAGS", "-O0")
    monkeypatch.chdir(tmp_path)
    small = {"objective": "across", "midpoints": False, "knots": 10}
    data = bench_end_to_end(PROBLEMS / "paper_3r.toml", repeats=1, nlp_options=small, baseline_budget_s=300.0)
    cold, warm, rnd = data["cold"], data["warm"], data["randomized"]
    if warm["key"] != data["compiled_key"]:
        pytest.skip("dynshape's sources changed while the test ran (another program key)")
    assert cold["program"] == "built" and cold["baseline"] == "computed" and cold["success"]
    assert warm["program"] == "cache" and warm["baseline"] == "cache" and warm["success"]
    assert rnd["success"] and data["compiled"]
    for rec in (cold, warm, rnd):  # one repeat: each record is one process's own times
        assert all(math.isfinite(rec[k]) for k in ("plan_s", "check_s", "import_s", "build_s", "solve_s"))
        assert rec["build_s"] + rec["solve_s"] <= rec["plan_s"]  # the plan's wall time holds both
    assert data["warm_over_randomized"] == warm["plan_s"] / rnd["plan_s"]
    assert data["cold_over_randomized"] == cold["plan_s"] / rnd["plan_s"]
    res = data["resolve"]
    if res["key"] != data["compiled_key"]:  # this process runs the sources it imported
        pytest.skip("dynshape's sources changed while the test ran (another program key)")
    assert res["program"] == "cache" and res["success"]
    assert res["resolve_iterations"] < res["cold_resolve_iterations"]
    assert os.listdir(tmp_path) == []


def test_bench_rejects_bad_knots(capsys):
    assert main(["bench", "--knots", "ten"]) == 2
    assert "knots" in capsys.readouterr().err


def test_closed_loop_compare_records_prediction_and_gains(tmp_path):
    """The default problem (PD tracking): the table has the covariance objective and its gains."""
    out = tmp_path / "cmp"
    assert main(["compare", "--trials", "3", "--out", str(out), "--no-figures",
                 "--planners", "nlp:covariance,quintic"]) == 0
    data = json.loads((out / "compare.json").read_text())
    assert data["tracking"]["controller"] == "pd" and set(data["planners"]) == {"nlp:covariance", "quintic"}
    recs = data["planners"]
    gains = recs["quintic"]["monte_carlo"]["tracking"]
    assert gains["controller"] == "pd" and len(gains["kp"]) == 3 and gains["bandwidth"] == 10.0
    # The closed-loop covariance objective, predicted: well below the comparison trajectory.
    assert recs["nlp:covariance"]["prediction"]["across_rms_m"] < 0.5 * recs["quintic"]["prediction"]["across_rms_m"]


def test_compare_rejects_an_objective_for_the_random_search(capsys):
    assert main(["compare", "--planners", "randomized:covariance", "--trials", "1"]) == 2
    assert "only the NLP" in capsys.readouterr().err
