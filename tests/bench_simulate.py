"""Benchmark of dynshape.simulate and dynshape.predict (not collected by pytest; no timed assertions).

Run: ``python tests/bench_simulate.py [problem.toml] [--out DIR]``. On the problem's NLP plan it
prints the wall and CPU time of 50 and 1,000 Monte Carlo trials for open loop and for the problem's
controller (compiled and virtual-machine RK4), the time of the linearized prediction, and the
largest difference of one open-loop noisy trial from an RK4 loop written with Pinocchio's ABA;
with ``--out`` it writes the table to ``bench_simulate.json``. Everything in one run: compare
ratios, the machines are shared.

``python tests/bench_simulate.py --throughput [--repeats R] [--out DIR]``: 1,000 trials of the
quintic plan on the paper task and the UR5 seam as shipped (digital controller), without the rate,
and with friction drawn per trial (``*_friction.toml``), on one core (the process pinned to one
CPU, BLAS and OpenMP at one thread), cache warm: before (``backend="casadi-jit"``, the reference
loop over CasADi's compiled RK4 step) and after (the SIMD run kernel) interleaved, ``R`` times
each, the fastest CPU time of each against the targets (0.5 s and 3 s); both give the same
numbers (checked). The kernels' compile time is measured apart, in an empty cache directory.
Writes ``bench_throughput.json``.
"""

from __future__ import annotations

import os

# One core: set before numpy loads its BLAS.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

import dynshape
from dynshape import Tracking
from dynshape.task.problem import ModelUncertainty
from dynshape.output.files import write_json_atomic
from dynshape.tables import format_table


def _aba_error(problem: dynshape.Problem, traj) -> float:
    res = dynshape.simulate(problem, traj, trials=1, seed=3, jit=False, tracking=Tracking())
    robot = problem.robot
    model, data, n = robot.model, robot.model.createData(), robot.n

    def f(x, tau):
        return np.concatenate([x[n:], pin.aba(model, data, x[:n], x[n:], tau)])

    x = np.concatenate([traj(0.0, 0), traj(0.0, 1)])
    err = 0.0
    for k in range(res.t.size - 1):
        h = res.t[k + 1] - res.t[k]
        tau = traj.torques(np.array([res.t[k], res.t[k] + h / 2, res.t[k + 1]])) + res.noise[0, k]
        k1 = f(x, tau[0])
        k2 = f(x + h / 2 * k1, tau[1])
        k3 = f(x + h / 2 * k2, tau[1])
        k4 = f(x + h * k3, tau[2])
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        err = max(err, float(np.abs(x[:n] - res.q[0, k + 1]).max()))
    return err


PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
TARGETS_S = {"paper_3r": 0.5, "ur5_seam": 3.0}
_TRIALS = 1000


def _one_core() -> str:
    """Pin this process to one CPU (where the OS allows it); a description of the condition."""
    threads = ", ".join(f"{v}={os.environ.get(v)}" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                            "MKL_NUM_THREADS"))
    if hasattr(os, "sched_setaffinity"):
        cpu = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu} of {os.cpu_count()}; {threads}"
    return f"not pinned (no sched_setaffinity); {threads}"


def _timed(problem, traj, backend: str):
    w0, c0 = time.perf_counter(), time.process_time()
    res = dynshape.simulate(problem, traj, trials=_TRIALS, seed=0, progress=False, backend=backend)
    return res, time.perf_counter() - w0, time.process_time() - c0


def _compile_time(path: Path, like: dynshape.Problem) -> float:
    """Wall time of a first SIMD run of ``like`` (building the CasADi step and compiling its
    kernel) in an empty cache directory, on a freshly loaded robot."""
    saved = os.environ.get("DYNSHAPE_CACHE_DIR")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["DYNSHAPE_CACHE_DIR"] = tmp
        try:
            problem = dynshape.load_problem(path)
            problem = problem.with_changes(tracking=like.tracking, disturbance=like.disturbance)
            traj = dynshape.plan(problem, planner="quintic", check=False).trajectory
            w0 = time.perf_counter()
            dynshape.simulate(problem, traj, trials=2, seed=0, progress=False, backend="simd")
            return time.perf_counter() - w0
        finally:
            if saved is None:
                os.environ.pop("DYNSHAPE_CACHE_DIR", None)
            else:
                os.environ["DYNSHAPE_CACHE_DIR"] = saved


def throughput(out: str | None, repeats: int = 3) -> None:
    """1,000 trials per cell and variant, before and after, CPU and wall time against the targets."""
    from dataclasses import replace

    condition = _one_core()
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"{condition}; load average {load}")
    rows = []
    for base, cells in (("paper_3r", ("paper_3r_pd", "paper_3r_friction")), ("ur5_seam", ("ur5_seam", "ur5_seam_friction"))):
        for cell in cells:
            path = PROBLEMS / f"{cell}.toml"
            problem = dynshape.load_problem(path)
            traj = dynshape.plan(problem, planner="quintic", check=False).trajectory
            variants = {f"{cell}, {problem.tracking.rate_hz:g} Hz": problem}
            if cell == cells[0]:
                variants[f"{cell}, continuous"] = problem.with_changes(tracking=replace(problem.tracking, rate_hz=None))
            if cell == "paper_3r_friction":  # link masses and a payload drawn per trial too
                model = replace(problem.disturbance, model=ModelUncertainty(mass=0.1, payload=0.5))
                variants[f"{cell} + model, {problem.tracking.rate_hz:g} Hz"] = problem.with_changes(disturbance=model)
            for label, prob in variants.items():
                compile_s = _compile_time(path, prob)
                for backend in ("casadi-jit", "simd"):  # build / compile / load
                    dynshape.simulate(prob, traj, trials=2, seed=0, progress=False, backend=backend)
                samples = {"casadi-jit": [], "simd": []}
                results = {}
                for _ in range(repeats):  # interleaved: both sides meet the same load
                    for backend in samples:
                        res, wall, cpu = _timed(prob, traj, backend)
                        samples[backend].append((cpu, wall))
                        results[backend] = res
                a, b = results["casadi-jit"], results["simd"]
                same = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in
                           ("q", "positions", "nominal", "across", "along", "saturated_fraction"))
                before = min(c for c, _ in samples["casadi-jit"])
                after = min(c for c, _ in samples["simd"])
                rows.append({"what": label, "substeps": b.substeps, "compile_s": compile_s,
                             "before_cpu_s": before, "after_cpu_s": after,
                             "before_cpu_samples_s": [c for c, _ in samples["casadi-jit"]],
                             "after_cpu_samples_s": [c for c, _ in samples["simd"]],
                             "after_wall_median_s": statistics.median(w for _, w in samples["simd"]),
                             "before_trials_per_s": _TRIALS / before, "after_trials_per_s": _TRIALS / after,
                             "speedup": before / after, "target_s": TARGETS_S[base],
                             "met": after <= TARGETS_S[base], "identical": same, "across_mm": b.across_rms_m * 1e3})
    print(format_table(rows, [("what", "what", "{}"), ("substeps", "substeps", "{}"),
                              ("before_cpu_s", "before CPU s", "{:.3f}"), ("after_cpu_s", "after CPU s", "{:.3f}"),
                              ("before_trials_per_s", "before trials/s", "{:.0f}"),
                              ("after_trials_per_s", "after trials/s", "{:.0f}"), ("speedup", "x", "{:.1f}"),
                              ("target_s", "target s", "{:.1f}"), ("met", "met", "{}"),
                              ("compile_s", "compile s", "{:.2f}"), ("identical", "identical", "{}"),
                              ("across_mm", "across rms mm", "{:.4f}")]))
    print(f"before: backend 'casadi-jit' (the loop over CasADi's compiled step); after: the SIMD run kernel; "
          f"fastest CPU time of {repeats}, {_TRIALS} trials, cache warm; compile apart (empty cache)")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        meta = {"trials": _TRIALS, "repeats": repeats, "condition": condition, "load_average_start": load,
                "load_average_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
                "machine": platform.processor() or platform.machine(), "rows": rows}
        print(f"wrote {write_json_atomic(Path(out) / 'bench_throughput.json', meta)}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem", nargs="?", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--throughput", action="store_true", help="1,000 trials of the shipped cells against the targets")
    ap.add_argument("--repeats", type=int, default=3, help="--throughput: runs of each side (the fastest counts)")
    args = ap.parse_args(argv)
    if args.throughput:
        throughput(args.out, args.repeats)
        return
    problem = dynshape.load_problem(args.problem or dynshape.default_problem_path())
    traj = dynshape.plan(problem, planner="nlp", check=False).trajectory
    steps = int(round(problem.duration / problem.disturbance.period))
    print(f"{problem.name}: n = {problem.robot.n}, {problem.duration} s, {steps} noise periods")
    rows = []
    controllers = {"none": Tracking()}
    if problem.tracking.closed_loop:
        controllers[problem.tracking.controller] = problem.tracking
    for label, tracking in controllers.items():
        for jit in (True, False):
            dynshape.simulate(problem, traj, trials=2, seed=0, jit=jit, tracking=tracking)  # build / compile
            for trials in (50, 1000):
                w0, c0 = time.perf_counter(), time.process_time()
                res = dynshape.simulate(problem, traj, trials=trials, seed=0, jit=jit, tracking=tracking,
                                        progress=False)
                rows.append({"what": f"simulate, {label}", "trials": trials, "backend": res.backend,
                             "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
                             "across_mm": res.across_rms_m * 1e3})
        dynshape.predict(problem, traj, tracking=tracking)  # build
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(10):
            pred = dynshape.predict(problem, traj, tracking=tracking)
        rows.append({"what": f"predict, {label}", "trials": None, "backend": "numpy",
                     "wall_s": (time.perf_counter() - w0) / 10, "cpu_s": (time.process_time() - c0) / 10,
                     "across_mm": pred.across_rms_m * 1e3})
    print(format_table(rows, [("what", "what", "{}"), ("trials", "trials", "{}"), ("backend", "backend", "{}"),
                              ("wall_s", "wall s", "{:.3f}"), ("cpu_s", "CPU s", "{:.3f}"),
                              ("across_mm", "across rms mm", "{:.3f}")]))
    aba = _aba_error(problem, traj)
    print(f"one open-loop noisy trial vs Pinocchio ABA RK4: max |dq| = {aba:.2e} rad")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print(f"wrote {write_json_atomic(Path(args.out) / 'bench_simulate.json', {'problem': problem.name, 'rows': rows, 'aba_error_rad': aba})}")


if __name__ == "__main__":
    main()
