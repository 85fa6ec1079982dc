"""The robust objective: the across mean square of every disturbance propagated along the plan.

Its value is checked against ds.predict on the same trajectory: the program propagates one
implicit-midpoint step per segment of its knot grid (36 segments on the paper task) and averages
over the knots by the trapezoid rule; ds.predict takes RK4 steps of the noise period (1 ms) and
averages over them. Both are second-order schemes of the same linear system, with the same
statistically linearized dry friction (up to its floor), so they differ by the grid's O(h^2)
error: measured 0.03-0.3% on the paper task; the tests allow 2%.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

import dynshape as ds
from dynshape.measure.propagated import PROPAGATED_PARTS
from dynshape.planners.nlp.aligned import default_objective
from dynshape.planners.nlp.costs import RobustCost, robust_function, time_weights
from dynshape.planners.nlp.transcription import Transcription
from dynshape.studies.comparison import default_planners
from dynshape.task.options import check_options
from dynshape.task.problem import Friction, ModelUncertainty

from conftest import PROBLEMS


@pytest.fixture(scope="module")
def paper():
    problem = ds.load_problem(PROBLEMS / "paper_3r_friction.toml")
    return problem, ds.plan(problem, "quintic", check=False).trajectory


def _with(problem, **changes):
    return problem.with_changes(disturbance=replace(problem.disturbance, **changes))


def _parts(problem, traj, knots=None, kinematic=False):
    tr = Transcription(problem, knots, "mx")
    fn = robust_function(problem, tr.t, kinematic)
    tm = 0.5 * (tr.t[:-1] + tr.t[1:])
    parts = np.asarray(fn(traj(tr.t, 0).T, traj(tm, 0).T, traj(tm, 1).T, traj(tm, 2).T,
                          tr.normals(tr.knot_tangents)))
    return parts @ time_weights(tr.t)  # time-averaged parts, m^2


@pytest.mark.parametrize("case", ["noise", "friction", "model"])
def test_value_is_the_predicted_time_averaged_mean_square(paper, case):
    problem, traj = paper
    # Where the two mechanisms coincide: ds.predict follows the dry friction's stick and slip and
    # each coefficient's own nonlinearity (a drawn viscous coefficient also changes the loop's
    # damping), the objective linearizes about the reference; with small viscous and model
    # errors both are the same linear loop.
    n = problem.robot.n
    viscous = _with(problem, friction=Friction(0.1 * problem.disturbance.friction.viscous, np.zeros((n, 2))))
    if case == "noise":
        problem = _with(problem, friction=None)
    elif case == "friction":
        problem = viscous
    elif case == "model":
        problem = _with(viscous, model=ModelUncertainty(mass=0.02, payload=0.05))
    ours = _parts(problem, traj)
    # The propagation is continuous (no zero-order hold): compared with the continuous prediction.
    pred = ds.predict(problem, traj, tracking=replace(problem.tracking, rate_hz=None))
    assert ours.sum() == pytest.approx(pred.across_rms_m ** 2, rel=0.02)
    if case == "noise":
        assert pred.across_parts is None and np.all(ours[1:] == 0.0)
        return
    predicted = {k: float(np.mean(v)) for k, v in pred.across_parts.items()}
    for name, value in zip(PROPAGATED_PARTS, ours):
        if name == "cross":
            continue
        assert value == pytest.approx(predicted[name], rel=0.03, abs=1e-4 * ours.sum()), name
    assert (ours[3] > 0) == (case == "model")


def test_kinematic_bias_matches_the_monte_carlo_where_first_order_fails(paper):
    """A fixed viscous coefficient, no noise: the plant is the linear loop up to the tool's
    kinematics, so the kinematic bias must match the simulation where the Jacobian's does not."""
    problem, _ = paper
    problem = problem.with_changes(tracking=replace(problem.tracking, rate_hz=None))
    traj = ds.plan(problem, "nlp", objective="covariance", check=False).trajectory
    n = problem.robot.n
    fixed = _with(problem, friction=Friction(np.tile([0.5, 0.5], (n, 1)), np.zeros((n, 2))), variance=1e-12)
    mc = ds.simulate(fixed, traj, trials=1, seed=0).across_rms_m
    first, kinematic = (float(np.sqrt(_parts(fixed, traj, kinematic=k).sum())) for k in (False, True))
    assert kinematic == pytest.approx(mc, rel=0.03)
    assert abs(first - mc) > 0.3 * mc


def test_gradient_matches_finite_differences(paper):
    problem, traj = paper
    tr = Transcription(problem, 13, "mx")
    f = RobustCost().expression(tr)
    F = ca.Function("f", [tr.x], [f, ca.gradient(f, tr.x)])
    x = tr.layout.pack(traj(tr.t, 0), traj(tr.t, 1), traj(tr.t, 2))
    f0, g = (np.asarray(v).ravel() for v in F(x))
    rng = np.random.default_rng(3)
    for _ in range(3):
        d = rng.standard_normal(x.size)
        d /= np.linalg.norm(d)
        eps = 1e-5
        fd = (float(F(x + eps * d)[0]) - float(F(x - eps * d)[0])) / (2 * eps)
        assert fd == pytest.approx(float(g @ d), rel=1e-5, abs=1e-9 * float(f0[0]))


def test_robust_plan_is_feasible_and_not_worse_than_its_start(tmp_path):
    text = (PROBLEMS / "paper_3r_friction.toml").read_text()
    text = text.replace('urdf = "robots/', f'urdf = "{PROBLEMS}/robots/').replace("points = 10", "points = 3")
    path = tmp_path / "small.toml"
    path.write_text(text)
    problem = ds.load_problem(path)
    res = ds.plan(problem, "nlp", objective="robust", max_iter=40, check=True)
    assert res.success, res.message
    terms = res.info["terms"]
    assert terms["robust"] <= res.info["scales"]["robust"] * (1 + 1e-9)  # the start's value is the scale
    value = float(np.sqrt(_parts(problem, res.trajectory, kinematic=True).sum()))
    assert value ** 2 == pytest.approx(terms["robust"], rel=1e-6)  # the program evaluates the same measure


def test_option_and_default():
    assert check_options("nlp", {"objective": "robust"}) == {"objective": "robust"}
    with pytest.raises(ds.ProblemError, match="objective"):
        check_options("nlp", {"objective": "robustt"})
    arc = ds.load_problem(PROBLEMS / "planar_4r_arc.toml")
    assert "objective" not in arc.options("nlp") and default_objective(arc) != "robust"
    n = arc.robot.n
    fr = Friction(np.tile([0.0, 0.5], (n, 1)), np.tile([0.0, 1.0], (n, 1)))
    assert default_objective(_with(arc, friction=fr)) == "robust"
    assert default_objective(_with(arc, model=ModelUncertainty(mass=0.1))) == "robust"
    assert default_planners(_with(arc, friction=fr))[:2] == ("nlp", "nlp:covariance" if arc.tracking.closed_loop
                                                              else "nlp:paper")
    ur5 = ds.load_problem(PROBLEMS / "ur5_seam_friction.toml")
    assert ur5.options("nlp")["objective"] == "covariance"  # an explicit objective still wins
    assert default_objective(ur5) == "covariance"
    assert default_planners(ur5)[:2] == ("nlp:robust", "nlp:covariance")


def test_open_loop_noise_only_is_allowed():
    problem = ds.load_problem(PROBLEMS / "paper_3r_small_noise.toml")
    assert not problem.tracking.closed_loop
    traj = ds.plan(problem, "quintic", check=False).trajectory
    ours = _parts(problem, traj)
    assert np.all(ours[1:] == 0.0)
    assert ours[0] == pytest.approx(ds.predict(problem, traj).across_rms_m ** 2, rel=0.02)
