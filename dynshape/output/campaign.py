"""A campaign's output directory: results as runs finish, resume, summary and figure.

:func:`run_campaign` runs the runs of a spec that ``out`` does not hold yet through an executor
(:mod:`dynshape.studies.campaign.engine`) and writes::

    results.csv            one row per run (COLUMNS), in the spec's order, rewritten atomically
    runs/<id>/result.json  each run's record (plan, prediction, Monte Carlo, or the error), atomic
    summary.csv / .txt     mean and spread over seeds per problem x planner x variant
    figures/<name>-rms.png across / along RMS by planner and controller, problems on the x axis
    campaign.json          the spec and its runs

Nothing is lost: a run's ``result.json`` is written as soon as it finishes and is the source of
truth; ``results.csv`` is a view rebuilt from them (a temporary file renamed over the old one).
Started again with the same spec and ``out`` (after a crash, a kill, Ctrl-C), a campaign runs only
the ids without a result and ends with every row exactly once; earlier rows are copied from
their records unchanged. One campaign at a time writes to a directory (a lock file).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import io
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynshape.version import __version__
from dynshape.cache import read_json, write_atomic
from dynshape.errors import DynshapeError
from dynshape.output.files import save_figure, to_jsonable, write_json_atomic
from dynshape.studies.campaign import (COLUMNS, LABEL_COLUMNS, SUMMARY_COLUMNS, CampaignSpec, Run, completed,
                                       default_workers, expand, format_summary, load_spec, local_pool, summarize)
from dynshape.studies.campaign.execute import base_row

__all__ = ["CampaignResult", "run_campaign", "read_results_csv", "results_csv_text", "write_reports",
           "campaign_lock", "RESULTS"]

RESULTS = "results.csv"
_LOCK = ".campaign.lock"
# dynshape.cache writes private (0600) files; a campaign's tables are for sharing: 0666 - umask.
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    out : Path
    runs : list of Run
        Every run of the spec, in order.
    rows : list of dict
        One row per run with a record (all of them unless interrupted), in order.
    ran : int
        Runs executed by this call (executor failures included).
    reused : int
        Runs whose result was already in ``out``.
    elapsed_s : float
    files : list of Path
        Summary and figure files written.
    foreign : int
        Results under ``out/runs`` that are not runs of this spec (an edited spec, another
        dynshape version): kept, not in ``results.csv``.
    """

    out: Path
    runs: list[Run]
    rows: list[dict]
    ran: int = 0
    reused: int = 0
    elapsed_s: float = 0.0
    files: list[Path] = field(default_factory=list)
    foreign: int = 0

    @property
    def errors(self) -> int:
        """Rows holding an error."""
        return sum(1 for r in self.rows if r.get("error"))

    @property
    def failed(self) -> int:
        """Runs that did not succeed (errors included)."""
        return sum(1 for r in self.rows if not r.get("success"))


# --- CSV ----------------------------------------------------------------------------------------

def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""  # repr: every digit, read back exactly
    return str(value)


def results_csv_text(rows: Iterable[Mapping[str, Any]], columns: Sequence[str] = COLUMNS) -> str:
    """CSV text of ``rows`` (header first; None and non-finite numbers as empty cells)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def _write_text(path: Path, text: str) -> Path:
    write_atomic(path, text)
    os.chmod(path, _FILE_MODE)
    return path


def read_results_csv(path: str | os.PathLike) -> list[dict[str, str]]:
    """Rows of a ``results.csv`` (or of a campaign directory's) as dicts of strings."""
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return list(csv.DictReader(fh))
    except FileNotFoundError:
        raise DynshapeError(f"no campaign results at {path}") from None


class _CsvView:
    """``results.csv`` rebuilt from the finished rows, in the spec's order.

    Rewritten after every finished run unless the last rewrite took long relative to the time
    since (a large CSV then costs the driver at most ~10% of its time); the records themselves
    are on disk already, so a lagging CSV loses nothing.
    """

    def __init__(self, path: Path, runs: list[Run], rows: dict[str, dict]):
        self.path, self.runs, self.rows = path, runs, rows
        self._last_end = self._last_cost = 0.0
        self.dirty = True

    def ordered(self) -> list[dict]:
        return [self.rows[r.id] for r in self.runs if r.id in self.rows]

    def write(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.dirty or (not force and now - self._last_end < 10 * self._last_cost):
            return
        _write_text(self.path, results_csv_text(self.ordered()))
        self._last_end = time.perf_counter()
        self._last_cost = self._last_end - now
        self.dirty = False


# --- the directory ------------------------------------------------------------------------------

@contextlib.contextmanager
def campaign_lock(out: Path) -> Iterator[None]:
    """Hold ``out``'s lock: one campaign at a time per directory (released by the OS if we die)."""
    try:
        import fcntl
    except ModuleNotFoundError:  # Windows: no lock
        yield
        return
    with open(out / _LOCK, "a+") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise DynshapeError(f"another campaign is writing to {out} (lock {out / _LOCK})") from None
        yield


def _record_path(out: Path, run_id: str) -> Path:
    return out / "runs" / run_id / "result.json"


def _finished_rows(out: Path, runs: list[Run], retry_errors: bool) -> dict[str, dict]:
    """Rows of the runs ``out`` holds a result of. Executor failures (and, with ``retry_errors``,
    every error) are left out, so that those runs run again; labels come from the current spec."""
    rows = {}
    for run in runs:
        record = read_json(_record_path(out, run.id))
        if not isinstance(record, dict) or record.get("id") != run.id or not isinstance(record.get("row"), dict):
            continue  # missing or unreadable: run it
        if record.get("retry") or (retry_errors and record.get("error")):
            continue
        label = base_row(run)
        rows[run.id] = {**dict.fromkeys(COLUMNS), **record["row"], **{k: label[k] for k in LABEL_COLUMNS}}
    return rows


def _write_record(out: Path, record: dict) -> None:
    path = _record_path(out, record["id"])
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        write_json_atomic(path, record)
    except TypeError:  # something in a planner's info JSON does not know: written as text
        write_json_atomic(path, json.loads(json.dumps(to_jsonable(record), default=str)))


def _clean_stale(out: Path) -> None:
    """Temporary files of a campaign killed while writing (we hold the lock: nobody writes now)."""
    for pattern in (".*.tmp", ".*.tmp.*", "runs/*/.*.tmp", "figures/.*.tmp.*"):
        for p in out.glob(pattern):
            with contextlib.suppress(OSError):
                p.unlink()


def write_reports(out: str | os.PathLike, name: str, rows: list[dict], figures: bool = True) -> list[Path]:
    """``summary.csv``, ``summary.txt`` and (``figures``) ``figures/<name>-rms.png`` under ``out``."""
    out = Path(out)
    summary = summarize(rows)
    written = [_write_text(out / "summary.csv", results_csv_text(summary, SUMMARY_COLUMNS)),
               _write_text(out / "summary.txt", format_summary(summary) + "\n")]
    if figures and any(r.get("across_rms_m") not in (None, "") for r in rows):
        from dynshape.output.plot.campaign import campaign_rms  # matplotlib only for the figure

        (out / "figures").mkdir(exist_ok=True)
        written.append(save_figure(campaign_rms(rows, title=f"{name}: across / along RMS by planner and "
                                                            "controller"), out / "figures" / f"{name}-rms.png"))
    return written


def _progress_bar(total: int, initial: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", disable=not enabled, file=sys.stderr,
                dynamic_ncols=True, smoothing=0.1)


def run_campaign(spec: CampaignSpec | str | os.PathLike, out: str | os.PathLike,
                 executor: cf.Executor | None = None, *, workers: int | None = None,
                 progress: bool | None = None, retry_errors: bool = False, figures: bool = True,
                 max_pending: int | None = None) -> CampaignResult:
    """Run the campaign's runs that ``out`` has no result of, and write the results under ``out``.

    Parameters
    ----------
    spec : CampaignSpec or path of a spec file
    out : path
        Output directory (created).
    executor : concurrent.futures.Executor, optional
        Where runs execute, e.g. ``distributed.Client(address).get_executor(pure=False)``; left
        running. Default: a local process pool of ``workers`` processes, stopped at the end.
    workers : int, optional
        Size of the default pool (default: the CPUs available); 0 runs in this process.
    progress : bool, optional
        Progress bar over runs on stderr (default: when stderr is a terminal).
    retry_errors : bool
        Also run again the runs recorded with an error (executor failures always are).
    figures : bool
        Draw the summary figure.
    max_pending : int, optional
        Runs submitted and not finished at any time (default: 4 x workers, at least 64).

    Raises
    ------
    DynshapeError
        A bad spec (:class:`~dynshape.studies.campaign.SpecError`), an unusable ``out``, or
        another campaign writing to it. A run that raises is a row with its error instead.
    """
    t_start = time.perf_counter()
    if not isinstance(spec, CampaignSpec):
        spec = load_spec(spec)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise DynshapeError(f"workers must be an integer >= 0, got {workers!r}")
    runs = expand(spec)
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise DynshapeError(f"output directory {out} exists and is not a directory")
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DynshapeError(f"cannot create output directory {out}: {exc.strerror}") from None
    if progress is None:
        progress = sys.stderr.isatty()
    with campaign_lock(out):
        _clean_stale(out)
        write_json_atomic(out / "campaign.json", {"dynshape_version": __version__, "spec": spec.to_dict(),
                                                  "runs": [r.describe() for r in runs]})
        rows = _finished_rows(out, runs, retry_errors)
        reused = len(rows)
        todo = [r for r in runs if r.id not in rows]
        view = _CsvView(out / RESULTS, runs, rows)
        view.write(force=True)
        ran = 0
        if todo:
            n_workers = default_workers() if workers is None else workers
            window = max_pending or max(64, 4 * max(1, n_workers))
            with contextlib.ExitStack() as stack:
                if executor is None:
                    executor = stack.enter_context(local_pool(min(n_workers, len(todo))))
                    cancel = False  # local_pool stops its own workers
                else:
                    cancel = True
                bar = stack.enter_context(_progress_bar(len(runs), reused, f"campaign {spec.name}", progress))
                finished = stack.enter_context(contextlib.closing(completed(executor, todo, window, cancel)))
                try:
                    for run, record in finished:
                        _write_record(out, record)
                        rows[run.id] = {**dict.fromkeys(COLUMNS), **record["row"]}
                        view.dirty = True
                        ran += 1
                        bar.update(1)
                        view.write()
                finally:
                    view.write(force=True)  # interrupted too: the CSV holds what is done
        rows_out = view.ordered()
        files = write_reports(out, spec.name, rows_out, figures=figures)
        ids = {r.id for r in runs}
        foreign = sum(1 for p in (out / "runs").iterdir() if p.name not in ids)
    return CampaignResult(out=out, runs=runs, rows=rows_out, ran=ran, reused=reused,
                          elapsed_s=time.perf_counter() - t_start, files=files, foreign=foreign)
