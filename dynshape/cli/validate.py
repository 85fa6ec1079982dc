"""``dynshape validate``: plan a motion and track it in MuJoCo, write result.json and figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path as FsPath

from dynshape.cli.common import add_tracking_arguments, positive_int, tracking_from_args
from dynshape.task import PLANNER_NAMES, load_problem

NAME = "validate"
HELP = ("Plan a motion and track it in MuJoCo (the planning URDF compiled by MuJoCo, or --plant MODEL) with "
        "the problem's controller and disturbances; write result.json and the simulate figures.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", help="problem file (TOML)")
    p.add_argument("--planner", default="nlp", choices=PLANNER_NAMES, help="planner (default: nlp)")
    p.add_argument("--plant", default=None, metavar="MODEL",
                   help="MJCF (.xml) or URDF model of the real arm, joints named as the planning model's "
                        "(default: the planning URDF)")
    p.add_argument("--seed", type=int, default=0, help="random seed of planner and disturbance draws (default 0)")
    p.add_argument("--trials", type=int, default=None,
                   help="disturbed trials (default: the problem's disturbance.trials)")
    p.add_argument("--substeps", type=int, default=None,
                   help="plant steps per controller period (rate_hz) or per disturbance period (continuous)")
    p.add_argument("--compare", action="store_true",
                   help="also run the project's Monte Carlo on the same draws and report both")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (result.json and figures; replaced only when the run succeeds)")
    p.add_argument("--no-figures", action="store_true", help="write result.json only")
    add_tracking_arguments(p)


def run(args: argparse.Namespace) -> int:
    from dynshape.evaluate import plan, simulate
    from dynshape.evaluate.mujoco_plant import import_mujoco
    from dynshape.evaluate.validate import plant_for, validate
    from dynshape.output.files import AtomicOutputDir
    from dynshape.output.report import solve_report, summary_lines

    import_mujoco()  # before planning: a missing engine is a one-line error, not minutes later
    problem = load_problem(args.problem)
    trials = positive_int("--trials", problem.disturbance.trials if args.trials is None else args.trials)
    positive_int("--substeps", args.substeps)
    tracking = tracking_from_args(args, problem)
    if tracking is not None:
        problem = problem.with_changes(tracking=tracking)
    plant = plant_for(problem, args.plant)  # a bad plant file fails before planning
    result = plan(problem, args.planner, args.seed)
    if not result.success:
        for line in summary_lines(problem, result, None):
            print(line)
        print(f"dynshape: plan did not succeed: {result.message} (nothing validated or written)", file=sys.stderr)
        return 1
    out = FsPath(args.out)
    with AtomicOutputDir(out) as tmp:
        run_ = validate(problem, result.trajectory, plant=plant, trials=trials, seed=args.seed,
                        substeps=args.substeps)
        meta = {"command": "validate", "seed": args.seed, "trials": trials, "engine": run_.backend,
                "plant": plant.source}
        mc = None
        if args.compare:
            mc = simulate(problem, result.trajectory, trials, args.seed)
            meta["monte_carlo"] = mc.to_dict()
        written = solve_report(problem, result, run_, tmp, figures=not args.no_figures, meta=meta)
    for line in summary_lines(problem, result, run_):
        print(line.replace("simulation (", "MuJoCo (", 1))
    if mc is not None:
        ratio = run_.across_rms_m / mc.across_rms_m if mc.across_rms_m > 0 else float("nan")
        print(f"project Monte Carlo ({mc.trials} trials): across-path RMS {mc.across_rms_m * 1e3:.3f} mm "
              f"(MuJoCo / project {ratio:.3f})")
    print(f"plant: {plant.source}")
    print(f"wrote {', '.join(str(out / p.name) for p in written)}")
    return 0
