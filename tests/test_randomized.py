"""The paper's randomized planner (phases 1-3) on the paper's task, the planar 4R, bad input."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import dynshape
from dynshape.errors import DynshapeError, ProblemError
from dynshape.planners import PlanResult, run_planner as plan
from dynshape.measure.numeric import PostureMeasure
from dynshape.planners.randomized import plan_randomized
from dynshape.task import problem_from_dict
from dynshape.measure.numeric import sensitivity
from dynshape.model.ik import axis_along
from dynshape.model.free_joints import AxisEquations, reaching_postures, task_branches
from dynshape.model.redundancy import nearest_on_task
from dynshape.planners.randomized.point_search import SearchContext

from conftest import ROBOTS, random_states


@pytest.fixture(scope="module")
def result(paper_problem) -> PlanResult:
    return plan(paper_problem, "randomized", seed=0)


def test_every_point_converges(result, paper_problem):
    assert result.success, result.message
    assert result.planner == "randomized"
    assert len(result.knots) == paper_problem.path.n_points
    for k in result.knots:
        assert k.converged
        assert k.deviation_deg <= 0.001
    assert result.max_deviation_deg <= 0.001
    it = result.iterations
    assert it["phase1_trials"] >= 1 and it["phase1_iterations"] >= it["phase1_trials"]
    assert len(it["phase2_trials"]) == paper_problem.path.n_points - 1
    assert it["posture_evaluations"] > 0
    # Both elbow branches were searched in phase 1.
    assert {s["branch"] for s in result.info["phase1_searches"]} == {1, -1}


def test_plain_reference_finds_the_planners_postures(result, paper_problem):
    """The plain phases 1-2 of tests/bench_randomized.py (closed-form IK of the 2R remainder, the
    paper's search written out) draw the same numbers in the same order as the planner: the same
    searches, the same postures to the planner's IK tolerance (its Newton stops within 1e-10 m)."""
    from bench_randomized import plain_phases_1_2

    plain = plain_phases_1_2(paper_problem, seed=0)
    it = result.iterations
    assert (plain["phase1_trials"], plain["phase1_iterations"]) == (it["phase1_trials"], it["phase1_iterations"])
    assert plain["phase2_trials"] == it["phase2_trials"] and plain["phase2_iterations"] == it["phase2_iterations"]
    assert plain["elbow"] == result.info["branch"] and all(plain["converged"])
    np.testing.assert_allclose(plain["q"], result.knot_q, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(plain["deviation_deg"], [k.deviation_deg for k in result.knots], rtol=0.0, atol=1e-7)
    np.testing.assert_allclose(plain["condition_number"], [k.condition_number for k in result.knots], rtol=1e-8)
    assert f"{plain['deviation_deg'].max():.2g}" == f"{result.max_deviation_deg:.2g}" == "0.00099"
    assert f"{plain['condition_number'].min():.3g}" == "3.53"


def test_knots_reach_the_path_points(result, paper_problem):
    robot = paper_problem.robot
    np.testing.assert_allclose(result.info["global_range_deg"], np.rad2deg(robot.position_limits[:1]))
    for k, p in zip(result.knots, paper_problem.path.points):
        np.testing.assert_allclose(robot.position(k.q), p, atol=1e-9)
        np.testing.assert_allclose(k.point, p)


def test_reported_measure_equals_sensitivity(result, paper_problem):
    tangents = paper_problem.path.tangent(paper_problem.path.point_s())
    for k, u_t in zip(result.knots, tangents):
        sens = sensitivity(paper_problem.robot, k.q)
        assert k.condition_number == pytest.approx(sens.condition_number, rel=1e-10)
        assert k.deviation_deg == pytest.approx(np.rad2deg(sens.deviation_angle(u_t)), abs=1e-9)


def test_fast_measure_equals_sensitivity(paper_robot, arm7):
    t2 = np.array([0.6, -0.8])
    t3 = np.array([0.0, 0.6, -0.8])
    for robot, t in ((paper_robot, t2), (arm7, t3)):
        measure = PostureMeasure(robot)
        for q, *_ in random_states(robot, 8, seed=21):
            dev, cond = measure(q, t)
            sens = sensitivity(robot, q)
            assert dev == pytest.approx(sens.deviation_angle(t), abs=1e-10)
            assert cond == pytest.approx(sens.condition_number, rel=1e-9)


def test_spline_through_the_knots(result, paper_problem):
    traj = result.trajectory
    t = paper_problem.point_times()
    assert traj.duration == pytest.approx(paper_problem.duration)
    for k, tk in zip(result.knots, t):
        assert k.t == pytest.approx(tk)
        np.testing.assert_allclose(traj(tk), k.q, atol=1e-12)
    np.testing.assert_allclose(traj(0.0, 1), 0.0, atol=1e-12)
    np.testing.assert_allclose(traj(traj.duration, 1), 0.0, atol=1e-12)


def test_torques_within_limits(result, paper_problem):
    robot = paper_problem.robot
    tau = result.trajectory.tau
    assert np.all(np.abs(tau) <= robot.torque_limits)
    np.testing.assert_allclose(result.info["max_abs_torque"], np.abs(tau).max(axis=0))
    # Independent check of one sample: RNEA at the spline's state.
    tk = 0.5
    traj = result.trajectory
    np.testing.assert_allclose(traj.torques(np.array([tk]))[0],
                               robot.inverse_dynamics(traj(tk), traj(tk, 1), traj(tk, 2)))


def test_same_seed_same_result(result, paper_problem):
    again = plan(paper_problem, "randomized", seed=0)
    np.testing.assert_array_equal(again.knot_q, result.knot_q)
    assert again.iterations == result.iterations


def test_other_seed_converges(result, paper_problem):
    other = plan(paper_problem, "randomized", seed=7)
    assert other.success, other.message
    assert other.max_deviation_deg <= 0.001


def test_i_max_stops_the_search(paper_problem):
    res = plan(paper_problem, "randomized", seed=0, i_max=3, candidates=1)
    assert not res.success
    assert "did not reach 0.001 deg" in res.message
    assert all(it <= 3 for it in res.iterations["phase2_iterations"])
    assert "path point" in res.message


def test_planar_4r_two_free_joints():
    """r = n - m = 2: both free joints searched (5 local moves), IK for the last two."""
    data = {
        "name": "planar4_short",
        "robot": {"urdf": str(ROBOTS / "planar_4r.urdf")},
        "path": {"kind": "line", "start": [0.30, 0.30], "end": [0.26, 0.32], "points": 4},
        "timing": {"duration": 1.0},
    }
    problem = problem_from_dict(data)
    robot = problem.robot
    assert robot.n == 4 and robot.m == 2
    res = plan_randomized(problem, seed=0)
    assert len(res.knots) == 4
    tangents = problem.path.tangent(problem.path.point_s())
    for k, p, u_t in zip(res.knots, problem.path.points, tangents):
        assert k.converged and k.deviation_deg <= 0.001
        np.testing.assert_allclose(robot.position(k.q), p, atol=1e-9)
        sens = sensitivity(robot, k.q)
        assert k.condition_number == pytest.approx(sens.condition_number, rel=1e-10)
    assert res.info["options"]["free_joints"] == robot.joint_names[:2]


def test_unreachable_path_point(tmp_path):
    toml = tmp_path / "far.toml"
    toml.write_text(f"""
name = "far"
[robot]
urdf = "{ROBOTS / 'paper_3r.urdf'}"
[path]
kind = "line"
start = [0.15, 0.45]
end = [0.15, 0.95]
points = 6
[timing]
duration = 1.0
""")
    problem = dynshape.load_problem(toml)
    # Points at y = 0.45 + 0.1 k; reach is l1 + l2 + l3 = 0.6 m, so points 2..5 are out.
    far = [i for i, p in enumerate(problem.path.points) if np.linalg.norm(p) > 0.6]
    assert far[0] == 2
    res = plan(problem, "randomized", seed=0)
    assert not res.success
    assert "path point 2" in res.message and "out of reach" in res.message
    assert res.trajectory is None


def test_options_are_validated(paper_problem):
    with pytest.raises(ProblemError, match=r"planner\.randomized\.bogus"):
        plan(paper_problem, "randomized", bogus=1)
    with pytest.raises(ProblemError, match=r"planner\.randomized\.i_max"):
        plan(paper_problem, "randomized", i_max="100")
    with pytest.raises(ProblemError, match=r"planner\.randomized\.epsilon_deg"):
        plan(paper_problem, "randomized", epsilon_deg=-1.0)
    with pytest.raises(ProblemError, match=r"planner\.randomized\.free_joints"):
        plan(paper_problem, "randomized", free_joints=[0, 1])
    with pytest.raises(ProblemError, match=r"planner\.randomized\.global_range_deg"):
        plan(paper_problem, "randomized", global_range_deg=[10, -10])


def test_problem_file_options_used(paper_problem):
    """[planner.randomized] of the problem file reaches the planner; keyword options win."""
    assert paper_problem.options("randomized")["epsilon_deg"] == 0.001
    changed = paper_problem.with_changes(planner={"randomized": {"i_max": 2, "candidates": 1}})
    res = plan(changed, "randomized", seed=0)
    assert res.info["options"]["i_max"] == 2 and not res.success
    res = plan(changed, "randomized", seed=0, i_max=2000)
    assert res.info["options"]["i_max"] == 2000


def test_unknown_planner(paper_problem):
    with pytest.raises(DynshapeError, match="randomized, quintic, nlp"):
        plan(paper_problem, "simplex")


# --- higher redundancy: free joints, branches, wide joints (issue 10, item 6) ----------------------


def _seam(urdf: str, frame: str | None, start, end, points: int = 4, **randomized) -> dynshape.Problem:
    robot = {"urdf": str(ROBOTS / urdf), "task": "xyz"}
    if frame:
        robot["frame"] = frame
    return problem_from_dict({
        "robot": robot, "path": {"kind": "line", "start": start, "end": end, "points": points},
        "timing": {"duration": 2.0}, "planner": {"randomized": randomized}}, name="seam")


def test_singular_free_joints_stop_phase_1_with_a_message():
    problem = _seam("arm7.urdf", None, [0.5, -0.15, 0.4], [0.5, 0.15, 0.4], free_joints=[0, 1, 2, 3])
    res = plan(problem, "randomized", seed=0)
    assert res.status is dynshape.Status.NOT_CONVERGED
    assert res.message.startswith("phase 1 cannot start: with free joints [joint1, joint2, joint3, joint4]")
    assert "singular at every sampled posture" in res.message
    assert "set planner.randomized.free_joints" in res.message and "e.g. [" in res.message
    assert res.iterations["posture_evaluations"] == 0  # it stops before searching anything


def test_ur5_postures_stay_within_a_turn():
    """UR5, tool0 on a seam: the wrist is free, phase 1 within a turn of mid, no 2 pi jumps.

    The plan does not converge (with the tool point on the flange axis no posture aligns u_max
    with the seam: the best deviation over the whole self-motion is ~50 deg), but its postures
    must still be continuous.
    """
    problem = _seam("ur5.urdf", "tool0", [0.45, -0.15, 0.2], [0.45, 0.15, 0.2], i_max=15)
    res = plan(problem, "randomized", seed=0)
    assert res.info["options"]["free_joints"] == ["wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
    assert res.status is dynshape.Status.NOT_CONVERGED and "did not reach" in res.message
    q = np.array([k.q for k in res.knots])
    assert len(q) == 4
    assert np.all(np.abs(q[0]) <= np.pi + 1e-9)  # phase 1 starts within one turn of mid (0)
    steps = np.abs(np.diff(q, axis=0))
    assert np.all(steps <= problem.robot.velocity_limits * np.diff(problem.point_times())[:, None] + 1e-9)
    lo, hi = problem.robot.position_limits.T
    assert np.all(res.trajectory.q >= lo) and np.all(res.trajectory.q <= hi)


def test_phase_1_without_any_posture_names_free_joints(paper_problem):
    """No draw of the free joint reaches point 0 (a range pointing away): the status says what to set."""
    res = plan(paper_problem, "randomized", seed=0, global_range_deg=[-90.0, -80.0], i_max=5)
    assert res.status is dynshape.Status.NOT_CONVERGED
    name = paper_problem.robot.joint_names[0]
    assert res.message.startswith(f"phase 1 cannot start: with free joints [{name}] no draw of them gave a "
                                 "posture reaching path point 0 on any of the 2 IK branches searched")
    assert "set planner.randomized.free_joints" in res.message


# --- a held tool axis: m + 2 equations, least deviation when alignment is impossible ---------------


def _problem_file(name: str, points: int, **sections) -> dynshape.Problem:
    """``problems/<name>.toml`` with ``points`` path points and some sections' keys changed."""
    path = ROBOTS.parent / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    data["path"]["points"] = points
    for section, values in sections.items():
        data[section] = {**data.get(section, {}), **values}
    return problem_from_dict(data, base_dir=path.parent, name=f"{name}_{points}")


@pytest.fixture(scope="module")
def ur5_seam4():
    """The UR5 welding seam (torch axis held down, roll free) with 4 path points, planned and checked.

    Without the shipped cell's workpiece and table: the figures below are the search's on the
    free self-motion (with the cell its colliding postures are skipped: max 67.3 deg,
    tests/test_clearance.py plans that)."""
    problem = _problem_file("ur5_seam", 4).with_changes(cell=None)
    return problem, dynshape.plan(problem, "randomized", seed=0)


def test_held_axis_least_deviation_on_a_ur5_seam(ur5_seam4):
    """One redundant DOF for a 2-angle direction: the least deviation, honestly labelled, axis held."""
    problem, res = ur5_seam4
    robot, orient = problem.robot, problem.orientation
    assert res.status is dynshape.Status.SOLVED and res.check.passed, res.message
    assert res.message.startswith("least deviation on the self-motion: max 49.9 deg over the 4 path points "
                                 "(exact alignment needs 2 redundant degrees of freedom, this task has 1 with "
                                 "the tool axis held); min condition number 1.29e+07; limits respected")
    assert res.info["alignment_dof"] == {"needed": 2, "free": 1, "search": "least deviation"}
    assert res.info["options"]["free_joints"] == ["shoulder_pan_joint"]
    # The axis and the tool position are held on the post-check's whole 1 ms grid.
    assert res.claims_path
    assert res.check.figures["orientation_error_max_deg"] < 1e-6
    assert res.check.figures["nominal_path_error_m"] < 1e-9
    # The local minimum the chain follows from point 0 (the seam is symmetric: 49.9 deg is point
    # 0's 13.1 deg minimum seen from the other end).
    np.testing.assert_allclose([k.deviation_deg for k in res.knots], [13.093, 20.713, 33.143, 49.860], atol=2e-3)
    eqs = AxisEquations(robot, problem.path.points, orient)
    tangents = problem.path.tangent(problem.path.point_s())
    for k, p, u_t in zip(res.knots, problem.path.points, tangents):
        assert k.converged  # a local minimum was reached
        np.testing.assert_allclose(robot.position(k.q), p, atol=1e-9)
        assert orient.error_deg(robot.tool_rotation(k.q)) < 1e-7  # along, not reversed (180 deg)
        # A local minimum along the self-motion: a step either way and back onto the task is worse.
        v = np.linalg.svd(eqs(k.q, k.index)[1])[2][-1]
        for h in (-1e-3, 1e-3):
            q2, _ = nearest_on_task(lambda x: eqs.at(x, p), k.q + h * v)
            assert np.rad2deg(sensitivity(robot, q2).deviation_angle(u_t)) > k.deviation_deg + 1e-5


def test_held_axis_needs_a_free_joint():
    """n = m + 2: the position and the held axis take every joint; the error says so."""
    problem = _problem_file("ur5_seam", 4, robot={"frame": "wrist_2_link"})  # wrist 3 locked: 5 joints
    assert problem.robot.n == 5
    with pytest.raises(ProblemError, match=(
            r"^planner randomized needs a redundant arm: robot 'ur5' has 5 joints and the task 5 equations "
            r"\(3 position \+ 2 for the tool z axis held by \[orientation\]\), so no joint is left free "
            r"\(planner.randomized.free_joints\)$")):
        plan(problem, "randomized", seed=0)
    with pytest.raises(ProblemError, match=r"must name 1 distinct joints \(n - m - 2 \(held tool axis\)"):
        plan(_problem_file("ur5_seam", 4), "randomized", free_joints=[0, 1])


def test_reversed_axis_postures_are_rejected():
    """The axis rows hold a reversed torch too: IK solutions pointing away are screened out."""
    problem = _problem_file("ur5_seam", 4)
    robot, orient = problem.robot, problem.orientation
    p, u_t = problem.path.points[0], problem.path.tangent(problem.path.point_s())[0]
    eqs = AxisEquations(robot, problem.path.points, orient)
    # Full IK from 16 draws: 11 reach point 0, 7 of them with the torch pointing up.
    found = reaching_postures(robot, eqs, [0], 16, np.random.default_rng(0))[0]
    up = [q for q in found if not eqs.along(q)]
    down = [q for q in found if eqs.along(q)]
    assert len(found) == 11 and len(up) == 7
    for q in found:
        assert np.abs(eqs(q, 0)[0]).max() < 1e-9  # the task's residual cannot tell them apart
    for q, along in [(q, False) for q in up] + [(q, True) for q in down]:
        assert axis_along(robot, q[None], orient)[0] == along
        assert orient.error_deg(robot.tool_rotation(q)) == pytest.approx(0.0 if along else 180.0, abs=1e-6)
    ctx = SearchContext(robot=robot, measure=PostureMeasure(robot), free=[0], solved=[1, 2, 3, 4, 5],
                        epsilon=np.deg2rad(1e-3), eps_factor=1 / 25, i_max=10, equations=eqs)
    for q, accepted in ((up[0], False), (down[0], True)):
        key = ctx.key(q, eqs(q, 0)[1])
        assert (ctx.evaluate(q[[0]], q, p, u_t, key) is not None) is accepted
    assert ctx.axis_reversals == 1
    # Phase 1's branches and seeds come from the same draws: none of the torches pointing up.
    banks, reached = task_branches(robot, eqs, 0, 16, np.random.default_rng(0), ctx.key, ctx.lo, ctx.hi)
    kept = [q for bank in banks.values() for q in bank]
    assert reached == 11 and 0 < len(kept) <= 4 and all(eqs.along(q) for q in kept)


def test_lean_measure_with_gravity_equals_sensitivity():
    """One Cholesky and matrix products: sensitivity()'s figures to rounding (which grows with cond)."""
    t = np.array([0.0, 0.6, -0.8])
    for name in ("ur5_seam", "panda_seam"):
        robot = dynshape.load_problem(ROBOTS.parent / f"{name}.toml").robot
        measure = PostureMeasure(robot)
        assert measure.gravity
        for q, *_ in random_states(robot, 20, seed=3):
            dev, cond = measure(q, t)
            sens = sensitivity(robot, q)
            assert dev == pytest.approx(sens.deviation_angle(t), abs=1e-12)
            assert abs(cond / sens.condition_number - 1.0) <= 1e-14 * sens.condition_number + 1e-12


def test_status_names_the_limit_holding_a_point_back(arm7):
    """A threshold miss on a spatial task: the points whose posture sits at a (margined) limit are named."""
    from dynshape.planners.randomized.planner import limits_holding_back
    from dynshape.planners.result import Knot

    ctx = SearchContext(robot=arm7, measure=PostureMeasure(arm7), free=[2, 4, 5, 6], solved=[0, 1, 3],
                        epsilon=np.deg2rad(1e-3), eps_factor=1 / 25, i_max=1, limit_margin=np.deg2rad(1.0))
    mid = arm7.mid_configuration()
    at_lo, inside = mid.copy(), mid.copy()
    at_lo[3] = ctx.lo[3] + 1e-6  # the descent stopped POLISH_STEP-close to the bound
    knots = [Knot(index=k, t=0.0, point=np.zeros(3), q=q, deviation_deg=1.0, condition_number=1.0, converged=False)
             for k, q in enumerate((at_lo, inside, at_lo))]
    assert limits_holding_back(ctx, knots) == f"; points 0, 2 held back by the limit of {arm7.joint_names[3]}"
    assert limits_holding_back(ctx, knots[1:2]) == ""


def test_a_failed_tighter_retry_keeps_the_earlier_plan(paper_problem, monkeypatch):
    """Only a velocity limit broken: phase 2 runs again with tighter step bounds; when that run
    finds no chain, the plan is the earlier attempt's, its status the limit it breaks (not the
    retry's failure)."""
    import dynshape.planners.randomized.planner as R

    real_chain, real_motion = R.best_chain, R.motion_through_knots
    calls = []

    def chain(*args, **kwargs):
        out = real_chain(*args, **kwargs)
        calls.append(out)
        return out if len(calls) == 1 else (out[0][:3], "path point 3: no posture (forced)", *out[2:])

    def too_fast(*args):
        traj, violations, on_path = real_motion(*args)
        return traj, violations + ["velocity limit exceeded: forced"], on_path

    monkeypatch.setattr(R, "best_chain", chain)
    monkeypatch.setattr(R, "motion_through_knots", too_fast)
    r = plan_randomized(paper_problem, seed=0)
    assert len(calls) == 2
    assert r.status is dynshape.Status.LIMIT_VIOLATED and "velocity limit exceeded: forced" in r.message
    assert "forced)" not in r.message and r.trajectory is not None
    first = calls[0][0]
    assert [k.q.tolist() for k in r.knots] == [s.best.q.tolist() for s in first]
    assert [a["step_fraction"] for a in r.info["phase2_attempts"]] == [1.0, 2.0 / 3.0]
