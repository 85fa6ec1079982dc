"""The randomized planner's additions for spatial threshold searches (r = m - 1, a held tool axis):
the alignment's Gauss-Newton along the self-motion, the backward search of a chain's prefix, the
scan for aligned postures at a point and the chain through one, on the Panda seam, where the
aligned postures form several curves (some leaving the limits, one along the whole seam)."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.measure.numeric import PostureMeasure
from dynshape.model.free_joints import AxisEquations, choose_free_joints
from dynshape.model.ik import solved_joints
from dynshape.model.redundancy import elbow_pair, one_turn_range, wide_joints
from dynshape.planners.randomized import branches, planner
from dynshape.planners.randomized.aligned_scan import scan_aligned
from dynshape.planners.randomized.options import LIMIT_MARGIN, resolve_options
from dynshape.planners.randomized.point_search import Search, SearchContext
from dynshape.planners.randomized.walk import backfill_missed_runs, walk_from

from conftest import PROBLEMS

# Near aligned postures of the Panda seam at path points 0 and 1 (deg), found by a bounded
# least-squares multistart on [tool position, axis, u_max across the tangent] (checked below).
_NEAR_0 = [18.1, -64.5, -58.1, -169.8, -63.6, 138.9, -27.8]
_NEAR_1 = [18.8, -64.3, -53.4, -172.5, -63.0, 139.5, -21.8]


@pytest.fixture(scope="module")
def panda():
    problem = dynshape.load_problem(PROBLEMS / "panda_seam.toml")
    robot, points = problem.robot, problem.path.points
    opts = resolve_options(robot, {}, problem.orientation)
    eqs = AxisEquations(robot, points, problem.orientation)
    free = choose_free_joints(robot, points, seed=0, equations=eqs).free
    solved = solved_joints(robot, free)
    ctx = SearchContext(robot=robot, measure=PostureMeasure(robot), free=free, solved=solved,
                        epsilon=np.deg2rad(opts["epsilon_deg"]), eps_factor=opts["eps_factor"],
                        i_max=opts["i_max"], pair=elbow_pair(robot, solved),
                        wide=[j for j in wide_joints(robot) if j in solved], limit_margin=LIMIT_MARGIN,
                        equations=eqs)
    ctx.fallback, ctx.det_only = True, True
    return problem, opts, ctx


def _start(ctx, problem, k, q_deg):
    tangent = problem.path.tangent(problem.path.point_s())[k]
    held = ctx.project(np.deg2rad(q_deg), problem.path.points[k], tangent)
    assert held is not None
    return Search(best=held, branch=ctx.key(held.q, ctx.task(held.q, problem.path.points[k])[1]), trials=1), tangent


def test_align_reaches_epsilon_on_the_task_within_the_limits(panda):
    problem, _, ctx = panda
    s, tangent = _start(ctx, problem, 0, _NEAR_0)
    assert np.rad2deg(s.best.dev) > 0.1  # the rounded posture is off by a fraction of a degree
    used = ctx.evaluations
    ctx.align(s, problem.path.points[0], tangent)
    assert s.converged and s.best.dev < ctx.epsilon
    assert ctx.evaluations - used < 100  # a handful of Gauss-Newton steps, not a compass budget
    residual, _ = ctx.task(s.best.q, problem.path.points[0])
    assert np.abs(residual).max() < 1e-9  # tool on the point, axis held
    assert np.all(s.best.q >= ctx.lo) and np.all(s.best.q <= ctx.hi)
    # The reported deviation is the measure's at the posture.
    assert ctx.measure(s.best.q, tangent)[0] == pytest.approx(s.best.dev, abs=1e-12)


def test_align_stops_at_a_joint_limit(panda):
    """The aligned curve through the later points leaves panda_joint2's limit before point 2:
    started next to it, the Gauss-Newton gives up at the bound instead of leaving the limits."""
    problem, _, ctx = panda
    s, tangent = _start(ctx, problem, 0, [40.4, -99.9, -66.9, -169.3, -88.3, 99.1, -5.2])
    ctx.align(s, problem.path.points[0], tangent)
    assert not s.converged and np.rad2deg(s.best.dev) > 1.0
    assert np.all(s.best.q >= ctx.lo) and np.all(s.best.q <= ctx.hi)


def test_backfill_replaces_a_missed_prefix(panda):
    problem, opts, ctx = panda
    points, tangents = problem.path.points, problem.path.tangent(problem.path.point_s())
    missed, _ = _start(ctx, problem, 0, [40.4, -99.9, -66.9, -169.3, -88.3, 99.1, -5.2])
    first, _ = _start(ctx, problem, 1, _NEAR_1)
    ctx.align(first, points[1], tangents[1])
    assert first.converged and not missed.converged
    chain = backfill_missed_runs(ctx, problem, [missed, first], opts, 1.0, np.random.default_rng(0))
    assert chain[1] is first
    assert chain[0].converged and chain[0].best.dev < ctx.epsilon
    # The new point-0 posture continues point 1's within the velocity step bound.
    dt = np.diff(problem.point_times())[0]
    assert np.all(np.abs(chain[0].best.q - first.best.q) <= problem.robot.velocity_limits * dt)
    # A chain converged at every point is returned as it is.
    again = backfill_missed_runs(ctx, problem, chain, opts, 1.0, np.random.default_rng(0))
    assert len(again) == 2 and all(x is y for x, y in zip(again, chain))


@pytest.fixture(scope="module")
def scanned(panda):
    problem, _, ctx = panda
    ranges = one_turn_range(problem.robot, ctx.free)
    return scan_aligned(ctx, problem.path.points, problem.path.tangent(problem.path.point_s()), 2, ranges, 0)


def test_scan_finds_the_aligned_postures_where_the_self_motion_folds(panda, scanned):
    problem, _, ctx = panda
    point, tangent = problem.path.points[2], problem.path.tangent(problem.path.point_s())[2]
    assert scanned, "no aligned posture found at path point 2"
    for s in scanned:
        assert s.converged and ctx.measure(s.best.q, tangent)[0] < ctx.epsilon
        residual, J = ctx.task(s.best.q, point)
        assert np.abs(residual).max() < 1e-9 and ctx.equations.along(s.best.q)
        assert np.all(s.best.q >= ctx.lo) and np.all(s.best.q <= ctx.hi)
        assert s.branch == ctx.key(s.best.q, J)
    conds = [s.best.cond for s in scanned]
    assert conds == sorted(conds, reverse=True)  # the paper's choice first
    # The curve aligned along the whole seam (panda_joint2 ~ 69 deg) is among them; there 2 deg of
    # the free panda_joint1 move the solved panda_joint3 by more than 10 deg: its draws miss it.
    c = next(s for s in scanned if np.rad2deg(s.best.q[1]) > 60.0)
    z = c.best.q[ctx.free] + np.deg2rad([2.0, 0.0])
    moved = ctx.evaluate(z, c.best.q, point, tangent, c.branch)
    assert moved is not None and np.rad2deg(abs(moved.q[2] - c.best.q[2])) > 10.0
    assert np.rad2deg(moved.dev) > 10.0


def test_walk_from_follows_a_scanned_posture_both_ways(panda, scanned):
    problem, opts, ctx = panda
    start = next(s for s in scanned if np.rad2deg(s.best.q[1]) > 60.0)
    chain, failure, trials, iters, dmax = walk_from(ctx, problem, 2, start, opts, 1.0, np.random.default_rng(0))
    K = len(problem.path.points)
    assert failure == "" and len(chain) == K and chain[2] is start
    assert len(trials) == len(iters) == len(dmax) == K - 1  # every point but the start
    assert all(s.converged for s in chain)
    dt = np.diff(problem.point_times())
    steps = np.abs(np.diff([s.best.q for s in chain], axis=0))
    assert np.all(steps <= problem.robot.velocity_limits * dt[:, None])
    assert ctx.step_bound is None  # left as found


def test_no_held_axis_posture_at_point_0_is_said(panda, monkeypatch):
    """With a held axis the branches come from full-IK postures at point 0: when none is inside the
    limits with the axis along, the status says so (not '0 draws on 0 branches' and free_joints)."""
    problem, _, _ = panda
    monkeypatch.setattr(planner, "branches_to_search", lambda *a, **k: ([], {"starts": 32, "reached": 14, "found": {}}, {}))
    r = planner.plan_randomized(problem, seed=0)
    assert r.status is dynshape.Status.NOT_CONVERGED and r.trajectory is None
    assert r.message.startswith("phase 1 cannot start: of 32 full-IK solves at path point 0, 14 reached it")
    assert "tool z axis along its direction" in r.message and "free_joints" not in r.message


def test_more_full_ik_starts_while_none_is_usable(panda, monkeypatch):
    problem, _, ctx = panda
    real, calls = branches.task_branches, []

    def first_misses(robot, equations, k, starts, rng, *rest):
        calls.append(starts)
        return ({}, 3) if len(calls) == 1 else real(robot, equations, k, starts, rng, *rest)

    monkeypatch.setattr(branches, "task_branches", first_misses)
    keys, scan, banks = branches.branches_to_search(ctx, problem.path.points[0], one_turn_range(problem.robot, ctx.free), 0)
    assert calls == [32, 96] and scan["starts"] == 128 and scan["reached"] > 3
    assert keys and set(keys) == set(banks)
