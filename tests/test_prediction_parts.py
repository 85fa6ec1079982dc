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
