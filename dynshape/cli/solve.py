"""``dynshape solve``: plan a motion, simulate it under the disturbance, write result.json and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path as FsPath

from dynshape.cli.common import add_tracking_arguments, tracking_from_args
from dynshape.errors import DynshapeError
from dynshape.task import PLANNER_NAMES, load_problem

NAME = "solve"
HELP = ("Plan a motion, predict and simulate it under the disturbance and controller, write result.json "
        "and figures (a failed plan goes to result.failed.json and leaves an earlier result alone).")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", help="problem file (TOML)")
    p.add_argument("--planner", default="nlp", choices=PLANNER_NAMES, help="planner (default: nlp)")
    p.add_argument("--seed", type=int, default=0, help="random seed of planner and simulation (default 0)")
    p.add_argument("--trials", type=int, default=None,
                   help="Monte Carlo trials (default: the problem's disturbance.trials)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (result.json and figures; replaced only when the run succeeds)")
    p.add_argument("--no-figures", action="store_true", help="write result.json only")
    add_tracking_arguments(p)


def run(args: argparse.Namespace) -> int:
    from dynshape.evaluate import plan, predict, simulate  # planning + the Pinocchio post-check
    from dynshape.output.files import AtomicOutputDir, write_json_atomic
    from dynshape.output.report import result_record, solve_report, summary_lines

    problem = load_problem(args.problem)
    trials = problem.disturbance.trials if args.trials is None else args.trials
    if trials < 1:
        raise DynshapeError(f"--trials must be >= 1, got {trials}")
    tracking = tracking_from_args(args, problem)
    if tracking is not None:
        problem = problem.with_changes(tracking=tracking)
    out = FsPath(args.out)
    meta = {"command": "solve", "seed": args.seed, "trials": trials}
    if problem.constant_speed is not None and problem.constant_speed.maximize:
        from dynshape.studies.max_speed import max_speed  # timing.speed = "max"
        found = max_speed(problem, seed=args.seed)
        problem, meta["max_speed"] = found.problem, found.to_dict()
        print(f"travel speed {found.speed:.4g} m/s (at +{found.margin:.0%}: {found.breaks})")
    result = plan(problem, args.planner, args.seed)
    if not result.success:
        # A failed plan never replaces an earlier result: it is written beside it.
        out.mkdir(parents=True, exist_ok=True)
        failed = write_json_atomic(out / "result.failed.json", result_record(problem, result, None, meta))
        for line in summary_lines(problem, result, None):
            print(line)
        print(f"dynshape: plan did not succeed: {result.message} (written to {failed}; "
              f"{'an earlier result.json is left as it was' if (out / 'result.json').exists() else 'no result.json'})",
              file=sys.stderr)
        return 1
    with AtomicOutputDir(out) as tmp:
        prediction = predict(problem, result.trajectory)
        simulation = simulate(problem, result.trajectory, trials, args.seed)
        written = solve_report(problem, result, simulation, tmp, figures=not args.no_figures, meta=meta,
                               prediction=prediction)
    (out / "result.failed.json").unlink(missing_ok=True)  # a stale failure no longer describes DIR
    for line in summary_lines(problem, result, simulation, prediction):
        print(line)
    print(f"wrote {', '.join(str(out / p.name) for p in written)}")
    return 0
