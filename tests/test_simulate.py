"""Disturbance simulation: exactness without noise, Pinocchio cross-check, Sec. II-C statistics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import dynshape
from dynshape.errors import DynshapeError
from dynshape.task import problem_from_dict
from dynshape.cache import compiler
from dynshape.evaluate import simulate, simulate_at_rest
from dynshape.evaluate.noise import noise_samples, time_grid
from dynshape.measure.gramian import output_gramian, predicted_covariance, principal_axes
from dynshape.measure.numeric import sensitivity
from dynshape.trajectory import Trajectory

from conftest import PAPER_POSTURE_A, PAPER_POSTURE_B, ROBOTS

PAPER_C = {"A": 5.76, "B": 3.30}


@pytest.fixture(scope="module")
def paper_trajectory(paper_problem) -> Trajectory:
    """A clamped spline through reachable postures of the paper's arm over the problem's 1.2 s."""
    q_mid = 0.5 * (PAPER_POSTURE_A + PAPER_POSTURE_B) + np.deg2rad([0.0, 10.0, -5.0])
    t = np.array([0.0, 0.5, 1.2])
    assert np.isclose(t[-1], paper_problem.duration)
    return Trajectory.cubic_spline(paper_problem.robot, t, [PAPER_POSTURE_A, q_mid, PAPER_POSTURE_B])


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    r = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (a + r[..., None] * d), axis=-1)


def test_time_grid():
    t = time_grid(1.2, 0.001)
    assert t.size == 1201 and t[-1] == 1.2 and np.allclose(np.diff(t), 1e-3)
    t = time_grid(0.0105, 0.001)  # not a multiple: the last period is shortened
    assert t.size == 12 and np.isclose(t[-1] - t[-2], 0.5e-3)


def test_noise_free_run_reproduces_the_trajectory(paper_problem, paper_trajectory):
    res = simulate(paper_problem, paper_trajectory, trials=2, seed=0)
    T = res.t.size
    assert res.positions.shape == (2, T, 2) and res.nominal.shape == (T, 2)
    assert res.noise.shape == (2, T - 1, 3)
    # Inverse-dynamics torques fed back through forward dynamics: the tool stays on the motion.
    assert np.abs(res.nominal - paper_trajectory.tool_positions(res.t)).max() < 1e-6
    assert np.abs(res.nominal_q - paper_trajectory(res.t)).max() < 1e-6
    assert np.allclose(res.torque, paper_trajectory.torques(res.t), atol=1e-9)
    # Statistics of the noise-free run, from the line's own geometry.
    path = paper_problem.path
    assert np.allclose(res.desired, paper_problem.time_law.position(res.t))
    # Across: the normal component (distance from the line extended past its ends); the
    # distance from the segment itself also counts overshoot and is reported apart.
    u = (path.end - path.start) / np.linalg.norm(path.end - path.start)
    rel = res.nominal - path.start
    across = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1)
    assert np.allclose(res.nominal_across, across, atol=1e-12)
    assert np.isclose(res.nominal_across_max_m, across.max())
    assert np.isclose(res.nominal_across_rms_m, np.sqrt(np.mean(across ** 2)))
    np.testing.assert_allclose(res.distance, _segment_distance(res.positions, path.start, path.end), atol=1e-12)
    assert np.all(res.distance >= res.across - 1e-15)
    u = (path.end - path.start) / np.linalg.norm(path.end - path.start)
    assert np.allclose(res.nominal_along, (res.nominal - res.desired) @ u, atol=1e-12)
    d = res.to_dict()
    for key in ("across_rms_m", "across_max_m", "along_rms_m", "nominal_across_rms_m",
                "nominal_across_max_m", "nominal_along_rms_m", "trials"):
        assert key in d
    assert d["trials"] == 2 and res.trials == 2
    # The disturbance moves the tool (variance 4 N^2 m^2 is large for this light arm).
    assert res.across_rms_m > res.nominal_across_rms_m
    assert np.allclose(res.final_errors, res.positions[:, -1] - res.desired[-1])


def _aba_rk4(robot, trajectory, t, noise):
    """Reference: the same RK4 scheme, written out with Pinocchio's ABA, one trial."""
    model, data = robot.model, robot.model.createData()
    n = robot.n

    def f(x, tau):
        return np.concatenate([x[n:], pin.aba(model, data, x[:n], x[n:], tau)])

    x = np.concatenate([trajectory(0.0, 0), trajectory(0.0, 1)])
    out = [x[:n].copy()]
    for k in range(t.size - 1):
        h = t[k + 1] - t[k]
        tau0, taum, tau1 = trajectory.torques(np.array([t[k], t[k] + h / 2, t[k + 1]])) + noise[k]
        k1 = f(x, tau0)
        k2 = f(x + h / 2 * k1, taum)
        k3 = f(x + h / 2 * k2, taum)
        k4 = f(x + h * k3, tau1)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x[:n].copy())
    return np.array(out)


def test_matches_pinocchio_aba_rk4(paper_problem, paper_trajectory):
    res = simulate(paper_problem, paper_trajectory, trials=2, seed=7, jit=False)
    q_ref = _aba_rk4(paper_problem.robot, paper_trajectory, res.t, res.noise[1])
    assert np.abs(res.q[1] - q_ref).max() < 1e-9
    p_ref = np.array([paper_problem.robot.position(q) for q in q_ref[::50]])
    assert np.abs(res.positions[1, ::50] - p_ref).max() < 1e-9
    # The noise really is white noise of the problem's variance, held per period.
    assert np.array_equal(res.noise, noise_samples(paper_problem.disturbance.variance,
                                                   res.t.size - 1, 2, 7))


@pytest.mark.skipif(compiler() is None, reason="no C compiler for CasADi's JIT")
def test_jit_equals_virtual_machine(paper_problem, paper_trajectory):
    a = simulate(paper_problem, paper_trajectory, trials=3, seed=1, jit=False)
    b = simulate(paper_problem, paper_trajectory, trials=3, seed=1, jit=True)
    assert a.backend == "casadi" and b.backend in ("simd", "casadi-jit")
    assert np.abs(a.q - b.q).max() < 1e-12


def test_determinism_and_per_trial_streams(paper_problem, paper_trajectory):
    a = simulate(paper_problem, paper_trajectory, trials=3, seed=5)
    b = simulate(paper_problem, paper_trajectory, trials=3, seed=5)
    c = simulate(paper_problem, paper_trajectory, trials=5, seed=5)
    d = simulate(paper_problem, paper_trajectory, trials=3, seed=6)
    assert np.array_equal(a.positions, b.positions) and a.to_dict() == b.to_dict()
    assert np.array_equal(a.noise, c.noise[:3])
    assert np.allclose(a.positions, c.positions[:3], rtol=0, atol=1e-12)
    assert not np.allclose(a.noise, d.noise)
    assert simulate(paper_problem, paper_trajectory, seed=0).trials == paper_problem.disturbance.trials
    # A seeded Generator is accepted and reproducible.
    g1 = simulate(paper_problem, paper_trajectory, trials=2, seed=np.random.default_rng(3))
    g2 = simulate(paper_problem, paper_trajectory, trials=2, seed=np.random.default_rng(3))
    assert np.array_equal(g1.noise, g2.noise)


def test_noise_statistics_per_joint():
    var = np.array([1.0, 4.0, 9.0])
    x = noise_samples(var, 4000, 5, seed=0).reshape(-1, 3)
    assert np.allclose(x.var(axis=0), var, rtol=0.03)
    assert np.abs(x.mean(axis=0)).max() < 0.05 * 3
    assert abs(np.corrcoef(x.T)[0, 1]) < 0.02


# --- at rest (Sec. II-C) ----------------------------------------------------------------------

def test_predicted_covariance_is_the_scaled_J_Minv_gram_when_G_is_zero(paper_robot):
    """For G = 0 the Gramian is (T^3/3) J M^-1 M^-T J^T: axis u_max, axis ratio = cond(N)."""
    T, h = 0.2, 1e-3
    for q in (PAPER_POSTURE_A, PAPER_POSTURE_B):
        sens = sensitivity(paper_robot, q)
        JY = paper_robot.jacobian(q) @ np.linalg.inv(paper_robot.mass_matrix(q))
        var = np.array([1.0, 4.0, 2.5])
        expect = h * T ** 3 / 3 * JY @ np.diag(var) @ JY.T
        got = predicted_covariance(paper_robot, q, T, var, h)
        assert np.allclose(got, expect, rtol=1e-9, atol=0)
        P = predicted_covariance(paper_robot, q, T, 4.0, h)
        assert np.allclose(P, 4.0 * h * output_gramian(paper_robot, q, T), rtol=1e-12)
        dirs, std = principal_axes(P)
        assert np.rad2deg(sens.deviation_angle(dirs[:, 0])) < 1e-6
        assert np.isclose(std[0] / std[1], sens.condition_number, rtol=1e-9)


def test_paper_postures_have_the_printed_condition_numbers(paper_robot):
    """Needs the calibrated problems/robots/paper_3r.urdf (Sec. II-C: c = 5.76 and 3.30)."""
    for q, c_paper in ((PAPER_POSTURE_A, PAPER_C["A"]), (PAPER_POSTURE_B, PAPER_C["B"])):
        assert sensitivity(paper_robot, q).condition_number == pytest.approx(c_paper, rel=0.02)


# The paper's 4 N^2 m^2 held for 1 ms moves this light arm's tool by centimetres in 0.2 s, where
# the curvature of the kinematics bends the cloud and fills in its minor axis. The measure is a
# statement about the linearized arm, so the cloud is compared in the linear regime: standard
# deviation 0.02 N m (the cloud is then ~1 mm long), the same 0.2 s and 1 ms period.
LINEAR_VARIANCE = 4e-4


@pytest.fixture(scope="module")
def at_rest(paper_robot):
    return {name: simulate_at_rest(paper_robot, q, duration=0.2, trials=2000, variance=LINEAR_VARIANCE,
                                   period=1e-3, seed=11)
            for name, q in (("A", PAPER_POSTURE_A), ("B", PAPER_POSTURE_B))}


@pytest.mark.parametrize("name", ["A", "B"])
def test_at_rest_cloud_follows_the_sensitivity_measure(paper_robot, at_rest, name):
    res = at_rest[name]
    q = PAPER_POSTURE_A if name == "A" else PAPER_POSTURE_B
    sens = sensitivity(paper_robot, q)
    assert res.errors.shape == (2000, 2)
    dirs, std = res.principal_axes()
    assert np.rad2deg(sens.deviation_angle(dirs[:, 0])) < 2.0
    # Sampling error of the ratio of two standard deviations from 2000 samples: ~2.2 % (1 sigma).
    assert std[0] / std[1] == pytest.approx(sens.condition_number, rel=0.07)
    # Monte Carlo covariance against the linearized prediction (~3 % sampling error).
    C, P = res.covariance(), res.predicted
    assert np.linalg.norm(C - P) / np.linalg.norm(P) < 0.10


@pytest.mark.parametrize("q", [PAPER_POSTURE_A, PAPER_POSTURE_B], ids=["A", "B"])
def test_at_rest_cloud_at_the_papers_variance_lies_along_u_max(paper_robot, q):
    res = simulate_at_rest(paper_robot, q, duration=0.2, trials=500, variance=4.0, seed=3)
    dirs, std = res.principal_axes()
    assert np.rad2deg(sensitivity(paper_robot, q).deviation_angle(dirs[:, 0])) < 5.0
    assert std[0] > std[1]


def test_at_rest_rejects_bad_input(paper_robot):
    with pytest.raises(DynshapeError):
        simulate_at_rest(paper_robot, PAPER_POSTURE_A, trials=0)
    with pytest.raises(DynshapeError):
        simulate_at_rest(paper_robot, PAPER_POSTURE_A[:2])
    with pytest.raises(DynshapeError):
        simulate_at_rest(paper_robot, PAPER_POSTURE_A, variance=[1.0, 2.0])
    with pytest.raises(DynshapeError):
        simulate_at_rest(paper_robot, PAPER_POSTURE_A, duration=-1.0)


# --- the 3-D arm, with gravity ------------------------------------------------------------------

def test_arm7_at_rest_is_held_by_gravity_torque(arm7):
    q = arm7.mid_configuration() + np.linspace(0.2, -0.3, arm7.n)
    assert np.abs(arm7.gravity(q)).max() > 1e-3  # gravity acts on this arm
    still = simulate_at_rest(arm7, q, duration=0.1, trials=2, variance=0.0, seed=0)
    assert np.abs(still.errors).max() < 1e-10
    res = simulate_at_rest(arm7, q, duration=0.05, trials=2000, variance=0.25, seed=1)
    assert res.errors.shape == (2000, 3)
    # The Gramian with G != 0 (Van Loan) against Monte Carlo; ~5 % sampling error (1 sigma).
    C, P = res.covariance(), res.predicted
    assert np.linalg.norm(C - P) / np.linalg.norm(P) < 0.10
    # The per-joint weighted Gramian reduces to output_gramian for equal variances.
    weighted = output_gramian(arm7, q, 0.05, np.full(arm7.n, 0.25 * 1e-3))
    assert np.allclose(weighted, P, rtol=1e-10, atol=1e-14 * np.abs(P).max())


def test_arm7_trajectory_in_3d(arm7):
    q0 = arm7.mid_configuration() + np.linspace(0.2, -0.3, arm7.n)
    q1 = q0 + np.linspace(0.15, -0.1, arm7.n)
    p0, p1 = arm7.position(q0), arm7.position(q1)
    data = {"robot": {"urdf": str(ROBOTS / "arm7.urdf")},
            "path": {"kind": "line", "start": p0.tolist(), "end": p1.tolist()},
            "timing": {"duration": 0.3}, "disturbance": {"variance": 0.5, "trials": 3}}
    problem = problem_from_dict(data)
    traj = Trajectory.cubic_spline(problem.robot, [0.0, 0.3], [q0, q1])
    res = simulate(problem, traj, seed=2)
    assert res.positions.shape == (3, 301, 3) and res.trials == 3
    assert np.abs(res.nominal - traj.tool_positions(res.t)).max() < 1e-6
    # Across: the distance from the line, recomputed from the simulated positions.
    u = (p1 - p0) / np.linalg.norm(p1 - p0)
    rel = res.positions - p0
    across = np.linalg.norm(rel - (rel @ u)[..., None] * u, axis=-1)
    np.testing.assert_allclose(res.across, across, rtol=0, atol=1e-12)
    assert res.across_max_m == pytest.approx(across.max(), rel=1e-12)
    assert res.across_rms_m == pytest.approx(np.sqrt(np.mean(across ** 2)), rel=1e-12)
    assert res.across_rms_m > res.nominal_across_rms_m  # the disturbance moves the tool off the line


# --- bad input ----------------------------------------------------------------------------------

def test_bad_input_raises_one_line(paper_problem, paper_trajectory, sample_manipulator):
    cases = [dict(trials=0), dict(trials=-3), dict(trials=2.5), dict(trials=2, substeps=0)]
    for kw in cases:
        with pytest.raises(DynshapeError) as exc:
            simulate(paper_problem, paper_trajectory, **kw)
        msg = str(exc.value)
        assert "\n" not in msg and ("trials" in msg or "substeps" in msg)
    other_robot = sample_manipulator
    other = Trajectory.cubic_spline(other_robot, [0.0, 1.2], [np.zeros(other_robot.n), 0.1 * np.ones(other_robot.n)])
    with pytest.raises(DynshapeError) as exc:
        simulate(paper_problem, other, trials=1)
    assert "\n" not in str(exc.value) and "robot" in str(exc.value)
    short = Trajectory.cubic_spline(paper_problem.robot, [0.0, 0.6], [PAPER_POSTURE_A, PAPER_POSTURE_B])
    with pytest.raises(DynshapeError) as exc:
        simulate(paper_problem, short, trials=1)
    assert "\n" not in str(exc.value) and "duration" in str(exc.value)
    with pytest.raises(DynshapeError):
        simulate(paper_problem, paper_trajectory, trials=1, seed=-1)


def test_same_urdf_loaded_twice_is_the_same_robot(paper_problem, paper_trajectory):
    """A trajectory planned on one load of a URDF runs on another load of it, with the same numbers."""
    again = dynshape.load_problem(paper_problem.source)
    assert again.robot is not paper_problem.robot and again.robot.fingerprint == paper_problem.robot.fingerprint
    res = simulate(again, paper_trajectory, trials=2, seed=4)
    ref = simulate(paper_problem, paper_trajectory, trials=2, seed=4)
    assert res.trials == 2 and np.array_equal(res.positions, ref.positions)
    assert np.array_equal(res.nominal, ref.nominal) and res.across_rms_m == ref.across_rms_m


# --- the SIMD run kernel against the reference loop over CasADi's step -----------------------------

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("trials", [1, 5, 12])  # batches of 2, 6, 13 runs: short last blocks of lanes
def test_the_simd_run_is_the_reference_loop_to_the_last_bit(paper_problem, paper_trajectory, trials):
    """Open loop, continuous and digital PD (with delay), per-trial friction and model errors, clipped
    torques: the SIMD run kernel gives the numbers of the loop over CasADi's step (virtual machine
    and compiled), bit for bit."""
    from dataclasses import replace

    from dynshape import Tracking
    from dynshape.task.problem import Friction, ModelUncertainty

    p, traj = paper_problem, paper_trajectory
    n = p.robot.n
    pd = Tracking("pd", 10.0)
    drawn = replace(p.disturbance, friction=Friction(np.tile([0, .5], (n, 1)), np.tile([0, 1.], (n, 1))),
                    model=ModelUncertainty(0.1, 0.5))
    weak = p.robot.with_limits(torque=[0.5, 0.3, 0.05])  # the commands clip
    cases = {"open loop": p.with_changes(tracking=Tracking()),
             "pd clipped": p.with_changes(robot=weak, tracking=pd),
             "pd 1 kHz, drawn arms": p.with_changes(disturbance=drawn, tracking=replace(pd, rate_hz=1000.0)),
             "pd 500 Hz, delay 2, clipped": p.with_changes(robot=weak, tracking=replace(pd, rate_hz=500.0, delay=2)),
             "pd 4 kHz, friction": p.with_changes(disturbance=replace(drawn, model=None),
                                                  tracking=replace(pd, rate_hz=4000.0))}
    clipped = 0.0
    for name, prob in cases.items():
        a = simulate(prob, traj, trials=trials, seed=2, backend="casadi", progress=False)
        b = simulate(prob, traj, trials=trials, seed=2, backend="simd", progress=False)
        assert (a.backend, b.backend) == ("casadi", "simd")
        for f in ("q", "positions", "nominal", "nominal_q", "across", "along", "saturated_fraction",
                  "saturated_trials"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{name}: {f}")
        clipped = max(clipped, float(b.saturated_fraction.max()))
        if "delay" in name:  # the reference loop over CasADi's compiled step, too
            c = simulate(prob, traj, trials=trials, seed=2, backend="casadi-jit", progress=False)
            assert c.backend == "casadi-jit"
            np.testing.assert_array_equal(c.q, b.q)
            np.testing.assert_array_equal(c.saturated_fraction, b.saturated_fraction)
    assert clipped > 0.01  # the saturation counts were compared where they are not all zero


def test_an_unknown_backend_is_named(paper_problem, paper_trajectory):
    with pytest.raises(DynshapeError, match="backend"):
        simulate(paper_problem, paper_trajectory, trials=1, backend="gpu")


@needs_cc
def test_the_lanes_min_max_and_sincos_are_libms_on_every_special_value(tmp_cache):
    """fmin/fmax as selects (signed zeros, NaNs, infinities) and sin/cos pairs as sincos give what
    CasADi's virtual machine gives, bit for bit."""
    import casadi as ca

    from dynshape.evaluate.vector_kernel import vector_kernel

    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fn = ca.Function("special", [x, y], [ca.vertcat(ca.fmin(x, y), ca.fmax(x, y), ca.sin(x), ca.cos(x),
                                                    ca.sin(x + y) * ca.cos(x + y))])
    specials = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 1e-310, 3.0, 1e22])
    X, Y = (a.reshape(-1).copy() for a in np.meshgrid(specials, specials))
    rng = np.random.default_rng(0)
    X, Y = np.concatenate([X, rng.uniform(-1e3, 1e3, 300)]), np.concatenate([Y, rng.uniform(-1e3, 1e3, 300)])
    kernel = vector_kernel(lambda: fn, [True, True], "test-special-" + str(X.size))
    assert kernel is not None
    out = np.empty((X.size, 5))
    kernel.bind(X.size, [X[:, None].copy(), Y[:, None].copy()], [out])()
    want = np.asarray(fn.map(X.size)(X[None], Y[None])).T
    assert want.shape == out.shape
    assert np.array_equal(want.view(np.int64), out.view(np.int64))  # NaN payloads and zero signs too
