"""Benchmarks: NLP build and solve time against the number of knots, the randomized baseline,
and the CasADi mirror's build and evaluation time.

Timing lives here, never in unit tests. Everything in one table is measured in one run, so
compare ratios (machines are shared and noisy).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from dynshape.measure.symbolic import symbolic_measure
from dynshape.model.robot import Robot
from dynshape.planners import plan as plan_raw
from dynshape.planners.nlp import DEFAULT_STARTS, NLPPlanner
from dynshape.task.options import NLP_STRUCTURE, NLP_WEIGHTS
from dynshape.task.problem import Problem

__all__ = ["bench_knots", "bench_symbolic", "loglog_slope"]


def loglog_slope(x, y) -> float:
    """Least-squares slope of ``log y`` against ``log x``."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    return float(np.polyfit(lx, ly, 1)[0])


def bench_knots(problem: Problem, knots=(40, 80, 160, 320), repeats: int = 3, seed: int = 0,
                nlp_options: dict | None = None) -> dict:
    """NLP build and solve time (median of ``repeats``) per knot count, and the randomized planner.

    Each repeat builds a fresh program (build time) and solves it once from the default
    multi-start initial guesses (solve time, Ipopt plus the initial guesses).
    """
    opts = {**problem.options("nlp"), **(nlp_options or {})}
    structure = {k: opts[k] for k in NLP_STRUCTURE if k in opts and k != "knots"}
    weights = {k: opts[k] for k in NLP_WEIGHTS if k in opts}
    starts = int(opts.get("starts", DEFAULT_STARTS))
    rows = []
    for K in knots:
        builds, solves, iters, ok = [], [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            nlp = NLPPlanner(problem, knots=int(K), **structure)
            builds.append(time.perf_counter() - t0)
            res = nlp.solve(seed=seed, starts=starts, **weights)
            solves.append(res.solve_time_s)
            iters.append(res.solver_iterations)
            ok.append(res.success)
        rows.append({"knots": int(K), "build_time_s": statistics.median(builds),
                     "solve_time_s": statistics.median(solves), "ipopt_iterations": int(np.median(iters)),
                     "success": all(ok)})
    rnd = []
    for _ in range(repeats):
        res = plan_raw(problem, planner="randomized", seed=seed)
        rnd.append(res.solve_time_s)
    out = {
        "problem": problem.name,
        "repeats": repeats,
        "starts": starts,
        "knots": [r["knots"] for r in rows],
        "build_time_s": [r["build_time_s"] for r in rows],
        "solve_time_s": [r["solve_time_s"] for r in rows],
        "ipopt_iterations": [r["ipopt_iterations"] for r in rows],
        "success": [r["success"] for r in rows],
        "randomized_time_s": statistics.median(rnd),
    }
    if len(rows) >= 2:
        out["solve_loglog_slope"] = loglog_slope(out["knots"], out["solve_time_s"])
        out["build_loglog_slope"] = loglog_slope(out["knots"], out["build_time_s"])
    return out


def bench_symbolic(robots: dict[str, Robot], evaluations: int = 2000, seed: int = 0) -> dict:
    """Build time of the CasADi mirror and of the symbolic measure, and per-call evaluation time.

    Evaluation is timed one call at a time (Python overhead included) and mapped over 1000
    postures in one call (what the planners do), against Pinocchio's numeric twin.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for name, robot in robots.items():
        fresh = Robot(robot.model, robot.frame, robot.task, name=robot.name)
        t0 = time.perf_counter()
        sym = fresh.symbolic
        build = time.perf_counter() - t0
        t0 = time.perf_counter()
        meas = symbolic_measure(fresh)
        build_measure = time.perf_counter() - t0
        q = rng.uniform(-1, 1, (evaluations, robot.n))
        row = {"n": robot.n, "build_mirror_s": build, "build_measure_s": build_measure}
        for fname in ("position", "jacobian", "mass_matrix", "inverse_dynamics", "forward_dynamics"):
            fn = getattr(sym, fname)
            args = [q[0]] * fn.n_in()
            t0 = time.perf_counter()
            for i in range(evaluations):
                args[0] = q[i]
                fn(*args)
            row[f"{fname}_call_us"] = 1e6 * (time.perf_counter() - t0) / evaluations
            mapped = fn.map(1000)
            margs = [q[:1000].T] * fn.n_in()
            t0 = time.perf_counter()
            mapped(*margs)
            row[f"{fname}_mapped_us"] = 1e6 * (time.perf_counter() - t0) / 1000
        num = fresh.inverse_dynamics
        z = np.zeros(robot.n)
        t0 = time.perf_counter()
        for i in range(evaluations):
            num(q[i], z, z)
        row["pinocchio_rnea_call_us"] = 1e6 * (time.perf_counter() - t0) / evaluations
        t0 = time.perf_counter()
        for i in range(evaluations):
            meas.gram(q[i])
        row["gram_call_us"] = 1e6 * (time.perf_counter() - t0) / evaluations
        out[name] = row
    return out
