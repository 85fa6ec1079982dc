"""MuJoCo as an independent plant: ds.validate against the project's Monte Carlo, bad plants, the CLI.

The default tests run the paper arm for a handful of trials with the continuous controller (the
PD inside MuJoCo's integrator: a second or two); the agreement at a controller rate, with
friction, with model error and on a 6-joint cell is marked ``slow`` (``-m slow``, minutes).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

import dynshape as ds
from dynshape.cli import main
from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import TrialDraws, plant_parameters
from dynshape.task.problem import ModelUncertainty

from conftest import PROBLEMS, ROBOTS, one_error_line

mujoco = pytest.importorskip("mujoco")

from dynshape.evaluate.mujoco_plant import import_mujoco, load_plant  # noqa: E402
from dynshape.evaluate.validate import planning_urdf, validate  # noqa: E402


def _continuous(problem):
    return problem.with_changes(tracking=replace(problem.tracking, rate_hz=None, delay=0))


@pytest.fixture(scope="module")
def paper():
    problem = _continuous(ds.load_problem(PROBLEMS / "paper_3r_pd.toml"))
    return problem, ds.plan(problem, "quintic", check=False).trajectory


def _per_trial_rms(run) -> np.ndarray:
    return np.sqrt(np.mean(run.across ** 2, axis=1))


@pytest.mark.parametrize("cell, urdf", [("paper_3r_pd", "paper_3r"), ("ur5_seam", "ur5"), ("panda_seam", "panda")])
def test_planning_urdf_in_mujoco_is_the_planning_model(cell, urdf):
    problem = ds.load_problem(PROBLEMS / f"{cell}.toml")
    robot = problem.robot
    assert planning_urdf(problem) == (ROBOTS / f"{urdf}.urdf").resolve()
    plant = load_plant(robot, planning_urdf(problem), planning=True)
    m, d = plant.model, mujoco.MjData(plant.model)
    assert m.nv == robot.n  # the Panda's fingers are locked, not simulated
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = robot.mid_configuration() + 0.5 * rng.standard_normal(robot.n)
        v, a = rng.standard_normal(robot.n), rng.standard_normal(robot.n)
        d.qpos[plant.qpos_adr], d.qvel[plant.dof_adr], d.qacc[plant.dof_adr] = q, v, a
        mujoco.mj_inverse(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M[np.ix_(plant.dof_adr, plant.dof_adr)], robot.mass_matrix(q), atol=1e-12)
        np.testing.assert_allclose(d.qfrc_inverse[plant.dof_adr], robot.inverse_dynamics(q, v, a), atol=1e-11)
        np.testing.assert_allclose(d.site_xpos[plant.site][robot.rows], robot.position(q), atol=1e-12)
    assert np.all(m.dof_damping == 0) and np.all(m.dof_frictionloss == 0)
    # A trial's model error: link masses scaled, a payload at the TCP, as the project's plant has them.
    scale = 1.0 + 0.2 * rng.standard_normal(robot.n)
    draws = TrialDraws(np.zeros((1, robot.n)), np.zeros((1, robot.n)), scale[None], np.array([0.5]))
    pi = plant_parameters(robot, draws)[0]
    model = pin.Model(robot.model)
    for j in range(1, model.njoints):
        model.inertias[j] = pin.Inertia.FromDynamicParameters(pi[10 * (j - 1):10 * j])
    trial = plant.trial_model(None, None, scale, 0.5)
    d = mujoco.MjData(trial)
    d.qpos[plant.qpos_adr], d.qvel[plant.dof_adr], d.qacc[plant.dof_adr] = q, v, a
    mujoco.mj_inverse(trial, d)
    np.testing.assert_allclose(d.qfrc_inverse[plant.dof_adr], pin.rnea(model, model.createData(), q, v, a), atol=1e-11)


def test_white_noise_agrees_with_the_monte_carlo_trial_by_trial(paper):
    problem, traj = paper
    sim = ds.simulate(problem, traj, trials=3, seed=4)
    run = validate(problem, traj, trials=3, seed=4)
    assert run.backend.startswith("mujoco") and "continuous pd" in run.backend
    assert run.across.shape == sim.across.shape and run.positions.shape == sim.positions.shape
    # Same noise draws, same controller, same arm: the engines agree per trial, not just on average.
    np.testing.assert_allclose(_per_trial_rms(run), _per_trial_rms(sim), rtol=1e-3)
    assert abs(run.across_rms_m / sim.across_rms_m - 1) < 1e-3
    assert run.nominal_across_rms_m < 1e-6


def test_bad_plant_files_are_one_line_errors(paper, tmp_path):
    problem, _ = paper
    robot = problem.robot
    missing = tmp_path / "two_joints.xml"
    missing.write_text('<mujoco><worldbody><body name="a"><joint name="joint1"/><geom size="0.1" mass="1"/>'
                       '<body name="b"><joint name="joint3"/><geom size="0.1" mass="1"/></body></body>'
                       '</worldbody></mujoco>')
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody")
    bad_urdf = tmp_path / "broken.urdf"
    bad_urdf.write_text("<robot name='x'><link name=")
    for path, match in ((tmp_path / "none.xml", "plant file not found"), (missing, "joint 'joint2'"),
                        (broken, "MuJoCo cannot read it"), (bad_urdf, "cannot read URDF")):
        with pytest.raises(DynshapeError, match=match) as info:
            load_plant(robot, path)
        assert "\n" not in str(info.value)


def test_user_mjcf_plant_extra_joints_removed_and_own_friction_kept(paper, tmp_path):
    """A user's MJCF: matched by name, an extra joint (with an equality on it) and actuators removed."""
    problem, traj = paper
    spec = mujoco.MjSpec.from_file(str(ROBOTS / "paper_3r.urdf"))
    spec.compiler.fusestatic = False
    tip = spec.body("link3")
    finger = tip.add_body(name="finger", pos=[0.05, 0, 0])
    finger.add_joint(name="finger_joint", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1, 0, 0])
    finger.add_geom(size=[0.01, 0, 0], mass=0.01)
    eq = spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1="finger_joint")
    assert eq is not None
    spec.add_actuator(name="motor", target="joint1", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    path = tmp_path / "arm.xml"
    xml = spec.to_xml()
    assert xml.count('name="joint2"') == 1
    path.write_text(xml.replace('name="joint2"', 'name="joint2" damping="0.05"'))
    plant = load_plant(problem.robot, path)
    assert plant.model.nv == 3 and plant.model.nu == 3
    assert plant.damping.tolist() == [0.0, 0.05, 0.0]
    run = validate(problem, traj, plant=plant, trials=2, seed=0)
    assert np.isfinite(run.across_rms_m) and "arm.xml" in run.backend


def test_without_mujoco_a_one_line_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(DynshapeError, match=r"pip install 'dynshape\[mujoco\]'") as info:
        import_mujoco()
    assert "\n" not in str(info.value)


def test_cli_bad_plant_exits_2_with_one_line(capsys, tmp_path):
    code = main(["validate", str(PROBLEMS / "paper_3r_pd.toml"), "--planner", "quintic",
                 "--plant", str(tmp_path / "missing.xml"), "--out", str(tmp_path / "out")])
    assert code == 2
    assert "plant file not found" in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_cli_writes_the_simulate_report(capsys, tmp_path):
    problem = tmp_path / "paper.toml"
    text = (PROBLEMS / "paper_3r_pd.toml").read_text().replace("rate_hz = 1000", "")
    problem.write_text(text.replace('urdf = "robots/paper_3r.urdf"', f'urdf = "{ROBOTS / "paper_3r.urdf"}"'))
    out = tmp_path / "out"
    assert main(["validate", str(problem), "--planner", "quintic", "--trials", "2", "--compare",
                 "--no-figures", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "MuJoCo (2 trials)" in text and "MuJoCo / project 1.00" in text
    rec = json.loads((out / "result.json").read_text())
    assert rec["command"] == "validate" and rec["simulation"]["trials"] == 2
    assert rec["plant"].startswith("planning URDF") and rec["engine"].startswith("mujoco")
    ratio = rec["simulation"]["across_rms_m"] / rec["monte_carlo"]["across_rms_m"]
    assert abs(ratio - 1) < 1e-3


# --- agreement at a rate, with friction and model error, on 6 joints (slow) -----------------------

def _agree(problem, planner, trials, tol=0.10):
    traj = ds.plan(problem, planner, check=False).trajectory
    sim = ds.simulate(problem, traj, trials=trials, seed=0)
    run = validate(problem, traj, trials=trials, seed=0)
    ratio = run.across_rms_m / sim.across_rms_m
    assert abs(ratio - 1) < tol, (problem.name, run.across_rms_m, sim.across_rms_m)
    return sim, run


@pytest.mark.slow
@pytest.mark.parametrize("cell", ["paper_3r_pd", "paper_3r_friction", "ur5_seam", "ur5_seam_friction"])
def test_mujoco_and_monte_carlo_agree_at_the_controller_rate(cell):
    """White noise and friction, the shipped controller rates (1 kHz paper arm, 500 Hz UR5)."""
    problem = ds.load_problem(PROBLEMS / f"{cell}.toml")
    assert problem.tracking.rate_hz is not None
    sim, run = _agree(problem, "quintic", trials=8)
    assert "Hz" in run.backend


@pytest.mark.slow
def test_mujoco_and_monte_carlo_agree_with_model_error():
    problem = ds.load_problem(PROBLEMS / "paper_3r_pd.toml")
    problem = problem.with_changes(disturbance=replace(problem.disturbance, variance=np.full(3, 1e-2),
                                                       model=ModelUncertainty(mass=0.2, payload=0.5)))
    _agree(problem, "quintic", trials=8)


@pytest.mark.slow
def test_mujoco_and_monte_carlo_agree_with_a_computation_delay():
    problem = ds.load_problem(PROBLEMS / "paper_3r_pd.toml")
    problem = problem.with_changes(tracking=replace(problem.tracking, delay=2))
    _agree(problem, "quintic", trials=4, tol=0.02)
