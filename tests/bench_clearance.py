"""Benchmark of collision-aware cells (not collected by pytest; no timed assertions).

Run: ``python tests/bench_clearance.py [--trials 50] [--repeats 3] [--out DIR] [--cells a,b] [--points 10,40]``.

1. **Solve time with obstacles against without** on the UR5 seam, in this process, interleaved:
   the shipped cell and the same problem without its cell (``cell=None``), each planned cold
   ``--repeats`` times (the program is built once per process and reused: the solve times are
   Ipopt's and the start's, the build is reported apart); the ratio of the medians, and how many
   of the cell's pairs the program had rows for and how many re-solves the check after the solve
   asked for (``info["clearance"]``).
2. **Per cell** (the shipped cells with a workpiece and a table, and two cells no setting was
   tuned on: a clamp wall standing on the UR5 seam's workpiece beside the seam, and a fixture
   under the path the UR5 seam NLP plan's elbow takes without it): the NLP and the quintic planned
   and post-checked, their least distance on the 1 ms grid, the closed-loop across-path RMS
   (Monte Carlo, ``--trials``, the same draws for both) and the ratio NLP / quintic; where the
   quintic fails its check the randomized baseline is run too and the ratio taken against the
   best plan that passed.

3. With ``--points``: the UR5 seam's line at those numbers of path points, with its cell and
   without, interleaved: build, solve, Ipopt iterations, the pairs with rows, the re-solves and
   the with-cell plan's post-check.

It prints its tables and, with ``--out``, writes ``bench_clearance.json``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import dynshape as ds
from dynshape.errors import ProblemError
from dynshape.output.files import write_json_atomic
from dynshape.tables import format_table
from dynshape.task.loader import problem_from_dict, read_toml

ROOT = Path(__file__).resolve().parent.parent / "problems"
SHIPPED = ("ur5_seam", "ur5_arc", "panda_seam", "panda_arc")
# Not tuned on: obstacles placed from the shipped cell's geometry, before any plan with them.
UNTUNED = {
    # A clamp wall 2 cm thick, 8 cm tall, standing on the workpiece 9 cm beside the seam.
    "ur5_seam_clamp_wall": ("ur5_seam", {"name": "clamp wall", "kind": "box", "center": [0.54, 0.0, 0.14],
                                         "size": [0.02, 0.50, 0.08]}),
    # A fixture behind the robot whose top lies 9 cm under the elbow of the UR5 seam's NLP plan
    # (elbow at about (-0.25, -0.28, 0.29) m mid-motion without it).
    "ur5_seam_fixture": ("ur5_seam", {"name": "fixture", "kind": "box", "center": [-0.25, -0.20, 0.10],
                                      "size": [0.20, 0.30, 0.20]}),
}


def load(name: str):
    if name in UNTUNED:
        base, extra = UNTUNED[name]
        data = read_toml(ROOT / f"{base}.toml", "problem file", ProblemError)
        data["name"] = name
        data["obstacle"] = [*data["obstacle"], extra]
        return problem_from_dict(data, base_dir=ROOT)
    return ds.load_problem(ROOT / f"{name}.toml")


def solve_times(repeats: int) -> dict:
    with_cell = ds.load_problem(ROOT / "ur5_seam.toml")
    without = with_cell.with_changes(cell=None)
    times = {"with obstacles": [], "without": []}
    builds, iters, messages, pairs = {}, {}, {}, {}
    for _ in range(repeats):
        for label, problem in (("with obstacles", with_cell), ("without", without)):
            res = ds.plan(problem, planner="nlp", check=False)
            times[label].append(res.solve_time_s)
            builds.setdefault(label, res.build_time_s)
            iters.setdefault(label, []).append(res.solver_iterations)
            messages[label] = res.message
            if "clearance" in res.info:
                pairs[label] = res.info["clearance"]
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"solve_time_s": times, "median_s": med, "build_time_s": builds, "iterations": iters,
            "messages": messages, "clearance": pairs, "ratio": med["with obstacles"] / med["without"]}


def points_timing(points: list[int], repeats: int) -> list[dict]:
    """The UR5 seam's line at each number of path points, with its cell and without, in this
    process: build, solve (median of ``repeats``, interleaved), Ipopt iterations, the with-cell
    plan's post-check and least distance."""
    shipped = ds.load_problem(ROOT / "ur5_seam.toml")
    out = []
    for count in points:
        line = shipped.with_changes(path=ds.Path.line(shipped.path.start, shipped.path.end, count,
                                                      shipped.path.normal))
        rows = {"with obstacles": {"solve_s": []}, "without": {"solve_s": []}}
        for _ in range(repeats):
            for label, problem in (("without", line.with_changes(cell=None)), ("with obstacles", line)):
                res = ds.plan(problem, planner="nlp", check=label == "with obstacles", check_baseline=False)
                rec = rows[label]
                rec["solve_s"].append(res.solve_time_s)
                rec.update(build_s=res.build_time_s, iterations=res.solver_iterations, message=res.message,
                           clearance=res.info.get("clearance"))
                if res.check is not None:
                    rec["passed"] = bool(res.check.passed)
                    rec["least_distance_m"] = res.check.figures["clearance"]["distance_m"]
        for label, rec in rows.items():
            out.append({"points": count, "cell": label, **rec, "median_s": statistics.median(rec["solve_s"])})
    return out


def cell_row(name: str, trials: int) -> dict:
    problem = load(name)
    t0 = time.perf_counter()
    nlp = ds.plan(problem, planner="nlp", check_baseline=False)
    nlp_wall = time.perf_counter() - t0
    plain = ds.plan(problem.with_changes(cell=None), planner="nlp", check=False)
    out = {"cell": name, "nlp_clearance": nlp.info.get("clearance"), "nlp_solve_s": nlp.solve_time_s, "nlp_build_s": nlp.build_time_s, "nlp_wall_s": nlp_wall,
           "nlp_plain_solve_s": plain.solve_time_s, "nlp_plain_build_s": plain.build_time_s, "plans": {}}
    plans = {"nlp": nlp, "quintic": ds.plan(problem, planner="quintic")}
    if not plans["quintic"].success:
        plans["randomized"] = ds.plan(problem, planner="randomized")
    for label, res in plans.items():
        rec = {"status": res.status.value, "message": res.message, "passed": bool(res.success)}
        if res.trajectory is not None:
            clear = res.check.figures.get("clearance") if res.check is not None else None
            rec["least_distance_m"] = None if clear is None else clear["distance_m"]
            rec["closest"] = None if clear is None else f"{clear['link']} / {clear['other']} at {clear['t']:.3f} s"
            sim = ds.simulate(problem, res.trajectory, trials=trials, seed=0)
            rec["across_rms_m"] = sim.to_dict()["across_rms_m"]
        out["plans"][label] = rec
    best = [r["across_rms_m"] for k, r in out["plans"].items() if k != "nlp" and r["passed"] and "across_rms_m" in r]
    nlp_rec = out["plans"]["nlp"]
    out["baseline_across_rms_m"] = min(best) if best else None
    out["ratio"] = (nlp_rec["across_rms_m"] / min(best)) if best and "across_rms_m" in nlp_rec else None
    return out


def _table(heads: list[str], rows: list[list[str]]) -> str:
    return format_table([dict(zip(heads, r)) for r in rows], [(h, h, "{}") for h in heads])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cells", default=",".join([*SHIPPED, *UNTUNED]))
    ap.add_argument("--skip-timing", action="store_true")
    ap.add_argument("--points", default="", help="path point counts of the UR5 line to time, e.g. 10,40")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    result: dict = {"trials": args.trials}
    if not args.skip_timing:
        timing = solve_times(args.repeats)
        result["timing"] = timing
        print(_table(["ur5_seam NLP", "solve s (median)", "solves s", "iterations", "build s"],
                     [[k, f"{timing['median_s'][k]:.2f}", " ".join(f"{v:.2f}" for v in timing["solve_time_s"][k]),
                       " ".join(map(str, timing["iterations"][k])), f"{timing['build_time_s'][k]:.1f}"]
                      for k in timing["median_s"]]))
        print(f"solve time with / without obstacles: {timing['ratio']:.2f}x; clearance pairs: {timing['clearance']}")
    if args.points:
        result["points"] = points_timing([int(v) for v in args.points.split(",")], max(1, args.repeats))
        print(_table(["points", "ur5_seam NLP", "build s", "solve s (median)", "iterations", "pairs with rows",
                      "re-solves", "least mm", "check"],
                     [[str(r["points"]), r["cell"], f"{r['build_s']:.1f}", f"{r['median_s']:.2f}", str(r["iterations"]),
                       "-" if r["clearance"] is None else f"{r['clearance']['pairs_with_rows']} of {r['clearance']['pairs']}",
                       "-" if r["clearance"] is None else str(r["clearance"]["resolves"]),
                       f"{r['least_distance_m'] * 1e3:.2f}" if "least_distance_m" in r else "-",
                       ("passed" if r["passed"] else "FAILED") if "passed" in r else "-"] for r in result["points"]]))
    rows, table = [], []
    for name in filter(None, args.cells.split(",")):
        row = cell_row(name, args.trials)
        rows.append(row)
        p = row["plans"]

        def mm(rec, key):
            v = rec.get(key)
            return "-" if v is None else f"{v * 1e3:.2f}" if key == "least_distance_m" else f"{v * 1e6:.3f}"

        table.append([name, mm(p["nlp"], "least_distance_m"), "yes" if p["nlp"]["passed"] else "NO",
                      mm(p["quintic"], "least_distance_m"), "yes" if p["quintic"]["passed"] else "NO",
                      mm(p["nlp"], "across_rms_m"), mm(p["quintic"], "across_rms_m"),
                      "-" if "randomized" not in p else mm(p["randomized"], "across_rms_m"),
                      "-" if row["ratio"] is None else f"{row['ratio']:.3f}",
                      f"{row['nlp_solve_s']:.1f}", f"{row['nlp_plain_solve_s']:.1f}"])
        print(name, {k: r["message"][:160] for k, r in p.items()}, row["nlp_clearance"], flush=True)
    result["cells"] = rows
    print(_table(["cell", "nlp least mm", "nlp ok", "quintic least mm", "quintic ok", "nlp across um",
                        "quintic across um", "randomized across um", "nlp / best baseline", "solve s",
                        "solve s no cell"], table))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out / "bench_clearance.json", result)
        print(f"wrote {args.out / 'bench_clearance.json'}")


if __name__ == "__main__":
    main()
