"""Accuracy and cost of the symbolic sensitivity measure against numpy's SVD of N.

For each robot: build time of the CasADi mirror and of :func:`dynshape.symbolic_measure`, the size
of the ``log_condition`` graph and the time to build its Hessian (what the NLP differentiates),
the evaluation time of the mapped functions, and, over random postures grouped by the decade of
the reference condition number (numpy SVD of N, :func:`dynshape.sensitivity`):

* ``cond_rel``: max ``|c_sym / c_ref - 1|``;
* ``dev_abs_deg``: max ``|dev_sym - dev_ref|`` in degrees, for a random path direction per posture
  (``dev_sym = asin(sqrt(sin2_deviation))``); ``dev_rel`` the same relative to ``dev_ref``;
* ``nan``: postures where a value is not finite; ``grad_nan``: where a gradient with respect to
  ``q`` is not finite.

The reference is itself accurate to about ``eps * cond`` relative in ``sigma_min`` (LAPACK), so
errors near that level are the reference's as much as the closed form's.

Usage::

    python tests/bench_measure.py [--samples 2000] [--robots arm7,panda,paper_3r,planar_4r] [--out f.json]

Prints a table per robot; ``--out`` writes the same numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

import dynshape
from dynshape.measure import sensitivity, symbolic_measure
from dynshape.studies.bench import build_times

ROBOTS = Path(__file__).resolve().parent.parent / "problems" / "robots"

#: name -> (urdf, frame, task); the planar arms also get near-singular postures (see _postures).
ROBOT_SPECS = {
    "arm7": ("arm7.urdf", None, None),
    "panda": ("panda.urdf", "panda_hand_tcp", "xyz"),
    "paper_3r": ("paper_3r.urdf", None, None),
    "planar_4r": ("planar_4r.urdf", None, None),
}


def load(name: str) -> dynshape.Robot:
    """A fresh robot (nothing cached), so that build times are measured from scratch."""
    urdf, frame, task = ROBOT_SPECS[name]
    return dynshape.Robot.from_urdf(ROBOTS / urdf, frame=frame, task=task)


def _postures(robot: dynshape.Robot, samples: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform postures in the sampling range; for arms without gravity half are near-singular.

    Planar arms are well conditioned almost everywhere; bending the joints after the first one
    to ``+-10^-u`` rad (u uniform in [0, 6]) straightens the arm and spreads the condition
    numbers over the decades up to ~1e6, where the accuracy claims are tested.
    """
    lo, hi = robot.sampling_range()
    Q = rng.uniform(lo, hi, (samples, robot.n))
    if robot.m == 2:
        half = samples // 2
        bend = rng.choice([-1.0, 1.0], (half, robot.n - 1)) * 10.0 ** -rng.uniform(0, 6, (half, robot.n - 1))
        Q[:half, 1:] = bend
    return Q


def _best_time(call, repeats: int = 3) -> float:
    """Shortest wall time of ``repeats`` calls, s (the machine may be shared: the minimum is stable)."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_robot(name: str, samples: int, seed: int) -> dict:
    """Build, evaluation and accuracy figures of one robot (see the module docstring)."""
    robot = load(name)
    t_mirror, t_measure = build_times(robot)
    meas = symbolic_measure(robot)

    qs = ca.SX.sym("q", robot.n)
    ts = ca.SX.sym("t", robot.m)
    t0 = time.perf_counter()
    logc = meas.log_condition(qs)
    s2 = meas.sin2_deviation(qs, ts)
    grad = ca.Function("measure_gradients", [qs, ts], [ca.gradient(logc, qs), ca.gradient(s2, qs)], {"cse": True})
    t_grad = time.perf_counter() - t0
    t0 = time.perf_counter()
    ca.Function("logc_hessian", [qs], [ca.hessian(logc, qs)[0]], {"cse": True})
    t_hess = time.perf_counter() - t0

    rng = np.random.default_rng(seed)
    Q = _postures(robot, samples, rng)
    T = rng.normal(size=(samples, robot.m))
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    ref_c, ref_dev = np.empty(samples), np.empty(samples)
    for i in range(samples):
        sens = sensitivity(robot, Q[i])
        ref_c[i] = sens.condition_number
        ref_dev[i] = sens.deviation_angle(T[i])

    lc_map, s2_map = meas.log_condition.map(samples), meas.sin2_deviation.map(samples)
    lc = np.asarray(lc_map(Q.T)).ravel()
    sd = np.asarray(s2_map(Q.T, T.T)).ravel()
    t_eval_logc = _best_time(lambda: lc_map(Q.T)) / samples
    t_eval_s2 = _best_time(lambda: s2_map(Q.T, T.T)) / samples
    g_lc, g_s2 = (np.asarray(x) for x in grad.map(samples)(Q.T, T.T))
    t0 = time.perf_counter()
    for i in range(min(samples, 200)):
        meas.log_condition(Q[i])
    t_call = (time.perf_counter() - t0) / min(samples, 200)

    with np.errstate(invalid="ignore", over="ignore"):
        cond_rel = np.abs(np.expm1(lc - np.log(ref_c)))
        dev = np.arcsin(np.sqrt(np.clip(sd, 0.0, 1.0)))
        dev_abs = np.degrees(np.abs(dev - ref_dev))
        dev_rel = np.abs(dev - ref_dev) / np.maximum(ref_dev, 1e-300)
    bad = ~np.isfinite(lc) | ~np.isfinite(sd)
    gbad = ~np.all(np.isfinite(g_lc), axis=0) | ~np.all(np.isfinite(g_s2), axis=0)

    decades = []
    dec = np.floor(np.log10(np.maximum(ref_c, 1.0))).astype(int)
    for d in sorted(set(dec.tolist())):
        sel = dec == d
        ok = sel & ~bad

        def mx(x):
            return float(np.max(x[ok])) if ok.any() else math.nan
        decades.append({"decade": d, "count": int(sel.sum()), "nan": int((sel & bad).sum()),
                        "grad_nan": int((sel & gbad).sum()), "cond_rel": mx(cond_rel),
                        "dev_abs_deg": mx(dev_abs), "dev_rel": mx(dev_rel)})
    return {"robot": name, "n": robot.n, "m": robot.m, "gravity": bool(meas.gravity_acts),
            "samples": samples, "build_mirror_s": t_mirror, "build_measure_s": t_measure,
            "logc_nodes": int(meas.log_condition.n_nodes()), "build_gradients_s": t_grad,
            "build_hessian_s": t_hess, "eval_logc_mapped_us": 1e6 * t_eval_logc,
            "eval_sin2_mapped_us": 1e6 * t_eval_s2, "eval_logc_call_us": 1e6 * t_call,
            "decades": decades}


def print_table(res: dict) -> None:
    """One robot's figures as a small text table."""
    print(f"\n{res['robot']} (n={res['n']}, m={res['m']}, gravity={res['gravity']}, {res['samples']} postures)")
    print(f"  build: mirror {res['build_mirror_s']:.2f} s, measure {res['build_measure_s']:.2f} s, "
          f"gradients {res['build_gradients_s']:.2f} s, Hessian {res['build_hessian_s']:.2f} s; "
          f"log_condition {res['logc_nodes']} nodes")
    print(f"  eval: log_condition {res['eval_logc_mapped_us']:.1f} us/posture mapped, "
          f"{res['eval_logc_call_us']:.1f} us/call; sin2_deviation {res['eval_sin2_mapped_us']:.1f} us mapped")
    print(f"  {'cond':>6} {'count':>6} {'nan':>4} {'gnan':>5} {'cond rel err':>13} {'dev abs deg':>12} {'dev rel':>9}")
    for d in res["decades"]:
        print(f"  {'1e%d' % d['decade']:>6} {d['count']:6d} {d['nan']:4d} {d['grad_nan']:5d} "
              f"{d['cond_rel']:13.1e} {d['dev_abs_deg']:12.1e} {d['dev_rel']:9.1e}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--robots", default=",".join(ROBOT_SPECS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    results = []
    for name in args.robots.split(","):
        res = bench_robot(name.strip(), args.samples, args.seed)
        print_table(res)
        results.append(res)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
