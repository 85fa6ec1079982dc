"""The Newton core (dynshape.model.newton): identities between its step rules, safeguards, batching."""

from __future__ import annotations

import numpy as np
import pytest

from dynshape.model.newton import (CONVERGED, CRAWLING, MAX_ITER, NO_DESCENT, SINGULAR, BatchMinNormStep,
                                   LevenbergMarquardt, MinNormStep, Safeguards, SquareStep, newton, newton_batch,
                                   solve_square)
from dynshape.model.task_space import batch_task, task_at

from conftest import PAPER_POSTURE_A

EVERY_STEP = Safeguards(max_step=None, halvings=None, stalls=None)


def _recording(task):
    """``task`` that also keeps every posture it is evaluated at."""
    seen = []

    def wrapped(q):
        seen.append(q.copy())
        return task(q)

    return wrapped, seen


def test_square_solve_is_numpy_solve_bit_for_bit():
    """solve_square calls LAPACK's gesv directly: the same bits as np.linalg.solve up to 5 x 5."""
    rng = np.random.default_rng(8)
    for k in (3, 4, 5):
        for _ in range(200):
            A, b = rng.normal(size=(k, k)), rng.normal(size=k)
            np.testing.assert_array_equal(solve_square(A, b), np.linalg.solve(A, b))
            np.testing.assert_array_equal(solve_square(A, b, strict=True), np.linalg.solve(A, b))
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    b = np.array([1.0, 2.0, 1.0])
    np.testing.assert_allclose(solve_square(singular, b), np.linalg.lstsq(singular, b, rcond=None)[0])
    with pytest.raises(np.linalg.LinAlgError, match="singular 3 x 3 system"):
        solve_square(singular, b, strict=True)
    A2 = np.array([[2.0, 1.0], [1.0, 3.0]])
    np.testing.assert_allclose(solve_square(A2, np.array([1.0, 2.0])), [0.2, 0.6], rtol=1e-15)


def test_square_and_min_norm_find_the_same_root_of_a_square_task(paper_robot):
    """With as many solved joints as task rows, J^T (J J^T)^-1 e is J^-1 e: both rules reach one root."""
    p = paper_robot.position(PAPER_POSTURE_A)
    task = task_at(paper_robot, p)
    for shift in (0.05, -0.1, 0.2):
        seed = PAPER_POSTURE_A.copy()
        seed[1:] += shift
        sq = newton(task, seed, SquareStep(), [1, 2], tol=1e-13)
        mn = newton(task, seed, MinNormStep(0.0), [1, 2], tol=1e-13)
        assert sq.status == mn.status == CONVERGED
        np.testing.assert_allclose(sq.q, PAPER_POSTURE_A, atol=1e-12)
        np.testing.assert_allclose(mn.q, sq.q, atol=1e-12)
        assert sq.q[0] == mn.q[0] == seed[0]  # the free joint is held


def test_levenberg_marquardt_converges_where_newton_is_singular(paper_robot):
    """Straight arm (q = 0): every column of J points along y, J_s is singular. A strict square step
    stops there; damped least squares leaves the singularity and reaches the point."""
    q0 = np.zeros(3)
    p = np.array([0.45, 0.15])
    task = task_at(paper_robot, p)
    assert np.linalg.matrix_rank(task(q0)[1]) == 1
    assert newton(task, q0, SquareStep(strict=True), [1, 2]).status == SINGULAR
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(task(q0)[1][:, [1, 2]], task(q0)[0])
    lm = newton(task, q0, LevenbergMarquardt(), [1, 2], max_iter=100)
    assert lm.converged, lm.status
    np.testing.assert_allclose(paper_robot.position(lm.q), p, atol=1e-10)


def test_projected_steps_stay_inside_the_limits(paper_robot):
    """Every posture the projected rule evaluates is inside the box, also when the root is outside it."""
    lo, hi = np.array([-0.3, -0.2, -0.2]), np.array([0.3, 0.2, 0.2])
    for target in (paper_robot.position(np.array([0.1, 0.1, -0.1])),  # a root inside the box
                   paper_robot.position(np.array([1.0, 1.0, 1.0]))):  # only roots outside it
        task, seen = _recording(task_at(paper_robot, target))
        r = newton(task, np.array([2.0, -2.0, 1.0]), LevenbergMarquardt(), tol=1e-10, max_iter=200,
                   guard=Safeguards(halvings=11, stationary=True), limits=(lo, hi))
        Q = np.array(seen)
        assert np.all((Q >= lo) & (Q <= hi))
        assert len(Q) > 3
    assert r.status != CONVERGED and r.error > 1e-3


def test_steps_are_capped_and_halved(paper_robot):
    """No iterate moves a joint by more than max_step from the last accepted one; the residual
    never grows between accepted iterates."""
    p = paper_robot.position(PAPER_POSTURE_A)
    task, seen = _recording(task_at(paper_robot, p))
    r = newton(task, PAPER_POSTURE_A + np.array([0.0, 2.0, -2.5]), SquareStep(), [1, 2],
               guard=Safeguards(max_step=0.3))
    assert r.converged and r.iterations > 3
    accepted = [seen[0]]
    for q in seen[1:]:
        assert np.abs(q - accepted[-1]).max() <= 0.3 + 1e-15
        if np.linalg.norm(task(q)[0]) < np.linalg.norm(task(accepted[-1])[0]):
            accepted.append(q)
    assert len(accepted) == r.iterations + 1


def test_out_of_reach_ends_early_with_its_reason(paper_robot):
    """A target beyond the reach: square Newton stops (crawl or no descent), far before max_iter;
    the minimum-norm rule without safeguards runs out of steps."""
    task = task_at(paper_robot, np.array([0.9, 0.3]))
    r = newton(task, PAPER_POSTURE_A, SquareStep(), [1, 2], max_iter=200)
    assert r.status in (CRAWLING, NO_DESCENT) and r.iterations < 60
    assert r.error == pytest.approx(np.linalg.norm(r.residual))
    np.testing.assert_array_equal(r.J, task(r.q)[1])
    m = newton(task, PAPER_POSTURE_A, MinNormStep(1e-6), max_iter=7, guard=EVERY_STEP)
    assert m.status == MAX_ITER and m.iterations == 7


def test_a_fresh_levenberg_marquardt_per_solve_adapts_its_damping(paper_robot):
    step = LevenbergMarquardt()
    step.accepted()
    assert step.lam == pytest.approx(1e-7)
    for _ in range(5):  # up to the ceiling 1e3: then no more retries
        assert step.retry()
    assert step.lam == pytest.approx(1e3) and not step.retry()


def _square_batch_task(robot, targets):
    def task(Q, rows):
        value, J = batch_task(robot, Q)
        return targets[rows] - value, J
    return task


@pytest.mark.parametrize("freeze", [True, False])
def test_batched_equals_one_by_one_to_the_bit(arm7, freeze):
    """newton_batch over S postures gives every posture the bits of a batch of one."""
    rng = np.random.default_rng(3)
    lo, hi = arm7.sampling_range()
    solved = [0, 1, 3]
    Qt = rng.uniform(lo, hi, size=(12, arm7.n))
    targets = np.array([arm7.position(q) for q in Qt])
    targets[::4] *= 4.0  # out of reach: they give up
    Q0 = Qt.copy()
    Q0[:, solved] += rng.normal(scale=0.3, size=(12, 3))
    step = BatchMinNormStep(damping=1e-300, relative=1e-14)
    opts = dict(stop_tol=1e-12, max_iter=30, max_step=0.5, give_up=(12, 1e-4))
    task = _square_batch_task(arm7, targets)
    Q, err, J = newton_batch(task, Q0, step, solved, **opts)
    assert (err < 1e-12).sum() >= 6 and (err[::4] > 1e-4).all()
    for s in range(len(Q0)):
        one = _square_batch_task(arm7, targets[s:s + 1])
        q1, e1, J1 = newton_batch(one, Q0[s:s + 1], step, solved, **opts)
        np.testing.assert_array_equal(q1[0], Q[s])
        assert e1[0] == err[s]
        np.testing.assert_array_equal(J1[0], J[s])
    # Minimum-norm on every joint (solve_ik_batch's rule), one target.
    p = arm7.position(Q0[1])
    shared = np.tile(p, (len(Q0), 1))
    Qm, em, _ = newton_batch(_square_batch_task(arm7, shared), Q0, BatchMinNormStep(1e-8), stop_tol=1e-11,
                             max_iter=30, freeze=freeze)
    if freeze:
        for s in range(len(Q0)):
            q1, e1, _ = newton_batch(_square_batch_task(arm7, shared[:1]), Q0[s:s + 1], BatchMinNormStep(1e-8),
                                     stop_tol=1e-11, max_iter=30)
            np.testing.assert_array_equal(q1[0], Qm[s])
            assert e1[0] == em[s]
    assert (em < 1e-9).sum() >= 8


def test_batched_step_is_the_single_step(arm7):
    """One batched minimum-norm step is the single-posture rule's step (to rounding: other kernels)."""
    rng = np.random.default_rng(5)
    lo, hi = arm7.sampling_range()
    Q = rng.uniform(lo, hi, size=(5, arm7.n))
    p = arm7.position(rng.uniform(lo, hi))
    values, J = batch_task(arm7, Q)
    E = p - values
    steps = BatchMinNormStep(1e-8)(J, E)
    single = task_at(arm7, p)
    for q, e_batch, dq in zip(Q, E, steps):
        e, Jq = single(q)
        np.testing.assert_allclose(e, e_batch, atol=1e-12)  # the CasADi mirror and Pinocchio
        np.testing.assert_allclose(MinNormStep(1e-8)(Jq, e), dq, rtol=1e-8, atol=1e-12)
