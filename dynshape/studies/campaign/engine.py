"""Running runs through any :class:`concurrent.futures.Executor`: the local pool, in-process, Dask.

dynshape has no scheduler of its own: :func:`completed` submits runs (a bounded number in
flight) to whatever executor it is given and yields each record as its run finishes. The
default executor is :func:`local_pool`, a process pool (``spawn``: no state copied from the
driver) whose workers use one BLAS / OpenMP thread each (a run is single-threaded numerics;
``N`` workers on ``N`` cores would otherwise oversubscribe them) and leave Ctrl-C to the driver.
A ``dask.distributed`` cluster is used through ``Client.get_executor()``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from dynshape.errors import DynshapeError
from dynshape.studies.campaign.execute import THREAD_VARS, execute_run, executor_error
from dynshape.studies.campaign.runs import Run

__all__ = ["default_workers", "local_pool", "InlineExecutor", "completed"]


def default_workers() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


class InlineExecutor(cf.Executor):
    """``workers=0``: every run in this process, one at a time, at submission (debugging, profiling)."""

    def submit(self, fn: Callable, /, *args: Any, **kwargs: Any) -> cf.Future:
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - delivered through the future, as a pool would
            future.set_exception(exc)
        return future


def _worker_init() -> None:
    """Initializer of the local pool's processes: Ctrl-C (sent to the whole foreground process
    group by a terminal) is the driver's to handle; it stops the pool itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _one_thread_env() -> Iterator[None]:
    """One BLAS / OpenMP thread in processes spawned meanwhile (the pool spawns its workers on
    demand, while runs are submitted: the environment is the only setting they inherit before
    importing numpy); the driver's own environment is restored afterwards."""
    saved = {v: os.environ.get(v) for v in THREAD_VARS}
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


@contextlib.contextmanager
def local_pool(workers: int) -> Iterator[cf.Executor]:
    """A local executor of ``workers`` processes (0: :class:`InlineExecutor`), stopped on exit.

    Leaving normally waits for the pool; leaving with an exception (Ctrl-C) cancels what has not
    started and terminates the pool's workers, whose runs would be thrown away anyway.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise DynshapeError(f"workers must be an integer >= 0, got {workers!r}")
    if workers == 0:
        yield InlineExecutor()
        return
    with _one_thread_env():
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_worker_init)
        try:
            yield pool
        except BaseException:
            processes = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in processes:
                with contextlib.suppress(Exception):
                    proc.terminate()
            raise
        pool.shutdown(wait=True)


def completed(executor: cf.Executor, runs: Sequence[Run], window: int,
              cancel_on_exit: bool = True) -> Iterator[tuple[Run, dict]]:
    """Submit ``runs`` to ``executor`` (at most ``window`` in flight); yield ``(run, record)`` as
    each finishes (in completion order).

    A future that fails (a worker died, the connection to a cluster was lost, the run could not
    be pickled) yields :func:`~dynshape.studies.campaign.execute.executor_error`'s record: the
    campaign goes on. When the consumer stops early (an exception, Ctrl-C) the futures still
    pending are cancelled if ``cancel_on_exit`` (a caller's executor is left running otherwise:
    our own pool is stopped by :func:`local_pool`, and cancelling its futures as well trips
    CPython 3.11's pool manager).
    """
    queue = iter(runs)
    pending: dict[cf.Future, Run] = {}

    def refill() -> None:
        while len(pending) < max(1, window):
            run = next(queue, None)
            if run is None:
                return
            try:
                pending[executor.submit(execute_run, run)] = run
            except Exception as exc:  # noqa: BLE001 - e.g. a broken pool: recorded, run again later
                failed: cf.Future = cf.Future()
                failed.set_exception(exc)
                pending[failed] = run

    try:
        refill()
        while pending:
            done, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for future in done:
                run = pending.pop(future)
                try:
                    record = future.result()
                except Exception as exc:  # noqa: BLE001 - the executor's failure, not the run's
                    record = executor_error(run, exc)
                yield run, record
            refill()
    finally:
        if cancel_on_exit:
            for future in pending:
                future.cancel()
