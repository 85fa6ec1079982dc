"""The NLP planner: known answers on the paper's task, re-solves, failures, other arms."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.evaluate import plan, post_check
from dynshape.planners import Status
from dynshape.planners.nlp import get_planner, knot_times
from dynshape.planners.nlp.diagnosis import condition_needles

from conftest import PROBLEMS, ROBOTS


@pytest.fixture(scope="module")
def randomized(paper_problem):
    return plan(paper_problem, planner="randomized", seed=0)


@pytest.fixture(scope="module")
def nlp_constraint(paper_problem):
    return plan(paper_problem, planner="nlp", alignment="constraint", check_baseline=False)


def test_knot_times_include_path_points():
    pts = np.array([0.0, 0.2, 0.5, 1.2])
    t, idx = knot_times(pts, 10)
    assert len(t) == 10
    np.testing.assert_allclose(t[idx], pts)
    assert np.all(np.diff(t) > 0)
    t_def, idx_def = knot_times(pts, None)
    assert len(t_def) == 4 * 3 + 1
    with pytest.raises(dynshape.ProblemError, match="planner.nlp.knots"):
        knot_times(pts, 3)


def test_constraint_alignment_on_paper_task(nlp_constraint, randomized):
    r = nlp_constraint
    assert r.success, r.message
    assert r.check.passed, r.check.failures
    # Aligned to the randomized planner's standard at every path point, and exactly on the path.
    assert r.max_deviation_deg <= 1e-3
    assert r.check.figures["nominal_path_error_m"] <= 1e-4
    # The NLP maximizes the sum of log condition numbers on the same aligned roots the random
    # search lands on: its smallest condition number is at least the baseline's (1e-3 slack for
    # the baseline's 0.001 deg tolerance).
    assert r.min_condition_number >= randomized.min_condition_number - 1e-3
    for knot, point in zip(r.knots, dynshape.load_problem(PROBLEMS / "paper_3r.toml").path.points):
        np.testing.assert_allclose(r.trajectory.robot.position(knot.q), point, atol=1e-9)


def test_penalty_default_and_weights_resolve_without_rebuild(paper_problem):
    nlp = get_planner(paper_problem, objective="paper")
    assert get_planner(paper_problem, objective="paper") is nlp
    soft = nlp.solve(w_dev=1.0, w_cond=1.0)
    hard = nlp.solve(w_dev=1e4, w_cond=1.0, initial=soft)
    assert soft.success and hard.success
    # A heavier deviation weight aligns better (monotone trade-off), from a warm start.
    assert hard.max_deviation_deg < soft.max_deviation_deg
    assert hard.iterations["starts"] == 1
    assert hard.build_time_s == nlp.build_time_s  # a solve reports its program's build


def test_across_objective_lowers_across_sensitivity(paper_problem):
    paper = plan(paper_problem, planner="nlp", check_baseline=False)
    across = plan(paper_problem, planner="nlp", objective="across", check_baseline=False)
    assert across.success, across.message

    def across_gain(res):
        robot = paper_problem.robot
        law = paper_problem.time_law
        t = res.trajectory.grid(0.01)
        normals = np.array([[-v[1], v[0]] for v in paper_problem.path.tangent(law.s(t))])
        q = res.trajectory(t)
        return np.mean([np.sum((nv @ robot.jacobian(qi) @ np.linalg.inv(robot.mass_matrix(qi))) ** 2)
                        for nv, qi in zip(normals, q)])

    assert across_gain(across) < across_gain(paper)


def test_warm_start_from_randomized(paper_problem, randomized):
    warm = plan(paper_problem, planner="nlp", alignment="constraint", initial=randomized,
                check_baseline=False)
    assert warm.success, warm.message
    assert warm.iterations["starts"] == 1
    assert warm.max_deviation_deg <= 1e-3


def test_check_reports_baseline_side_by_side(paper_problem):
    res = plan(paper_problem, planner="nlp", alignment="constraint")
    base = res.check.baseline
    assert base["planner"] == "randomized"
    # The spline through isolated postures leaves the path; the NLP does not.
    assert base["nominal_path_error_m"] > res.check.figures["nominal_path_error_m"]


def test_tight_torque_limits_name_joint_and_knot(paper_problem):
    robot = paper_problem.robot.with_limits(torque=[0.05, 0.01, 0.002])
    problem = paper_problem.with_changes(robot=robot, duration=0.3)
    res = plan(problem, planner="nlp", starts=1, max_iter=300, check_baseline=False)
    assert res.status is dynshape.Status.INFEASIBLE
    assert "torque limit" in res.message and "joint" in res.message and ("knot" in res.message or "segment" in res.message)
    # Overriding limits makes a new robot: the original and everything built for it are untouched.
    np.testing.assert_array_equal(paper_problem.robot.torque_limits, [70.0, 15.0, 15.0])
    assert robot.fingerprint != paper_problem.robot.fingerprint
    with pytest.raises(AttributeError):
        paper_problem.robot.torque_limits = robot.torque_limits
    with pytest.raises(ValueError):
        paper_problem.robot.torque_limits[0] = 1.0


def test_unreachable_point_caught_before_ipopt(paper_problem):
    far = paper_problem.with_changes(path=dynshape.Path.line([0.15, 0.45], [0.9, 0.45], 10))
    res = plan(far, planner="nlp")
    assert not res.success
    assert "path point" in res.message and "reach" in res.message
    assert res.trajectory is None and res.build_time_s == 0.0


def test_ipopt_failure_never_raises(paper_problem):
    res = plan(paper_problem, planner="nlp", max_iter=1, starts=1, check_baseline=False)
    assert not res.success
    assert res.trajectory is not None
    # An iteration limit is "not converged", never "infeasible": it proves nothing about the limits.
    assert res.status == Status.NOT_CONVERGED, res.message
    assert "Maximum_Iterations_Exceeded" in res.message and "infeasible" not in res.message
    assert "isolated maximum" not in res.message  # G = 0: the paper's N has no needles to blame


def test_condition_needles_are_isolated_maxima():
    # The UR3 seam's paper-objective iterate (tests/test_unseen_arms.py): one point ~1e6x both neighbours.
    assert condition_needles(np.log([36.8, 49.5, 68.5, 96.4, 146.0, 1.11e8, 228.0, 325.0, 481.0, 1198.0])) == [5]
    assert condition_needles(np.log([6.1e11, 1.3e4, 1.3e4])) == [0]  # an end point has one neighbour
    assert condition_needles(np.log(np.geomspace(10.0, 1e6, 10))) == []  # steep but smooth: 3.6x per point
    assert condition_needles(np.log([1.0, 5e3, 6e3])) == []  # a step, not a needle: the next point is as high
    assert condition_needles(np.log([5.0])) == []


def test_failed_check_is_not_success(paper_problem):
    res = plan(paper_problem, planner="nlp", check_baseline=False)
    assert res.success
    # Loosen nothing: make the path check impossible and see the verdict flip.
    report = post_check(paper_problem, res, path_tol=0.0)
    assert not report.passed and "leaves the path" in report.summary


def test_unknown_option(paper_problem):
    with pytest.raises(dynshape.ProblemError, match="planner.nlp.wdev"):
        plan(paper_problem, planner="nlp", wdev=3)


def test_planar_4r_two_dimensional_self_motion(tmp_path):
    f = tmp_path / "p4.toml"
    f.write_text(f"""
[robot]
urdf = "{ROBOTS / 'planar_4r.urdf'}"
[path]
kind = "arc"
center = [0.3, 0.0]
start = [0.4, 0.0]
sweep_deg = 90
points = 6
[timing]
duration = 1.0
""")
    problem = dynshape.load_problem(f)
    res = plan(problem, planner="nlp", alignment="constraint", check_baseline=False)
    assert res.success, res.message
    assert res.max_deviation_deg <= 1e-3
    assert res.check.figures["nominal_path_error_m"] <= 1e-4


def test_arm7_spatial_line(tmp_path):
    f = tmp_path / "a7.toml"
    f.write_text(f"""
[robot]
urdf = "{ROBOTS / 'arm7.urdf'}"
[path]
kind = "line"
start = [0.5, -0.1, 0.4]
end = [0.5, 0.1, 0.4]
points = 4
[timing]
duration = 1.0
""")
    problem = dynshape.load_problem(f)
    # The across objective works on J M^-1 alone; the paper's N stacks blocks J K^j M^-1 whose
    # sizes span many orders of magnitude once gravity acts, which makes its log condition
    # number a poorly scaled objective for a 7-joint arm.
    res = plan(problem, planner="nlp", objective="across", check_baseline=False)
    assert res.success, res.message
    assert res.check.figures["nominal_path_error_m"] <= 1e-4
    assert len(res.knots) == 4


def test_limit_refinement_re_solves_warm(paper_problem, monkeypatch):
    """A dense-grid refinement re-solves from the optimum warm (its primal-dual point): with the
    bounds unchanged it stays there in a few iterations, where a cold start from the optimum wanders
    (xArm7 seam: 40 iterations back, once 578 to another optimum)."""
    from dynshape.planners.nlp import NLPPlanner

    nlp = NLPPlanner(paper_problem, objective="across", midpoints=False, knots=10, cache=False)
    rounds = []

    def once(xs, bounds):
        rounds.append(xs)
        return bounds if len(rounds) == 1 else None  # one refinement, same bounds

    monkeypatch.setattr(nlp.limits, "tighten", once)
    res = nlp.solve()
    first, again = res.info["runs"]
    assert res.success and res.info["limit_refinements"] == 1
    assert not first["warm"] and again["warm"] and again["success"]
    assert again["iterations"] <= 3 < first["iterations"]
    assert again["f"] == pytest.approx(first["f"], rel=1e-8)
