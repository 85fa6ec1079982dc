"""The CasADi mirror against its numeric twin (Pinocchio), function by function."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_states

ROBOTS = ["paper_robot", "arm7", "planar4", "sample_manipulator", "mixed_robot"]
FUNCTIONS = ["position", "jacobian", "mass_matrix", "gravity", "gravity_derivative",
             "inverse_dynamics", "forward_dynamics"]


def _args(name, q, v, a, tau):
    if name == "inverse_dynamics":
        return (q, v, a)
    if name == "forward_dynamics":
        return (q, v, tau)
    return (q,)


@pytest.mark.parametrize("robot_name", ROBOTS)
@pytest.mark.parametrize("fname", FUNCTIONS)
def test_symbolic_matches_pinocchio(request, robot_name, fname):
    robot = request.getfixturevalue(robot_name)
    sym_fn = getattr(robot.symbolic, fname)
    num_fn = getattr(robot, fname)
    worst = 0.0
    for q, v, a, tau in random_states(robot, 25, seed=1):
        args = _args(fname, q, v, a, tau)
        expected = np.atleast_1d(num_fn(*args))
        got = np.asarray(sym_fn(*args)).reshape(expected.shape)
        # Relative to the quantity's size; g = 0 for planar arms, so floor the scale at the
        # size of the mass matrix (the natural unit of the dynamics).
        scale = max(np.abs(expected).max(), 1e-3 * np.abs(robot.mass_matrix(q)).max())
        worst = max(worst, np.abs(got - expected).max() / scale)
    assert worst <= 1e-9, f"{robot_name}.{fname}: max relative error {worst:.2e}"


def test_symbolic_signature(paper_robot):
    sym = paper_robot.symbolic
    assert sym.inverse_dynamics.name_in() == ["q", "v", "a"]
    assert sym.forward_dynamics.name_in() == ["q", "v", "tau"]
    assert sym.jacobian.size_out(0) == (2, 3)
    assert sym.mass_matrix.size_out(0) == (3, 3)


def test_forward_dynamics_inverts_inverse_dynamics(arm7):
    sym = arm7.symbolic
    for q, v, a, _ in random_states(arm7, 5, seed=3):
        tau = sym.inverse_dynamics(q, v, a)
        np.testing.assert_allclose(np.asarray(sym.forward_dynamics(q, v, tau)).ravel(), a,
                                   rtol=1e-9, atol=1e-9)


def test_mapped_evaluation_matches_single(arm7):
    """Planners evaluate the mirror at many knots with Function.map: same numbers."""
    fmap = arm7.symbolic.mass_matrix.map(4)
    states = [q for q, *_ in random_states(arm7, 4, seed=4)]
    out = np.asarray(fmap(np.column_stack(states)))
    for k, q in enumerate(states):
        np.testing.assert_allclose(out[:, 7 * k:7 * (k + 1)], arm7.mass_matrix(q), rtol=1e-12, atol=1e-14)


def test_horizontal_arm_has_no_gravity(paper_robot):
    q = np.array([0.3, -1.0, 0.5])
    assert np.abs(paper_robot.gravity(q)).max() < 1e-12
    assert np.abs(np.asarray(paper_robot.symbolic.gravity_derivative(q))).max() < 1e-12


def test_symbolic_graph_is_compact(arm7):
    """Solves, not symbolic inverses: forward dynamics for 7 joints stays a small graph."""
    fd = arm7.symbolic.forward_dynamics
    assert fd.n_instructions() < 20000
    # ... and that small graph is still Pinocchio's ABA.
    q, v, _, tau = next(random_states(arm7, 1, seed=11))
    np.testing.assert_allclose(np.asarray(fd(q, v, tau)).ravel(), arm7.forward_dynamics(q, v, tau),
                               rtol=1e-10, atol=1e-10)
