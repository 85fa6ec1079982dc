"""``dynshape compare``: every planner on one problem under the same disturbance draws."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path as FsPath

from dynshape.cli.common import add_tracking_arguments, load, tracking_from_args
from dynshape.errors import DynshapeError

NAME = "compare"
HELP = ("Run the NLP, the randomized baseline and the quintic comparison on one problem, predict and "
        "simulate each under the same disturbance draws and controller, print a table and write "
        "compare.json and figures.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", nargs="?", default=None,
                   help="problem file (TOML); default: the paper's task with PD tracking")
    p.add_argument("--trials", type=int, default=None,
                   help="Monte Carlo trials (default: the problem's disturbance.trials)")
    p.add_argument("--seed", type=int, default=0, help="seed of planners and disturbance (default 0)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write compare.json and figures to DIR (replaced only when the run succeeds)")
    p.add_argument("--planners", default=None,
                   help="comma-separated planners, 'nlp:OBJECTIVE' for the NLP with another objective "
                        "(default: nlp,randomized,quintic, plus nlp:covariance in closed loop)")
    p.add_argument("--no-figures", action="store_true", help="write compare.json only")
    add_tracking_arguments(p)


def run(args: argparse.Namespace) -> int:
    from dynshape.output.files import AtomicOutputDir
    from dynshape.output.report import compare_report
    from dynshape.studies.comparison import compare, parse_entry

    problem = load(args.problem)
    if args.trials is not None and args.trials < 1:
        raise DynshapeError(f"--trials must be >= 1, got {args.trials}")
    tracking = tracking_from_args(args, problem)
    planners = None
    if args.planners is not None:
        planners = tuple(p.strip() for p in args.planners.split(",") if p.strip())
        for entry in planners:
            try:
                parse_entry(entry)
            except DynshapeError as exc:
                raise DynshapeError(f"--planners: {exc}") from None
    kw = dict(trials=args.trials, seed=args.seed, planners=planners, tracking=tracking)
    if args.out is None:
        result = compare(problem, **kw)
    else:
        with AtomicOutputDir(args.out) as tmp:
            result = compare(problem, **kw)
            written = compare_report(result, tmp, figures=not args.no_figures)
    loop = result.tracking.to_dict()
    print(f"problem {problem.name}: {result.trials} disturbed trials per planner, seed {result.seed}, "
          f"controller {loop.pop('controller')}{' ' + str(loop) if len(loop) > 1 else ''}")
    print(result.table())
    for name, res in result.results.items():
        if not res.success:
            print(f"{name}: {res.message}")
    if args.out is not None:
        out = FsPath(args.out)
        print(f"wrote {', '.join(str(out / p.name) for p in written)}")
    failed = [name for name, res in result.results.items() if not res.success]
    if failed:
        print(f"dynshape: planners did not succeed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
