"""Figures: the drawn geometry equals the library's numbers (Pinocchio placements, u_max, data)."""

from __future__ import annotations

import os
import subprocess
import sys

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from matplotlib.figure import Figure

from dynshape.output import plot
from dynshape.errors import DynshapeError, InfeasibleError
from dynshape.output.files import save_figure
from dynshape.model.ik import solve_ik
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.measure.selfmotion import self_motion
from dynshape.measure.numeric import deviation_angle, sensitivity
from dynshape.evaluate import simulate, simulate_at_rest
from dynshape.trajectory import Trajectory

from conftest import PAPER_POSTURE_A, PAPER_POSTURE_B

P0 = np.array([0.15, 0.45])


def _gid(ax, gid):
    return [line for line in ax.get_lines() if line.get_gid() == gid]


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _cross2(a, b):
    return float(a[0] * b[1] - a[1] * b[0])


def _same_line(a, b, tol=1e-9):
    """2-D directions a and b span the same line (sign-free)."""
    return abs(_cross2(_unit(a), _unit(b))) < tol


@pytest.fixture(scope="module")
def plan_and_sim(paper_problem):
    """A plan built without any planner: IK along the path points from the Fig. 3 posture
    (joint 1 held, joints 2-3 solved), a clamped spline through the postures, 4 simulated trials."""
    problem = paper_problem
    robot = problem.robot
    tangents = problem.path.tangent(problem.path.point_s())
    t = problem.point_times()
    q = PAPER_POSTURE_A.copy()
    knots = []
    for k, p in enumerate(problem.path.points):
        res = solve_ik(robot, p, q, free=[0])
        assert res.success, res.message
        q = res.q
        sens = sensitivity(robot, q)
        knots.append(Knot(k, float(t[k]), p, q.copy(), float(np.rad2deg(sens.deviation_angle(tangents[k]))),
                          sens.condition_number, converged=False))
    traj = Trajectory.cubic_spline(robot, t, np.array([kn.q for kn in knots]))
    history = np.array([PAPER_POSTURE_B, PAPER_POSTURE_A])
    result = PlanResult("randomized", Status.NOT_CONVERGED, "synthetic", knots=knots, trajectory=traj,
                        iterations={"phase1_trials": 2}, search_history=history)
    sim = simulate(problem, traj, trials=4, seed=0)
    return problem, result, sim


# --- arm (Figs. 3a / 4a) ------------------------------------------------------------------------

@pytest.mark.parametrize("q, c_text", [(PAPER_POSTURE_A, "5.76"), (PAPER_POSTURE_B, "3.30")])
def test_arm_draws_pinocchio_links_and_singular_directions(paper_robot, q, c_text, tmp_path):
    robot = paper_robot
    fig = plot.arm(robot, q)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    (arm_line,) = _gid(ax, "arm")
    pts = arm_line.get_xydata()
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    expected = [data.oMi[j].translation[:2] for j in range(1, robot.model.njoints)] + [robot.position(q)]
    np.testing.assert_allclose(pts, np.array(expected), atol=1e-12)
    np.testing.assert_allclose(pts[-1], P0, atol=2e-3)  # both paper postures reach p = (0.15, 0.45)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 0.2, atol=1e-9)

    sens = sensitivity(robot, q)
    tool = robot.position(q)
    for gid, u in (("u_max", sens.u_max), ("u_min", sens.u_min)):
        (line,) = _gid(ax, gid)
        a, b = line.get_xydata()
        assert _same_line(b - a, u)
        np.testing.assert_allclose(0.5 * (a + b), tool, atol=1e-12)  # centered on the tool
    assert ax.get_legend().get_title().get_text() == f"c = {c_text}"
    out = save_figure(fig, tmp_path / "arm.png")
    assert out.stat().st_size > 10_000


def test_arm_into_given_axes_and_without_directions(paper_robot):
    fig = Figure()
    ax = fig.add_subplot()
    assert plot.arm(paper_robot, PAPER_POSTURE_A, ax=ax, directions=False) is fig
    assert len(_gid(ax, "arm")) == 1 and not _gid(ax, "u_max")


def test_arm_spatial_is_projected(arm7):
    q = arm7.mid_configuration() + 0.3
    fig = plot.arm(arm7, q)
    ax = fig.axes[0]
    assert "x-y projection" in ax.get_title()
    a, b = _gid(ax, "u_max")[0].get_xydata()
    assert _same_line(b - a, sensitivity(arm7, q).u_max[:2])
    np.testing.assert_allclose(_gid(ax, "arm")[0].get_xydata()[-1], arm7.position(q)[:2], atol=1e-12)


# --- self-motion (Fig. 5) -----------------------------------------------------------------------


def test_self_motion_reaches_point_and_refines_alignment(paper_robot):
    sm = self_motion(paper_robot, P0, samples=180, direction=[-1.0, 0.0])
    assert len(sm) > 20 and set(np.unique(sm.branch)) == {-1, 1}
    for q in sm.q[::7]:
        np.testing.assert_allclose(paper_robot.position(q), P0, atol=1e-10)
    lo, hi = paper_robot.position_limits.T
    assert np.all((sm.q >= lo - 1e-12) & (sm.q <= hi + 1e-12))
    i = 11
    sens = sensitivity(paper_robot, sm.q[i])
    assert sm.condition_number[i] == pytest.approx(sens.condition_number, rel=1e-12)
    assert sm.deviation_deg[i] == pytest.approx(np.rad2deg(sens.deviation_angle([-1, 0])), abs=1e-10)

    best = self_motion(paper_robot, P0, samples=180, direction=[-1.0, 0.0], refine=True)
    assert len(best) >= 1
    # Aligned postures exist at the path start (facts.md); refinement beats the 2-deg grid.
    assert best.deviation_deg[0] < 1e-4
    assert best.deviation_deg[0] <= np.nanmin(sm.deviation_deg)
    for q, dev in zip(best.q, best.deviation_deg):
        np.testing.assert_allclose(paper_robot.position(q), P0, atol=1e-10)
        assert np.rad2deg(deviation_angle(sensitivity(paper_robot, q).u_max, [-1, 0])) == pytest.approx(dev, abs=1e-9)


def test_self_motion_bad_input(paper_robot, arm7):
    with pytest.raises(DynshapeError, match="planar 3R"):
        self_motion(arm7, [0.1, 0.2, 0.3])
    with pytest.raises(InfeasibleError, match="reaches"):
        self_motion(paper_robot, [2.0, 0.0])


def test_self_motion_sweep_lines_through_point(paper_robot):
    fig = plot.self_motion_sweep(paper_robot, P0, n=8, direction=[-1, 0], samples=90)
    ax = fig.axes[0]
    lines = _gid(ax, "u_max")
    assert len(lines) == 8 and len(_gid(ax, "u_max_best")) == 1
    sm = self_motion(paper_robot, P0, samples=90)
    for line in lines:
        a, b = line.get_xydata()
        np.testing.assert_allclose(0.5 * (a + b), P0, atol=1e-12)
        # every drawn direction is the u_max of one posture of the self-motion
        assert min(abs(_cross2(_unit(b - a), u)) for u in sm.u_max) < 1e-12
    assert len(fig.axes) == 2  # the colorbar (condition number)


# --- error cloud (Figs. 3b / 4b) ----------------------------------------------------------------

def test_error_cloud_matches_simulation_and_measure(paper_robot):
    at = simulate_at_rest(paper_robot, PAPER_POSTURE_A, trials=20, seed=1)
    fig = plot.error_cloud(paper_robot, PAPER_POSTURE_A, at)
    ax = fig.axes[0]
    (cloud,) = [ln for ln in ax.get_lines() if ln.get_marker() == "x"]
    np.testing.assert_allclose(cloud.get_xydata(), at.errors * 1e3)
    sens = sensitivity(paper_robot, PAPER_POSTURE_A)
    (umax,) = _gid(ax, "u_max")
    (umin,) = _gid(ax, "u_min")
    a, b = umax.get_xydata()
    assert _same_line(b - a, sens.u_max)
    len_max = np.linalg.norm(b - a)
    len_min = np.linalg.norm(np.diff(umin.get_xydata(), axis=0))
    assert len_max / len_min == pytest.approx(sens.condition_number, rel=1e-9)
    assert len_max / 2 == pytest.approx(np.max(np.abs(at.errors @ sens.u_max)) * 1e3, rel=1e-12)
    assert len(_gid(ax, "predicted")) == 1
    # the cloud lies along u_max (G = 0: the Gramian's principal axis is u_max)
    axes, std = at.principal_axes()
    assert np.rad2deg(deviation_angle(axes[:, 0], sens.u_max)) < 15
    fig2 = plot.error_cloud(paper_robot, PAPER_POSTURE_A, at.errors, unit="m")
    np.testing.assert_allclose(fig2.axes[0].get_lines()[0].get_xydata(), at.errors)
    with pytest.raises(DynshapeError, match="columns"):
        plot.error_cloud(paper_robot, PAPER_POSTURE_A, np.zeros((3, 3)))


# --- plan figures (Figs. 6-10) ------------------------------------------------------------------

def test_phase_postures(plan_and_sim):
    problem, result, _ = plan_and_sim
    fig = plot.phase_postures(result, problem)
    assert len(fig.axes) == 2
    ax_a, ax_b = fig.axes
    assert len(_gid(ax_a, "u_max_history")) == 2 and len(_gid(ax_a, "u_max")) == 1
    lines = _gid(ax_b, "u_max")
    assert len(lines) == len(result.knots)
    for line, knot in zip(lines, result.knots):
        a, b = line.get_xydata()
        np.testing.assert_allclose(0.5 * (a + b), knot.point, atol=1e-9)
        assert _same_line(b - a, sensitivity(problem.robot, knot.q).u_max)
    assert len(_gid(ax_b, "arm")) == len(result.knots)
    other = PlanResult("nlp", Status.SOLVED, "ok", knots=result.knots, trajectory=result.trajectory)
    assert len(plot.phase_postures(other, problem).axes) == 1


def test_joint_trajectory(plan_and_sim):
    _, result, _ = plan_and_sim
    ax = plot.joint_trajectory(result).axes[0]
    traj = result.trajectory
    curves = [ln for ln in ax.get_lines() if ln.get_label().startswith(r"$\theta")]
    assert len(curves) == 3
    for j, ln in enumerate(curves):
        np.testing.assert_allclose(ln.get_ydata(), np.rad2deg(traj.q[:, j]))
    marks = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata()) == len(result.knots)]
    assert len(marks) == 3
    np.testing.assert_allclose(marks[0].get_xdata(), [k.t for k in result.knots])


def test_tool_x(plan_and_sim):
    problem, result, _ = plan_and_sim
    fig = plot.tool_x(result, problem)
    ax_p, ax_v = fig.axes
    traj = result.trajectory
    planned_p = ax_p.get_lines()[0].get_ydata()
    np.testing.assert_allclose(planned_p, traj.tool_positions()[:, 0], atol=1e-12)
    planned_v = ax_v.get_lines()[0].get_ydata()
    np.testing.assert_allclose(planned_v[1:-1], np.gradient(planned_p, traj.t)[1:-1], atol=2e-3)
    np.testing.assert_allclose(ax_p.get_lines()[1].get_ydata(), problem.time_law.position(traj.t)[:, 0])


def test_joint_torque(plan_and_sim):
    _, result, sim = plan_and_sim
    ax = plot.joint_torque(result).axes[0]
    np.testing.assert_allclose(_gid(ax, "nominal")[0].get_ydata(), result.trajectory.tau[:, 0])
    assert not _gid(ax, "disturbed")
    ax = plot.joint_torque(result, sim, joint=1, trial=2).axes[0]
    (dist,) = _gid(ax, "disturbed")
    np.testing.assert_allclose(dist.get_ydata(), sim.torque[:-1, 1] + sim.noise[2, :, 1])
    with pytest.raises(DynshapeError, match="joint 5"):
        plot.joint_torque(result, joint=5)


def test_loci(plan_and_sim):
    problem, _, sim = plan_and_sim
    ax = plot.loci(problem, sim).axes[0]
    lines = _gid(ax, "locus")
    assert len(lines) == sim.trials
    for ln, p in zip(lines, sim.positions):
        np.testing.assert_allclose(ln.get_xydata(), p[:, :2])
    (desired,) = _gid(ax, "desired")
    np.testing.assert_allclose(desired.get_xydata()[[0, -1]], problem.path.points[[0, -1]], atol=1e-12)
    assert "mm" in ax.get_title()


def test_knot_measures(plan_and_sim):
    _, result, _ = plan_and_sim
    other = PlanResult("quintic", Status.SOLVED, "ok", knots=result.knots[::-1])
    fig = plot.knot_measures({"a": result, "b": other})
    ax_d, ax_c = fig.axes
    assert len(ax_d.get_lines()) == len(ax_c.get_lines()) == 2
    np.testing.assert_allclose(ax_c.get_lines()[0].get_ydata(), [k.condition_number for k in result.knots])
    np.testing.assert_allclose(ax_d.get_lines()[0].get_ydata(),
                               np.maximum([k.deviation_deg for k in result.knots], 1e-4))
    with pytest.raises(DynshapeError):
        plot.knot_measures({})


def test_knot_measures_condition_axis_is_log_across_decades(plan_and_sim):
    """Condition numbers decades apart (Panda seam: 1e2 and 7e6) go on a log axis, else linear."""
    _, result, _ = plan_and_sim
    knots = result.knots
    close = PlanResult("quintic", Status.SOLVED, "ok", knots=[replace(k, condition_number=2.0 * k.condition_number)
                                                              for k in knots])
    far = PlanResult("quintic", Status.SOLVED, "ok", knots=[replace(k, condition_number=1e3 * max(
        x.condition_number for x in knots)) for k in knots])
    assert plot.knot_measures({"a": result, "b": close}).axes[1].get_yscale() == "linear"
    ax_c = plot.knot_measures({"a": result, "b": far}).axes[1]
    assert ax_c.get_yscale() == "log" and "(log)" in ax_c.get_ylabel()


def test_all_figures_render(plan_and_sim, tmp_path):
    problem, result, sim = plan_and_sim
    figs = {"postures": plot.phase_postures(result, problem), "joints": plot.joint_trajectory(result),
            "tool_x": plot.tool_x(result, problem), "torque": plot.joint_torque(result, sim),
            "loci": plot.loci(problem, sim), "knots": plot.knot_measures({"r": result})}
    for name, fig in figs.items():
        out = save_figure(fig, tmp_path / f"{name}.png")
        assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 10_000


def test_plot_without_trajectory_is_an_error(plan_and_sim):
    _, result, _ = plan_and_sim
    empty = PlanResult("nlp", Status.UNREACHABLE, "path point 3 out of reach")
    with pytest.raises(DynshapeError, match="out of reach"):
        plot.joint_trajectory(empty)


def test_plot_module_never_imports_pyplot():
    code = ("import sys, numpy as np, pinocchio as pin, dynshape, dynshape.output.plot as p, dynshape.output.report\n"
            "r = dynshape.Robot.from_model(pin.buildSampleModelManipulator())\n"
            "p.arm(r, np.zeros(r.n)).savefig(sys.argv[1])\n"
            "assert 'matplotlib.pyplot' not in sys.modules\n")
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    proc = subprocess.run([sys.executable, "-c", code, "/dev/null"], capture_output=True, text=True,
                          timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
