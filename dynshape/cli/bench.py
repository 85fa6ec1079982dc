"""``dynshape bench``: NLP build and solve time against knots, the randomized planner, the mirror,
and the end-to-end plan in fresh processes with a cold and a warm disk cache."""

from __future__ import annotations

import argparse
from pathlib import Path as FsPath

from dynshape.cli.common import load
from dynshape.errors import DynshapeError
from dynshape.task import default_problem_path

NAME = "bench"
HELP = ("Benchmark the NLP (build and solve time against the number of knots; plan() end to end in fresh "
        "processes, cold and warm disk cache; the warm re-solve) and the randomized planner in one run; "
        "print tables and write bench.json.")


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 2 for v in values):
        raise argparse.ArgumentTypeError(f"expected knot counts >= 2, got {text!r}")
    return values


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", nargs="?", default=None,
                   help="problem file (TOML); default: the paper's task")
    p.add_argument("--knots", type=_int_list, default=[40, 80, 160, 320],
                   help="comma-separated knot counts (default 40,80,160,320)")
    p.add_argument("--repeats", type=int, default=3, help="repeats per setting, median reported (default 3)")
    p.add_argument("--graph", choices=("sx", "mx"), default=None, help="NLP expression graph")
    p.add_argument("--symbolic", action="store_true",
                   help="also time the CasADi mirror (build, evaluation) for the problem's robot and a 7-joint arm")
    p.add_argument("--no-end-to-end", dest="end_to_end", action="store_false",
                   help="skip plan() in fresh processes with a cold and a warm cache (it compiles the program: "
                        "up to a minute)")
    p.add_argument("--kernels", action="store_true",
                   help="also time build and solve with the per-point functions compiled (6-7 joint arms) "
                        "against CasADi's virtual machine, in fresh processes (the first compiles them: a minute)")
    p.add_argument("--out", default=None, metavar="DIR", help="write bench.json to DIR")


def run(args: argparse.Namespace) -> int:
    from dynshape.studies.bench import bench_knots, bench_symbolic
    from dynshape.tables import format_table
    from dynshape.output.files import write_json_atomic

    problem = load(args.problem)
    if args.repeats < 1:
        raise DynshapeError(f"--repeats must be >= 1, got {args.repeats}")
    options = {} if args.graph is None else {"graph": args.graph}
    data = bench_knots(problem, knots=args.knots, repeats=args.repeats, nlp_options=options)
    rows = [{"knots": k, "build": b, "solve": s, "iters": i, "ok": "yes" if ok else "NO",
             "ratio": s / data["randomized_time_s"]}
            for k, b, s, i, ok in zip(data["knots"], data["build_time_s"], data["solve_time_s"],
                                      data["ipopt_iterations"], data["success"])]
    print(f"problem {problem.name}: median of {args.repeats} repeats")
    print(format_table(rows, [("knots", "knots", "{}"), ("build", "build s", "{:.3f}"),
                              ("solve", "solve s", "{:.3f}"), ("iters", "Ipopt iters", "{}"),
                              ("ratio", "solve / randomized", "{:.2f}"), ("ok", "ok", "{}")]))
    print(f"randomized planner: {data['randomized_time_s']:.3f} s")
    if "solve_loglog_slope" in data:
        print(f"log-log slope of solve time vs knots: {data['solve_loglog_slope']:.2f} "
              f"(build: {data['build_loglog_slope']:.2f})")
    if args.symbolic:
        from dynshape.model.robot import Robot

        robots = {problem.robot.name: problem.robot}
        arm7 = default_problem_path().parent / "robots" / "arm7.urdf"
        if arm7.is_file():
            robots["arm7"] = Robot.from_urdf(arm7)
        sym = bench_symbolic(robots)
        data["symbolic"] = sym
        cols = [("n", "joints", "{}"), ("build_mirror_s", "build mirror s", "{:.3f}"),
                ("build_measure_s", "build measure s", "{:.3f}"),
                ("inverse_dynamics_call_us", "rnea call us", "{:.1f}"),
                ("inverse_dynamics_mapped_us", "rnea mapped us", "{:.2f}"),
                ("forward_dynamics_mapped_us", "fd mapped us", "{:.2f}"),
                ("pinocchio_rnea_call_us", "pin rnea call us", "{:.1f}"), ("gram_call_us", "W(q) call us", "{:.1f}")]
        print(format_table([{"name": k, **v} for k, v in sym.items()], [("name", "robot", "{}"), *cols]))
    if args.kernels:
        data["kernels"] = _kernels(args, problem, options, format_table)
    if args.end_to_end:
        data["end_to_end"] = _end_to_end(args, problem, options, format_table)
    if args.out is not None:
        FsPath(args.out).mkdir(parents=True, exist_ok=True)
        path = write_json_atomic(FsPath(args.out) / "bench.json", data)
        print(f"wrote {path}")
    return 0


def _kernels(args: argparse.Namespace, problem, options: dict, format_table) -> dict:
    """Run and print :func:`dynshape.studies.bench.bench_kernels` for the problem file."""
    from dynshape.studies.bench import bench_kernels

    path = problem.source if problem.source is not None else default_problem_path()
    out = bench_kernels(path, knots=args.knots, repeats=args.repeats, structure=options)
    print(f"\nkernels, {problem.name}: fresh processes, median of {args.repeats} "
          f"({'has kernels' if out['kernels'] else 'no kernels: a small arm, the same code both ways'}; "
          f"compiling them took {out['compile_s']:.1f} s)")
    print(format_table(out["rows"], [("knots", "knots", "{}"), ("vm_build_s", "build s (VM)", "{:.3f}"),
                                     ("vm_solve_s", "solve s (VM)", "{:.3f}"),
                                     ("kernels_build_s", "build s (kernels)", "{:.3f}"),
                                     ("kernels_solve_s", "solve s (kernels)", "{:.3f}"),
                                     ("kernels_solve_min_s", "least (kernels)", "{:.3f}"),
                                     ("solve_ratio", "solve ratio", "{:.2f}"), ("iterations", "iters", "{}"),
                                     ("same_objective", "same optimum", "{}"), ("success", "ok", "{}")]))
    return out


def _end_to_end(args: argparse.Namespace, problem, options: dict, format_table) -> dict:
    """Run and print :func:`dynshape.studies.bench.bench_end_to_end` for the problem file."""
    from dynshape.studies.bench import bench_end_to_end

    path = problem.source if problem.source is not None else default_problem_path()
    e2e = bench_end_to_end(path, repeats=args.repeats, nlp_options=options)
    rows = []
    for name, label in (("cold", "nlp, cold cache"), ("warm", "nlp, warm cache"),
                        ("randomized", f"randomized (seed {e2e['randomized_seed']})")):
        rec = e2e[name]
        rows.append({"run": label, "plan": rec["plan_s"], "build": rec["build_s"], "solve": rec["solve_s"],
                     "check": rec["check_s"], "ratio": rec["plan_s"] / e2e["randomized"]["plan_s"],
                     "program": rec["program"] or "-", "baseline": rec["baseline"] or "-", "import": rec["import_s"]})
    print(f"\nplan() in a fresh process, {problem.name}: median of {args.repeats} (build = program build or load)")
    print(format_table(rows, [("run", "run", "{}"), ("plan", "plan s", "{:.3f}"), ("build", "build s", "{:.3f}"),
                              ("solve", "solve s", "{:.3f}"), ("check", "check s", "{:.3f}"),
                              ("ratio", "/ randomized", "{:.2f}"), ("program", "program", "{}"),
                              ("baseline", "baseline", "{}"), ("import", "import s", "{:.2f}")]))
    print(f"compiling the program once: {e2e['compile_s']:.1f} s (in the background when a program is built "
          f"again); warm / randomized {e2e['warm_over_randomized']:.2f}, cold / randomized "
          f"{e2e['cold_over_randomized']:.2f}")
    res = e2e.get("resolve")
    if res:
        print(f"warm re-solve ({res['weight']} x {res['factor']:g}, program {res['program']}): "
              f"{res['resolve_ms']:.1f} ms median ({res['resolve_min_ms']:.1f} min, {res['resolve_cpu_ms']:.1f} ms CPU), "
              f"{res['resolve_iterations']} Ipopt iterations; from the trajectory alone "
              f"{res['cold_resolve_ms']:.1f} ms, {res['cold_resolve_iterations']} iterations")
    return e2e
