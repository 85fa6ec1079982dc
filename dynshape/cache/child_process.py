"""Work in detached child processes: compiling a program, the randomized baseline.

CasADi and Ipopt hold Python's GIL while they work, so a thread does not overlap them; a fresh
interpreter would spend a second importing. A forked child shares the caller's loaded modules and
built objects at no cost. Children are double-forked (adopted by init: nothing to reap), leave the
caller's process group (a Ctrl-C of the caller does not kill a compile half way), have their
standard streams on /dev/null, and exit with ``os._exit`` (no atexit handlers, no flushing of the
caller's buffers) within a hard cap of :data:`CHILD_TIME_CAP_S`.
"""

from __future__ import annotations

import os
import select
import signal
import threading
import time
from collections.abc import Callable

__all__ = ["BACKGROUND_ENV", "CHILD_TIME_CAP_S", "can_fork", "run_detached", "Worker"]

BACKGROUND_ENV = "DYNSHAPE_BACKGROUND"
#: A detached child never outlives this (s): a stuck compiler or search must not linger.
CHILD_TIME_CAP_S = 900


def can_fork() -> bool:
    """Whether work can run in a forked child: POSIX, enabled, and no other Python thread alive.

    Forking a process whose other threads may hold locks can deadlock the child; with threads
    alive (a Jupyter kernel, a thread pool) work runs in the caller instead.
    """
    if os.environ.get(BACKGROUND_ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return hasattr(os, "fork") and threading.active_count() == 1


def _detach(target: Callable[[], None], keep_fd: int | None, nice: bool, reap: bool = True) -> int | None:
    """Double fork: run ``target`` in a grandchild adopted by init (module docstring).

    Returns the child's pid in the caller, None when forking failed. The child only forks the
    grandchild and exits; with ``reap`` it is reaped here, else the caller reaps it later
    (:func:`_reap`), so as not to wait for the second fork.
    """
    try:
        pid = os.fork()
    except OSError:
        return None
    if pid:
        if reap:
            _reap(pid)
        return pid
    try:  # the child: fork the worker, exit at once
        if os.fork():
            os._exit(0)
        os.setsid()
        devnull = os.open(os.devnull, os.O_RDWR)
        for fd in (0, 1, 2):
            os.dup2(devnull, fd)
        if hasattr(signal, "alarm"):
            signal.signal(signal.SIGALRM, signal.SIG_DFL)  # a test runner's timeout handler is not ours
            signal.alarm(CHILD_TIME_CAP_S)
        if nice and hasattr(os, "nice"):
            os.nice(19)
        target()
    except BaseException:  # noqa: BLE001 - a detached worker has nobody to report to
        pass
    finally:
        if keep_fd is not None:
            try:
                os.close(keep_fd)
            except OSError:
                pass
        os._exit(0)


def _reap(pid: int) -> None:
    """Reap the intermediate child ``pid`` (it exits right after forking the worker)."""
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:  # reaped already (a SIGCHLD handler, os.wait elsewhere)
        pass


def run_detached(target: Callable[[], None], nice: bool = True) -> bool:
    """Run ``target()`` in a detached child process (:func:`can_fork`); False when it cannot."""
    if not can_fork():
        return False
    return _detach(target, None, nice) is not None


class Worker:
    """``target() -> bytes`` computed in a detached child process, its result read with a timeout.

    The child runs to completion even when the caller stops waiting (so that it can store its
    result in the cache for the next call), within :data:`CHILD_TIME_CAP_S`.

    Raises
    ------
    OSError
        When the child cannot be forked (check :func:`can_fork` first).
    """

    def __init__(self, target: Callable[[], bytes]):
        self._buf = bytearray()
        self._done = False
        self._fd: int | None = None
        read_fd, write_fd = os.pipe()

        def child() -> None:
            os.close(read_fd)
            view = memoryview(target())
            while view:
                try:
                    n = os.write(write_fd, view)
                except BrokenPipeError:  # the caller stopped listening: the result is cached anyway
                    return
                view = view[n:]

        self._pid = _detach(child, write_fd, nice=False, reap=False)
        if self._pid is None:
            os.close(read_fd)
            os.close(write_fd)
            raise OSError("fork failed")
        os.close(write_fd)
        self._fd = read_fd

    def result(self, timeout: float) -> bytes | None:
        """The child's bytes, or None when it has not finished within ``timeout`` s (or died)."""
        deadline = time.monotonic() + max(timeout, 0.0)
        while not self._done and self._fd is not None:
            ready, _, _ = select.select([self._fd], [], [], max(deadline - time.monotonic(), 0.0))
            if not ready:
                return None
            chunk = os.read(self._fd, 1 << 16)
            if chunk:
                self._buf.extend(chunk)
                continue
            self._done = True
            self.close()
        return bytes(self._buf) if self._done and self._buf else None

    def close(self) -> None:
        """Stop listening (the child, if still running, finishes on its own)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if getattr(self, "_pid", None) is not None:
            pid, self._pid = self._pid, None
            _reap(pid)

    def __del__(self):
        self.close()
