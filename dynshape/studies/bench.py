"""Benchmarks: NLP build and solve time against the number of knots, the randomized baseline,
the CasADi mirror's build and evaluation time, and the end-to-end plan in fresh processes.

Timing lives here, never in unit tests. Everything in one table is measured in one run, so
compare ratios (machines are shared and noisy).

:func:`bench_end_to_end` is what a user waits for: ``dynshape.plan(problem, "nlp")`` in a fresh
process (``sys.executable -c ...``) with a cold disk cache (an empty ``DYNSHAPE_CACHE_DIR``: the
program is built, the randomized baseline computed) and with a warm one (the program compiled
and the baseline cached by earlier processes), against ``plan(problem, "randomized")`` with
another seed in a fresh process; plus the warm re-solve after a weight change in this process.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace as dataclasses_replace
from pathlib import Path

import numpy as np

from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.model.robot import Robot
from dynshape.planners import run_planner
from dynshape.planners.nlp import DEFAULT_STARTS, NLPPlanner
from dynshape.task.options import NLP_STRUCTURE, NLP_WEIGHTS
from dynshape.task.problem import Problem

__all__ = ["bench_knots", "bench_kernels", "bench_symbolic", "bench_end_to_end", "bench_resolve", "loglog_slope"]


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
            nlp = NLPPlanner(problem, knots=int(K), cache=False, **structure)  # a build, not a load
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
        res = run_planner(problem, planner="randomized", seed=seed)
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


def build_times(robot: Robot) -> tuple[float, float]:
    """Seconds to build ``robot``'s whole CasADi mirror and then its symbolic measure.

    ``robot`` should be fresh (its mirror not yet built): both are cached on the robot.
    """
    t0 = time.perf_counter()
    robot.symbolic.build_all()
    mirror = time.perf_counter() - t0
    t0 = time.perf_counter()
    symbolic_measure(robot)
    return mirror, time.perf_counter() - t0


def bench_symbolic(robots: dict[str, Robot], evaluations: int = 2000, seed: int = 0) -> dict:
    """Build time of the CasADi mirror and of the symbolic measure, and per-call evaluation time.

    Evaluation is timed one call at a time (Python overhead included) and mapped over 1000
    postures in one call (what the planners do), against Pinocchio's numeric twin.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for name, robot in robots.items():
        fresh = Robot(robot.model, robot.frame, robot.task, name=robot.name)
        build, build_measure = build_times(fresh)
        sym, meas = fresh.symbolic, symbolic_measure(fresh)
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


# One plan in a fresh process: prints one JSON line (times in s).
_FRESH = """
import json, sys, time
t0 = time.perf_counter()
import dynshape
from dynshape.evaluate import post_check
t_import = time.perf_counter() - t0
path, planner, seed, options = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
budget = json.loads(sys.argv[5]) if len(sys.argv) > 5 else None
problem = dynshape.load_problem(path)
t0 = time.perf_counter()
result = dynshape.plan(problem, planner=planner, seed=seed, baseline_budget_s=budget, **options)
wall = time.perf_counter() - t0
t0 = time.perf_counter()
post_check(problem, result)
check = time.perf_counter() - t0
base = (result.check.baseline or {}) if result.check is not None else {}
print(json.dumps({"plan_s": wall, "import_s": t_import, "build_s": result.build_time_s,
                  "solve_s": result.solve_time_s, "check_s": check, "success": result.success,
                  "program": getattr(result, "program_source", ""), "baseline": base.get("source", ""),
                  "iterations": result.solver_iterations, "min_condition_number": result.min_condition_number,
                  "key": getattr(getattr(result, "warm_start", None), "program", ""),
                  "max_deviation_deg": result.max_deviation_deg}))
"""

# Compile the program in a fresh process (as a background compile would), timed.
_COMPILE = """
import json, sys, time
import dynshape
from dynshape.planners.nlp import get_planner
from dynshape.planners.nlp.planner import structure_of
problem = dynshape.load_problem(sys.argv[1])
t0 = time.perf_counter()
nlp = get_planner(problem, **structure_of(problem, json.loads(sys.argv[2])))
print(json.dumps({"compile_s": time.perf_counter() - t0, "done": nlp.compile_scheduled, "key": nlp.key}))
"""


def _fresh(code: str, args: list[str], cache_root: Path, compile_policy: str = "never") -> dict:
    env = {**os.environ, "DYNSHAPE_CACHE_DIR": str(cache_root), "DYNSHAPE_COMPILE": compile_policy,
           "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True,
                         cwd=str(cache_root), timeout=1800)
    if out.returncode != 0:
        lines = (out.stderr or out.stdout).strip().splitlines()[-3:]
        raise RuntimeError(f"benchmark process failed: {' / '.join(lines)}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# Build and solve one program in a fresh process: prints one JSON line (times in s).
_KNOTS = """
import json, sys, time
import dynshape
from dynshape.planners.nlp import NLPPlanner
from dynshape.planners.nlp.planner import structure_of
problem = dynshape.load_problem(sys.argv[1])
structure = {**structure_of(problem, json.loads(sys.argv[3])), "knots": int(sys.argv[2])}
t0 = time.perf_counter()
nlp = NLPPlanner(problem, cache=False, **structure)
build = time.perf_counter() - t0
res = nlp.solve(seed=0)
print(json.dumps({"build_s": build, "solve_s": res.solve_time_s, "iterations": res.solver_iterations,
                  "success": res.success, "objective_value": res.objective, "kernels": nlp.tr.kernels,
                  "objective": nlp.objective}))
"""


def bench_kernels(problem_path: str | os.PathLike, knots=(40, 100), repeats: int = 3,
                  structure: dict | None = None) -> dict:
    """Build and solve time with the per-point functions in CasADi's virtual machine and compiled
    (:mod:`dynshape.cache.kernels`), each in fresh processes, interleaved; medians per knot count,
    and every solve time with the least of the compiled ones.
    The program is the one ``plan`` builds for the problem (its ``[planner.nlp]`` and ``structure``;
    ``objective``: its cost) at every knot count.

    One process with ``DYNSHAPE_COMPILE=sync`` compiles the kernels first (``compile_s``, that
    process's wall time with its build and solve: about what a background compile costs, once per
    robot, tool and controller); the timed ones never compile. ``kernels``: whether the program
    has kernels at all (:attr:`~dynshape.planners.nlp.transcription.Transcription.kernels`).
    ``same_objective``: both variants reached the same optimum to the last bit.
    """
    path = str(Path(problem_path).resolve())
    options = json.dumps(structure or {})
    root = Path(tempfile.mkdtemp(prefix="dynshape-bench-kernels-"))
    try:
        vm_root, kernel_root = root / "vm", root / "kernels"
        vm_root.mkdir(mode=0o700)  # private, or the cache would not load compiled code from them
        kernel_root.mkdir(mode=0o700)
        t0 = time.perf_counter()
        first = _fresh(_KNOTS, [path, str(knots[0]), options], kernel_root, compile_policy="sync")
        compile_s = time.perf_counter() - t0
        rows = []
        for K in knots:
            vm, fast = [], []
            for _ in range(repeats):
                vm.append(_fresh(_KNOTS, [path, str(K), options], vm_root))
                fast.append(_fresh(_KNOTS, [path, str(K), options], kernel_root))
            a, b = _median_record(vm), _median_record(fast)
            rows.append({"knots": int(K), "vm_build_s": a["build_s"], "vm_solve_s": a["solve_s"],
                         "kernels_build_s": b["build_s"], "kernels_solve_s": b["solve_s"],
                         "iterations": [a["iterations"], b["iterations"]],
                         "success": a["success"] and b["success"],
                         "same_objective": all(r["objective_value"] == vm[0]["objective_value"] for r in vm + fast),
                         "solve_ratio": b["solve_s"] / a["solve_s"],
                         # A shared machine's load moves single runs by +-30 %: every sample, and
                         # the least (the run the load disturbed least).
                         "vm_solve_samples_s": [r["solve_s"] for r in vm],
                         "kernels_solve_samples_s": [r["solve_s"] for r in fast],
                         "kernels_solve_min_s": min(r["solve_s"] for r in fast)})
        return {"problem": path, "repeats": repeats, "kernels": first["kernels"], "objective": first["objective"],
                "compile_s": compile_s, "rows": rows}
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _median_record(records: list[dict]) -> dict:
    """Median of every time (``*_s``) over the records, the other fields of the first."""
    out = dict(records[0])
    for key in records[0]:
        if key.endswith("_s"):
            out[key] = statistics.median(r[key] for r in records)
    out["repeats"] = len(records)
    return out


def bench_end_to_end(problem_path: str | os.PathLike, repeats: int = 3, seed: int = 0, other_seed: int = 1,
                     nlp_options: dict | None = None, resolve: bool = True,
                     baseline_budget_s: float | None = None) -> dict:
    """``plan(nlp)`` in fresh processes, cold and warm disk cache, against ``plan(randomized)``.

    Per repeat: a cold process (an empty cache), a warm one (the cache filled by a cold process and
    a compile) and a randomized one (``other_seed``), interleaved; medians of each. ``compile_s`` is
    the time one process takes to compile the program (what a background compile costs).

    Returns a dict with ``cold``, ``warm``, ``randomized`` (``plan_s``: the ``plan`` call's wall
    time; ``build_s`` the program's build or load, ``solve_s``, ``check_s`` a post-check's time,
    ``import_s``; ``program`` and ``baseline``: where they came from), ``compile_s``, and the
    ratios ``warm_over_randomized`` and ``cold_over_randomized``; with ``resolve``, ``resolve``:
    :func:`bench_resolve` on the compiled program, in this process. ``baseline_budget_s``: the
    NLP plans' wait for their randomized baseline (default: ``plan``'s; a long one makes where the
    baseline came from independent of the machine's load).
    """
    path = str(Path(problem_path).resolve())
    options = json.dumps(nlp_options or {})
    nlp_args = [options, json.dumps(baseline_budget_s)]
    root = Path(tempfile.mkdtemp(prefix="dynshape-bench-"))
    try:
        warm_root = root / "warm"
        warm_root.mkdir(mode=0o700)
        # Fill the warm cache as a user's earlier processes would: a plan, then a compile.
        _fresh(_FRESH, [path, "nlp", str(seed), *nlp_args], warm_root)
        compiled = _fresh(_COMPILE, [path, options], warm_root, compile_policy="sync")
        cold, warm, rnd = [], [], []
        for i in range(repeats):
            cold_root = root / f"cold{i}"
            cold_root.mkdir(mode=0o700)
            cold.append(_fresh(_FRESH, [path, "nlp", str(seed), *nlp_args], cold_root))
            warm.append(_fresh(_FRESH, [path, "nlp", str(seed), *nlp_args], warm_root))
            rnd_root = root / f"rnd{i}"
            rnd_root.mkdir(mode=0o700)
            rnd.append(_fresh(_FRESH, [path, "randomized", str(other_seed), "{}"], rnd_root))
        out = {"problem": path, "repeats": repeats, "seed": seed, "randomized_seed": other_seed,
               "nlp_options": nlp_options or {}, "cold": _median_record(cold), "warm": _median_record(warm),
               "randomized": _median_record(rnd), "compile_s": compiled["compile_s"],
               "compiled": compiled["done"] in ("compiled", "kernels"), "compiled_key": compiled["key"]}
        base = out["randomized"]["plan_s"]
        out["warm_over_randomized"] = out["warm"]["plan_s"] / base
        out["cold_over_randomized"] = out["cold"]["plan_s"] / base
        if resolve:
            from dynshape.task import load_problem

            out["resolve"] = bench_resolve(load_problem(path), warm_root, nlp_options=nlp_options)
        return out
    finally:
        shutil.rmtree(root, ignore_errors=True)


def bench_resolve(problem: Problem, cache_root: str | os.PathLike | None = None, solves: int = 20,
                  weight: str = "w_cond", factor: float = 1.5, nlp_options: dict | None = None) -> dict:
    """The warm re-solve after a weight change, in this process (median of ``solves``).

    ``nlp = get_planner(problem, ...); prev = nlp.solve(); nlp.solve(weight=factor x, initial=prev)``
    with the program loaded from ``cache_root`` when given (a compiled program), else built here;
    against the same re-solve from the trajectory alone (a cold Ipopt start).
    """
    from dynshape.planners.nlp.planner import structure_of

    old = os.environ.get("DYNSHAPE_CACHE_DIR")
    if cache_root is not None:
        os.environ["DYNSHAPE_CACHE_DIR"] = str(cache_root)
    try:
        structure = structure_of(problem, nlp_options or {})
        nlp = NLPPlanner(problem, cache=cache_root is not None, **structure)
    finally:
        if cache_root is not None:
            if old is None:
                os.environ.pop("DYNSHAPE_CACHE_DIR", None)
            else:
                os.environ["DYNSHAPE_CACHE_DIR"] = old
    prev = nlp.solve()
    new = {weight: float(prev.info["weights"][weight]) * factor}
    cold_start = dataclasses_replace(prev, warm_start=None)
    nlp.solve(initial=prev, **new)  # first warm solve: the warm solver is made
    warm_t, warm_cpu, cold_t = [], [], []
    for _ in range(solves):
        t0, c0 = time.perf_counter(), time.process_time()
        warm = nlp.solve(initial=prev, **new)
        warm_t.append(time.perf_counter() - t0)
        warm_cpu.append(time.process_time() - c0)  # on a loaded machine, closer to an idle one's wall time
    for _ in range(max(3, solves // 4)):
        t0 = time.perf_counter()
        cold = nlp.solve(initial=cold_start, **new)
        cold_t.append(time.perf_counter() - t0)
    return {"program": nlp.source, "key": nlp.key, "build_s": nlp.build_time_s, "solve_s": prev.solve_time_s,
            "first_iterations": prev.solver_iterations, "weight": weight, "factor": factor,
            "resolve_ms": 1e3 * statistics.median(warm_t), "resolve_min_ms": 1e3 * min(warm_t),
            "resolve_cpu_ms": 1e3 * statistics.median(warm_cpu),
            "resolve_iterations": warm.solver_iterations, "cold_resolve_ms": 1e3 * statistics.median(cold_t),
            "cold_resolve_iterations": cold.solver_iterations, "success": bool(warm.success and cold.success),
            "objective_difference": abs(warm.objective - cold.objective)}
