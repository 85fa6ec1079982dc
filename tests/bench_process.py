"""Benchmark of process paths (not collected by pytest; no timed assertions).

Run: ``python tests/bench_process.py [--trials 50] [--out DIR] [--skip-timing]``. For the shipped
seams (``ur5_s_curve``, ``ur5_blended``, ``ur5_saddle``, ``panda_saddle``) and one seam no setting was tuned on
(a helical seam on a curved panel, written by this script), it plans with the NLP and the quintic planner and reports:

* the tool speed on the 1 ms grid over the seam (leads excluded) against the set speed (worst
  relative error);
* the path error (largest distance of the tool from the path on the 1 ms grid);
* the held tool axis against the file's normals (largest angle, where the problem holds it);
* how far each curved lead of a seam from a file leaves the straight line along the end tangent;
* the closed-loop across-path RMS under the cell's disturbances (Monte Carlo, ``--trials``), split
  along the file's normals and laterally, and the NLP/quintic ratio;
* NLP build + solve time on a 40-point CSV seam against a 40-point line (UR5), each in a fresh
  program cache.

It prints a table and, with ``--out``, writes ``bench_process.json``. Everything in one run:
compare ratios, the machines are shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import dynshape
from dynshape.errors import ProblemError
from dynshape.output.files import write_json_atomic
from dynshape.output.plot.seam import seam_profile
from dynshape.tables import format_table
from dynshape.task.loader import problem_from_dict, read_toml

ROOT = Path(__file__).resolve().parent.parent / "problems"


def _untuned(tmp: Path):
    """A seam no setting was tuned on: a helical seam on a curved panel (a cylinder of radius
    0.25 m about an axis along y), its normals the cylinder's (they turn by 30 deg), for the UR5
    with the saddle cell's torch, 40 mm/s."""
    u = np.linspace(0.0, 1.0, 30)
    th = np.radians(-15.0 + 30.0 * u)
    R = 0.25
    rows = np.column_stack([0.45 + R * np.sin(th), -0.10 + 0.20 * u, -0.15 + R * np.cos(th),
                            np.sin(th), np.zeros(u.size), np.cos(th)])
    csv = tmp / "panel.csv"
    csv.write_text("x, y, z, nx, ny, nz\n" + "\n".join(", ".join(f"{v:.9f}" for v in r) for r in rows) + "\n")
    data = read_toml(ROOT / "ur5_saddle.toml", "problem file", ProblemError)
    data["name"] = "ur5_panel_untuned"
    data["path"] = {"kind": "points", "file": str(csv), "points": 16}
    data["timing"] = {"speed": 0.04, "lead_in": 0.008, "lead_out": 0.008, "accel_time": 0.4}
    return problem_from_dict(data, base_dir=ROOT)


def _ratio_spread(nlp, quintic, draws: int = 2000) -> float:
    """Standard deviation of the across RMS ratio NLP / quintic over a paired bootstrap of the
    trials (both runs draw the same disturbances, trial by trial)."""
    a, b = np.mean(nlp.across ** 2, axis=1), np.mean(quintic.across ** 2, axis=1)
    idx = np.random.default_rng(0).integers(0, a.size, size=(draws, a.size))
    return float(np.std(np.sqrt(a[idx].mean(axis=1) / b[idx].mean(axis=1))))


def _figures(problem, plan) -> dict:
    prof = seam_profile(problem, plan, 1e-3)
    on = (prof["s"] >= 0.0) & (prof["s"] <= float(np.diff(problem.path.seam_range)[0]))
    out = {"speed_error_max_rel": float(np.abs(prof["speed"][on] / problem.constant_speed.speed - 1).max()),
           "path_error_max_m": float(prof["path_error"].max())}
    if "axis_error" in prof:  # against the held direction: the file's normals where the axis follows them
        out["axis_off_file_normals_max_deg"] = float(prof["axis_error"].max())
    return out


def _timed_nlp(problem) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        old = os.environ.get("DYNSHAPE_CACHE_DIR")
        os.environ["DYNSHAPE_CACHE_DIR"] = cache
        try:
            t0 = time.perf_counter()
            res = dynshape.plan(problem, planner="nlp", check=False)
            wall = time.perf_counter() - t0
        finally:
            if old is None:
                os.environ.pop("DYNSHAPE_CACHE_DIR")
            else:
                os.environ["DYNSHAPE_CACHE_DIR"] = old
    return {"success": res.success, "build_s": res.build_time_s, "solve_s": res.solve_time_s, "wall_s": wall}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--out", default=None)
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated problem names")
    args = ap.parse_args(argv)
    rows, record = [], {"trials": args.trials, "problems": {}}
    with tempfile.TemporaryDirectory() as tmp:
        problems = [dynshape.load_problem(ROOT / f"{name}.toml") for name in ("ur5_s_curve", "ur5_blended", "ur5_saddle",
                                                                               "panda_saddle")]
        problems.append(_untuned(Path(tmp)))
        if args.only:
            problems = [p for p in problems if p.name in args.only.split(",")]
        for problem in problems:
            entry = {"speed_m_s": problem.constant_speed.speed, "seam_length_m": float(np.diff(problem.path.seam_range)[0]),
                     "duration_s": problem.duration, "lead_offsets_m": problem.path.lead_offsets}
            across, sims = {}, {}
            for planner in ("nlp", "quintic"):
                t0 = time.perf_counter()
                plan = dynshape.plan(problem, planner=planner, seed=0)
                fig = {"success": plan.success, "status": plan.message, "plan_s": time.perf_counter() - t0}
                if plan.trajectory is not None:
                    fig.update(_figures(problem, plan))
                    sim = dynshape.simulate(problem, plan.trajectory, trials=args.trials, seed=0)
                    fig.update(across_rms_m=sim.across_rms_m, across_normal_rms_m=sim.across_normal_rms_m,
                               across_lateral_rms_m=sim.across_lateral_rms_m, along_rms_m=sim.along_rms_m)
                    across[planner], sims[planner] = sim.across_rms_m, sim
                entry[planner] = fig
                rows.append([problem.name, planner, "yes" if plan.success else "NO",
                             f"{fig.get('speed_error_max_rel', np.nan) * 100:.3g}",
                             f"{fig.get('path_error_max_m', np.nan) * 1e3:.3g}",
                             f"{fig.get('axis_off_file_normals_max_deg', np.nan):.3g}",
                             f"{fig.get('across_rms_m', np.nan) * 1e6:.4g}", f"{fig['plan_s']:.1f}"])
                print(" | ".join(rows[-1]), flush=True)
            if len(across) == 2:
                entry["across_ratio_nlp_over_quintic"] = across["nlp"] / across["quintic"]
                entry["across_ratio_bootstrap_std"] = _ratio_spread(sims["nlp"], sims["quintic"])
            record["problems"][problem.name] = entry
    heads = ["problem", "planner", "ok", "speed err %", "path err mm", "axis off deg", "across RMS um", "plan s"]
    print(format_table([dict(zip(heads, r)) for r in rows], [(h, h, "{}") for h in heads]))
    for name, e in record["problems"].items():
        if "across_ratio_nlp_over_quintic" in e:
            print(f"{name}: across RMS NLP / quintic = {e['across_ratio_nlp_over_quintic']:.3f} "
                  f"+- {e['across_ratio_bootstrap_std']:.3f} (paired bootstrap of the {args.trials} trials)")
    if not args.skip_timing:
        # The path's own cost: both without their cells' obstacles (tests/bench_clearance.py times those).
        line = dynshape.load_problem(ROOT / "ur5_seam.toml")
        line = line.with_changes(path=dynshape.Path.line(line.path.start, line.path.end, 40, line.path.normal),
                                 cell=None)
        seam = dynshape.load_problem(ROOT / "ur5_s_curve.toml")
        seam = seam.with_changes(path=_with_points(seam.path, 40), cell=None)
        record["timing"] = {"line_40": _timed_nlp(line), "csv_seam_40": _timed_nlp(seam)}
        tl, ts = record["timing"]["line_40"], record["timing"]["csv_seam_40"]
        ratio = (ts["build_s"] + ts["solve_s"]) / (tl["build_s"] + tl["solve_s"])
        record["timing"]["ratio_seam_over_line"] = ratio
        print(f"NLP build + solve, 40 points, fresh cache: line {tl['build_s']:.2f} + {tl['solve_s']:.2f} s, "
              f"CSV seam {ts['build_s']:.2f} + {ts['solve_s']:.2f} s (ratio {ratio:.2f}; success {tl['success']}, "
              f"{ts['success']})")
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        print("wrote", write_json_atomic(Path(args.out) / "bench_process.json", record))


def _with_points(path, n):
    from dataclasses import replace
    base = replace(path.unextended, n_points=n)
    return base.with_leads(path.lead_in, path.lead_out)


if __name__ == "__main__":
    main()
