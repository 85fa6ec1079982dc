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
from dynshape.planners.nlp.costs import (REFINE_TOL, RobustCost, refinement_error, robust_parts, robust_propagation,
                                        step_samples, time_weights)
from dynshape.planners.nlp.hermite import segment_maps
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
    return robust_parts(problem, traj, tr.t, kinematic) @ time_weights(tr.t)  # time-averaged parts, m^2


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


@pytest.mark.parametrize("substeps", [1, 3])
def test_gauss_newton_residuals_and_jacobian(paper, substeps):
    """The residuals' squares sum to the measure less its noise part, and their Jacobian is the
    derivative of the residuals up to the dropped dependence of the dry friction's linearization
    on the noise spread (measured 8e-5 relative on the paper task), with one or several steps per
    segment."""
    problem, traj = paper
    tr = Transcription(problem, 13, "mx")
    prop = robust_propagation(problem, tr.t, substeps=substeps)
    assert prop.substeps == substeps
    n = tr.n
    fn = prop.gauss_newton_function(segment_maps(tr.t, n, prop.fractions()), np.hstack([np.eye(n), np.zeros((n, 2 * n))]))
    Qm, Vm, Am = step_samples(tr, prop.fractions())
    w = time_weights(tr.t)
    Jr, r = fn(ca.reshape(tr.x, 3 * n, tr.K), ca.DM(tr.normals(tr.knot_tangents)), ca.DM(w))
    parts = prop.parts_function()(tr.Q, Qm, Vm, Am, ca.DM(tr.normals(tr.knot_tangents))) @ ca.DM(w)
    F = ca.Function("F", [tr.x], [r, Jr, ca.jacobian(r, tr.x), parts])
    x = tr.layout.pack(traj(tr.t, 0), traj(tr.t, 1), traj(tr.t, 2))
    rv, Jv, Jad, pv = (np.asarray(v) for v in F(x))
    assert float(rv.ravel() @ rv.ravel()) == pytest.approx(pv.sum() - pv[0, 0], rel=1e-9)
    assert np.linalg.norm(Jv - Jad) <= 1e-3 * np.linalg.norm(Jad)


def test_step_samples_are_the_pieces_values():
    """The sub-step samples are the trajectory's own values at the steps' midpoints, segment by
    segment, and the dense segment maps give the same numbers."""
    problem = ds.load_problem(PROBLEMS / "paper_3r_friction.toml")
    traj = ds.plan(problem, "quintic").trajectory
    tr = Transcription(problem, 13, "mx")
    fr = np.array([0.125, 0.375, 0.625, 0.875])
    x = tr.layout.pack(traj(tr.t, 0), traj(tr.t, 1), traj(tr.t, 2))
    samples = [np.asarray(ca.Function("f", [tr.x], [v])(x)) for v in step_samples(tr, fr)]
    maps = segment_maps(tr.t, tr.n, fr)
    X = x.reshape(tr.K, 3 * tr.n)
    for k in range(tr.K - 1):
        for i, f in enumerate(fr):
            u = maps[k, i] @ np.r_[X[k], X[k + 1]]
            for order in range(3):
                col = samples[order][:, 4 * k + i]
                np.testing.assert_allclose(col, u[order * tr.n:(order + 1) * tr.n], rtol=1e-12, atol=1e-12)
    # At fraction 0 a piece takes its first knot's data.
    start = segment_maps(tr.t, tr.n, np.array([0.0]))
    np.testing.assert_allclose(start[2, 0] @ np.r_[X[2], X[3]], X[2], rtol=0, atol=1e-12)


def test_refinement_error_sees_what_one_step_hides():
    """Open loop, the robust plan solved with one step per segment reads lower than its own
    motion; :func:`dynshape.plan` refines it to a measure within REFINE_TOL, and the refined plan's
    measure agrees with ds.predict (the measured error was 27 % at one step, under 3 % refined)."""
    problem = ds.load_problem(PROBLEMS / "paper_3r_small_noise.toml")
    paper = ds.plan(problem, "nlp", objective="paper", alignment="penalty", check_baseline=False)
    coarse = ds.plan(problem, "nlp", objective="robust", initial=paper, substeps=1, check_baseline=False)
    tr = Transcription(problem, None, "mx")
    assert refinement_error(problem, coarse.trajectory, tr.t, 1) > 0.1
    refined = ds.plan(problem, "nlp", objective="robust", initial=paper, check_baseline=False)
    steps = refined.info["robust_substeps"]
    assert steps > 1 and refined.info["refinement_error"] <= REFINE_TOL
    assert refinement_error(problem, refined.trajectory, tr.t, steps) <= REFINE_TOL
    # The measure refined further is the prediction's (the same linear loop on a fine grid).
    ms = robust_parts(problem, refined.trajectory, tr.t, substeps=4 * steps).sum(axis=0) @ time_weights(tr.t)
    assert np.sqrt(ms) == pytest.approx(ds.predict(problem, refined.trajectory).across_rms_m, rel=0.01)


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
