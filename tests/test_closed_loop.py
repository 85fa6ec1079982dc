"""Closed loop: controllers, the linearized prediction against the Monte Carlo, the stationary measure."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

import dynshape
from dynshape import Tracking
from dynshape.errors import DynshapeError, ProblemError
from dynshape.evaluate import tracking_errors
from dynshape.measure.closed_loop import closed_loop_measure, stationary_covariance, stationary_covariance_function
from dynshape.measure.gramian import predicted_covariance
from dynshape.model.control import max_inertia_diagonal
from dynshape.task import problem_from_dict
from dynshape.trajectory import Trajectory

from conftest import PROBLEMS, ROBOTS

EQUAL = Tracking("pd", gains="explicit", kp=(20.0, 20.0, 20.0), kd=(4.0, 4.0, 4.0))


@lru_cache(maxsize=None)
def _pd_problem():
    return dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml")


@lru_cache(maxsize=None)
def _plan(planner, objective=None, tracking=None):
    problem = _pd_problem() if tracking is None else _pd_problem().with_changes(tracking=tracking)
    opts = {} if objective is None else {"objective": objective}
    return dynshape.plan(problem, planner=planner, check_baseline=False, **opts)


# --- controllers ---------------------------------------------------------------------------------

def test_inertia_gains_come_from_the_largest_diagonal(paper_robot):
    mbar = max_inertia_diagonal(paper_robot)
    # The calibrated arm's maximum diagonals (problems/robots/paper_3r.urdf header).
    np.testing.assert_allclose(mbar, [0.7400, 0.1955, 0.0297], atol=5e-5)
    rng = np.random.default_rng(1)
    lo, hi = paper_robot.sampling_range()
    diag = np.array([np.diag(paper_robot.mass_matrix(q)) for q in rng.uniform(lo, hi, (2000, 3))])
    assert np.all(diag <= mbar + 1e-12)
    law = Tracking("pd", bandwidth=10.0, damping=0.7).law(paper_robot)
    np.testing.assert_allclose(law.kp, mbar * 100.0)
    np.testing.assert_allclose(law.kd, 2 * 0.7 * 10.0 * mbar)
    ct = Tracking("computed-torque", bandwidth=10.0).law(paper_robot)
    np.testing.assert_allclose(ct.kp, 100.0) and np.testing.assert_allclose(ct.kd, 20.0)


@pytest.mark.parametrize("section, message", [
    ({"bandwidth": 10.0}, "tracking.controller"),
    ({"controller": "pid"}, "tracking.controller"),
    ({"controller": "pd", "kp": [1.0, 2.0, 3.0]}, "kd"),
    ({"controller": "pd", "kp": [1.0, 2.0], "kd": [1.0, 1.0, 1.0]}, "tracking.kp"),
    ({"controller": "pd", "bandwidth": -1.0}, "tracking.bandwidth"),
    ({"controller": "pd", "gains": "magic"}, "tracking.gains"),
    ({"controller": "pd", "stiffness": 3}, "tracking.stiffness"),
])
def test_tracking_section_errors_name_the_key(section, message):
    data = {"robot": {"urdf": str(ROBOTS / "paper_3r.urdf")},
            "path": {"kind": "line", "start": [0.15, 0.45], "end": [-0.15, 0.45]},
            "timing": {"duration": 1.2}, "tracking": section}
    with pytest.raises(ProblemError, match=message):
        problem_from_dict(data)


def test_noise_free_tracking_reproduces_the_plan():
    problem, res = _pd_problem(), _plan("quintic")
    traj = res.trajectory
    # continuous controllers (the shipped cell samples at 1 kHz: its hold lags the plan by ~1e-4 rad)
    for tracking in (replace(problem.tracking, rate_hz=None), Tracking("computed-torque", 10.0), Tracking()):
        sim = dynshape.simulate(problem, traj, trials=1, seed=0, tracking=tracking)
        assert np.abs(sim.nominal_q - traj(sim.t)).max() < 1e-6, tracking.controller
        assert sim.nominal_across_max_m < 1e-6 and np.all(sim.saturated_fraction == 0)


def test_saturation_is_counted():
    problem, traj = _pd_problem(), _plan("quintic").trajectory
    weak = problem.with_changes(robot=problem.robot.with_limits(torque=[0.5, 0.3, 0.05]))
    sim = dynshape.simulate(weak, traj, trials=2, seed=0)
    assert sim.saturated_fraction.max() > 0.01
    assert sim.to_dict()["saturated_fraction"] == pytest.approx(sim.saturated_fraction.tolist())


# --- definitions of the errors --------------------------------------------------------------------

def test_across_ignores_overshoot_along_the_seam():
    problem = _pd_problem()
    start, end = problem.path.start, problem.path.end
    u = (end - start) / np.linalg.norm(end - start)
    n = np.array([-u[1], u[0]])
    t = np.array([0.0, problem.duration])
    # Lagging 3 mm behind the start and 1 mm off; overshooting the end by 5 mm and 2 mm off.
    p = np.array([start - 3e-3 * u + 1e-3 * n, end + 5e-3 * u - 2e-3 * n])
    err = tracking_errors(problem, t, p)
    np.testing.assert_allclose(err.across, [1e-3, 2e-3], atol=1e-15)
    np.testing.assert_allclose(err.along, [-3e-3, 5e-3], atol=1e-15)
    np.testing.assert_allclose(err.distance, [np.hypot(3e-3, 1e-3), np.hypot(5e-3, 2e-3)], atol=1e-15)


def test_arc_across_is_radial_inside_and_tangent_beyond():
    arc = dynshape.Path.arc([0.0, 0.0], [1.0, 0.0], 90.0)
    s, off = arc.project_extended(np.array([[0.0, 1.1], [1.05 * np.cos(0.3), 1.05 * np.sin(0.3)],
                                            [-0.2, 0.97]]))
    np.testing.assert_allclose(np.linalg.norm(off, axis=1), [0.1, 0.05, 0.03], atol=1e-12)
    np.testing.assert_allclose(s, [np.pi / 2, 0.3, np.pi / 2 + 0.2], atol=1e-12)


# --- prediction against Monte Carlo ----------------------------------------------------------------

@pytest.mark.parametrize("planner, tracking", [("nlp", None), ("quintic", None), ("nlp", EQUAL)],
                         ids=["nlp-inertia", "quintic-inertia", "nlp-equal"])
def test_prediction_matches_closed_loop_monte_carlo(planner, tracking):
    problem = _pd_problem() if tracking is None else _pd_problem().with_changes(tracking=tracking)
    traj = _plan(planner).trajectory
    pred = dynshape.predict(problem, traj)
    sim = dynshape.simulate(problem, traj, trials=1000, seed=0)
    assert pred.linear
    # 1,000 trials: the Monte Carlo's own standard error is about 1.2 %.
    assert sim.across_rms_m == pytest.approx(pred.across_rms_m, rel=0.04)
    assert sim.along_rms_m == pytest.approx(pred.along_rms_m, rel=0.04)


def test_prediction_open_loop_small_noise_and_where_it_fails():
    small = dynshape.load_problem(PROBLEMS / "paper_3r_small_noise.toml")
    traj = _plan("nlp").trajectory
    pred = dynshape.predict(small, traj)
    sim = dynshape.simulate(small, traj, trials=1000, seed=0)
    assert pred.linear and sim.across_rms_m == pytest.approx(pred.across_rms_m, rel=0.05)
    # At the paper's variance, open loop, the tool wanders far outside the linearization: it says so.
    paper = dynshape.load_problem(PROBLEMS / "paper_3r.toml")
    assert not dynshape.predict(paper, traj).linear


def test_prediction_reduces_to_the_paper_gramian_open_loop(paper_robot):
    """Open loop, G = 0, held at rest: the recursion gives the short-horizon Gramian s^2 h C W C^T."""
    q = np.deg2rad([127.3, -73.9, -12.6])
    problem = problem_from_dict({"robot": {"urdf": str(ROBOTS / "paper_3r.urdf")},
                                 "path": {"kind": "line", "start": [0.14, 0.45], "end": [0.16, 0.45]},
                                 "timing": {"duration": 0.2}, "disturbance": {"variance": 4e-4}})
    rest = Trajectory(paper_robot, lambda t, order: np.tile(q if order == 0 else np.zeros(3), (len(t), 1)), 0.2)
    pred = dynshape.predict(problem, rest)
    gram = predicted_covariance(paper_robot, q, 0.2, 4e-4, 1e-3)
    np.testing.assert_allclose(pred.tool_cov[-1], gram, rtol=1e-4)
    sens = dynshape.sensitivity(paper_robot, q)
    w, V = np.linalg.eigh(pred.tool_cov[-1])
    assert np.degrees(dynshape.measure.deviation_angle(V[:, -1], sens.u_max)) < 1e-3
    assert np.sqrt(w[-1] / w[0]) == pytest.approx(sens.condition_number, rel=1e-4)


# --- the stationary measure ------------------------------------------------------------------------

@pytest.mark.parametrize("urdf, tracking", [("paper_3r.urdf", Tracking("pd", 10.0)),
                                            ("paper_3r.urdf", Tracking("computed-torque", 8.0)),
                                            ("arm7.urdf", Tracking("pd", 20.0))])
def test_stationary_covariance_casadi_matches_scipy(urdf, tracking):
    robot = dynshape.Robot.from_urdf(ROBOTS / urdf)
    law = tracking.law(robot)
    s = np.full(robot.n, 4e-3)
    functions = [stationary_covariance_function(robot, law.kind, "lapacklu")]
    if robot.n <= 3:
        functions.append(stationary_covariance_function(robot, law.kind, None))
    rng = np.random.default_rng(2)
    lo, hi = robot.sampling_range()
    checked = 0
    for q in rng.uniform(lo, hi, (8, robot.n)):
        try:
            ref = stationary_covariance(robot, q, law, s)
        except DynshapeError:
            continue  # gravity stiffer than the gains: no stationary covariance to compare
        for fn in functions:
            P = np.asarray(fn(q, law.kp, law.kd, s)[0])
            np.testing.assert_allclose(P, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
        checked += 1
    assert checked >= 4


def test_closed_loop_measure_reports_across_and_along(paper_robot):
    law = Tracking("pd", 10.0).law(paper_robot)
    m = closed_loop_measure(paper_robot, np.deg2rad([127.3, -73.9, -12.6]), law, np.full(3, 4e-3))
    axes, std = m.principal_axes
    assert m.across_std(axes[:, 0]) == pytest.approx(std[1], rel=1e-9)
    assert m.along_std(axes[:, 0]) == pytest.approx(std[0], rel=1e-9)
    with pytest.raises(DynshapeError, match="open-loop"):
        closed_loop_measure(paper_robot, np.zeros(3), Tracking().law(paper_robot), np.ones(3))


# --- planning on the closed-loop measure ------------------------------------------------------------

def test_covariance_objective_beats_the_paper_criterion_with_equal_gains():
    problem = _pd_problem().with_changes(tracking=EQUAL)
    paper, cov, quintic = (_plan("nlp", tracking=EQUAL), _plan("nlp", "covariance", EQUAL),
                           _plan("quintic", tracking=EQUAL))
    assert cov.success and cov.check.passed, cov.message
    across = {k: dynshape.predict(problem, r.trajectory).across_rms_m
              for k, r in (("paper", paper), ("cov", cov), ("quintic", quintic))}
    assert across["cov"] <= 0.9 * across["paper"] and across["cov"] <= 0.8 * across["quintic"]


def test_covariance_objective_needs_a_controller():
    open_loop = dynshape.load_problem(PROBLEMS / "paper_3r.toml")
    with pytest.raises(ProblemError, match="tracking controller"):
        dynshape.plan(open_loop, planner="nlp", objective="covariance", check_baseline=False)
