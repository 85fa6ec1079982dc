"""The sensitivity measure: N against a direct construction, SVD facts, symbolic closed forms."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import dynshape
from dynshape.measure import (deviation_angle, gravity_acts, normal_basis, output_gramian, sensitivity,
                              symbolic_measure)
from dynshape.measure import closed_form

from conftest import PAPER_POSTURE_A, ROBOTS, random_states


def _direct_N(sens: dynshape.Sensitivity) -> np.ndarray:
    """Eq. (6) literally: C [B, AB, ..., A^(2n-1) B] with explicit matrix powers."""
    A, B, C = sens.A, sens.B, sens.C
    blocks, Ak = [], np.eye(A.shape[0])
    for _ in range(A.shape[0]):
        blocks.append(C @ Ak @ B)
        Ak = A @ Ak
    return np.hstack(blocks)


@pytest.mark.parametrize("robot_name", ["paper_robot", "arm7", "planar4", "sample_manipulator"])
def test_N_matches_direct_construction(request, robot_name):
    robot = request.getfixturevalue(robot_name)
    for q, *_ in random_states(robot, 10, seed=2):
        sens = sensitivity(robot, q)
        assert sens.N.shape == (robot.m, 2 * robot.n ** 2)
        direct = _direct_N(sens)
        # Each block is compared relative to its own size: the blocks J K^j M^-1 differ by
        # orders of magnitude, and the direct powers carry the rounding of the largest one.
        for j in range(2 * robot.n):
            blk = sens.N[:, j * robot.n:(j + 1) * robot.n]
            ref = direct[:, j * robot.n:(j + 1) * robot.n]
            if j % 2 == 0:
                assert np.all(blk == 0.0)
            else:
                np.testing.assert_allclose(blk, ref, rtol=1e-7, atol=1e-10 * np.abs(ref).max())


def test_state_space_structure(paper_robot):
    sens = sensitivity(paper_robot, PAPER_POSTURE_A)
    n = 3
    np.testing.assert_array_equal(sens.A[:n, n:], np.eye(n))
    np.testing.assert_array_equal(sens.A[:n, :n], np.zeros((n, n)))
    np.testing.assert_allclose(sens.B[n:], np.linalg.inv(paper_robot.mass_matrix(PAPER_POSTURE_A)))
    np.testing.assert_allclose(sens.C[:, :n], paper_robot.jacobian(PAPER_POSTURE_A))


def test_horizontal_arm_N_is_J_Minv(paper_robot):
    """G = 0: N = [0, J M^-1, 0, ...], so its SVD is that of J M^-1 (facts.md)."""
    assert not gravity_acts(paper_robot)
    for q, *_ in random_states(paper_robot, 5, seed=5):
        sens = sensitivity(paper_robot, q)
        JM = paper_robot.jacobian(q) @ np.linalg.inv(paper_robot.mass_matrix(q))
        U, s, _ = np.linalg.svd(JM)
        np.testing.assert_allclose(sens.singular_values, s, rtol=1e-12)
        assert deviation_angle(sens.u_max, U[:, 0]) < 1e-9


def test_singular_vectors(arm7):
    assert gravity_acts(arm7)
    for q, *_ in random_states(arm7, 5, seed=6):
        sens = sensitivity(arm7, q)
        s = sens.singular_values
        assert np.all(np.diff(s) <= 0)
        np.testing.assert_allclose(np.linalg.norm(sens.u_max), 1.0)
        assert abs(sens.u_max @ sens.u_min) < 1e-12
        np.testing.assert_allclose(sens.gain(sens.u_max), s[0], rtol=1e-12)
        np.testing.assert_allclose(sens.gain(sens.u_min), s[-1], rtol=1e-9)
        assert sens.condition_number == pytest.approx(s[0] / s[-1])


def test_deviation_angle_properties():
    t = np.array([1.0, 0.0])
    assert deviation_angle(t, t) == 0.0
    assert deviation_angle(-t, t) == 0.0  # sign-invariant
    assert deviation_angle(np.array([0.0, 1.0]), t) == pytest.approx(np.pi / 2)
    for angle in (1e-9, 1e-5, 0.3, 1.2, 2.0, 3.0):
        u = np.array([np.cos(angle), np.sin(angle)])
        expected = min(angle, np.pi - angle)
        assert deviation_angle(u, t) == pytest.approx(expected, rel=1e-12, abs=1e-15)
    u3 = np.array([1.0, 1e-7, 0.0])
    assert deviation_angle(u3, np.array([2.0, 0.0, 0.0])) == pytest.approx(1e-7, rel=1e-9)


def test_normal_basis():
    for t in (np.array([1.0, 2.0]), np.array([0.2, -1.0, 0.5]), np.array([0.0, 0.0, 1.0])):
        Nb = normal_basis(t)
        assert Nb.shape == (t.size, t.size - 1)
        np.testing.assert_allclose(Nb.T @ t, 0.0, atol=1e-14)
        np.testing.assert_allclose(Nb.T @ Nb, np.eye(t.size - 1), atol=1e-14)


@pytest.mark.parametrize("robot_name", ["paper_robot", "planar4", "arm7"])
def test_symbolic_measure_matches_svd(request, robot_name):
    robot = request.getfixturevalue(robot_name)
    meas = symbolic_measure(robot)
    assert meas is symbolic_measure(robot)  # built once per robot
    rng = np.random.default_rng(7)
    checked = 0
    for q, *_ in random_states(robot, 20, seed=8):
        sens = sensitivity(robot, q)
        if sens.condition_number > 1e6:  # the accuracy claims (test below) hold up to 1e6
            continue
        checked += 1
        W = np.asarray(meas.gram(q))
        np.testing.assert_allclose(W, sens.N @ sens.N.T, rtol=1e-9, atol=1e-12 * np.abs(W).max())
        np.testing.assert_allclose(float(meas.log_condition(q)), np.log(sens.condition_number),
                                   rtol=1e-7, atol=1e-9)
        t = rng.normal(size=robot.m)
        np.testing.assert_allclose(float(meas.sin2_deviation(q, t)),
                                   np.sin(sens.deviation_angle(t)) ** 2, atol=1e-9)
        res, margin = meas.alignment(q, sens.u_max, normal_basis(sens.u_max))
        assert np.abs(np.asarray(res)).max() < 1e-9 * np.abs(W).max()
        assert float(margin) > 0
        _, margin_min = meas.alignment(q, sens.u_min, normal_basis(sens.u_min))
        assert float(margin_min) < 0
    assert checked >= 5


def test_output_gramian_short_horizon(paper_robot):
    """G = 0: C W(T) C^T = (T^3/3) J M^-1 M^-T J^T exactly (facts.md)."""
    q = PAPER_POSTURE_A
    JM = paper_robot.jacobian(q) @ np.linalg.inv(paper_robot.mass_matrix(q))
    for T in (0.01, 0.2, 1.0):
        np.testing.assert_allclose(output_gramian(paper_robot, q, T), T ** 3 / 3 * JM @ JM.T,
                                   rtol=1e-10)


# --- accuracy, smoothness and NaN-freedom of the closed forms (issue 10, item 5) ---------------

EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def panda() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "panda.urdf", frame="panda_hand_tcp", task="xyz")


def _cond_tolerance(cond: np.ndarray) -> np.ndarray:
    """Relative tolerance ~ 200 eps cond: the closed forms' error, plus the reference's own (LAPACK)."""
    return 1e-12 + 5e-14 * cond


def _postures(robot: dynshape.Robot, count: int, seed: int) -> np.ndarray:
    """Random postures; for arms without gravity half of them nearly stretched (cond up to ~1e6)."""
    rng = np.random.default_rng(seed)
    Q = np.array([q for q, *_ in random_states(robot, count, seed=seed)])
    if robot.m == 2:
        half = count // 2
        Q[:half, 1:] = rng.choice([-1.0, 1.0], (half, robot.n - 1)) * 10.0 ** -rng.uniform(0, 6, (half, robot.n - 1))
    return Q


@pytest.mark.parametrize("robot_name, count", [("arm7", 300), ("panda", 300), ("paper_robot", 300), ("planar4", 300)])
def test_closed_forms_accurate_to_cond_1e6(request, robot_name, count):
    """log c, the singular values and sin^2(deviation) against numpy's SVD of N at random postures.

    With gravity (7 joints) N is close to rank one at many postures (sigma_mid / sigma_max < 1e-4,
    where the forms on W = N N^T returned NaN or no digit); the relative error of c must stay at
    ~eps c up to c = 1e6, and nothing may be NaN at any posture (c up to ~1e10 here).
    """
    robot = request.getfixturevalue(robot_name)
    meas = symbolic_measure(robot)
    Q = _postures(robot, count, seed=21)
    rng = np.random.default_rng(22)
    T = rng.normal(size=(count, robot.m))
    ref = [sensitivity(robot, q) for q in Q]
    cond = np.array([s.condition_number for s in ref])
    sv_ref = np.array([s.singular_values for s in ref])
    s2_ref = np.array([np.sin(s.deviation_angle(t)) ** 2 for s, t in zip(ref, T)])
    logc = np.asarray(meas.log_condition.map(count)(Q.T)).ravel()
    sv = np.asarray(meas.singular_values.map(count)(Q.T)).T
    s2 = np.asarray(meas.sin2_deviation.map(count)(Q.T, T.T)).ravel()
    s2_pm, logc_pm = (np.asarray(x).ravel() for x in meas.point_measure.map(count)(Q.T, T.T))
    assert np.all(np.isfinite(logc)) and np.all(np.isfinite(sv)) and np.all(np.isfinite(s2))
    np.testing.assert_array_equal(logc_pm, logc)
    np.testing.assert_array_equal(s2_pm, s2)
    ok = cond <= 1e6
    assert ok.sum() >= count // 2 and (cond[ok] > 1e4).sum() >= 3  # the decades up to 1e6 are visited
    if robot.m == 3:
        assert (sv_ref[:, 1] / sv_ref[:, 0] < 1e-4).sum() >= 5  # the near-rank-one regime is visited
    rel = np.abs(np.expm1(logc - np.log(cond)))
    assert np.all(rel[ok] <= _cond_tolerance(cond[ok])), (rel[ok].max(), cond[ok][np.argmax(rel[ok])])
    sv_rel = np.abs(sv / sv_ref - 1)
    assert np.all(sv_rel[ok] <= _cond_tolerance(sv_ref[ok, :1] / sv_ref[ok])), sv_rel[ok].max()
    np.testing.assert_allclose(s2, s2_ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("robot_name", ["arm7", "panda", "paper_robot"])
def test_closed_forms_derivatives_match_finite_differences(request, robot_name):
    """Gradients of log c and sin^2 against central differences of numpy's SVD; H v against
    differences of the gradient; everything finite at every sampled posture (the NLP uses both)."""
    robot = request.getfixturevalue(robot_name)
    meas = symbolic_measure(robot)
    n, m = robot.n, robot.m
    q, t, v = ca.SX.sym("q", n), ca.SX.sym("t", m), ca.SX.sym("v", n)
    g_lc = ca.gradient(meas.log_condition(q), q)
    g_s2 = ca.gradient(meas.sin2_deviation(q, t), q)
    fn = ca.Function("measure_derivatives", [q, t, v], [g_lc, g_s2, ca.jtimes(g_lc, q, v), ca.jtimes(g_s2, q, v)],
                     {"cse": True})
    count = 60
    Q = _postures(robot, count, seed=31)
    rng = np.random.default_rng(32)
    T, V = rng.normal(size=(count, m)), rng.normal(size=(count, n))
    out = [np.asarray(x) for x in fn.map(count)(Q.T, T.T, V.T)]
    assert all(np.all(np.isfinite(x)) for x in out)

    def reference(qq, tt):
        sens = sensitivity(robot, qq)
        return np.array([np.log(sens.condition_number), np.sin(sens.deviation_angle(tt)) ** 2])

    h, checked = 1e-6, 0
    for i in range(count):
        if sensitivity(robot, Q[i]).condition_number > 1e4 or checked == 5:
            continue
        checked += 1
        fd = np.array([(reference(Q[i] + h * e, T[i]) - reference(Q[i] - h * e, T[i])) / (2 * h) for e in np.eye(n)])
        for k in (0, 1):
            np.testing.assert_allclose(out[k][:, i], fd[:, k], rtol=1e-5, atol=1e-6 * np.abs(fd[:, k]).max())
        gp = [np.asarray(x).ravel() for x in fn(Q[i] + h * V[i], T[i], V[i])[:2]]
        gm = [np.asarray(x).ravel() for x in fn(Q[i] - h * V[i], T[i], V[i])[:2]]
        for k in (0, 1):
            hv_fd = (gp[k] - gm[k]) / (2 * h)
            np.testing.assert_allclose(out[2 + k][:, i], hv_fd, rtol=1e-4, atol=1e-5 * np.abs(hv_fd).max())
    assert checked == 5


def _rows(rng: np.random.Generator, sigma, k: int = 7, scale: float = 1.0) -> np.ndarray:
    """An m x k matrix with singular values ``scale * sigma`` and random singular vectors."""
    m = len(sigma)
    U, _ = np.linalg.qr(rng.normal(size=(m, m)))
    V, _ = np.linalg.qr(rng.normal(size=(k, m)))
    return scale * U @ np.diag(sigma) @ V.T


def _closed_form_functions(m: int, k: int = 7) -> ca.Function:
    R, t = ca.SX.sym("R", m, k), ca.SX.sym("t", m)
    W = R @ R.T
    outs = [closed_form.log_condition(W, R), closed_form.log_condition(W), closed_form.sin2_deviation(W, t),
            *closed_form.gram_spectrum(W, R)]
    grads = [ca.gradient(o, ca.vec(R)) for o in outs[:3]]
    hess = [ca.jtimes(g, ca.vec(R), ca.DM.ones(m * k)) for g in grads[:1]]
    return ca.Function("closed_forms", [R, t], outs + grads + hess)


# (singular values, relative tolerance of c): well separated spectra at ~eps cond; spectra with
# two equal singular values (the kinks of c) are NaN-free but, being double roots of the
# trigonometric formula, accurate to ~sqrt(eps) only.
SPECTRA = {
    2: [((1, 1), 1e-14), ((1, 1e-3), 1e-12), ((1, 1e-6), 1e-9), ((1, 1e-9), 1e-6)],
    3: [((1, 1, 1), 1e-14), ((1, 0.3, 1e-3), 1e-12), ((1, 1e-4, 1e-6), 1e-9), ((1, 1e-3, 1e-9), 1e-6),
        ((1, 1e-8, 1e-8), 1e-7), ((1, 1e-5, 1e-5), 1e-7), ((1, 1, 1e-3), 1e-7), ((1, 0.5, 0.5), 1e-7),
        ((1, 1 - 1e-9, 1e-2), 1e-7)],
}


@pytest.mark.parametrize("m", [2, 3])
def test_closed_forms_degenerate_and_huge_spectra(m):
    """Accurate, scale invariant and NaN-free (values, gradients, Hessian products) for near-rank-one,
    isotropic and double spectra, and at scales where W = N N^T has entries ~1e200."""
    fn = _closed_form_functions(m)
    rng = np.random.default_rng(41)
    for sigma, tol in SPECTRA[m]:
        for scale in (1.0, 1e16, 1e100):
            R = _rows(rng, np.array(sigma, float), scale=scale)
            out = [np.asarray(x).ravel() for x in fn(R, rng.normal(size=m))]
            assert all(np.all(np.isfinite(x)) for x in out), (sigma, scale)
            s = np.linalg.svd(R, compute_uv=False)
            assert abs(np.expm1(out[0][0] - np.log(s[0] / s[-1]))) <= tol, (sigma, scale)
            np.testing.assert_allclose(np.sqrt(np.concatenate(out[3:3 + m])), s, rtol=tol)


def test_gram_only_forms_are_nan_free_where_det_rounds_negative():
    """Without the rows (W alone) the small eigenvalue is only eps cond^2 accurate, but finite.

    At sigma = (1, 1e-4, 1e-6) det W = 1e-20 is below W's rounding (~1e-16): the old forms took
    the log of a negative lambda_min there.
    """
    fn = _closed_form_functions(3)
    rng = np.random.default_rng(42)
    for sigma in ((1, 1e-4, 1e-6), (1, 1e-8, 1e-9), (1, 1e-2, 1e-3)):
        for _ in range(20):
            out = [np.asarray(x).ravel() for x in fn(_rows(rng, np.array(sigma)), rng.normal(size=3))]
            assert all(np.all(np.isfinite(x)) for x in out)
    R = _rows(rng, np.array([1, 1e-2, 1e-3]))
    s = np.linalg.svd(R, compute_uv=False)
    assert abs(float(fn(R, np.ones(3))[1]) - np.log(s[0] / s[-1])) < 1e-8  # eps cond^2 = 2e-10
