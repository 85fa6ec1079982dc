"""Small CasADi functions compiled to C one by one, by content, shared by every program that uses them.

A 6-7 joint arm's per-point functions (the exact Hessian of the inverse dynamics at one grid
point, the posture data of the covariance and its derivatives) are 10,000-60,000 SX instructions
each. Compiled to C they evaluate several times faster than in CasADi's virtual machine, and compiling one
takes seconds, where compiling a whole program made of them takes minutes and gigabytes
(:mod:`dynshape.planners.nlp.program_cache`). :func:`kernel` returns a function's compiled twin from the
cache when it is there and the function itself otherwise, after asking for its compilation as
:func:`~dynshape.cache.compile_policy` says:

``auto``
    in a detached background process, when a second process asks for the same function (one-off
    functions never cost a compile);
``background``
    in the background, the first time;
``sync``
    at once, in the caller;
``never``
    not at all (a function compiled earlier is still loaded).

The key is the function's own serialization (with CasADi's version and the compiler flags): the
same robot, tool and controller give the same kernels for every path, knot count and weight.
Background compiles go through a queue of serialized functions in the cache; one detached child
at a time (the machine's compiler slot, shared with whole programs) compiles the queue at the
lowest priority. The generated C performs the virtual machine's operations in its order, so a
compiled kernel's numbers are the function's own (checked by the tests to the last bit).
"""

from __future__ import annotations

import time
from pathlib import Path

import dynshape.cache.compiled as _compiled
from dynshape.cache.compiled import compiled_function, compiler, compiler_slot, is_compiled, load_compiled
from dynshape.cache.child_process import run_detached
from dynshape.cache.store import (by_age, cache_dir, compile_policy, content_key, prune, remove_entry, seen_before,
                                  trusted, write_atomic)

__all__ = ["kernel", "kernel_key", "compile_queue"]

KIND = "kernel"
# A build asks for a dozen kernels within a second: one compiling child takes them all (it waits
# _SETTLE_S before reading the queue, and this process starts no other for _RESPAWN_S).
_SETTLE_S, _RESPAWN_S = 1.0, 30.0
_KEEP = 256  # kernels kept (0.1-1 MB each; least recently used go first): ~20 arm configurations
_last_spawn = -float("inf")


def kernel_key(fn) -> str:
    """The cache key of ``fn`` (a casadi.Function): its serialization, CasADi's version, the flags
    it is compiled with (:data:`dynshape.cache.COMPILE_FLAGS`, read at the call)."""
    import casadi as ca

    return content_key(KIND, ca.__version__, _compiled.COMPILE_FLAGS, fn.serialize())


def kernel(fn, policy: str | None = None):
    """``fn``'s compiled twin (``casadi.external``) when the cache has it, else ``fn`` itself.

    A failed compile, or a cache that cannot be written or is not private to this user
    (:func:`~dynshape.cache.trusted`), only costs speed: ``fn`` is returned.

    Parameters
    ----------
    fn : casadi.Function
        A function CasADi can generate C for (SX, or MX without plugins that cannot).
    policy : str, optional
        :func:`~dynshape.cache.compile_policy` (default: ``$DYNSHAPE_COMPILE``).
    """
    try:
        return _kernel(fn, compile_policy() if policy is None else policy)
    except OSError:  # an unwritable or vanished cache: the function itself, as without a compiler
        return fn


def _kernel(fn, policy: str):
    key = kernel_key(fn)
    loaded = load_compiled(fn.name(), KIND, key)
    if loaded is not None:
        return loaded
    if policy == "never" or compiler() is None or not trusted(cache_dir(KIND)):
        return fn  # nothing to compile into (an untrusted directory: nothing would be loaded from it)
    if policy == "sync":
        try:
            out = compiled_function(fn.name(), KIND, key, lambda: fn)
        except RuntimeError:
            return fn
        _prune()
        return out
    if policy == "background" or seen_before(KIND, key, keep=1024):
        _enqueue(fn, key)
    return fn


def _queue() -> Path:
    return cache_dir(f"{KIND}-queue")


def _enqueue(fn, key: str) -> None:
    """Queue ``fn`` for compilation and start the compiling child unless one runs."""
    global _last_spawn
    entry = _queue() / f"{key}.casadi"
    if not entry.exists():
        write_atomic(entry, fn.serialize())
    if time.monotonic() - _last_spawn < _RESPAWN_S or compiler_slot().held():
        return
    _last_spawn = time.monotonic()
    run_detached(lambda: compile_queue(settle_s=_SETTLE_S))


def compile_queue(settle_s: float = 0.0) -> int:
    """Compile every queued function into the cache (in the detached child); how many were compiled.

    One child at a time on the machine (the compiler slot); after ``settle_s`` it takes queued
    entries until none is left, so that functions queued while it runs are compiled too. An entry
    that cannot be read or compiled is dropped (its function is then simply not compiled).
    """
    import casadi as ca

    slot = compiler_slot()
    if not slot.acquire():
        return 0
    done = 0
    try:
        time.sleep(settle_s)
        while True:
            entries = [entry for _, entry in sorted(by_age(_queue().glob("*.casadi")))]
            if not entries:
                return done
            for entry in entries:
                key = entry.name[:-len(".casadi")]
                try:
                    if not is_compiled(KIND, key):
                        fn = ca.Function.deserialize(entry.read_text())
                        compiled_function(fn.name(), KIND, key, lambda: fn, nice=True)
                        done += 1
                except (OSError, RuntimeError, ValueError):
                    pass
                remove_entry(entry)
            _prune()
    finally:
        slot.release()


def _prune() -> None:
    """Keep the :data:`_KEEP` most recently used kernels (a library and its manifest each)."""
    prune(KIND, keep=_KEEP)
