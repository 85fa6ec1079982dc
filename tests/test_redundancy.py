"""Redundancy (dynshape.model.redundancy): IK branches and their keys, wide joints, the self-motion."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.model.free_joints import AxisEquations, PositionEquations
from dynshape.model.ik import newton_ik
from dynshape.model.orientation import Orientation
from dynshape.model.redundancy import (branch_key, branch_sign, elbow_pair, ik_branches, nearest_on_task, nearest_turn,
                                       one_turn_range, same_posture, wide_joints)

from conftest import PAPER_POSTURE_A, PAPER_POSTURE_B, ROBOTS, inner_postures, random_states, well_posed_free


def _ur5() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "ur5.urdf", frame="tool0", task="xyz")


def test_ik_branches_finds_all_four_on_a_ur5():
    """A 3-joint positioning remainder (UR5, wrist free): up to four solutions, four distinct keys."""
    robot = _ur5()
    free, solved = [3, 4, 5], [0, 1, 2]
    assert elbow_pair(robot, solved) == (1, 2)
    rng = np.random.default_rng(4)
    box = one_turn_range(robot, range(robot.n))
    fours = 0
    for _ in range(6):
        q = rng.uniform(box[:, 0], box[:, 1])
        p = robot.position(q)
        sols = ik_branches(robot, p, q, free)
        dense = ik_branches(robot, p, q, free, seeds_per_joint=7)
        assert len(sols) == len(dense) <= 4
        keys = [branch_key(robot, s, solved) for s in sols]
        assert len(set(keys)) == len(keys) and 0 not in {k for key in keys for k in key}
        assert keys == sorted(keys, reverse=True)
        assert any(branch_key(robot, q, solved) == k for k in keys)
        for s in sols:
            np.testing.assert_allclose(robot.position(s), p, atol=1e-10)
            np.testing.assert_array_equal(s[free], q[free])
            assert np.all(np.abs(s[[0, 1]]) <= np.pi + 1e-9)  # wide joints at the turn nearest mid (0)
        fours += len(sols) == 4
    assert fours >= 4


def test_branch_key_constant_along_a_self_motion():
    """The key changes only through a singularity: tracked by small Newton steps, it never flips."""
    robot = _ur5()
    free, solved = [3, 4, 5], [0, 1, 2]
    rng = np.random.default_rng(5)
    steps = 0
    for _ in range(3):
        q = rng.uniform(-2.0, 2.0, robot.n)
        p = robot.position(q)
        for s in ik_branches(robot, p, q, free):
            key = branch_key(robot, s, solved)
            d = rng.normal(size=3)
            d *= 0.01 / np.linalg.norm(d)
            for _ in range(100):
                q0 = s.copy()
                q0[free] += d
                new, err, _, J, _ = newton_ik(robot, p, q0, solved)
                if err > 1e-10 or np.abs(new - s).max() > 0.2:
                    break  # the branch ends here (the point leaves its workspace)
                s = new
                steps += 1
                assert branch_key(robot, s, solved, J) == key
    assert steps > 500


def test_wide_joints_taken_nearest_the_previous_turn():
    robot = _ur5()
    assert wide_joints(robot) == [0, 1, 3, 4, 5]  # +-2 pi; the elbow has +-pi
    box = one_turn_range(robot, [0, 2])
    np.testing.assert_allclose(box, [[-np.pi, np.pi], [-np.pi, np.pi]])
    q = np.array([3.0, 0.2, 0.1, -3.0, 0.0, 6.0])
    ref = np.array([-3.0, 0.2, 0.1, 3.0, 0.0, 0.0])
    out = nearest_turn(q, ref, [0, 3, 5])
    np.testing.assert_allclose(out, [3.0 - 2 * np.pi, 0.2, 0.1, 2 * np.pi - 3.0, 0.0, 6.0 - 2 * np.pi])
    assert wide_joints(dynshape.load_problem(ROBOTS.parent / "paper_3r.toml").robot) == []  # +-3.141592654


def test_both_elbow_branches(paper_robot):
    """theta_1 fixed: the planar 2R remainder has two solutions, elbow angles of opposite sign."""
    for q_true in (PAPER_POSTURE_A, PAPER_POSTURE_B):
        p = paper_robot.position(q_true)
        sols = ik_branches(paper_robot, p, q_true[:1])
        assert len(sols) == 2
        assert [branch_sign(paper_robot, q) for q in sols] == [1, -1]
        for q in sols:
            assert q[0] == q_true[0]
            np.testing.assert_allclose(paper_robot.position(q), p, atol=1e-10)
        # Links along x at q = 0 (test_robot): the two elbow angles are opposite.
        assert sols[0][2] == pytest.approx(-sols[1][2], abs=1e-8)
        assert min(np.abs(q - q_true).max() for q in sols) < 1e-8


def test_arm7_branches_contain_the_posture(arm7):
    free = well_posed_free(arm7)
    for q in inner_postures(arm7, 3, seed=8):
        p = arm7.position(q)
        sols = ik_branches(arm7, p, q, free=free)
        assert sols
        for s in sols:
            np.testing.assert_allclose(arm7.position(s), p, atol=1e-10)
            np.testing.assert_array_equal(s[free], q[free])
        assert min(np.abs(np.angle(np.exp(1j * (s - q)))).max() for s in sols) < 1e-7


def test_random_states_helper_consistent(paper_robot):
    """IK recovers the postures of the shared random states (same generator as other tests)."""
    for q, *_ in random_states(paper_robot, 5, seed=11):
        p = paper_robot.position(q)
        sols = ik_branches(paper_robot, p, q)
        assert any(np.abs(np.angle(np.exp(1j * (s - q)))).max() < 1e-7 for s in sols)


@pytest.mark.parametrize("held_axis", [False, True])
def test_nearest_on_task_is_the_nearest_solution_to_first_order(held_axis):
    """From a posture off the task, the minimum-norm steps land on it; the move is (to first order)
    orthogonal to the self-motion there, so no shorter move reaches it."""
    robot = _ur5()
    rng = np.random.default_rng(2)
    q_true = rng.uniform(-1.5, 1.5, robot.n)
    p = robot.position(q_true)
    eqs = (AxisEquations(robot, p[None], Orientation("z", robot.tool_rotation(q_true)[:, 2])) if held_axis
           else PositionEquations(robot, p[None]))
    start = q_true + 1e-4 * rng.normal(size=robot.n)
    q, J = nearest_on_task(lambda x: eqs.at(x, p), start)
    e, J_at = eqs.at(q, p)
    assert np.linalg.norm(e) <= 1e-10
    np.testing.assert_array_equal(J, J_at)
    null = np.linalg.svd(J)[2][J.shape[0]:]  # the self-motion's tangent at q
    move = q - start
    assert np.linalg.norm(null @ move) < 1e-5 * np.linalg.norm(move)
    assert nearest_on_task(lambda x: eqs.at(x, p), start, max_iter=1) is None  # one evaluation: no step


def test_same_posture_compares_angles_modulo_a_turn(paper_robot):
    a = np.array([np.pi - 1e-9, 0.5, -0.2])
    b = np.array([-np.pi + 1e-9, 0.5, -0.2])
    assert same_posture(paper_robot, a, b, 1e-8)
    assert not same_posture(paper_robot, a, b + [0.0, 1e-7, 0.0], 1e-8)
