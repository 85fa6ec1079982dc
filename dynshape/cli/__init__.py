"""Command line: ``dynshape sensitivity | solve | compare | bench | campaign | validate``, one module per command.

Usage::

    dynshape sensitivity [--problem TOML] [--q Q1 Q2 ...] [--deg | --rad] [--point X Y]
                         [--out PNG] [--sweep]
    dynshape solve PROBLEM --planner {randomized,quintic,nlp} [--seed S] [--trials N]
                   --out DIR [--no-figures]
    dynshape compare [PROBLEM] [--trials N] [--seed S] [--out DIR] [--planners LIST]
    dynshape bench [PROBLEM] [--knots 40,80,160,320] [--repeats R] [--symbolic] [--out DIR]
    dynshape campaign SPEC --out DIR [--workers N | --scheduler ADDRESS] [--list] [--retry-errors]
                      [--no-progress] [--no-figures]
    dynshape export RESULT.json --format {csv,jointtrajectory,urscript} [--rate HZ] --out FILE
    dynshape validate PROBLEM [--planner NAME] [--plant MODEL.xml|URDF] [--trials N] [--seed S] --out DIR

Exit status: 0 success, 1 the plan did not succeed (its result is still written), 2 bad input
(one ``dynshape: error: ...`` line on stderr, never a traceback). Any other exception is a bug and
keeps its traceback.

Each command module (:data:`COMMANDS`) has ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dynshape.version import __version__
from dynshape.cli import bench, campaign, compare, export, sensitivity, solve, validate
from dynshape.errors import DynshapeError

__all__ = ["main", "build_parser", "COMMANDS"]

COMMANDS = (sensitivity, solve, compare, bench, campaign, validate, export)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, in the same format as the library's errors."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"dynshape: error: {message} (see '{self.prog} --help')\n")


def _first_line(text: str | None, default: str = "") -> str:
    for line in (text or "").strip().splitlines():
        if line.strip():
            return line.strip()
    return default


def build_parser() -> argparse.ArgumentParser:
    """The ``dynshape`` parser with every command."""
    parser = _Parser(prog="dynshape", description=(
        "Plan robot-arm tracking motions whose disturbance-induced tool errors fall along the path "
        "(dynamics shaping with the output-controllability sensitivity measure)."))
    parser.add_argument("--version", action="version", version=f"dynshape {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.NAME, help=cmd.HELP, description=cmd.HELP)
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
