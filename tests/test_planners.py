"""One harness: every planner on every problem factory, known answers and universal properties."""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

import dynshape
from dynshape import Status
from dynshape.output.files import to_jsonable

from problems import CASES

PLANNERS = ("randomized", "quintic", "nlp")
COMBOS = [(factory, planner) for factory in CASES for planner in PLANNERS]


@lru_cache(maxsize=None)
def _plan(factory, planner):
    case = factory()
    return case, dynshape.plan(case.problem, planner=planner, check_baseline=False,
                               **case.options.get(planner, {}))


@pytest.mark.parametrize("factory, planner", COMBOS, ids=[f"{f.__name__}-{p}" for f, p in COMBOS])
def test_known_answer(factory, planner):
    case, res = _plan(factory, planner)
    exp = case.expect[planner]
    assert res.status is exp.status, res.message
    assert res.planner == planner
    assert exp.message_contains in res.message
    if exp.max_deviation_deg is not None:
        assert res.max_deviation_deg <= exp.max_deviation_deg
    if exp.min_condition is not None:
        lo, hi = exp.min_condition
        assert lo <= res.min_condition_number <= hi
    if exp.sum_log_condition is not None:
        lo, hi = exp.sum_log_condition
        assert lo <= sum(np.log(k.condition_number) for k in res.knots) <= hi
    if exp.path_error_m is not None:
        assert res.check.figures["nominal_path_error_m"] <= exp.path_error_m


@pytest.mark.parametrize("factory, planner", COMBOS, ids=[f"{f.__name__}-{p}" for f, p in COMBOS])
def test_every_plan_is_consistent(factory, planner):
    case, res = _plan(factory, planner)
    problem, robot = case.problem, case.problem.robot
    # JSON-ready, and the code in the file is the enum's value.
    data = json.loads(json.dumps(to_jsonable(res.to_dict()), allow_nan=False))
    assert data["code"] == res.status.value and data["success"] == (res.status is Status.SOLVED)
    if res.status is not Status.SOLVED:
        assert res.message and res.message != "solved"
        return
    assert res.check is not None and res.check.passed, res.check.failures
    # One posture per path point, each putting the tool on its point.
    assert [k.index for k in res.knots] == list(range(problem.path.n_points))
    for knot, point in zip(res.knots, problem.path.points):
        np.testing.assert_allclose(knot.point, point, atol=1e-12)
        np.testing.assert_allclose(robot.position(knot.q), point, atol=1e-9)
    # sample() is one consistent record of the motion: torques are Pinocchio's RNEA, the tool FK.
    t = np.linspace(0.0, problem.duration, 7)
    s = res.sample(t)
    for i in (1, 3, 5):
        np.testing.assert_allclose(s.tau[i], robot.inverse_dynamics(s.q[i], s.qd[i], s.qdd[i]), atol=1e-9)
        np.testing.assert_allclose(s.tool[i], robot.position(s.q[i]), atol=1e-12)
    # Rest to rest, at the path's ends.
    assert np.abs(s.qd[[0, -1]]).max() < 1e-6
    np.testing.assert_allclose(s.tool[0], problem.path.start, atol=1e-9)
    np.testing.assert_allclose(s.tool[-1], problem.path.end, atol=1e-9)
