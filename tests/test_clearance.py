"""Collision-aware cells: the clearance check, the NLP's clearance rows, the collision-free starts.

The shipped UR5 seam declares a workpiece under the seam and the table under the arm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dynshape as ds
from dynshape.errors import ProblemError
from dynshape.evaluate.clearance import clearance
from dynshape.model.geometry import Capsule, capsule_distance
from dynshape.task.cell import check_path_clear, read_cell

ROOT = Path(__file__).resolve().parent.parent / "problems"
# The seam runs along y at x = 0.45, z = 0.10: the workpiece's top face carries it.
WORKPIECE = {"kind": "box", "center": [0.45, 0.0, 0.05], "size": [0.30, 0.50, 0.10], "name": "workpiece"}
TABLE = {"kind": "plane", "point": [0.0, 0.0, 0.0], "normal": [0.0, 0.0, 1.0], "name": "table",
         "ignore_links": ["shoulder_link", "upper_arm_link"]}


@pytest.fixture(scope="module")
def ur5():
    return ds.load_problem(ROOT / "ur5_seam.toml")


def _cell(problem, obstacles, margin=0.02, tool=None):
    data = {"obstacle": obstacles, "cell": {"margin": margin}, "tool": tool or {"radius": 0.015, "contact": 0.03}}
    return read_cell(data, problem.robot, ROOT / "robots" / "ur5.urdf", "tool0")


def _skeleton_least(problem, q, box):
    # The independent check: joint origins joined by segments, against the workpiece.
    robot = problem.robot
    import pinocchio as pin

    least = np.inf
    for qk in q[::10]:
        pin.forwardKinematics(robot.model, robot.data, qk)
        origins = [robot.data.oMi[j].translation.copy() for j in range(1, robot.model.njoints)]
        for a, b in zip(origins[:-1], origins[1:]):
            least = min(least, capsule_distance(Capsule(a, b, 0.0), box))
    return least


def test_quintic_plan_on_the_ur5_seam_puts_a_link_into_the_workpiece(ur5):
    # The minimum-norm track from the mid configuration (the quintic planner without a cell).
    cell = _cell(ur5, [WORKPIECE, TABLE])
    res = ds.plan(ur5.with_changes(cell=None), planner="quintic", check=False)
    traj = res.trajectory
    t = traj.grid()
    report = clearance(ur5.robot, cell, t, traj(t))
    assert not report.ok
    assert report.other == "workpiece" and report.distance < 0
    assert "breaks the 20.0 mm margin" in report.message and report.link in report.message
    # The skeleton (no link thickness) agrees that the arm reaches into the part.
    assert _skeleton_least(ur5, traj(t), cell.obstacles[0]) < report.distance + 0.1


def test_a_motion_far_above_everything_keeps_the_margin(ur5):
    cell = _cell(ur5, [WORKPIECE, TABLE])
    q = np.tile([0.0, -1.57, 0.0, -1.57, 0.0, 0.0], (5, 1))  # the arm straight up
    report = clearance(ur5.robot, cell, np.linspace(0, 1, 5), q)
    assert report.ok and report.distance > 0.03
    assert np.isfinite(report.distance)


def test_self_collision_is_found():
    problem = ds.load_problem(ROOT / "ur5_seam.toml")
    cell = _cell(problem, [])
    # Elbow folded flat: the forearm lies on the upper arm.
    q = np.array([[0.0, -1.57, 3.1, 0.0, 0.0, 0.0]])
    report = clearance(problem.robot, cell, np.zeros(1), q)
    assert not report.ok
    assert {report.link, report.other} <= {c.link for c in cell.capsules}


def test_cell_errors_name_the_key(ur5):
    with pytest.raises(ProblemError, match=r"cell.margin = 0.05 m cannot be kept at the TCP"):
        _cell(ur5, [WORKPIECE], margin=0.05, tool={"radius": 0.015, "contact": 0.01})
    with pytest.raises(ProblemError, match=r"obstacle\[1\]\.ignore_links: 'elbow' is not a link"):
        _cell(ur5, [WORKPIECE, dict(TABLE, ignore_links=["elbow"])])
    with pytest.raises(ProblemError, match="'workpiece' is used twice"):
        _cell(ur5, [WORKPIECE, WORKPIECE])
    with pytest.raises(ProblemError, match="tool.contact needs tool.radius"):
        _cell(ur5, [WORKPIECE], tool={"contact": 0.01})
    cell = _cell(ur5, [WORKPIECE, TABLE])
    check_path_clear(cell, ur5.path.points)  # on the top face: allowed
    with pytest.raises(ProblemError, match=r"path point 0 .* inside obstacle 'workpiece' \(20.0 mm deep\)"):
        check_path_clear(cell, ur5.path.points - [0, 0, 0.02])


def test_tool_capsule_stops_contact_short_of_the_tcp(ur5):
    cell = _cell(ur5, [WORKPIECE], tool={"radius": 0.015, "contact": 0.03})
    tool = cell.capsules[-1]
    assert tool.link == "tool"
    robot = ur5.robot
    frame = robot.model.frames[robot.frame_id]
    tip = frame.placement.translation
    # The capsule's far cap ends 3 cm before the TCP.
    assert np.linalg.norm(tip - tool.capsule.b) - tool.capsule.radius == pytest.approx(0.03)


def test_problem_file_cell_and_post_check(tmp_path, ur5):
    # The shipped UR5 seam declares its workpiece and table; a plan that ignores them (the quintic
    # planned without the cell) fails the post-check naming the link, the obstacle and the time;
    # the loader rejects a seam inside the part.
    assert [o.name for o in ur5.cell.obstacles] == ["workpiece", "table"]
    assert ur5.cell.margin == 0.02
    assert ur5.fingerprint != ur5.with_changes(cell=None).fingerprint
    blind = ds.plan(ur5.with_changes(cell=None), planner="quintic", check=False)
    report = ds.post_check(ur5, blind)
    assert not report.passed
    failure = next(f for f in report.failures if "margin" in f)
    assert "workpiece" in failure and "link" in failure and "t = " in failure
    assert report.figures["clearance"]["distance_m"] < 0
    text = (ROOT / "ur5_seam.toml").read_text().replace('urdf = "robots/ur5.urdf"',
                                                        f'urdf = "{(ROOT / "robots" / "ur5.urdf").as_posix()}"')
    path = tmp_path / "cell.toml"
    path.write_text(text.replace("start = [0.45, -0.15, 0.10]", "start = [0.45, -0.15, 0.05]"))
    with pytest.raises(ProblemError, match=r"path point 0 .* inside obstacle 'workpiece'"):
        ds.load_problem(path)


# --- the NLP's rows ---------------------------------------------------------------------------------
def _pair_rows(problem):
    import casadi as ca

    from dynshape.planners.nlp.clearance import pair_rows
    from dynshape.planners.nlp.transcription import Transcription

    q = ca.SX.sym("q", problem.robot.n)
    pairs = pair_rows(Transcription(problem, None, "sx"), problem.robot.symbolic.joint_placements(q))
    return {p.label.removeprefix("clearance "): ca.Function("rows", [q], [ca.vertcat(*p.expressions)]) for p in pairs}


def test_casadi_segment_distance_equals_the_numeric_one():
    import casadi as ca

    from dynshape.model.geometry import casadi_segment_distance, segment_segment_distance

    rng = np.random.default_rng(3)
    p1, q1, p2, q2 = (ca.SX.sym(n, 3) for n in ("p1", "q1", "p2", "q2"))
    cases = [rng.normal(size=(4, 3)) for _ in range(200)]
    a = rng.normal(size=3)
    cases += [np.array([a, a, *rng.normal(size=(2, 3))]), np.array([*rng.normal(size=(2, 3)), a, a]),
              np.array([a, a + [1, 0, 0], a + [0, 1, 0], a + [2, 1, 0]])]  # points, parallel
    for c in cases:
        l1, l2 = np.linalg.norm(c[1] - c[0]), np.linalg.norm(c[3] - c[2])
        f = ca.Function("d", [p1, q1, p2, q2], [casadi_segment_distance(p1, q1, p2, q2, l1, l2)])
        assert float(f(*c)) == pytest.approx(float(segment_segment_distance(*c)), abs=1e-8)


def test_clearance_rows_bound_the_exact_distances(ur5):
    # Plane and self pairs: exact; box pairs: ball chains, below the capsule's distance by at
    # most BALL_EXCESS (conservative), at postures on the path (the rows left out are those
    # that cannot come near from such postures).
    from dynshape.planners.nlp.clearance import BALL_EXCESS, CUSHION
    from dynshape.planners.nlp.guess import sample_postures

    rows = _pair_rows(ur5)
    Q = np.vstack(sample_postures(ur5.robot, ur5.path.points[::3], 32, np.random.default_rng(0), ur5.orientation))
    d, names = ur5.cell.distances(ur5.robot, Q)
    labels = [f"{a} / {b}" for a, b in names]
    checked = 0
    for label, fn in rows.items():
        col = labels.index(label) if label in labels else labels.index(" / ".join(label.split(" / ")[::-1]))
        for qk, exact in zip(Q, d[:, col]):
            value = float(np.min(np.asarray(fn(qk))))
            if exact <= 0:
                continue  # inside the box the balls' rows are not the box's distances
            below = BALL_EXCESS if label.endswith("workpiece") else 0.0
            assert value >= exact - below - 2e-6
            if exact < ur5.cell.margin + CUSHION:  # a pair this close shows in its rows
                assert value <= exact + 2e-6
                checked += 1
            checked += 1
    assert checked > 300


def test_reach_bounds_hold_and_far_pairs_get_no_rows(ur5):
    import pinocchio as pin

    from dynshape.planners.nlp.clearance import base_reach, tcp_reach

    model, data = ur5.robot.model, ur5.robot.data
    rng = np.random.default_rng(1)
    lo, hi = ur5.robot.sampling_range()
    for qk in rng.uniform(lo, hi, size=(50, ur5.robot.n)):
        pin.forwardKinematics(model, data, qk)
        pin.updateFramePlacements(model, data)
        tcp = data.oMf[ur5.robot.frame_id].translation
        for lc in ur5.cell.capsules:
            local = np.array([lc.capsule.a, lc.capsule.b])
            world = local @ data.oMi[lc.joint].rotation.T + data.oMi[lc.joint].translation
            reach = tcp_reach(model, ur5.robot.frame_id, lc.joint, local)
            assert np.all(np.linalg.norm(world - tcp, axis=1) <= reach + 1e-12)
            centre, radius = base_reach(model, lc.joint, local)
            assert np.all(np.linalg.norm(world - centre, axis=1) <= radius + 1e-12)
    # A ball 3 m away and one beside the seam: only the near one gets rows.
    far = {"kind": "sphere", "center": [3.0, 0.0, 0.5], "radius": 0.1, "name": "far"}
    near = {"kind": "sphere", "center": [0.45, 0.25, 0.3], "radius": 0.05, "name": "near"}
    problem = ur5.with_changes(cell=_cell(ur5, [WORKPIECE, TABLE, far, near], tool={"radius": 0.015, "contact": 0.06}))
    labels = set(_pair_rows(problem))
    assert not any(label.endswith("/ far") for label in labels)
    assert "tool / near" in labels and "upper_arm_link / workpiece" in labels


def test_keeps_margin_agrees_with_the_distances(ur5):
    rng = np.random.default_rng(2)
    lo, hi = ur5.robot.sampling_range()
    Q = rng.uniform(lo, hi, size=(400, ur5.robot.n))
    d, _ = ur5.cell.distances(ur5.robot, Q)
    expected = d.min(axis=1) >= ur5.cell.margin
    assert 0 < expected.sum() < len(Q)
    assert np.array_equal(ur5.cell.keeps_margin(ur5.robot, Q), expected)


def test_quintic_starts_clear_of_the_cell(ur5):
    res = ds.plan(ur5, planner="quintic")
    assert res.check.passed, res.check.failures
    assert res.check.figures["clearance"]["distance_m"] >= ur5.cell.margin


def test_nlp_plan_on_the_ur5_seam_keeps_the_margin(ur5):
    res = ds.plan(ur5, planner="nlp", check_baseline=False)
    assert res.success, res.message
    clear = res.check.figures["clearance"]
    assert clear["ok"] and clear["distance_m"] >= ur5.cell.margin
    # The independent check of the issue: joint origins joined by segments, >= 2 cm from the part.
    t = res.trajectory.grid()
    assert _skeleton_least(ur5, res.trajectory(t), ur5.cell.obstacles[0]) >= 0.02
    # The pairs name their links; the shoulder's against the workpiece are left out (it cannot
    # reach it from any posture on the path).
    from dynshape.planners.nlp.planner import get_planner, structure_of

    planner = get_planner(ur5, **structure_of(ur5))
    candidates = set(planner.screen.labels)
    assert {"clearance upper_arm_link / workpiece", "clearance tool / table", "clearance forearm_link / tool"} <= candidates
    assert "clearance shoulder_link / workpiece" not in candidates
    # The program has rows for the pairs its start comes near (the torch against the part), and
    # its solution keeps the others without a re-solve.
    labels = {b.label for b in planner.rows.blocks if b.label.startswith("clearance")}
    assert "clearance tool / workpiece" in labels and labels < candidates
    # The cell's several roadmap starts may come near more pairs: the plan's program has their rows too.
    info = res.info["clearance"]
    assert info["pairs"] == len(candidates) and info["resolves"] == 0
    assert len(labels) <= info["pairs_with_rows"] < len(candidates)


def test_nlp_plan_clears_a_fixture_under_the_elbow(ur5):
    # Not tuned on: a fixture whose top lies 9 cm under the elbow of the plan without it.
    fixture = {"kind": "box", "center": [-0.25, -0.20, 0.10], "size": [0.20, 0.30, 0.20], "name": "fixture"}
    problem = ur5.with_changes(cell=_cell(ur5, [WORKPIECE, TABLE, fixture], tool={"radius": 0.015, "contact": 0.06}))
    free = ds.plan(ur5, planner="nlp", check=False)
    t = free.trajectory.grid()
    assert clearance(problem.robot, problem.cell, t, free.trajectory(t)).other == "fixture"  # it is in the way
    res = ds.plan(problem, planner="nlp", check_baseline=False)
    assert res.success, res.message
    assert res.check.figures["clearance"]["distance_m"] >= problem.cell.margin


def test_clearance_rows_derivatives_match_finite_differences(ur5):
    # The rows' exact Jacobians (what Ipopt gets, through the symbolic joint placements) against
    # central differences, at postures on the path.
    import casadi as ca

    from dynshape.planners.nlp.clearance import pair_rows
    from dynshape.planners.nlp.guess import sample_postures
    from dynshape.planners.nlp.transcription import Transcription

    q = ca.SX.sym("q", ur5.robot.n)
    pairs = pair_rows(Transcription(ur5, None, "sx"), ur5.robot.symbolic.joint_placements(q))
    rows = ca.vertcat(*[r for p in pairs for r in p.expressions])
    f, jac = ca.Function("f", [q], [rows]), ca.Function("j", [q], [ca.jacobian(rows, q)])
    Q = np.vstack(sample_postures(ur5.robot, ur5.path.points[::3], 32, np.random.default_rng(5), ur5.orientation))
    h = 1e-6
    for qk in Q:
        J = np.asarray(jac(qk))
        fd = np.column_stack([(np.asarray(f(qk + h * e)) - np.asarray(f(qk - h * e))).ravel() / (2 * h)
                              for e in np.eye(ur5.robot.n)])
        assert np.allclose(J, fd, atol=1e-6, rtol=1e-5)
    assert len(Q) > 10 and rows.shape[0] > 50


def test_the_screen_evaluates_the_rows_of_the_program_with_every_pair(ur5):
    from dynshape.model.casadi_call import call_dense
    from dynshape.planners.nlp.program import NLPPlanner

    base = ds.plan(ur5, planner="nlp", check=False)
    full = NLPPlanner(ur5, objective="covariance", clearance_pairs=frozenset(ur5_screen_keys(ur5)))
    assert len(full.clearance_pairs) == len(full.screen.keys)
    x = base.warm_start.x
    g = call_dense(full.parts.g, x)[0][0]
    least: dict = {}
    for start, block in zip(full.rows.starts, full.rows.blocks):
        if block.label.startswith("clearance"):
            gap = float(np.min(g[start:start + block.size] - block.lb))
            least[block.label] = min(least.get(block.label, np.inf), gap)
    screened = dict(zip(full.screen.labels, full.screen.least(x)))
    assert set(least) == set(screened)
    assert max(abs(least[k] - screened[k]) for k in least) < 1e-12
    # The plan keeps every pair, and the program it came from has rows for the pairs its start came near only.
    assert min(screened.values()) >= -1e-9
    assert base.info["clearance"]["pairs_with_rows"] < len(screened)


def ur5_screen_keys(problem):
    from dynshape.planners.nlp.clearance import PairScreen
    from dynshape.planners.nlp.transcription import Transcription

    return PairScreen(Transcription(problem, None, "mx")).keys


def test_a_pair_without_rows_that_the_solution_breaks_is_solved_again(ur5, monkeypatch):
    # No pair gets rows from a start (the screen distance is below any gap), and the start is the
    # shipped plan, whose forearm ends where a ball now sits: Ipopt, without that pair's rows,
    # stays there; the check after the solve finds the pair broken, and the program with its
    # rows solves again, from that solution, to a plan that keeps the margin.
    import dynshape.planners.nlp.clearance as clearance_module
    import dynshape.planners.nlp.program as program_module
    from dynshape.model.geometry import world_capsules

    base = ds.plan(ur5, planner="nlp", check=False)
    forearm = next(i for i, c in enumerate(ur5.cell.capsules) if c.link == "forearm_link")
    end = base.trajectory.duration
    late, last = (world_capsules(ur5.robot, ur5.cell.capsules, base.trajectory(np.array([t]))[0])[forearm]
                  for t in (end - 0.3, end))
    ahead = (last.a + last.b - late.a - late.b) / 2  # where the forearm was heading
    centre = (last.a + last.b) / 2 + (last.radius + 0.03) * ahead / np.linalg.norm(ahead)
    ball = {"kind": "sphere", "center": centre.tolist(), "radius": 0.02, "name": "ball"}
    problem = ur5.with_changes(cell=_cell(ur5, [WORKPIECE, TABLE, ball], tool={"radius": 0.015, "contact": 0.06}))
    t = base.trajectory.grid()
    before = clearance(problem.robot, problem.cell, t, base.trajectory(t))
    assert before.other == "ball" and before.distance < problem.cell.margin
    monkeypatch.setattr(program_module, "SCREEN_DISTANCE", -1.0)
    monkeypatch.setattr(clearance_module, "SCREEN_DISTANCE", -1.0)
    planner = program_module.NLPPlanner(problem, objective="covariance")
    assert planner.clearance_pairs == frozenset()
    res = planner.solve(initial=base)
    assert res.success, res.message
    assert res.info["clearance"]["resolves"] == 1 and res.info["clearance"]["pairs_with_rows"] >= 1
    assert len(res.info["runs"]) >= 2
    after = ds.post_check(problem, res)
    assert after.passed, after.failures
    assert after.figures["clearance"]["distance_m"] >= problem.cell.margin


def test_the_roadmap_start_follows_clear_postures_at_40_points(ur5):
    # The roadmap carries only postures clear of the cell on to the next path point: at 40 points
    # the few clear postures at the seam's start are followed to its end. Carried at random among
    # all samples, that family was lost, the roadmap had no chain, and the start was the mid
    # track with the upper arm 13 cm inside the workpiece (320 Ipopt iterations).
    from dynshape.planners.nlp.guess import roadmap_guess
    from dynshape.planners.nlp.program import DEFAULT_WEIGHTS
    from dynshape.planners.nlp.transcription import Transcription

    problem = ur5.with_changes(path=ds.Path.line(ur5.path.start, ur5.path.end, 40, ur5.path.normal))
    tr = Transcription(problem, None, "mx")
    start = roadmap_guess(tr, "covariance", DEFAULT_WEIGHTS, 0)
    assert start is not None
    assert problem.cell.keeps_margin(problem.robot, start[0][tr.point_index]).all()
