"""``dynshape solve``: plan a motion, simulate it under the disturbance, write result.json and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path as FsPath

from dynshape.errors import DynshapeError
from dynshape.task import PLANNER_NAMES, load_problem

NAME = "solve"
HELP = "Plan a motion, simulate it under the disturbance and write result.json and figures."


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", help="problem file (TOML)")
    p.add_argument("--planner", required=True, choices=PLANNER_NAMES, help="planner")
    p.add_argument("--seed", type=int, default=0, help="random seed of planner and simulation (default 0)")
    p.add_argument("--trials", type=int, default=None,
                   help="Monte Carlo trials (default: the problem's disturbance.trials)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (result.json and figures; replaced only when the run succeeds)")
    p.add_argument("--no-figures", action="store_true", help="write result.json only")


def run(args: argparse.Namespace) -> int:
    from dynshape.evaluate import plan, simulate  # planning + the Pinocchio post-check
    from dynshape.output.files import AtomicOutputDir
    from dynshape.output.report import solve_report, summary_lines

    problem = load_problem(args.problem)
    trials = problem.disturbance.trials if args.trials is None else args.trials
    if trials < 1:
        raise DynshapeError(f"--trials must be >= 1, got {trials}")
    with AtomicOutputDir(args.out) as tmp:
        result = plan(problem, args.planner, args.seed)
        simulation = None
        if result.trajectory is not None:
            simulation = simulate(problem, result.trajectory, trials, args.seed)
        meta = {"command": "solve", "seed": args.seed, "trials": trials}
        written = solve_report(problem, result, simulation, tmp, figures=not args.no_figures, meta=meta)
    out = FsPath(args.out)
    for line in summary_lines(problem, result, simulation):
        print(line)
    print(f"wrote {', '.join(str(out / p.name) for p in written)}")
    if not result.success:
        print(f"dynshape: plan did not succeed: {result.status} (result written to {out / 'result.json'})",
              file=sys.stderr)
        return 1
    return 0
