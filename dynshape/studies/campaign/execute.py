"""One run on a worker: load the problem by content, plan, predict, Monte Carlo; never raise.

:func:`execute_run` is what the executors run. It returns the run's *record* (its row of
``results.csv`` and the full plan, prediction and Monte Carlo statistics); a run that raises
becomes a record with the error (stage, type, message, traceback) and ``success = False``.

A worker keeps the problems it loaded (by content digest, a few per thread): a second run of the
same problem reuses its robot and what dynshape caches per robot (the CasADi mirror, the RK4
step, the NLP), so those are built once per worker and problem, not once per run. Compiled
functions come from the worker's own disk cache (:func:`dynshape.cache.compiled_function`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
import traceback
from typing import Any

from dynshape.cache.lru import LRUCache
from dynshape.evaluate import plan, predict, simulate
from dynshape.studies.campaign.runs import ProblemContent, Run, materialized
from dynshape.task.problem import Problem

__all__ = ["COLUMNS", "TIME_COLUMNS", "LABEL_COLUMNS", "execute_run", "executor_error", "base_row", "clear_problem_cache",
           "first_line", "THREAD_VARS"]

#: Columns of ``results.csv``, in order.
COLUMNS: tuple[str, ...] = (
    "id", "problem", "problem_file", "planner", "variant", "options", "controller", "tracking", "seed", "trials",
    "success", "code", "status", "error",
    "solve_time_s", "build_time_s", "run_time_s",
    "max_deviation_deg", "min_condition_number", "nominal_path_error_m",
    "predicted_across_rms_m", "predicted_along_rms_m",
    "across_rms_m", "along_rms_m", "across_max_m",
)
#: Columns that measure wall time: they differ between two executions of the same run.
TIME_COLUMNS: tuple[str, ...] = ("solve_time_s", "build_time_s", "run_time_s")
#: Columns that describe a run (not computed by it): taken from the spec on resume.
LABEL_COLUMNS: tuple[str, ...] = ("id", "problem", "problem_file", "planner", "variant", "options",
                                  "controller", "tracking", "seed", "trials")
#: Environment variables that set the BLAS / OpenMP threads of a worker process.
THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
_PROBLEM_CACHE_SIZE = 16


class _ProblemCache(threading.local):
    """Loaded problems by content digest, per thread: a worker thread reuses its own robots
    (a worker process with one thread, the local pool or ``dask worker --nthreads 1``, has one)."""

    def __init__(self):
        self.problems: LRUCache[str, Problem] = LRUCache(_PROBLEM_CACHE_SIZE)


_CACHE = _ProblemCache()


def _problem(content: ProblemContent) -> Problem:
    """The problem of ``content`` from this thread's cache (least recently used dropped)."""
    def load() -> Problem:
        with materialized(content) as problem:
            pass
        return problem

    return _CACHE.problems.get_or_build(content.digest, load)


def clear_problem_cache() -> None:
    """Forget the problems loaded by this thread (their compiled functions go with them)."""
    _CACHE.problems.clear()


def first_line(text: Any) -> str:
    """The first non-blank line of ``str(text)``, stripped ("" if none)."""
    for line in str(text).strip().splitlines():
        if line.strip():
            return line.strip()
    return ""


def _num(x: Any) -> float | None:
    """A finite float, or None (NaN, infinite, missing): an empty cell of the CSV."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


def base_row(run: Run) -> dict:
    """The row of ``run`` with its labels filled in and nothing computed yet."""
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(id=run.id, problem=run.problem.name, problem_file=run.problem.file, planner=run.planner,
               variant=run.variant, options=_canonical(run.options), controller=run.controller,
               tracking=_canonical(run.tracking), seed=run.seed, trials=run.trials, success=False)
    return row


def _worker() -> dict:
    return {"host": socket.gethostname(), "pid": os.getpid(), "cwd": os.getcwd(),
            "threads": {v: os.environ.get(v) for v in THREAD_VARS[:2]}}


def execute_run(run: Run) -> dict:
    """Plan, predict and simulate one run; a run that raises is recorded, not raised.

    The plan is post-checked (without the randomized baseline beside it); every plan with a
    trajectory is then predicted (:func:`dynshape.predict`, the linearized closed loop under the
    problem's controller) and simulated (:func:`dynshape.simulate`, ``run.trials`` trials seeded
    with ``run.seed``).

    Returns
    -------
    dict
        ``{"id", "run", "row", "plan", "prediction", "monte_carlo", "error", "retry", "worker"}``:
        ``row`` holds plain numbers (None for NaN / infinite), the others what the results'
        ``to_dict()`` give (numpy arrays included).
    """
    t0 = time.perf_counter()
    row = base_row(run)
    record: dict[str, Any] = {"id": run.id, "run": run.describe(), "row": row, "plan": None,
                              "prediction": None, "monte_carlo": None, "error": None, "retry": False,
                              "worker": _worker()}
    stage = "load"
    try:
        problem = _problem(run.problem)
        stage = "plan"
        result = plan(problem, planner=run.planner, seed=run.seed, check_baseline=False, **run.options)
        figures = result.check.figures if result.check is not None else {}
        row.update(success=bool(result.success), code=result.status.value, status=first_line(result.message),
                   solve_time_s=_num(result.solve_time_s), build_time_s=_num(result.build_time_s),
                   max_deviation_deg=_num(result.max_deviation_deg),
                   min_condition_number=_num(result.min_condition_number),
                   nominal_path_error_m=_num(figures.get("nominal_path_error_m")))
        record["plan"] = result.to_dict()
        if result.trajectory is not None:
            stage = "predict"
            pred = predict(problem, result.trajectory)
            row.update(predicted_across_rms_m=_num(pred.across_rms_m), predicted_along_rms_m=_num(pred.along_rms_m))
            record["prediction"] = pred.to_dict()
            stage = "simulate"
            sim = simulate(problem, result.trajectory, trials=run.trials, seed=run.seed, progress=False)
            row.update(across_rms_m=_num(sim.across_rms_m), along_rms_m=_num(sim.along_rms_m),
                       across_max_m=_num(sim.across_max_m))
            record["monte_carlo"] = sim.to_dict()
    except Exception as exc:  # noqa: BLE001 - a run that raises becomes a row with its error
        row.update(success=False, code="error", status="error",
                   error=f"{stage}: {type(exc).__name__}: {first_line(exc) or type(exc).__name__}")
        record["error"] = {"stage": stage, "type": type(exc).__name__, "message": str(exc),
                           "traceback": traceback.format_exc()}
    row["run_time_s"] = time.perf_counter() - t0
    return record


def executor_error(run: Run, exc: BaseException) -> dict:
    """The record of a run whose future failed in the executor (a worker died, a cancelled
    future, a lost connection): not a result of the run, so it is run again on resume (``retry``)."""
    row = base_row(run)
    row.update(code="error", status="error",
               error=f"executor: {type(exc).__name__}: {first_line(exc) or type(exc).__name__}")
    return {"id": run.id, "run": run.describe(), "row": row, "plan": None, "prediction": None,
            "monte_carlo": None, "retry": True, "worker": None,
            "error": {"stage": "executor", "type": type(exc).__name__, "message": str(exc),
                      "traceback": "".join(traceback.format_exception(exc))}}
