"""The disturbance model: [disturbance.friction], [disturbance.model], [tracking] rate_hz/delay,
their fingerprints and the per-trial draws."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

import dynshape
from dynshape.errors import DynshapeError, ProblemError
from dynshape.evaluate.draws import MASS_SCALE_MIN, plant_parameters, trial_draws
from dynshape.evaluate.noise import noise_samples
from dynshape.task.loader import problem_from_dict

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


def _data(name: str = "paper_3r_pd.toml") -> dict:
    """The cell's data with a continuous controller (the shipped one samples at 1 kHz)."""
    data = tomllib.loads((PROBLEMS / name).read_text())
    data.get("tracking", {}).pop("rate_hz", None)
    return data


def _load(data: dict):
    return problem_from_dict(data, base_dir=PROBLEMS)


def _with(section: str, sub: str | None, values: dict, name: str = "paper_3r_pd.toml"):
    data = _data(name)
    target = data.setdefault(section, {})
    if sub is not None:
        target = target.setdefault(sub, {})
    target.update(values)
    return _load(data)


def test_absent_sections_keep_the_dicts_of_today():
    p = _load(_data())
    assert p.disturbance.friction is None and p.disturbance.model is None
    assert p.tracking.rate_hz is None and p.tracking.delay == 0
    d = p.to_dict()
    assert set(d["disturbance"]) == {"variance", "period", "trials"}
    assert "rate_hz" not in d["tracking"] and "delay" not in d["tracking"]


def test_friction_one_pair_for_all_joints_or_one_per_joint():
    p = _with("disturbance", "friction", {"viscous": [0.0, 0.5], "coulomb": [[0, 1], [0, 2], [0.5, 0.5]]})
    f = p.disturbance.friction
    assert f.viscous.shape == (3, 2) and np.all(f.viscous == [0.0, 0.5])
    assert f.coulomb.tolist() == [[0, 1], [0, 2], [0.5, 0.5]]
    only = _with("disturbance", "friction", {"coulomb": [0.2, 0.3]}).disturbance.friction
    assert np.all(only.viscous == 0.0) and np.all(only.coulomb == [0.2, 0.3])


def test_model_error_and_rate_parse():
    p = _with("disturbance", "model", {"mass": 0.1, "payload": 0.5})
    assert (p.disturbance.model.mass, p.disturbance.model.payload) == (0.1, 0.5)
    t = _with("tracking", None, {"rate_hz": 1000, "delay": 1}).tracking
    assert t.rate_hz == 1000.0 and isinstance(t.rate_hz, float) and t.delay == 1
    assert t.digital and t.control_period == pytest.approx(1e-3)


@pytest.mark.parametrize("section, sub, values, words", [
    ("disturbance", "friction", {"viscous": [0.5, 0.1]}, ["disturbance.friction.viscous", "lo > hi"]),
    ("disturbance", "friction", {"coulomb": [-1.0, 1.0]}, ["disturbance.friction.coulomb", ">= 0"]),
    ("disturbance", "friction", {"coulomb": [[0, 1], [0, 1]]}, ["disturbance.friction.coulomb", "2 [lo, hi]", "3 joints"]),
    ("disturbance", "friction", {"coulomb": [0, 1, 2]}, ["disturbance.friction.coulomb", "pair"]),
    ("disturbance", "friction", {"coulomb": [[0, 1], [0, 1], [2, 1]]}, ["disturbance.friction.coulomb[2]", "lo > hi"]),
    ("disturbance", "friction", {"static": [0, 1]}, ["disturbance.friction.static", "unknown"]),
    ("disturbance", "friction", {"viscous": 0.5}, ["disturbance.friction.viscous", "array"]),
    ("disturbance", "model", {"mass": -0.1}, ["disturbance.model.mass", ">= 0"]),
    ("disturbance", "model", {"inertia": 0.1}, ["disturbance.model.inertia", "unknown"]),
    ("disturbance", "model", {"payload": "heavy"}, ["disturbance.model.payload", "number"]),
    ("tracking", None, {"rate_hz": 0}, ["tracking.rate_hz", "positive"]),
    ("tracking", None, {"rate_hz": -500.0}, ["tracking.rate_hz", "positive"]),
    ("tracking", None, {"rate_hz": 1000, "delay": -1}, ["tracking.delay", ">= 0"]),
    ("tracking", None, {"rate_hz": 1000, "delay": 1.5}, ["tracking.delay", "whole number"]),
    ("tracking", None, {"delay": 1}, ["tracking.delay", "rate_hz"]),
])
def test_bad_input_is_one_line_naming_the_key(section, sub, values, words):
    with pytest.raises(ProblemError) as exc:
        _with(section, sub, values)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_fingerprint_changes_with_each_new_field_only():
    base = _load(_data())
    seen = {base.fingerprint}
    for p in (_with("disturbance", "friction", {"coulomb": [0.0, 1.0]}),
              _with("disturbance", "friction", {"coulomb": [0.0, 2.0]}),
              _with("disturbance", "model", {"mass": 0.1}),
              _with("tracking", None, {"rate_hz": 1000}),
              _with("tracking", None, {"rate_hz": 1000, "delay": 1})):
        assert p.fingerprint not in seen
        seen.add(p.fingerprint)
    assert _load(_data()).fingerprint == base.fingerprint


def test_no_disturbance_sections_draw_nothing():
    p = _load(_data())
    d = trial_draws(p, 4, seed=0)
    assert d.viscous.shape == (4, 3) and not d.has_friction and not d.has_model_error
    assert np.all(d.mass_scale == 1.0) and np.all(d.payload == 0.0)


def _disturbed():
    data = _data()
    data["disturbance"]["friction"] = {"viscous": [0.0, 0.5], "coulomb": [[0, 1], [0.5, 0.5], [0.2, 0.4]]}
    data["disturbance"]["model"] = {"mass": 0.1, "payload": 0.5}
    return _load(data)


def test_draws_stay_in_their_ranges_and_are_seeded_per_trial():
    p = _disturbed()
    d = trial_draws(p, 500, seed=7)
    assert np.all((d.viscous >= 0) & (d.viscous <= 0.5))
    assert np.all(d.coulomb[:, 1] == 0.5) and np.all((d.coulomb[:, 2] >= 0.2) & (d.coulomb[:, 2] <= 0.4))
    assert np.all((d.payload >= 0) & (d.payload <= 0.5)) and d.payload.std() > 0.1
    assert np.all(d.mass_scale >= MASS_SCALE_MIN) and abs(d.mass_scale.std() - 0.1) < 0.02
    # trial i's draws do not depend on how many trials run, and differ between seeds
    few = trial_draws(p, 3, seed=7)
    assert np.array_equal(few.viscous, d.viscous[:3]) and np.array_equal(few.mass_scale, d.mass_scale[:3])
    assert not np.array_equal(trial_draws(p, 3, seed=8).viscous, few.viscous)
    # a seed shared with the noise: the noise of the same seed is unchanged
    assert np.array_equal(noise_samples(np.ones(3), 5, 3, 7), noise_samples(np.ones(3), 5, 3, 7))
    # a Generator's root drawn once gives the same draws as its SeedSequence
    from dynshape.evaluate.noise import seed_sequence
    root = seed_sequence(np.random.default_rng(3))
    assert np.array_equal(trial_draws(p, 3, root).coulomb, trial_draws(p, 3, root).coulomb)


def test_plant_parameters_scale_links_and_add_the_payload_at_the_tool():
    p = _disturbed()
    robot = p.robot
    d = trial_draws(p, 3, seed=1)
    pi = plant_parameters(robot, d).reshape(3, -1, 10)
    base = robot.link_parameters()
    frame = robot.model.frames[robot.frame_id]
    last = frame.parentJoint - 1
    for i in range(3):
        for link in range(base.shape[0]):
            extra = np.zeros(10)
            if link == last:
                extra[0] = d.payload[i]
                extra[1:4] = d.payload[i] * np.asarray(frame.placement.translation)
            np.testing.assert_allclose(pi[i, link, :4], d.mass_scale[i, link] * base[link, :4] + extra[:4],
                                       atol=1e-14)
    # the nominal trial is the planning model
    np.testing.assert_array_equal(plant_parameters(robot, d.nominal()).reshape(-1, 10), base)


def test_tracking_refuses_a_bad_rate_directly():
    with pytest.raises(DynshapeError, match="rate_hz"):
        dynshape.Tracking("pd", rate_hz=float("nan"))
    with pytest.raises(DynshapeError, match="delay"):
        dynshape.Tracking("pd", rate_hz=100.0, delay=True)
