"""Weight sweeps: inputs, the Pareto front on known answers, a real sweep cross-checked, figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from dynshape import Disturbance, Path
from dynshape.output.plot import sweep as plot_sweep
from dynshape.errors import DynshapeError, ProblemError
from dynshape.output.files import to_jsonable
from dynshape.planners.nlp import DEFAULT_WEIGHTS
from dynshape.measure.numeric import gravity_acts, normal_basis, sensitivity
from dynshape.evaluate import simulate
from dynshape.studies.sweep import across_gain, log_weights, pareto_front, records_table, resimulate, weight_sweep

NAN = float("nan")


# --- inputs -------------------------------------------------------------------------------------

def test_log_weights_are_geometric_and_include_the_ends():
    w = log_weights(0.1, 1e3, 5)
    assert w[0] == pytest.approx(0.1) and w[-1] == pytest.approx(1e3)
    np.testing.assert_allclose(w[1:] / w[:-1], 10.0, rtol=1e-12)
    assert log_weights(2.0, 2.0, 1).tolist() == [2.0]
    for bad in [(0.0, 1.0, 3), (1.0, -1.0, 3), (1.0, 10.0, 0), (1.0, NAN, 2)]:
        with pytest.raises(DynshapeError):
            log_weights(*bad)


@pytest.mark.parametrize("kwargs, match", [
    ({}, "exactly one weight"),
    ({"w_dev": [1.0, 2.0], "w_cond": [1.0, 2.0]}, "exactly one weight"),
    ({"w_dev": [1.0, -2.0]}, "w_dev: sweep value 1"),
    ({"w_dev": [1.0, NAN]}, "w_dev: sweep value 1"),
    ({"w_dev": []}, "w_dev: no sweep values"),
    ({"w_dev": [1.0], "w_cond": -1.0}, "w_cond must be a number >= 0"),
])
def test_sweep_inputs(paper_problem, kwargs, match):
    with pytest.raises(DynshapeError, match=match):
        weight_sweep(paper_problem, **kwargs)


@pytest.mark.parametrize("kwargs, match", [
    ({"objective": "fast"}, "objective must be"),
    ({"warm": "hot"}, "warm must be one of"),
    ({"knotz": 5}, "unknown NLP option 'knotz'"),
])
def test_sweep_options(paper_problem, kwargs, match):
    with pytest.raises(ProblemError, match=match):
        weight_sweep(paper_problem, w_dev=[1.0], **kwargs)


# --- the Pareto front ---------------------------------------------------------------------------

RECORDS = [
    {"a": 1.0, "b": 5.0},                   # 0 front
    {"a": 2.0, "b": 4.0},                   # 1 front
    {"a": 2.0, "b": 6.0},                   # 2 dominated by 0 and 1
    {"a": 3.0, "b": 1.0},                   # 3 front
    {"a": 3.0, "b": 1.0},                   # 4 tied with 3: kept
    {"a": 0.5, "b": NAN},                   # 5 not measured: left out
    {"a": 0.1, "b": 0.1, "success": False},  # 6 failed: left out unless asked
]


def test_pareto_front_known_answer():
    assert pareto_front(RECORDS, {"a": "min", "b": "min"}) == [0, 1, 3, 4]
    assert pareto_front(RECORDS, {"a": "min", "b": "min"}, include_failed=True) == [6]
    # Maximizing a: (3, 1) beats every other record in both figures.
    assert pareto_front(RECORDS, {"a": "max", "b": "min"}) == [3, 4]
    # Sorted by the first key's goodness: b ascending.
    assert pareto_front(RECORDS, {"b": "min", "a": "min"}) == [3, 4, 1, 0]
    assert pareto_front([], {"a": "min"}) == []


def test_pareto_front_tolerance_and_senses():
    recs = [{"a": 1.0, "b": 1.0}, {"a": 1.005, "b": 0.5}]
    assert pareto_front(recs, {"a": "min", "b": "min"}) == [0, 1]
    assert pareto_front(recs, {"a": "min", "b": "min"}, rtol=0.01) == [1]
    # Default keys know their sense: small deviation, large condition number, small error.
    recs = [{"max_deviation_deg": 1.0, "min_condition_number": 5.0, "across_rms_m": 1e-3},
            {"max_deviation_deg": 1.0, "min_condition_number": 6.0, "across_rms_m": 1e-3},
            {"max_deviation_deg": 0.5, "min_condition_number": 4.0, "across_rms_m": 2e-3}]
    assert pareto_front(recs) == [2, 1]
    with pytest.raises(DynshapeError, match="'a' is to be minimized or maximized"):
        pareto_front(RECORDS, ["a"])
    with pytest.raises(DynshapeError, match="rtol"):
        pareto_front(RECORDS, {"a": "min"}, rtol=-1.0)


def test_records_table_formats_lengths_in_mm():
    text = records_table([{"label": "x", "value": 10.0, "success": True, "across_rms_m": 0.00123,
                           "max_deviation_deg": NAN}], ("label", "value", "success", "across_rms_m",
                                                        "max_deviation_deg"))
    head, rule, row = text.splitlines()
    assert "across rms mm" in head and row.split() == ["x", "10", "yes", "1.23", "-"]


# --- a real sweep ----------------------------------------------------------------------------------

W_DEV = [1.0, 100.0, 1e4]


@pytest.fixture(scope="module")
def dev_sweep(paper_problem):
    # The task file asks for the alignment constraint; a w_dev sweep needs the penalty form.
    return weight_sweep(paper_problem, w_dev=W_DEV, trials=2, seed=3, alignment="penalty")


def test_sweep_records(dev_sweep):
    recs = dev_sweep.records
    assert len(dev_sweep) == len(dev_sweep.results) == 3
    assert [r["value"] for r in recs] == W_DEV
    assert [r["warm_start"] for r in recs] == ["cold", "previous", "previous"]
    assert all(r["success"] and r["check_passed"] for r in recs), [r["status"] for r in recs]
    for r in recs:
        assert r["weights"] == {**DEFAULT_WEIGHTS, "w_dev": r["value"]}
    # Warm-started solves are one Ipopt run each.
    assert [r["starts"] for r in recs[1:]] == [1, 1]
    # A larger penalty on the deviation cannot leave a larger deviation at the optimum.
    dev = dev_sweep.column("max_deviation_deg")
    assert np.all(np.diff(dev) <= 1e-9 * dev[:-1]), dev
    assert dev[-1] < 0.1 * dev[0]


def test_sweep_figures_agree_with_independent_numerics(dev_sweep, paper_problem):
    problem = paper_problem
    tangents = problem.path.tangent(problem.path.point_s())
    for rec, res in zip(dev_sweep.records, dev_sweep.results):
        devs, conds = [], []
        for knot, tan in zip(res.knots, tangents):
            s = sensitivity(problem.robot, knot.q)
            devs.append(math.degrees(s.deviation_angle(tan)))
            conds.append(s.condition_number)
        np.testing.assert_allclose(rec["deviation_deg"], devs, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(rec["condition_number"], conds, rtol=1e-9)
        assert rec["max_deviation_deg"] == pytest.approx(max(devs), abs=1e-9)
        assert rec["min_condition_number"] == pytest.approx(min(conds), rel=1e-9)
        # Same seed, same trials: the same disturbance draws, so the same statistics.
        sim = simulate(problem, res.trajectory, trials=2, seed=3)
        assert rec["across_rms_m"] == sim.across_rms_m
        assert rec["along_rms_m"] == sim.along_rms_m
        assert rec["nominal_path_error_m"] < 1e-4


def test_sweep_helpers(dev_sweep):
    assert dev_sweep.nearest(90.0) == 1 and dev_sweep.nearest(1e6) == 2
    plans = dev_sweep.plans([1e4])
    assert list(plans) == ["paper: w_dev = 1e+04"] and plans["paper: w_dev = 1e+04"] is dev_sweep.results[2]
    text = json.dumps(to_jsonable(dev_sweep.to_dict()), allow_nan=False)
    assert json.loads(text)["swept"] == "w_dev"
    assert len(dev_sweep.table().splitlines()) == 2 + 3
    front = dev_sweep.front()
    assert front
    for i in front:  # no record beats a front member in all three figures
        a = dev_sweep.records[i]
        for b in dev_sweep.records:
            assert not (b["max_deviation_deg"] < a["max_deviation_deg"]
                        and b["min_condition_number"] > a["min_condition_number"]
                        and b["across_rms_m"] < a["across_rms_m"])
    assert dev_sweep.wall_time_s >= dev_sweep.solve_time_s  # the sweep's wall time holds its solves


def test_across_gain_matches_the_output_controllability_matrix(dev_sweep, paper_problem):
    """With G = 0, N = [0, J M^-1, 0, ...] (facts.md): the gain from N's second block."""
    problem = paper_problem
    robot = problem.robot
    assert not gravity_acts(robot)
    traj = dev_sweep.results[0].trajectory
    t = np.linspace(0.0, traj.duration, 31)
    std = np.sqrt(problem.disturbance.variance)
    total = 0.0
    for tk, q in zip(t, traj(t, 0)):
        block = sensitivity(robot, q).N[:, robot.n:2 * robot.n]
        nb = normal_basis(problem.path.tangent(problem.time_law.s(np.array([tk])))[0])
        total += float(np.sum((nb.T @ block * std) ** 2))
    assert across_gain(problem, traj, samples=31) == pytest.approx(math.sqrt(total / len(t)), rel=1e-9)


def test_resimulate_same_plans_other_disturbance(dev_sweep, paper_problem):
    same = resimulate(dev_sweep, paper_problem)
    for a, b in zip(dev_sweep.records, same.records):
        assert (a["across_rms_m"], a["across_gain"], a["max_deviation_deg"]) == \
               (b["across_rms_m"], b["across_gain"], b["max_deviation_deg"])
    d = paper_problem.disturbance
    weak = paper_problem.with_changes(disturbance=Disturbance(d.variance * 1e-4, d.period, d.trials))
    other = resimulate(dev_sweep, weak, label="weak")
    assert other.results == dev_sweep.results and other.label == "weak"
    # The gain is linear in the disturbance's standard deviation.
    np.testing.assert_allclose(other.column("across_gain"), 1e-2 * dev_sweep.column("across_gain"), rtol=1e-12)
    assert np.all(other.column("across_rms_m") < dev_sweep.column("across_rms_m"))
    moved = paper_problem.with_changes(path=Path.line([0.15, 0.40], [-0.15, 0.40], 10))
    with pytest.raises(DynshapeError, match="another path or duration"):
        resimulate(dev_sweep, moved)


def test_across_sweep_is_anchored(paper_problem):
    sweep = weight_sweep(paper_problem, objective="across", w_across=[0.01, 100.0, 100.0], trials=1)
    assert sweep.warm == "anchor" and sweep.anchor is not None and sweep.anchor.success
    recs = sweep.records
    assert [r["warm_start"] for r in recs] == ["anchor"] * 3
    assert all(r["success"] for r in recs), [r["status"] for r in recs]
    # The same start and the same weights give the same solve.
    assert recs[1]["cost"] == recs[2]["cost"]
    np.testing.assert_array_equal(sweep.results[1].knot_q, sweep.results[2].knot_q)
    # More weight on the across-path term (against smoothness): no larger across-path gain.
    assert recs[1]["across_gain"] <= recs[0]["across_gain"] * (1 + 1e-9)


def test_unreachable_path_gives_failed_records_not_exceptions(paper_problem):
    far = paper_problem.with_changes(path=Path.line([0.65, 0.0], [0.75, 0.0], 3))
    sweep = weight_sweep(far, w_dev=[1.0, 10.0], trials=1)
    assert [r["success"] for r in sweep.records] == [False, False]
    assert all("out of reach" in r["status"] for r in sweep.records)
    assert np.isnan(sweep.column("across_rms_m")).all()
    assert sweep.front() == []


# --- figures ------------------------------------------------------------------------------------------

def _gid_count(ax, gid):
    return sum(1 for c in ax.get_children() if getattr(c, "get_gid", lambda: None)() == gid)


def test_pareto_panels_draw_every_point_and_the_front(dev_sweep):
    fig = plot_sweep.pareto_panels({"w_dev": dev_sweep})
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"][:3]
    front = dev_sweep.front()
    for ax in panels:
        (sc,) = [c for c in ax.collections if c.get_gid() == "sweep"]
        assert len(sc.get_offsets()) == len(dev_sweep)
        rings = [ln for ln in ax.get_lines() if ln.get_gid() == "front"]
        assert sum(len(ln.get_xdata()) for ln in rings) == len(front)
    # The first panel: deviation (y) against condition number (x), in the records' units.
    (sc,) = [c for c in panels[0].collections if c.get_gid() == "sweep"]
    np.testing.assert_allclose(sc.get_offsets()[:, 0], dev_sweep.column("min_condition_number"))
    np.testing.assert_allclose(sc.get_offsets()[:, 1], dev_sweep.column("max_deviation_deg"))


def test_posture_and_trend_figures(dev_sweep, paper_problem):
    plans = dev_sweep.plans([1.0, 1e4])
    fig = plot_sweep.postures(paper_problem, plans)
    assert len(fig.axes) == 2
    for ax, res in zip(fig.axes, plans.values()):
        assert len([ln for ln in ax.get_lines() if ln.get_gid() == "arm"]) == len(res.knots)
    fig = plot_sweep.joint_paths(plans)
    assert len(fig.axes) == paper_problem.robot.n
    for j, ax in enumerate(fig.axes):
        lines = [ln for ln in ax.get_lines() if ln.get_gid() == "joint"]
        assert len(lines) == 2
        np.testing.assert_allclose(lines[0].get_ydata(), np.rad2deg(dev_sweep.results[0].trajectory.q[:, j]))
    fig = plot_sweep.trends(dev_sweep, keys=("max_deviation_deg", "across_rms_m"))
    assert len(fig.axes) == 2
    (line,) = [ln for ln in fig.axes[1].get_lines() if ln.get_gid() == "trend"]
    np.testing.assert_allclose(line.get_ydata(), dev_sweep.column("across_rms_m") * 1e3)
    with pytest.raises(DynshapeError):
        plot_sweep.postures(paper_problem, {})
    with pytest.raises(DynshapeError):
        plot_sweep.pareto([])
