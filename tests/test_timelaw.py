"""The time law: today's quintic unchanged, and the constant-speed law with its ramps."""

from __future__ import annotations

import numpy as np
import pytest

from dynshape.errors import ProblemError
from dynshape.task.path import Path
from dynshape.task.timelaw import ConstantSpeed, TimeLaw, quintic_blend


def test_quintic_without_speed_is_the_rest_to_rest_quintic():
    path = Path.line([0.0, 0.0], [0.3, 0.0], 10)
    law = TimeLaw(path, 1.2)
    t = np.linspace(0, 1.2, 101)
    assert np.array_equal(law.s(t), 0.3 * quintic_blend(t / 1.2))
    assert np.array_equal(law.s(t, 1), 0.3 * quintic_blend(t / 1.2, 1) / 1.2)


def test_blended_polyline_without_speed_runs_one_quintic():
    b = Path.blended([[0, 0], [0.2, 0], [0.2, 0.2]], 0.02, 10)
    law = TimeLaw(b, 2.0)
    t = np.linspace(0, 2, 51)
    assert np.allclose(law.s(t), b.length * quintic_blend(t / 2.0), atol=1e-15)


def _law(v=0.05, ta=0.4, lead=0.01, path=None):
    path = (path or Path.line([0.4, -0.1, 0.1], [0.4, 0.1, 0.1], 10)).with_leads(lead, lead)
    cs = ConstantSpeed(v, ta)
    return TimeLaw(path, cs.duration(path.length), cs)


def test_constant_speed_on_the_whole_seam_and_rest_at_the_ends():
    law = _law()
    t = np.arange(0.0, law.duration, 1e-3)
    s, sd = law.s(t), law.s(t, 1)
    lo, hi = law.path.seam_range
    on = (s >= lo) & (s <= hi)
    assert on.sum() > 3900 and np.all(sd[on] == 0.05)
    assert law.s(0.0, 1) == 0 and law.s(law.duration, 1) == 0
    assert law.s(0.0, 2) == 0 and law.s(law.duration, 2) == 0
    assert abs(law.s(law.duration) - law.path.length) < 1e-15
    assert abs(law.duration - (0.4 + law.path.length / 0.05)) < 1e-12


def test_ramp_derivatives_are_consistent_and_jerk_limited():
    law = _law()
    t = np.linspace(0.0, law.duration, 20001)
    s, sd, sdd = law.s(t), law.s(t, 1), law.s(t, 2)
    h = t[1] - t[0]
    assert np.abs(np.gradient(s, h)[1:-1] - sd[1:-1]).max() < 1e-6
    assert np.abs(np.gradient(sd, h)[1:-1] - sdd[1:-1]).max() < 1e-4
    assert abs(np.abs(sdd).max() - 1.875 * 0.05 / 0.4) < 1e-6
    jerk = np.gradient(sdd, h)
    assert np.abs(jerk).max() < 5.78 * 0.05 / 0.4 ** 2  # continuous acceleration, bounded jerk


def test_time_at_inverts_the_law():
    law = _law()
    s = np.linspace(0, law.path.length, 37)
    assert np.abs(law.s(law.time_at(s)) - s).max() < 1e-12


def test_short_lead_is_an_error_naming_the_key():
    with pytest.raises(ProblemError, match="timing.lead_in = 0.005 m is shorter than the 0.01 m"):
        _law(lead=0.005)


def test_velocity_follows_a_curved_seam_at_the_speed():
    th = np.linspace(0, np.pi, 12)
    X = np.c_[0.5 + 0.1 * np.cos(th), 0.1 * np.sin(th), 0.3 + 0.0 * th]
    law = _law(path=Path.from_samples(X, None, 10))
    t = np.arange(0.0, law.duration, 1e-3)
    s = law.s(t)
    lo, hi = law.path.seam_range
    on = (s >= lo) & (s <= hi)
    v = np.linalg.norm(law.velocity(t), axis=1)
    assert np.abs(v[on] - 0.05).max() < 1e-15
    a = law.acceleration(t[on])
    assert np.abs(np.sum(a * law.velocity(t[on]), axis=1)).max() < 1e-14  # centripetal only


def test_max_speed_finds_the_limit_and_names_what_breaks():
    from pathlib import Path as FsPath

    from dynshape.studies.max_speed import max_speed
    from dynshape.task.loader import problem_from_dict, read_toml
    root = FsPath(__file__).resolve().parent.parent / "problems"
    data = read_toml(root / "paper_3r.toml", "problem file", ProblemError)
    data["timing"] = {"speed": "max", "accel_time": 0.1}
    problem = problem_from_dict(data, base_dir=root)
    assert problem.constant_speed.maximize
    found = max_speed(problem, margin=0.05)
    assert found.plan.success and found.problem.constant_speed.speed == found.speed
    over = [ok for v, ok, _ in found.trials if v == found.speed * 1.05]
    assert over == [False] and found.breaks.startswith("torque limit exceeded: joint 'joint2'")
    assert 1.3 < found.speed < 1.6


@pytest.mark.parametrize("timing, message", [
    ({"speed": 0.1, "duration": 1.0}, "timing.speed and timing.duration exclude each other"),
    ({"speed": "fast"}, "timing.speed must be a number of m/s or \"max\""),
    ({"duration": 1.0, "lead_in": 0.01}, "timing.lead_in applies to a constant speed"),
    ({"speed": 0.1, "lead_in": 0.001, "accel_time": 0.1}, "timing.lead_in = 0.001 m is shorter than the 0.005 m"),
    ({"speed": -0.1}, "timing.speed must be positive"),
])
def test_timing_errors_name_the_key(timing, message):
    from pathlib import Path as FsPath

    from dynshape.task.loader import problem_from_dict, read_toml
    root = FsPath(__file__).resolve().parent.parent / "problems"
    data = read_toml(root / "paper_3r.toml", "problem file", ProblemError)
    data["timing"] = timing
    with pytest.raises(ProblemError) as exc:
        problem_from_dict(data, base_dir=root)
    assert message in str(exc.value)


def test_default_leads_are_the_ramp():
    from pathlib import Path as FsPath

    from dynshape.task.loader import DEFAULT_ACCEL_TIME, problem_from_dict, read_toml
    root = FsPath(__file__).resolve().parent.parent / "problems"
    data = read_toml(root / "paper_3r.toml", "problem file", ProblemError)
    data["timing"] = {"speed": 0.1}
    p = problem_from_dict(data, base_dir=root)
    assert p.path.lead_in == p.path.lead_out == 0.1 * DEFAULT_ACCEL_TIME / 2
    assert p.path.kind == "line" and abs(p.path.length - 0.3 - 2 * p.path.lead_in) < 1e-15
    assert p.fingerprint != problem_from_dict(dict(data, timing={"speed": 0.1, "accel_time": 0.3}),
                                              base_dir=root).fingerprint
