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
from dynshape.measure.friction import CASADI_OPS, dry_friction
from dynshape.measure.propagated import PROPAGATED_PARTS
from dynshape.planners.nlp.aligned import default_objective
from dynshape.planners.nlp.costs import RobustCost, robust_function, robust_propagation, sample_map, time_weights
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
    explicit = _with(arc, friction=fr)
    explicit = explicit.with_changes(planner={**explicit.planner, "nlp": {"objective": "covariance"}})
    assert default_objective(explicit) == "covariance"  # an explicit objective still wins
    for cell in ("paper_3r_friction", "ur5_seam_friction", "panda_seam_friction"):  # the shipped friction cells
        problem = ds.load_problem(PROBLEMS / f"{cell}.toml")
        assert "objective" not in problem.options("nlp") and default_objective(problem) == "robust"
        assert default_planners(problem)[:2] == ("nlp", "nlp:covariance")


def test_open_loop_noise_only_is_allowed():
    problem = ds.load_problem(PROBLEMS / "paper_3r_small_noise.toml")
    assert not problem.tracking.closed_loop
    traj = ds.plan(problem, "quintic", check=False).trajectory
    ours = _parts(problem, traj)
    assert np.all(ours[1:] == 0.0)
    assert ours[0] == pytest.approx(ds.predict(problem, traj).across_rms_m ** 2, rel=0.02)


def test_gauss_newton_residuals_and_jacobian(paper):
    """The residuals' squares sum to the measure less its noise part, and their Jacobian is the
    derivative of the residuals up to the dropped dependence of the dry friction's linearization
    on the noise spread (measured 8e-5 relative on the paper task)."""
    problem, traj = paper
    tr = Transcription(problem, 13, "mx")
    prop = robust_propagation(problem, tr.t)
    fn = prop.gauss_newton_function()
    Qm, Vm, Am = tr.interior(0.5)
    w = time_weights(tr.t)
    Jr, r = fn(tr.Q, Qm, Vm, Am, ca.DM(tr.normals(tr.knot_tangents)), ca.DM(w))
    parts = prop.parts_function()(tr.Q, Qm, Vm, Am, ca.DM(tr.normals(tr.knot_tangents))) @ ca.DM(w)
    F = ca.Function("F", [tr.x], [r, ca.mtimes(Jr, sample_map(tr, 0.5)), ca.jacobian(r, tr.x), parts])
    x = tr.layout.pack(traj(tr.t, 0), traj(tr.t, 1), traj(tr.t, 2))
    rv, Jv, Jad, pv = (np.asarray(v) for v in F(x))
    assert float(rv.ravel() @ rv.ravel()) == pytest.approx(pv.sum() - pv[0, 0], rel=1e-9)
    assert np.linalg.norm(Jv - Jad) <= 1e-3 * np.linalg.norm(Jad)


def test_large_arm_gets_the_gauss_newton_matrix():
    """A 6-joint arm's robust program: no limited-memory approximation, a PSD cost Hessian given."""
    problem = ds.load_problem(PROBLEMS / "ur5_seam_friction.toml")
    tr = Transcription(problem, 10, "mx")
    term = RobustCost()
    assert "ipopt.hessian_approximation" not in term.solver_options(tr, "structured")
    assert term.solver_options(tr, "auto")["ipopt.hessian_approximation"] == "limited-memory"
    H = term.gauss_newton(tr)
    assert H.shape == (tr.layout.size, tr.layout.size)
    traj = ds.plan(problem, "quintic", check=False).trajectory
    x = tr.layout.pack(traj(tr.t, 0), traj(tr.t, 1), traj(tr.t, 2))
    Hv = np.asarray(ca.Function("H", [tr.x], [H])(x))
    assert np.allclose(Hv, Hv.T) and np.linalg.eigvalsh(Hv)[0] > -1e-9 * np.abs(Hv).max()
    small = Transcription(ds.load_problem(PROBLEMS / "paper_3r_friction.toml"), 10, "mx")
    assert term.gauss_newton(small) is None  # a 3-joint arm keeps the exact Hessian


def test_dry_friction_is_one_formula_for_both_backends():
    rng = np.random.default_rng(1)
    qd, qdd, sigma, minv = rng.standard_normal(4) * [0.05, 1.0, 0.01, 0.0]
    minv = 2.0
    sigma = abs(sigma) + 1e-3
    ref = dry_friction(np.array([qd]), np.array([qdd]), np.array([sigma]), np.array([minv]), 1.5, np.array([0.7]), 0.1)
    v, a, s_, mi = (ca.SX.sym(k) for k in "vasm")
    sym = ca.Function("f", [v, a, s_, mi], list(dry_friction(v, a, s_, mi, 1.5, 0.7, 0.1, CASADI_OPS)))
    got = [float(g) for g in sym(qd, qdd, sigma, minv)]
    assert got == pytest.approx([float(ref[0][0]), float(ref[1][0])], rel=1e-12)
    # A joint without dry friction (numeric only): its sign and no slope.
    shape, slope = dry_friction(np.array([-0.2, 0.001]), np.zeros(2), np.zeros(2), np.ones(2), np.ones(2), np.array([0.0, 1.0]))
    assert shape[0] == -1.0 and slope[0] == 0.0 and slope[1] > 0.0  # the second joint is held
