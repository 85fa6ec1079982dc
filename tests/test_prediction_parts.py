"""ds.predict's parts: white noise, friction and model error, against the project's Monte Carlo.

The Monte Carlo comparisons use tens of trials: the tolerance is the target's 10% plus three
standard errors of the Monte Carlo's RMS (the spread of the per-trial mean squares over the
square root of the trials, halved for the root), so a correct prediction fails with odds below
1e-3 and a prediction off by more than 10% + 3 SE fails.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import dynshape as ds
from dynshape.evaluate.prediction import PART_NAMES
from dynshape.task.problem import Friction, ModelUncertainty

from conftest import PROBLEMS


@pytest.fixture(scope="module")
def paper():
    problem = ds.load_problem(PROBLEMS / "paper_3r_pd.toml")
    problem = problem.with_changes(tracking=replace(problem.tracking, rate_hz=None))
    return problem, ds.plan(problem, "quintic", check=False).trajectory


def _with(problem, **changes):
    return problem.with_changes(disturbance=replace(problem.disturbance, **changes))


def _mc_band(sim) -> tuple[float, float]:
    """The Monte Carlo's across RMS and its standard error, m."""
    per = np.mean(sim.across ** 2, axis=1)
    return sim.across_rms_m, float(np.std(per, ddof=1) / np.sqrt(per.size) / (2.0 * sim.across_rms_m))


def _agrees(pred: float, sim) -> bool:
    mc, se = _mc_band(sim)
    return abs(pred - mc) <= 0.10 * mc + 3.0 * se


def test_without_friction_or_model_error_the_prediction_is_todays(paper):
    problem, traj = paper
    pred = ds.predict(problem, traj)
    assert pred.across_parts is None and pred.along_parts is None and pred.parts_rms_m() is None
    assert pred.coefficients == () and pred.tool_sensitivity is None
    assert pred.across_rms_m == float(np.sqrt(np.mean(pred.across_mean ** 2 + pred.across_var)))
    assert "across_parts_rms_m" not in pred.to_dict()


def test_parts_sum_to_the_total_and_are_reported(paper):
    problem, traj = paper
    fr = Friction(np.tile([0.0, 0.5], (3, 1)), np.tile([0.0, 1.0], (3, 1)))
    pred = ds.predict(_with(problem, friction=fr, model=ModelUncertainty(mass=0.1, payload=0.5)), traj)
    assert tuple(pred.across_parts) == PART_NAMES and tuple(pred.along_parts) == PART_NAMES
    assert len(pred.coefficients) == 3 + 3 + 3 + 1 and pred.tool_sensitivity.shape == (pred.t.size, 2, 10)
    rms = pred.parts_rms_m("across")
    total = sum(np.copysign(v * v, v) for v in rms.values())
    assert total == pytest.approx(pred.across_rms_m ** 2, rel=1e-12)
    for name in ("noise", "friction_bias", "friction_spread", "model_bias", "model_spread"):
        assert rms[name] > 0
    d = pred.to_dict()
    assert set(d["across_parts_rms_m"]) == set(PART_NAMES) and set(d["along_parts_rms_m"]) == set(PART_NAMES)


def test_viscous_friction_bias_is_the_monte_carlos(paper):
    """A known viscous coefficient (lo = hi), negligible noise: the error is the bias alone."""
    problem, traj = paper
    p = _with(problem, variance=np.full(3, 1e-8), friction=Friction(np.tile([0.02, 0.02], (3, 1)), np.zeros((3, 2))))
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=2, seed=0)
    assert pred.parts_rms_m()["friction_spread"] == 0.0
    assert pred.across_rms_m == pytest.approx(sim.across_rms_m, rel=0.01)
    assert pred.along_rms_m == pytest.approx(sim.along_rms_m, rel=0.01)


def test_model_error_parts_agree_with_the_monte_carlo(paper):
    problem, traj = paper
    p = _with(problem, variance=np.full(3, 1e-8), model=ModelUncertainty(mass=0.1, payload=0.5))
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=40, seed=0)
    assert pred.parts_rms_m()["model_bias"] > 0 and pred.parts_rms_m()["model_spread"] > 0
    assert _agrees(pred.across_rms_m, sim), (pred.across_rms_m, _mc_band(sim))


def test_friction_with_noise_agrees_with_the_monte_carlo(paper):
    """The shipped paper cell's friction ranges with its noise (the noise dithers the dry friction)."""
    problem, traj = paper
    p = ds.load_problem(PROBLEMS / "paper_3r_friction.toml")
    p = p.with_changes(tracking=problem.tracking)
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=40, seed=0)
    assert _agrees(pred.across_rms_m, sim), (pred.across_rms_m, _mc_band(sim))
    # The noise alone would predict less, the dry friction's sign model far more.
    assert pred.parts_rms_m()["friction_bias"] > 0.3 * pred.parts_rms_m()["noise"]


# --- dry friction: stick and slip ---------------------------------------------------------------

def _fixed_coulomb(problem, level: float, variance: float = 1e-12):
    n = problem.robot.n
    return _with(problem, variance=np.full(n, variance),
                 friction=Friction(np.zeros((n, 2)), np.tile([level, level], (n, 1))))


@pytest.mark.parametrize("level", [0.2, 2.0])
def test_a_fixed_dry_friction_is_the_monte_carlos(paper, level):
    """A known level, no noise: the plant is deterministic and the prediction follows its stick
    and slip (at 2 N m the joints stick for most of the motion; a linearization about the
    reference slides them against the full level instead)."""
    problem, traj = paper
    p = _fixed_coulomb(problem, level)
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=1, seed=0)
    assert pred.parts_rms_m()["friction_spread"] == 0.0
    assert pred.across_rms_m == pytest.approx(sim.across_rms_m, rel=0.02)
    assert pred.along_rms_m == pytest.approx(sim.along_rms_m, rel=0.03)


def test_drawn_dry_friction_levels_agree_with_the_monte_carlo(paper):
    """Levels drawn in [0, 2] N m with little noise: the spread follows each level's stick-or-slide
    dependence (the error is far from linear in the level)."""
    problem, traj = paper
    n = problem.robot.n
    p = _with(problem, variance=np.full(n, 1e-6), friction=Friction(np.zeros((n, 2)), np.tile([0.0, 2.0], (n, 1))))
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=60, seed=1)
    assert pred.parts_rms_m()["friction_spread"] > 0.2 * pred.parts_rms_m()["friction_bias"]
    assert _agrees(pred.across_rms_m, sim), (pred.across_rms_m, _mc_band(sim))


def test_parts_by_disturbance_sum_to_the_total(paper):
    problem, traj = paper
    fr = Friction(np.tile([0.0, 0.5], (3, 1)), np.tile([0.0, 1.0], (3, 1)))
    pred = ds.predict(_with(problem, friction=fr, model=ModelUncertainty(mass=0.1, payload=0.5)), traj)
    rms = pred.disturbance_rms_m()
    assert set(rms) == {"noise", "friction", "model", "cross"}
    assert sum(np.copysign(v * v, v) for v in rms.values()) == pytest.approx(pred.across_rms_m ** 2, rel=1e-12)
    assert rms["friction"] > 0 and rms["model"] > 0
    assert pred.to_dict()["across_disturbance_rms_m"] == rms


# --- the digital controller's zero-order hold ---------------------------------------------------

@pytest.fixture(scope="module")
def paper_pd():
    problem = ds.load_problem(PROBLEMS / "paper_3r_pd.toml")
    return problem, ds.plan(problem, "quintic", check=False).trajectory


def _at_rate(problem, rate_hz, delay=0):
    return problem.with_changes(tracking=replace(problem.tracking, rate_hz=rate_hz, delay=delay))


def test_the_hold_converges_to_the_continuous_prediction(paper_pd):
    problem, traj = paper_pd
    cont = ds.predict(_at_rate(problem, None), traj)
    gaps = [abs(ds.predict(_at_rate(problem, rate), traj).across_rms_m / cont.across_rms_m - 1.0)
            for rate in (250.0, 1000.0, 4000.0, 16000.0)]
    assert all(a > b for a, b in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 2e-3 and gaps[0] > 4 * gaps[-1]


@pytest.mark.parametrize("rate_hz, delay", [(250.0, 0), (500.0, 1)])
def test_the_hold_agrees_with_the_monte_carlo(paper_pd, rate_hz, delay):
    """The hold's own lag (the noise-free error) exactly, and the across RMS within the band, at
    a noise small enough for the lag to matter."""
    problem, traj = paper_pd
    p = _with(_at_rate(problem, rate_hz, delay), variance=np.full(3, 1e-4))
    pred = ds.predict(p, traj)
    sim = ds.simulate(p, traj, trials=40, seed=0)
    assert float(np.sqrt(np.mean(pred.across_mean ** 2))) == pytest.approx(sim.nominal_across_rms_m, rel=0.01)
    assert _agrees(pred.across_rms_m, sim), (pred.across_rms_m, _mc_band(sim))
    # The continuous prediction misses the hold at these rates.
    assert not _agrees(ds.predict(_at_rate(p, None), traj).across_rms_m, sim)


def test_at_rest_the_held_covariance_is_the_sampled_stationary_one(paper_pd):
    """A plan held still: the propagated covariance settles at the sampled loop's stationary one
    (:func:`dynshape.measure.closed_loop.sampled_stationary_covariance`, the exact hold)."""
    from dynshape.measure.closed_loop import sampled_stationary_covariance

    problem, traj = paper_pd
    p = _at_rate(problem, 1000.0, 1)
    q0 = traj(0.0, 0)
    T = problem.duration
    rest = ds.Trajectory.hermite(problem.robot, np.array([0.0, T]), np.stack([q0, q0]), np.zeros((2, 3)))
    pred = ds.predict(p, rest)
    law = p.tracking.law(problem.robot)
    P = sampled_stationary_covariance(problem.robot, q0, law, p.disturbance.variance * p.disturbance.period,
                                      1e-3, 1)
    assert np.allclose(pred.P[-1], P, rtol=1e-3, atol=1e-6 * np.abs(P).max())


# --- the parts in compare and in the figure -----------------------------------------------------

@pytest.fixture(scope="module")
def compared():
    problem = ds.load_problem(PROBLEMS / "paper_3r_friction.toml")
    return ds.compare(problem, trials=4, seed=0, planners=("quintic",))


def test_compare_reports_each_part(compared):
    header = compared.table().splitlines()[0]
    for column in ("pred noise mm", "pred friction mm", "pred model mm"):
        assert column in header
    rms = compared.records["quintic"]["prediction"]["across_disturbance_rms_m"]
    assert rms == compared.predictions["quintic"].disturbance_rms_m()
    assert rms["friction"] > 0 and rms["model"] == 0.0


def test_compare_without_friction_has_no_part_columns():
    problem = ds.load_problem(PROBLEMS / "paper_3r_pd.toml")
    result = ds.compare(problem, trials=2, seed=0, planners=("quintic",))
    assert "pred friction mm" not in result.table()
    assert "across_disturbance_rms_m" not in result.records["quintic"]["prediction"]


def test_the_parts_figure_stacks_to_the_prediction(compared):
    from dynshape.output import plot

    preds = {"paper_3r_friction": compared.predictions, "again": compared.predictions}
    fig = plot.disturbance_parts(preds, {"paper_3r_friction": compared.simulations})
    assert len(fig.axes) == 2
    ax = fig.axes[0]
    heights = {g: sum(p.get_height() for p in ax.patches if p.get_gid() == f"part:{g}") for g in ("noise", "friction", "model")}
    total = compared.predictions["quintic"].across_rms_m * 1e3
    assert sum(heights.values()) == pytest.approx(total, rel=1e-12)
    assert heights["friction"] > 0 and heights["model"] == 0.0
    assert [line.get_gid() for line in ax.lines] == ["monte_carlo"] and not fig.axes[1].lines


def test_a_loop_unstable_at_its_rate_has_no_prediction():
    """The Panda seam's quintic plan at 1 kHz (a wrist direction too light for the hold): the
    prediction says the loop diverges, rather than returning an overflowed number."""
    problem = ds.load_problem(PROBLEMS / "panda_seam_1khz.toml")
    traj = ds.plan(problem, "quintic", check=False).trajectory
    with pytest.raises(ds.DynshapeError, match="diverges along the plan"):
        ds.predict(problem, traj)
    continuous = problem.with_changes(tracking=replace(problem.tracking, rate_hz=None))
    assert np.isfinite(ds.predict(continuous, traj).across_rms_m)
