"""The NLP's structured derivatives: per-knot covariance value, gradient and Hessian against CasADi's AD.

The covariance objective's separable form (:mod:`dynshape.measure.closed_loop_derivatives`,
:mod:`dynshape.planners.nlp.derivatives`) must give Ipopt exactly what CasADi's automatic
derivatives of the reference expression (the reduced Lyapunov solve) give.
"""

from __future__ import annotations

import os
import tomllib
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest

import dynshape
from dynshape import Tracking
from dynshape.cache import compiler
from dynshape.measure.closed_loop import stationary_covariance_function
from dynshape.measure.closed_loop_derivatives import across_variance_functions
from dynshape.measure.numeric import normal_basis
from dynshape.planners.nlp.program import NLPPlanner
from dynshape.task import problem_from_dict

from conftest import PROBLEMS, ROBOTS

ARMS = {"panda": ("panda.urdf", "panda_hand_tcp", "xyz"), "arm7": ("arm7.urdf", None, None),
        "ur5": ("ur5.urdf", "tool0", "xyz")}


@lru_cache(maxsize=None)
def _robot(name: str) -> dynshape.Robot:
    urdf, frame, task = ARMS[name]
    return dynshape.Robot.from_urdf(ROBOTS / urdf, frame=frame, task=task)


def _reference(robot, kind: str, kp, kd, s):
    """``(q, nb) -> (f, g, H)`` by ``ca.hessian`` of the reference expression (MX, lapacklu)."""
    F = stationary_covariance_function(robot, kind, "lapacklu")
    q, nb = ca.MX.sym("q", robot.n), ca.MX.sym("nb", robot.m, max(robot.m - 1, 1))
    J = robot.symbolic.jacobian(q)
    X = F(q, ca.DM(kp), ca.DM(kd), ca.DM(s))[1]
    f = ca.trace(nb.T @ J @ X @ J.T @ nb)
    H, g = ca.hessian(f, q)
    return ca.Function("reference", [q, nb], [f, g, H])


def _stable_postures(robot, law, count: int, seed: int):
    """Random postures where the closed loop is stable (gravity softer than the gains)."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.sampling_range()
    out = []
    for q in rng.uniform(lo, hi, (10 * count, robot.n)):
        try:
            dynshape.measure.closed_loop.stationary_covariance(robot, q, law, np.ones(robot.n))
        except dynshape.errors.DynshapeError:
            continue
        out.append(q)
        if len(out) == count:
            break
    assert len(out) == count
    return out


@pytest.mark.parametrize("arm, tracking", [("panda", Tracking("pd", 10.0)),
                                           ("panda", Tracking("computed-torque", 10.0)),
                                           ("arm7", Tracking("pd", 20.0)),
                                           ("ur5", Tracking("pd", 10.0)),
                                           ("ur5", Tracking("computed-torque", 15.0))])
@pytest.mark.parametrize("linsol", ["qr", "lapacklu"])
def test_per_knot_derivatives_match_casadi_ad(arm, tracking, linsol):
    robot = _robot(arm)
    law = tracking.law(robot)
    s = np.full(robot.n, 1e-4 * 1e-3)
    fns = across_variance_functions(robot, law.kind, linsol)
    ref = _reference(robot, law.kind, law.kp, law.kd, s)
    rng = np.random.default_rng(3)
    for q in _stable_postures(robot, law, 3, seed=1):
        t = rng.normal(size=robot.m)
        nb = normal_basis(t / np.linalg.norm(t))
        f0, g0, H0 = (np.asarray(v) for v in ref(q, nb))
        f0 = f0.item()
        args = [q, nb, law.kp, law.kd, s]
        f1 = np.asarray(fns.value(*args)).item()
        f2, g2 = (np.asarray(v) for v in fns.gradient(*args))
        f3, g3, H3 = (np.asarray(v) for v in fns.hessian(*args))
        for f in (f1, f2.item(), f3.item()):
            assert f == pytest.approx(f0, rel=1e-10)
        for g in (g2, g3):
            np.testing.assert_allclose(g, g0, rtol=1e-8, atol=1e-8 * np.abs(g0).max())
        np.testing.assert_allclose(H3, H0, rtol=1e-8, atol=1e-8 * np.abs(H0).max())
        np.testing.assert_array_equal(H3, H3.T)


@lru_cache(maxsize=None)
def _short(arm: str):
    """The shipped seam of ``arm`` made small: 4 path points, 0.5 s (UR5: the covariance objective
    under PD tracking) or 0.6 s (Panda: a held tool axis, the orientation rows)."""
    data = tomllib.loads((PROBLEMS / f"{arm}_seam.toml").read_text())
    data["timing"]["duration"] = {"ur5": 0.5, "panda": 0.6}[arm]
    data["path"]["points"] = 4
    return problem_from_dict(data, base_dir=PROBLEMS, name=f"{arm}_seam_small")


@lru_cache(maxsize=None)
def _programs(knots: int = 12, arm: str = "ur5"):
    problem = _short(arm)
    return {mode: NLPPlanner(problem, knots=knots, objective="covariance", graph="mx", cache=False,
                             derivatives=mode) for mode in ("structured", "auto")}


def test_structured_oracle_equals_automatic_oracle():
    """Ipopt's f, grad_f and the Lagrangian's Hessian agree between the two programs at a random point."""
    progs = _programs()
    st, au = progs["structured"], progs["auto"]
    assert "hess_lag" in st.parts.oracle_options and not au.parts.oracle_options
    rng = np.random.default_rng(0)
    x0 = st.initial_guesses(None, 1, 0)[0]
    x = x0 + 1e-3 * rng.normal(size=x0.size)
    p = st.tr.parameter_values(dict(zip(dynshape.task.options.NLP_WEIGHTS, rng.uniform(0.5, 2.0, 8))),
                               st.scale_values(x0))
    lam_f, lam_g = 0.7, rng.normal(size=st.rows.size)
    out = {}
    for mode, prog in progs.items():
        f = float(prog.solver.get_function("nlp_f")(x, p)[0])
        fg, grad = prog.solver.get_function("nlp_grad_f")(x, p)
        H = prog.solver.get_function("nlp_hess_l")(x, p, lam_f, lam_g)
        out[mode] = (f, float(fg), np.asarray(grad).ravel(), ca.triu(H).full())
    (fs, fgs, gs, Hs), (fa, fga, ga, Ha) = out["structured"], out["auto"]
    assert fs == pytest.approx(fa, rel=1e-10) and fgs == pytest.approx(fga, rel=1e-10)
    np.testing.assert_allclose(gs, ga, rtol=1e-8, atol=1e-8 * np.abs(ga).max())
    np.testing.assert_allclose(Hs, Ha, rtol=1e-8, atol=1e-8 * np.abs(Ha).max())


@pytest.mark.parametrize("arm", ["ur5", "panda"])
def test_per_knot_constraint_hessian_equals_casadi_hessian(arm):
    """The Lagrangian Hessian with per-knot constraint Hessians (path, orientation, torques at knots
    and midpoints) equals CasADi's over the whole graph, and the rows it covers left CasADi's part."""
    from dynshape.planners.nlp import derivatives
    st, au = _programs(12, arm)["structured"], _programs(12, arm)["auto"]
    labels = {b.label for b in st.rows.blocks if b.local is not None}
    assert {"path position", "path acceleration", "torque limit", "orientation"} <= labels
    assert any(b.local is not None and b.interior for b in st.rows.blocks)
    rng = np.random.default_rng(1)
    x = st.initial_guesses(None, 1, 0)[0] + 1e-2 * rng.normal(size=st.tr.layout.size)
    p = st.tr.parameter_values(dynshape.planners.nlp.program.DEFAULT_WEIGHTS, st.scale_values(x))
    for lam_f in (0.0, 1.3):
        lam_g = rng.normal(size=st.rows.size)
        Hs = ca.triu(st.solver.get_function("nlp_hess_l")(x, p, lam_f, lam_g)).full()
        Ha = ca.triu(au.solver.get_function("nlp_hess_l")(x, p, lam_f, lam_g)).full()
        np.testing.assert_allclose(Hs, Ha, rtol=1e-8, atol=1e-8 * np.abs(Ha).max())
    hess = derivatives.oracle_functions(st.tr, derivatives.build_cost(st.tr, st.costs), st.parts.nlp["g"], st.rows)
    rest = [f for f in hess["hess_lag"].find_functions() if f.name() == "nlp_rest_hess"]
    assert rest and rest[0].size_in(3)[0] < st.rows.size  # lam:g of the rows left to CasADi


@pytest.mark.parametrize("arm", ["ur5", "panda"])
def test_per_point_constraint_jacobian_equals_casadi_jacobian(arm):
    """``nlp_jac_g`` with per-point Jacobians of the local rows (``jac_g`` option) has CasADi's
    signature, names and sparsity and equals CasADi's Jacobian of the whole ``g`` at random points."""
    st, au = _programs(12, arm)["structured"], _programs(12, arm)["auto"]
    assert "jac_g" in st.parts.oracle_options and "jac_g" not in au.parts.oracle_options
    js, ja = st.solver.get_function("nlp_jac_g"), au.solver.get_function("nlp_jac_g")
    assert js.find_functions() and any(f.name() == "local_jac" for f in js.find_functions())
    assert js.name_in() == ja.name_in() == ["x", "p"] and js.name_out() == ja.name_out() == ["g", "jac_g_x"]
    assert js.sparsity_out(1) == ja.sparsity_out(1)
    rng = np.random.default_rng(2)
    for scale in (1e-2, 1e-1):
        x = st.initial_guesses(None, 1, 0)[0] + scale * rng.normal(size=st.tr.layout.size)
        p = st.tr.parameter_values(dynshape.planners.nlp.program.DEFAULT_WEIGHTS, st.scale_values(x))
        (gs, Js), (ga, Ja) = js(x, p), ja(x, p)
        np.testing.assert_array_equal(np.asarray(gs), np.asarray(ga))
        Js, Ja = np.asarray(Js.nonzeros()), np.asarray(Ja.nonzeros())
        np.testing.assert_allclose(Js, Ja, rtol=1e-10, atol=1e-10 * np.abs(Ja).max())


def test_sx_programs_keep_casadis_constraint_hessian():
    """``graph="sx"`` (the planar paper task): no per-knot constraint Hessians, CasADi's own oracle."""
    from dynshape.planners.nlp import derivatives
    prog = NLPPlanner(dynshape.load_problem(PROBLEMS / "paper_3r.toml"), knots=10, graph="sx", cache=False)
    parts = derivatives.build_cost(prog.tr, prog.costs, prog.derivatives)
    assert derivatives.oracle_functions(prog.tr, parts, prog.parts.nlp["g"], prog.rows) == {}
    assert not prog.parts.oracle_options


def test_structured_and_automatic_derivatives_reach_the_same_optimum():
    progs = _programs()
    res = {mode: prog.solve(starts=1) for mode, prog in progs.items()}
    for mode, r in res.items():
        assert r.success, (mode, r.message)
    cs, ca_ = res["structured"].info["cost"], res["auto"].info["cost"]
    assert cs == pytest.approx(ca_, rel=1e-6)
    qs, qa = res["structured"].knot_q, res["auto"].knot_q
    np.testing.assert_allclose(qs, qa, atol=1e-5)


def test_derivatives_option_is_checked():
    with pytest.raises(dynshape.errors.ProblemError, match="derivatives"):
        NLPPlanner(_short("ur5"), knots=4, objective="covariance", derivatives="finite")


def _planar_programs(knots: int = 12):
    """The paper arm's covariance programs (PD tracking): small enough to be compiled whole."""
    problem = dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml")
    return {mode: NLPPlanner(problem, knots=knots, objective="covariance", graph="mx", cache=False,
                             derivatives=mode) for mode in ("structured", "auto")}


def test_structured_program_generates_code(tmp_path):
    """The compiled-program path: the structured oracle functions (``"qr"`` solves) generate
    self-contained C (no LAPACK), and an automatic program is another cache entry. (A 6-7 joint
    program has kernels instead: tests/test_kernels.py.)"""
    progs = _planar_programs()
    prog = progs["structured"]
    assert not prog.tr.kernels
    cg = ca.CodeGenerator("program.c", {"with_header": False})
    for name in ("nlp_f", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l"):
        cg.add(prog.solver.get_function(name))
    cg.generate(str(tmp_path) + os.sep)
    source = (tmp_path / "program.c").read_text()
    assert "casadi_qr" in source and "lapack" not in source.lower()
    assert "local_jac" in source  # the per-point constraint Jacobian
    assert progs["structured"].key != progs["auto"].key  # never one cache entry for both


@pytest.mark.skipif(not os.environ.get("DYNSHAPE_TEST_COMPILE") or compiler() is None,
                    reason="compiles a program (minutes); set DYNSHAPE_TEST_COMPILE=1")
def test_compiled_structured_program_solves_as_built(tmp_path, monkeypatch):
    from dynshape import cache
    monkeypatch.setenv("DYNSHAPE_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cache.compiled, "COMPILE_FLAGS", ("-O0",))
    problem = dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml")
    built = NLPPlanner(problem, knots=12, objective="covariance", graph="mx")
    built.compile()
    loaded = NLPPlanner(problem, knots=12, objective="covariance", graph="mx")
    assert loaded.source == "cache"
    rb, rl = built.solve(starts=1), loaded.solve(starts=1)
    assert rb.success and rl.success
    assert rl.info["cost"] == pytest.approx(rb.info["cost"], rel=1e-8)
    np.testing.assert_allclose(rl.knot_q, rb.knot_q, atol=1e-7)
