"""The paper's randomized planner as the baseline every plan is compared with.

The design asks that each plan be put side by side with the paper's method on the same task:
:func:`baseline_figures` plans with ``"randomized"``, post-checks that plan with the same
Pinocchio checks (:func:`dynshape.evaluate.check.post_check`) and returns a JSON-ready record.

Off the critical path
---------------------
The baseline never dominates the plan it accompanies:

* **cached on disk** by content (:func:`baseline_key`: the problem's fingerprint, the seed, the
  randomized planner's options, the code), in ``cache_dir("baseline")``; every plan with the
  randomized planner (``compare``'s row, ``dynshape solve --planner randomized``) stores its
  record there too, so ``compare`` and ``solve`` share it;
* **concurrent** (:class:`BaselineJob`): when not cached it runs in a forked child process while
  the caller plans (CasADi and Ipopt hold Python's GIL, so a thread would not overlap; a fresh
  interpreter would spend longer importing than the search takes), and the child stores its
  record in the cache even when the caller stopped waiting;
* **on a budget**: the caller waits for it at most ``budget_s`` after its own plan is done
  (default :func:`default_budget`: as long as the plan took, at least
  :data:`MIN_BUDGET_S`), and only when it reads the record (:meth:`BaselineJob.collector`:
  ``plan()`` returns once its own plan is post-checked). Where no child process can be forked
  (another Python thread alive, Windows, ``DYNSHAPE_BACKGROUND=0``) the search runs in the
  caller (when the record is read) with that wall-time deadline
  (:data:`dynshape.planners.randomized.SEARCH_DEADLINE`); a search cut short is reported
  as such and not cached.

The record's ``"source"`` says which happened: ``"cache"``, ``"computed"`` (in the child or the
caller), ``"pending"`` (the child had not finished within the budget: its figures will be
cached for the next plan) or ``"budget"`` (cut short in the caller).
"""

from __future__ import annotations

import json
import math
import time

from dynshape.cache import Worker, cache_dir, can_fork, code_version, content_key, read_json, write_atomic
from dynshape.evaluate.check import post_check
from dynshape.planners import PlanResult
from dynshape.planners import run_planner
from dynshape.planners.randomized import SEARCH_DEADLINE
from dynshape.task.options import check_options, default_options
from dynshape.task.problem import Problem

__all__ = ["baseline_figures", "baseline_key", "baseline_record", "cached_baseline", "store_baseline",
           "BaselineJob", "default_budget", "MIN_BUDGET_S"]

#: The least wall time (s) a plan waits for its baseline after planning (when not cached).
MIN_BUDGET_S = 0.5

# The code a baseline record depends on: the randomized planner and the post-check (stages up to
# evaluate; tests/test_architecture.py keeps the imports that way).
_CODE = ("__init__.py", "cache", "errors.py", "tables.py", "trajectory.py", "model", "measure", "task",
         "planners", "evaluate")


def default_budget(plan_time_s: float) -> float:
    """The wait for a baseline after a plan that took ``plan_time_s`` seconds: at most doubling it."""
    return max(MIN_BUDGET_S, float(plan_time_s))


def _options(problem: Problem, options: dict | None = None) -> dict:
    """The randomized planner's options for ``problem`` (file, then ``options``), defaults filled in."""
    given = {**problem.options("randomized"), **(options or {})}
    return {**default_options("randomized"), **check_options("randomized", given)}


def baseline_key(problem: Problem, seed: int = 0, options: dict | None = None) -> str:
    """The cache key of the randomized plan of ``problem`` with ``seed`` and these options."""
    return content_key("baseline", problem.fingerprint, int(seed), _options(problem, options),
                       code_version(*_CODE))


def baseline_record(result: PlanResult) -> dict:
    """The JSON-ready record of a post-checked randomized plan (outcome, check, Pinocchio figures)."""
    base = {"planner": "randomized", "success": result.success, "code": result.status.value,
            "status": result.message, "solve_time_s": result.solve_time_s}
    check = result.check
    if check is not None:
        base.update(check.figures)
        base["check"] = {"passed": check.passed, "failures": list(check.failures)}
    return base


def cached_baseline(problem: Problem, seed: int = 0) -> dict | None:
    """The cached baseline record of ``problem`` and ``seed`` (``"source": "cache"``), or None."""
    key = baseline_key(problem, seed)
    data = read_json(cache_dir("baseline") / f"{key}.json")
    if not (isinstance(data, dict) and data.get("key") == key and isinstance(data.get("record"), dict)):
        return None
    return {**data["record"], "source": "cache"}


def store_baseline(problem: Problem, seed: int, record: dict, options: dict | None = None) -> None:
    """Store a baseline record (atomically; a failure to write only costs a later recomputation)."""
    key = baseline_key(problem, seed, options)
    record = {k: v for k, v in record.items() if k != "source"}
    try:
        write_atomic(cache_dir("baseline") / f"{key}.json",
                     json.dumps({"key": key, "record": record}, default=_plain))
    except OSError:
        pass


def _plain(obj):
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"not JSON: {type(obj).__name__}")


def _compute(problem: Problem, seed: int, deadline: float | None = None) -> tuple[dict, bool]:
    """Plan with the randomized planner and post-check it: ``(record, cut short by the deadline)``."""
    token = SEARCH_DEADLINE.set(deadline)
    try:
        rnd = run_planner(problem, planner="randomized", seed=seed)
    finally:
        SEARCH_DEADLINE.reset(token)
    cut = deadline is not None and time.monotonic() > deadline
    if rnd.trajectory is not None:
        rnd.check = post_check(problem, rnd)
    return baseline_record(rnd), cut


def baseline_figures(problem: Problem, seed: int = 0, budget_s: float | None = None) -> dict:
    """The randomized planner's outcome and Pinocchio figures on ``problem`` (JSON-ready).

    From the cache when it is there; otherwise computed here (within ``budget_s`` seconds of
    wall time, default none) and cached.
    """
    cached = cached_baseline(problem, seed)
    if cached is not None:
        return cached
    deadline = None if budget_s is None or math.isinf(budget_s) else time.monotonic() + budget_s
    record, cut = _compute(problem, seed, deadline)
    if cut:
        return {**record, "source": "budget", "budget_s": budget_s}
    store_baseline(problem, seed, record)
    return {**record, "source": "computed"}


class BaselineJob:
    """The baseline of one plan: started before planning, collected after it (module docstring).

    Parameters
    ----------
    problem : Problem
    seed : int
    """

    def __init__(self, problem: Problem, seed: int = 0):
        self.problem, self.seed = problem, int(seed)
        self._record = cached_baseline(problem, seed)
        self._worker: Worker | None = None
        if self._record is None and can_fork():
            try:
                self._worker = Worker(self._child)
            except OSError:
                self._worker = None

    @property
    def cached(self) -> bool:
        """Whether the record came from the cache."""
        return self._record is not None and self._record.get("source") == "cache"

    def _child(self) -> bytes:
        # In the forked child: the whole search (no deadline), stored for every later plan.
        record, _ = _compute(self.problem, self.seed)
        store_baseline(self.problem, self.seed, record)
        return json.dumps(record, default=_plain).encode()

    def collector(self, budget_s: float):
        """The record now when it is known, else a callable collecting it later (for
        :attr:`~dynshape.evaluate.check.CheckReport.baseline`, read after the plan returns): the
        child is waited for only for what is left of ``budget_s`` (counted from this call) at
        the first read; a search in the caller (no child) gets the whole budget then."""
        if self._record is not None:
            return self._record
        if self._worker is None:
            return lambda: self.figures(budget_s)
        deadline = time.monotonic() + budget_s
        return lambda: self.figures(max(deadline - time.monotonic(), 0.0))

    def figures(self, budget_s: float) -> dict:
        """The record, waiting at most ``budget_s`` seconds for it (``inf``: until it is done)."""
        if self._record is not None:
            return self._record
        if self._worker is not None:
            data = self._worker.result(1e9 if math.isinf(budget_s) else budget_s)
            self._worker.close()
            self._worker = None
            if data is not None:
                try:
                    self._record = {**json.loads(data), "source": "computed"}
                    return self._record
                except ValueError:
                    pass
            self._record = {"planner": "randomized", "success": False, "code": "", "source": "pending",
                            "budget_s": budget_s,
                            "status": (f"the randomized baseline had not finished {budget_s:.3g} s after the "
                                       "plan; it finishes in the background and is cached for the next plan")}
            return self._record
        self._record = baseline_figures(self.problem, self.seed, budget_s)
        return self._record
