"""The plant of ds.simulate (friction, other inertias), the digital controller (sample and hold,
delay) and the post-check's sampled-loop stability."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

import dynshape
from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import plant_parameters, trial_draws
from dynshape.evaluate.stability import sampled_spectral_radius
from dynshape.measure.closed_loop import (sampled_stationary_covariance, sampled_transition,
                                          stationary_covariance)
from dynshape.model.control import FRICTION_IMPEDANCE, FRICTION_IMPEDANCE_MAX, FRICTION_TIMECONST, Plant
from dynshape.task.problem import Friction, ModelUncertainty

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


@pytest.fixture(scope="module")
def paper():
    p = dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml")
    p = p.with_changes(tracking=replace(p.tracking, rate_hz=None))
    return p, dynshape.plan(p, planner="quintic", check=False).trajectory


def _quiet(p, **tracking):
    """No noise (deterministic runs), the given tracking fields."""
    return p.with_changes(disturbance=replace(p.disturbance, variance=np.zeros(p.robot.n)),
                          tracking=replace(p.tracking, **tracking))


def _zoh_reference(problem, traj, rate_hz, delay=0, substeps=1):
    """One noise-free trial: numpy RK4 with Pinocchio's ABA, the PD torque sampled and held."""
    robot = problem.robot
    model, data, n = robot.model, robot.model.createData(), robot.n
    law = problem.tracking.law(robot)
    T = 1.0 / rate_hz
    K = int(round(problem.duration * rate_hz))
    x = np.concatenate([traj(0.0, 0), traj(0.0, 1)])
    pending, qs = [], [x[:n].copy()]
    for k in range(K):
        t = k * T
        ff = pin.rnea(model, data, traj(t, 0), traj(t, 1), traj(t, 2))
        u = ff + law.kp * (traj(t, 0) - x[:n]) + law.kd * (traj(t, 1) - x[n:])
        u = np.clip(u, -robot.torque_limits, robot.torque_limits)
        pending.append(u)
        u = pending.pop(0) if len(pending) > delay else pending[0]
        h = T / substeps
        for _ in range(substeps):
            def f(z):
                return np.concatenate([z[n:], pin.aba(model, data, z[:n], z[n:], u)])
            k1 = f(x)
            k2 = f(x + h / 2 * k1)
            k3 = f(x + h / 2 * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        qs.append(x[:n].copy())
    return np.array(qs)


@pytest.mark.parametrize("rate, delay", [(1000.0, 0), (500.0, 1)])
def test_sample_and_hold_matches_a_pinocchio_loop(paper, rate, delay):
    p, traj = paper
    prob = _quiet(p, rate_hz=rate, delay=delay)
    res = dynshape.simulate(prob, traj, trials=1, seed=0, jit=False, progress=False)
    ref = _zoh_reference(prob, traj, rate, delay)
    every = int(round(1.0 / (rate * prob.disturbance.period)))
    np.testing.assert_allclose(res.q[0, ::every], ref, atol=1e-10)
    np.testing.assert_allclose(res.nominal_q[::every], ref, atol=1e-10)


def test_hold_lag_shrinks_with_the_period_and_grows_with_delay(paper):
    p, traj = paper
    err = {}
    for rate, delay in ((500.0, 0), (1000.0, 0), (4000.0, 0), (1000.0, 1)):
        res = dynshape.simulate(_quiet(p, rate_hz=rate, delay=delay), traj, trials=1, seed=0, progress=False)
        err[rate, delay] = res.nominal_across_rms_m
    cont = dynshape.simulate(_quiet(p), traj, trials=1, seed=0, progress=False).nominal_across_rms_m
    assert cont < 1e-7 < err[4000.0, 0] < err[1000.0, 0] < err[500.0, 0]
    # zero-order hold lags half a period: the error is about linear in the period
    assert 1.6 < err[500.0, 0] / err[1000.0, 0] < 2.4
    assert err[1000.0, 1] > 2.0 * err[1000.0, 0]


def test_a_rate_that_does_not_fit_the_period_is_refused(paper):
    p, traj = paper
    with pytest.raises(DynshapeError, match="rate_hz = 300"):
        dynshape.simulate(_quiet(p, rate_hz=300.0), traj, trials=1, progress=False)


def _acceleration(robot, friction=True, parametric=False):
    plant = Plant(robot, friction=friction, parametric=parametric)
    n = robot.n
    q, qd, tau = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("tau", n)
    return ca.Function("a", [q, qd, tau, *plant.inputs], [plant.acceleration(q, qd, tau)])


def test_dry_friction_is_mujocos_soft_box_qp():
    robot = dynshape.load_problem(PROBLEMS / "ur5_seam.toml").robot
    n = robot.n
    acc = _acceleration(robot)
    rng = np.random.default_rng(0)
    d = FRICTION_IMPEDANCE
    beta = 2.0 / (FRICTION_IMPEDANCE_MAX * FRICTION_TIMECONST)
    for _ in range(12):
        q, qd = rng.uniform(-2, 2, n), rng.normal(size=n) * 10 ** rng.uniform(-4, 0)
        tau, b, c = rng.normal(size=n) * 5, rng.uniform(0, 0.5, n), rng.uniform(0.1, 2, n)
        Minv = np.linalg.inv(robot.mass_matrix(q))
        a_u = robot.forward_dynamics(q, qd, tau - b * qd)
        G = Minv + np.diag((1 - d) / d * np.diag(Minv))
        rhs = a_u + beta * qd
        f = minimize(lambda f: 0.5 * f @ G @ f + f @ rhs, np.zeros(n), jac=lambda f: G @ f + rhs,
                     bounds=list(zip(-c, c)), method="L-BFGS-B",
                     options={"ftol": 1e-15, "gtol": 1e-13, "maxiter": 5000}).x
        a = np.asarray(acc(q, qd, tau, b, c)).ravel()
        np.testing.assert_allclose(a, a_u + Minv @ f, atol=0.02 * np.abs(Minv).max() * c.max())


def test_stiction_holds_a_joint_and_sliding_meets_c():
    robot = dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml").robot
    acc = _acceleration(robot)
    n = robot.n
    q = robot.mid_configuration()
    g = robot.gravity(q)
    zero = np.zeros(n)
    push = np.array([0.0, 0.0, 0.3])  # below the joint's dry friction level
    a_free = robot.forward_dynamics(q, zero, g + push)
    a = np.asarray(acc(q, zero, g + push, zero, np.full(n, 0.5))).ravel()
    # held: MuJoCo's soft constraint leaves (1 - d) of the acceleration
    assert np.abs(a).max() <= (1 - FRICTION_IMPEDANCE) * np.abs(a_free).max() * 1.01
    # a joint sliding fast meets a torque of exactly c against its motion
    qd = np.array([0.0, 0.0, 2.0])
    c = np.array([0.0, 0.0, 0.4])
    a = np.asarray(acc(q, qd, g, zero, c)).ravel()
    expected = robot.forward_dynamics(q, qd, g - np.array([0.0, 0.0, 0.4]))
    np.testing.assert_allclose(a, expected, atol=1e-9)


def test_parametric_plant_is_the_planning_model_at_its_parameters_and_carries_the_payload():
    p = dynshape.load_problem(PROBLEMS / "panda_seam.toml")
    robot = p.robot
    acc = _acceleration(robot, friction=False, parametric=True)
    rng = np.random.default_rng(1)
    q, qd, tau = rng.uniform(-1, 1, robot.n), rng.normal(size=robot.n), rng.normal(size=robot.n)
    pi = robot.link_parameters().ravel()
    np.testing.assert_allclose(np.asarray(acc(q, qd, tau, pi)).ravel(), robot.forward_dynamics(q, qd, tau),
                               rtol=1e-10, atol=1e-10)
    # a payload at the TCP: the torque holding the arm still grows by m J_tcp^T g
    prob = p.with_changes(disturbance=replace(p.disturbance, model=ModelUncertainty(payload=2.0)))
    draws = trial_draws(prob, 1, seed=0)
    pi_load = plant_parameters(robot, draws)[0]
    zero = np.zeros(robot.n)
    M, bias = robot.symbolic.parametric_dynamics(q, zero, pi_load)
    J = pin.computeFrameJacobian(robot.model, robot.model.createData(), q, robot.frame_id,
                                 pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    expected = robot.gravity(q) + draws.payload[0] * J.T @ -robot.model.gravity.linear
    np.testing.assert_allclose(np.asarray(bias).ravel(), expected, rtol=1e-9, atol=1e-9)


def test_friction_and_model_error_move_the_tool_and_the_nominal_stays_the_planning_arm(paper):
    p, traj = paper
    n = p.robot.n
    base = dynshape.simulate(_quiet(p), traj, trials=3, seed=0, progress=False)
    fr = _quiet(p).with_changes(disturbance=replace(_quiet(p).disturbance,
                                                    friction=Friction(np.tile([0, .5], (n, 1)), np.tile([0, 1.], (n, 1))),
                                                    model=ModelUncertainty(0.1, 0.5)))
    res = dynshape.simulate(fr, traj, trials=3, seed=0, progress=False)
    assert res.draws is not None and res.draws.trials == 3
    assert res.across_rms_m > 100 * max(base.across_rms_m, 1e-9)
    np.testing.assert_allclose(res.nominal, base.nominal, atol=1e-12)
    again = dynshape.simulate(fr, traj, trials=2, seed=0, progress=False)
    np.testing.assert_array_equal(again.q, res.q[:2])  # trial i's arm does not depend on the trial count
    assert set(res.to_dict()) >= {"saturated_trials", "saturated_fraction"}


def test_sampled_velocity_loop_has_the_textbook_radius():
    # a unit mass under D feedback, held: v_{k+1} = (1 - kd T) v_k
    A_p = np.array([[0.0, 1.0], [0.0, 0.0]])
    B_p = np.array([[0.0], [1.0]])
    for kd, T in ((100.0, 1e-3), (1500.0, 1e-3), (2500.0, 1e-3)):
        F, _ = sampled_transition(A_p, B_p, np.array([[0.0, -kd]]), T)
        assert np.max(np.abs(np.linalg.eigvals(F))) == pytest.approx(max(1.0, abs(1 - kd * T)))
    # one period of delay: z^2 - z + kd T = 0 (beside the position's z = 1), unstable from kd T = 1
    F, _ = sampled_transition(A_p, B_p, np.array([[0.0, -900.0]]), 1e-3, delay=1)
    radii = np.sort(np.abs(np.linalg.eigvals(F)))
    np.testing.assert_allclose(radii, [np.sqrt(0.9), np.sqrt(0.9), 1.0], rtol=1e-9)
    F, _ = sampled_transition(A_p, B_p, np.array([[0.0, -1100.0]]), 1e-3, delay=1)
    assert np.max(np.abs(np.linalg.eigvals(F))) > 1.0


def test_sampled_stationary_covariance_tends_to_the_continuous_one():
    p = dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml")
    robot, law = p.robot, p.tracking.law(p.robot)
    q = robot.mid_configuration()
    S = p.disturbance.variance * p.disturbance.period
    P = stationary_covariance(robot, q, law, S)
    Pd = sampled_stationary_covariance(robot, q, law, S, 1e-5)
    np.testing.assert_allclose(Pd[:3, :3], P[:3, :3], rtol=2e-3, atol=1e-3 * np.abs(P[:3, :3]).max())
    with pytest.raises(DynshapeError, match="unstable"):
        sampled_stationary_covariance(robot, q, replace(law, kd=law.kd * 1e4), S, 1e-3)


def test_post_check_names_the_unstable_rate(paper):
    p, traj = paper
    slow = p.with_changes(tracking=replace(p.tracking, rate_hz=20.0))
    rho = sampled_spectral_radius(p.robot, p.tracking.law(p.robot), traj, 20.0, 0, np.array([0.0, 0.6]))
    assert np.all(rho > 1.0)
    res = dynshape.plan(slow, planner="quintic", check_baseline=False)
    assert not res.check.passed and res.status == dynshape.Status.CHECK_FAILED
    msg = [f for f in res.check.failures if "unstable at rate_hz = 20" in f]
    assert msg and "nearest path point 0" in msg[0] and "t = 0 s" in msg[0]
    fast = p.with_changes(tracking=replace(p.tracking, rate_hz=1000.0))
    ok = dynshape.plan(fast, planner="quintic", check_baseline=False)
    assert ok.check.passed and ok.check.figures["sampled_spectral_radius_max"] < 1.0


def test_simd_kernel_is_bit_identical_to_casadi_on_every_plant(paper):
    p, traj = paper
    n = p.robot.n
    fr = replace(p.disturbance, friction=Friction(np.tile([0, .5], (n, 1)), np.tile([0, 1.], (n, 1))),
                 model=ModelUncertainty(0.1, 0.5))
    for prob in (p.with_changes(disturbance=fr), p.with_changes(disturbance=fr, tracking=replace(p.tracking, rate_hz=1000.0)),
                 p.with_changes(tracking=replace(p.tracking, rate_hz=500.0, delay=1))):
        a = dynshape.simulate(prob, traj, trials=5, seed=2, jit=False, progress=False)
        b = dynshape.simulate(prob, traj, trials=5, seed=2, jit=True, progress=False)
        assert a.backend == "casadi" and b.backend in ("simd", "casadi-jit")
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.saturated_fraction, b.saturated_fraction)
