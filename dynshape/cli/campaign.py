"""``dynshape campaign``: a campaign spec on a local process pool or a Dask cluster.

``dynshape campaign SPEC --out DIR [--workers N | --scheduler ADDRESS] [--list] [--retry-errors]
[--no-progress] [--no-figures]``

Writes ``DIR/results.csv`` (one row per run, rewritten atomically as runs finish),
``DIR/runs/<id>/result.json``, ``DIR/summary.csv``, ``DIR/summary.txt`` and
``DIR/figures/<name>-rms.png``. Started again with the same spec and ``--out``, only the runs
without a result run. Exit status: 0 every run succeeded, 1 some did not or raised (their rows
hold the status and error), 2 bad input (one ``dynshape: error:`` line), 130 interrupted (the
finished runs are kept).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from dynshape.errors import DynshapeError

NAME = "campaign"
HELP = ("Run a campaign spec (problems x planners x variants x seeds, each planned, predicted and "
        "simulated) on a local process pool or a Dask cluster; write results.csv, each run's "
        "result.json, a summary and a figure. Resumes where a killed campaign stopped.")


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", metavar="SPEC", help="campaign spec (TOML)")
    p.add_argument("--out", metavar="DIR", help="output directory (required unless --list); runs whose "
                   "result DIR holds already are not run again")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_workers, default=None, metavar="N",
                       help="local worker processes (default: the CPUs available; 0: in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on a Dask cluster (e.g. tcp://host:8786); needs dynshape[dask]")
    p.add_argument("--list", action="store_true", help="print the runs (id, problem, planner, variant, "
                   "controller, seed, trials) and which ones DIR holds; run nothing")
    p.add_argument("--retry-errors", action="store_true", help="also run again the runs whose rows hold an error")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="no summary figure")


def _connect(address: str):
    from dynshape.studies.campaign.execute import first_line

    try:
        from distributed import Client
    except ModuleNotFoundError:
        raise DynshapeError("--scheduler needs dask.distributed (pip install 'dynshape[dask]')") from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise DynshapeError(f"--scheduler {address}: cannot connect: {first_line(exc)}") from None


def _list(spec, out: Path | None) -> int:
    from dynshape.studies.campaign import expand

    runs = expand(spec)
    have = set()
    if out is not None and (out / "runs").is_dir():
        have = {p.name for p in (out / "runs").iterdir() if (p / "result.json").is_file()}
    print(f"campaign {spec.name}: {len(runs)} runs" + (f", {len(have & {r.id for r in runs})} in {out}" if out else ""))
    width = max(len(r.problem.name) for r in runs)
    vwidth = max(len(r.variant) for r in runs)
    for r in runs:
        print(f"{r.id}  {r.problem.name:<{width}}  {r.planner:<10}  {r.variant:<{vwidth}}  {r.controller:<15}  "
              f"seed {r.seed:<4} trials {r.trials}{'  done' if r.id in have else ''}")
    return 0


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except BrokenPipeError:  # e.g. `dynshape campaign SPEC --list | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


def _run(args: argparse.Namespace) -> int:
    from dynshape.output.campaign import run_campaign
    from dynshape.studies.campaign import format_summary, load_spec, summarize

    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else None
    if args.list:
        return _list(spec, out)
    if out is None:
        raise DynshapeError("--out DIR is required (or --list to print the runs)")
    client = executor = None
    if args.scheduler:
        client = _connect(args.scheduler)
        executor = client.get_executor(pure=False)  # pure=False: a run is never deduplicated by Dask
    try:
        result = run_campaign(spec, out, executor, workers=args.workers, progress=not args.no_progress,
                              retry_errors=args.retry_errors, figures=not args.no_figures)
    except KeyboardInterrupt:
        print(f"dynshape: interrupted; the finished runs are in {out} (run the same command to resume)",
              file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    print(f"campaign {spec.name}: {len(result.runs)} runs, {result.ran} run now, "
          f"{result.reused} already in {out} ({result.elapsed_s:.1f} s)")
    if result.foreign:
        print(f"note: {result.foreign} results in {out / 'runs'} are not runs of this spec (kept, not in results.csv)")
    print(format_summary(summarize(result.rows)))
    print(f"wrote {out / 'results.csv'}, {', '.join(str(p) for p in result.files)}")
    if result.failed:
        print(f"dynshape: {result.failed} of {len(result.rows)} runs did not succeed ({result.errors} raised an "
              f"error); see the code, status and error columns of {out / 'results.csv'}", file=sys.stderr)
        return 1
    return 0
