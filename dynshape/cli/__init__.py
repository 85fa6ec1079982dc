"""Command line: ``dynshape sensitivity`` and ``dynshape solve`` (plus registered extensions).

Usage::

    dynshape sensitivity [--problem TOML] [--q Q1 Q2 ...] [--deg | --rad] [--point X Y]
                         [--out PNG] [--sweep]
    dynshape solve PROBLEM --planner {randomized,quintic,nlp} [--seed S] [--trials N]
                   --out DIR [--no-figures]
    dynshape compare [PROBLEM] [--trials N] [--seed S] [--out DIR] [--planners LIST]
    dynshape bench [PROBLEM] [--knots 40,80,160,320] [--repeats R] [--symbolic] [--out DIR]

Exit status: 0 success, 1 the plan did not succeed (its result is still written), 2 bad input
(one ``dynshape: error: ...`` line on stderr, never a traceback). Any other exception is a bug and
keeps its traceback.

Subcommands live in a registry (:data:`COMMANDS`). Modules listed in :data:`EXTENSION_MODULES`
are added when importable: each provides
``add_arguments(parser)`` and ``run(args) -> int``, optionally ``COMMAND`` (the subcommand name,
default the module's last name) and ``HELP`` (default the first docstring line).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from dynshape import __version__
from dynshape.errors import DynshapeError
from dynshape.task.problem import Problem, default_problem_path, load_problem

__all__ = ["main", "build_parser", "Command", "COMMANDS", "register", "EXTENSION_MODULES"]

EXTENSION_MODULES: tuple[str, ...] = ()  # modules registering further subcommands
PLANNERS = ("randomized", "quintic", "nlp")


@dataclass(frozen=True)
class Command:
    """A subcommand: its name, one-line help, argument setup and the function that runs it."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


COMMANDS: dict[str, Command] = {}


def register(command: Command) -> Command:
    """Add (or replace) a subcommand in the registry."""
    COMMANDS[command.name] = command
    return command


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, in the same format as the library's errors."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"dynshape: error: {message} (see '{self.prog} --help')\n")


def _first_line(text: str | None, default: str = "") -> str:
    for line in (text or "").strip().splitlines():
        if line.strip():
            return line.strip()
    return default


def _load_extensions() -> None:
    for modname in EXTENSION_MODULES:
        name = modname.rsplit(".", 1)[-1]
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name == modname:  # not written (yet): no subcommand
                continue
            _register_broken(name, exc)
            continue
        except Exception as exc:  # noqa: BLE001 - re-raised when the subcommand is used
            _register_broken(name, exc)
            continue
        name = getattr(mod, "COMMAND", name)
        if not (callable(getattr(mod, "add_arguments", None)) and callable(getattr(mod, "run", None))):
            continue  # a library module without a command line (yet)
        register(Command(name=name, help=getattr(mod, "HELP", _first_line(mod.__doc__, name)),
                         add_arguments=mod.add_arguments, run=mod.run))


def _register_broken(name: str, exc: BaseException) -> None:
    """A subcommand whose module fails to import: the other commands keep working, and using
    this one raises the import error with its traceback (it is a bug, not bad input)."""

    def add_arguments(p: argparse.ArgumentParser) -> None:
        p.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)

    def run(args: argparse.Namespace) -> int:
        raise exc

    register(Command(name=name, help=f"(unavailable: {type(exc).__name__}: {_first_line(str(exc))})",
                     add_arguments=add_arguments, run=run))


def build_parser() -> argparse.ArgumentParser:
    """The ``dynshape`` parser with every registered subcommand."""
    _load_extensions()
    parser = _Parser(prog="dynshape", description=(
        "Plan robot-arm tracking motions whose disturbance-induced tool errors fall along the path "
        "(dynamics shaping with the output-controllability sensitivity measure)."))
    parser.add_argument("--version", action="version", version=f"dynshape {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for cmd in COMMANDS.values():
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (see the module docstring)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args))
    except DynshapeError as exc:
        print(f"dynshape: error: {_first_line(str(exc), type(exc).__name__)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dynshape: interrupted (no output written)", file=sys.stderr)
        return 130


# --- shared helpers ------------------------------------------------------------------------------

def _load(path: str | None) -> Problem:
    return load_problem(default_problem_path() if path is None else path)


def _vec(v: np.ndarray, fmt: str = ".4f") -> str:
    return "(" + ", ".join(format(float(x), fmt) for x in np.atleast_1d(v)) + ")"


def _png_path(path: str) -> FsPath:
    out = FsPath(path)
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise DynshapeError(f"--out {path}: expected a .png (or .pdf / .svg) file name")
    return out


def _sibling(path: FsPath, tag: str) -> FsPath:
    return path.with_name(f"{path.stem}-{tag}{path.suffix}")


# --- sensitivity -----------------------------------------------------------------------------------

def _sensitivity_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--problem", metavar="TOML", help="problem file (default: the paper's arm and path, "
                   f"{default_problem_path().name})")
    p.add_argument("--q", nargs="+", type=float, metavar="Q",
                   help="posture, one value per joint (deg unless --rad; prismatic joints in m)")
    unit = p.add_mutually_exclusive_group()
    unit.add_argument("--deg", dest="rad", action="store_false", help="--q in degrees (default)")
    unit.add_argument("--rad", dest="rad", action="store_true", help="--q in radians")
    p.set_defaults(rad=False)
    p.add_argument("--point", nargs="+", type=float, metavar="X",
                   help="tool point of the self-motion report (default: the path start), m")
    p.add_argument("--samples", type=int, default=720,
                   help="tool-link angles per elbow branch in the self-motion sweep (default 720)")
    p.add_argument("--out", metavar="PNG", help="write the arm figure (Fig. 3a style) to PNG")
    p.add_argument("--sweep", action="store_true",
                   help="with --out, also write the self-motion sweep (Fig. 5 style) to PNG-sweep.png")


def _q_from_args(args: argparse.Namespace, problem: Problem) -> np.ndarray:
    robot = problem.robot
    values = np.asarray(args.q, float)
    if values.size != robot.n:
        raise DynshapeError(f"--q has {values.size} values but robot '{robot.name}' has {robot.n} joints "
                            f"({', '.join(robot.joint_names)})")
    if not np.all(np.isfinite(values)):
        raise DynshapeError("--q values must be finite numbers")
    if args.rad:
        return values
    rev = np.array(robot.kinds) == "R"
    return np.where(rev, np.deg2rad(values), values)


def _run_sensitivity(args: argparse.Namespace) -> int:
    from dynshape.measure.selfmotion import supports_self_motion

    problem = _load(args.problem)
    robot = problem.robot
    out = _png_path(args.out) if args.out else None
    if args.sweep and out is None:
        raise DynshapeError("--sweep writes a figure: give --out PNG as well")
    if args.sweep and not supports_self_motion(robot):
        raise DynshapeError(f"--sweep needs a planar 3R arm; robot '{robot.name}' has {robot.n} joints "
                            f"and task '{robot.task}'")
    print(f"problem: {problem.name} ({problem.source})")
    print(f"robot: {robot.name}, {robot.n} joints ({', '.join(robot.joint_names)}), task {robot.task}, "
          f"tool frame '{robot.frame}'")
    if args.q is not None:
        q = _q_from_args(args, problem)
        point = robot.position(q)
        _print_posture(problem, q)
    else:
        point = _point_from_args(args, problem)
        q = _self_motion_report(problem, point, args.samples)
    if out is not None:
        from dynshape.output.plot import plan as plot  # matplotlib only when a figure is asked for
        from dynshape.output.files import save_figure

        out.parent.mkdir(parents=True, exist_ok=True)
        save_figure(plot.arm(robot, q, path=problem.path), out)
        print(f"wrote {out}")
        if args.sweep:
            s, _ = problem.path.project(point[None, :])
            sweep = _sibling(out, "sweep")
            save_figure(plot.self_motion_sweep(robot, point, direction=problem.path.tangent(s[0]),
                                               samples=args.samples), sweep)
            print(f"wrote {sweep}")
    return 0


def _point_from_args(args: argparse.Namespace, problem: Problem) -> np.ndarray:
    if args.point is None:
        return problem.path.start
    point = np.asarray(args.point, float)
    if point.size != problem.robot.m:
        raise DynshapeError(f"--point has {point.size} coordinates but the task '{problem.robot.task}' "
                            f"has {problem.robot.m}")
    return point


def _print_posture(problem: Problem, q: np.ndarray) -> None:
    from dynshape.measure.sensitivity import normal_basis, sensitivity

    robot = problem.robot
    sens = sensitivity(robot, q)
    p = robot.position(q)
    s, dist = problem.path.project(p[None, :])
    t = problem.path.tangent(s[0])
    print(f"posture q: {_vec(np.rad2deg(q), '.2f')} deg")
    print(f"tool position: {_vec(p)} m (closest path point at s = {s[0]:.4f} m, {dist[0] * 1e3:.2f} mm away)")
    print(f"singular values: {', '.join(f'{v:.6g}' for v in sens.singular_values)}")
    print(f"u_max: {_vec(sens.u_max)}")
    print(f"u_min: {_vec(sens.u_min)}")
    print(f"condition number: {sens.condition_number:.2f}")
    print(f"path direction u_t: {_vec(t)}")
    print(f"deviation of u_max from the path direction: {np.rad2deg(sens.deviation_angle(t)):.3f} deg")
    across = float(np.linalg.norm(normal_basis(t).T @ sens.N))
    print(f"across-path gain |n^T N|: {across:.6g}")


def _self_motion_report(problem: Problem, point: np.ndarray, samples: int) -> np.ndarray:
    """Print the self-motion summary at ``point``; return the posture to draw (best aligned)."""
    from dynshape.measure.selfmotion import self_motion, supports_self_motion

    robot = problem.robot
    s, dist = problem.path.project(point[None, :])
    t = problem.path.tangent(s[0])
    if not supports_self_motion(robot):
        from dynshape.model.ik import closest_ik

        res = closest_ik(robot, point, robot.mid_configuration())
        if not res.success:
            raise DynshapeError(f"no posture of robot '{robot.name}' reaches {_vec(point)} m: {res.message}")
        print(f"self-motion sweep needs a planar 3R arm; posture closest to the mid configuration "
              f"reaching {_vec(point)} m:")
        _print_posture(problem, res.q)
        return res.q
    sm = self_motion(robot, point, samples=samples, direction=t)
    best = self_motion(robot, point, samples=samples, direction=t, refine=True)
    print(f"self-motion at {_vec(point)} m (path direction {_vec(t)}): {len(sm)} of {2 * samples} "
          f"sampled postures inside the joint limits")
    print(f"  condition number over the self-motion: {sm.condition_number.min():.2f} .. "
          f"{sm.condition_number.max():.2f}")
    print(f"  deviation of u_max from the path: {np.nanmin(sm.deviation_deg):.3f} .. "
          f"{np.nanmax(sm.deviation_deg):.3f} deg (sampled)")
    print(f"  across-path gain |n^T N|: min {np.nanmin(sm.across_gain):.4g}, median "
          f"{np.nanmedian(sm.across_gain):.4g}")
    print("best aligned postures (local minima of the deviation, refined; aligned by c first):")
    header = f"  {'q [deg]':<28} {'dev [deg]':>10} {'c':>7} {'|n^T N|':>9} {'branch':>6}"
    print(header)
    for i in range(len(best)):
        print(f"  {_vec(np.rad2deg(best.q[i]), '.2f'):<28} {best.deviation_deg[i]:>10.2g} "
              f"{best.condition_number[i]:>7.2f} {best.across_gain[i]:>9.4g} {int(best.branch[i]):>+6d}")
    pick = 0  # refined postures are ranked: the aligned one with the largest c first
    j = int(np.nanargmin(sm.across_gain))
    label = "aligned, largest c" if best.deviation_deg[pick] < 1e-3 else "none aligned: least deviation"
    print(f"paper's choice ({label}): {_vec(np.rad2deg(best.q[pick]), '.2f')} deg, "
          f"c = {best.condition_number[pick]:.2f}")
    print(f"lowest across-path gain (sampled): {_vec(np.rad2deg(sm.q[j]), '.2f')} deg, "
          f"|n^T N| = {sm.across_gain[j]:.4g}, deviation {sm.deviation_deg[j]:.2f} deg, "
          f"c = {sm.condition_number[j]:.2f}")
    return best.q[pick]


register(Command("sensitivity", "Print the sensitivity measure at a posture, or the self-motion "
                 "report at a tool point.", _sensitivity_arguments, _run_sensitivity))


# --- solve ---------------------------------------------------------------------------------------

def _solve_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", help="problem file (TOML)")
    p.add_argument("--planner", required=True, choices=PLANNERS, help="planner")
    p.add_argument("--seed", type=int, default=0, help="random seed of planner and simulation (default 0)")
    p.add_argument("--trials", type=int, default=None,
                   help="Monte Carlo trials (default: the problem's disturbance.trials)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory (result.json and figures; replaced only when the run succeeds)")
    p.add_argument("--no-figures", action="store_true", help="write result.json only")


def _run_solve(args: argparse.Namespace) -> int:
    from dynshape.evaluate.check import plan  # planners.plan + the Pinocchio post-check
    from dynshape.output.files import AtomicOutputDir
    from dynshape.output.report import solve_report, summary_lines
    from dynshape.evaluate.simulate import simulate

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


register(Command("solve", "Plan a motion, simulate it under the disturbance and write result.json "
                 "and figures.", _solve_arguments, _run_solve))


def _compare_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", nargs="?", default=None,
                   help="problem file (TOML); default: the paper's task")
    p.add_argument("--trials", type=int, default=None,
                   help="Monte Carlo trials (default: the problem's disturbance.trials)")
    p.add_argument("--seed", type=int, default=0, help="seed of planners and disturbance (default 0)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write compare.json and figures to DIR (replaced only when the run succeeds)")
    p.add_argument("--planners", default="nlp,randomized,quintic",
                   help="comma-separated planners (default nlp,randomized,quintic)")
    p.add_argument("--no-figures", action="store_true", help="write compare.json only")


def _run_compare(args: argparse.Namespace) -> int:
    from dynshape.studies.compare import compare
    from dynshape.output.files import AtomicOutputDir
    from dynshape.output.report import compare_report

    problem = _load(args.problem)
    if args.trials is not None and args.trials < 1:
        raise DynshapeError(f"--trials must be >= 1, got {args.trials}")
    planners = tuple(p.strip() for p in args.planners.split(",") if p.strip())
    for name in planners:
        if name not in PLANNERS:
            raise DynshapeError(f"--planners: unknown planner {name!r} (available: {', '.join(PLANNERS)})")
    if args.out is None:
        result = compare(problem, trials=args.trials, seed=args.seed, planners=planners)
    else:
        with AtomicOutputDir(args.out) as tmp:
            result = compare(problem, trials=args.trials, seed=args.seed, planners=planners)
            written = compare_report(result, tmp, figures=not args.no_figures)
    print(f"problem {problem.name}: {result.trials} disturbed trials per planner, seed {result.seed}")
    print(result.table())
    for name, res in result.results.items():
        if not res.success:
            print(f"{name}: {res.status}")
    if args.out is not None:
        out = FsPath(args.out)
        print(f"wrote {', '.join(str(out / p.name) for p in written)}")
    failed = [name for name, res in result.results.items() if not res.success]
    if failed:
        print(f"dynshape: planners did not succeed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


register(Command("compare", "Run the NLP, the randomized baseline and the quintic comparison on one "
                 "problem, simulate each under the same disturbance draws, print a table and write "
                 "compare.json and figures.", _compare_arguments, _run_compare))


def _int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or any(v < 2 for v in values):
        raise argparse.ArgumentTypeError(f"expected knot counts >= 2, got {text!r}")
    return values


def _bench_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("problem", metavar="PROBLEM", nargs="?", default=None,
                   help="problem file (TOML); default: the paper's task")
    p.add_argument("--knots", type=_int_list, default=[40, 80, 160, 320],
                   help="comma-separated knot counts (default 40,80,160,320)")
    p.add_argument("--repeats", type=int, default=3, help="repeats per setting, median reported (default 3)")
    p.add_argument("--graph", choices=("sx", "mx"), default=None, help="NLP expression graph")
    p.add_argument("--symbolic", action="store_true",
                   help="also time the CasADi mirror (build, evaluation) for the problem's robot and a 7-joint arm")
    p.add_argument("--out", default=None, metavar="DIR", help="write bench.json to DIR")


def _run_bench(args: argparse.Namespace) -> int:
    from dynshape.studies.bench import bench_knots, bench_symbolic, format_table
    from dynshape.output.files import write_json_atomic

    problem = _load(args.problem)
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
    if args.out is not None:
        FsPath(args.out).mkdir(parents=True, exist_ok=True)
        path = write_json_atomic(FsPath(args.out) / "bench.json", data)
        print(f"wrote {path}")
    return 0


register(Command("bench", "Benchmark the NLP (build and solve time against the number of knots) and "
                 "the randomized planner in one run; print a table and write bench.json.",
                 _bench_arguments, _run_bench))
