"""The sensitivity measure: N against a direct construction, SVD facts, symbolic closed forms."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.measure import (deviation_angle, gravity_acts, normal_basis, output_gramian, sensitivity,
                              symbolic_measure)

from conftest import PAPER_POSTURE_A, random_states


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
        if sens.condition_number > 1e3:  # closed forms on W = N N^T square the conditioning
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
