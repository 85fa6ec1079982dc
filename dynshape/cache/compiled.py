"""Functions compiled to C once per machine and loaded from the cache by every later process.

CasADi generates C for a function (:class:`casadi.CodeGenerator`); :func:`compile_library` builds
a shared library with the shell compiler, written atomically into the cache, and
``casadi.external`` (or ``nlpsol`` for a whole program) loads it in milliseconds. Nothing is
compiled in, or written to, the current directory. Nothing is loaded from, or compiled into, a
cache directory that another user could write (:func:`dynshape.cache.trusted`): the functions are
then interpreted.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from dynshape.cache.store import (Claim, cache_dir, file_digest, read_json, remove_entry, staging_dir, trusted,
                                  write_atomic)

if TYPE_CHECKING:
    import casadi

__all__ = ["COMPILE_FLAGS", "compiler", "compiler_slot", "jit_options", "compile_library", "compiled_function",
           "load_compiled", "is_compiled"]

#: Flags of compiled functions (``$DYNSHAPE_CFLAGS`` overrides them): -O1 evaluates the NLP's
#: Hessian several times faster than -O0 and compiles in a fraction of -O2's time (the generated functions
#: are long straight-line code).
COMPILE_FLAGS: tuple[str, ...] = tuple(os.environ.get("DYNSHAPE_CFLAGS", "-O1").split())

_LOADED: dict[str, casadi.Function] = {}
_LOADED_LOCK = threading.Lock()


def compiler() -> str | None:
    """A C compiler on PATH (gcc, cc or clang), or None."""
    for name in ("gcc", "cc", "clang"):
        if shutil.which(name):
            return name
    return None


def compiler_slot() -> Claim:
    """The machine's one background-compile slot: detached children compile one at a time."""
    return Claim(cache_dir("nlp-claims") / "compiler.lock")


def jit_options(flags: tuple[str, ...] = ("-O1",)) -> dict:
    """CasADi ``Function`` options that JIT-compile it with the shell compiler into the cache.

    CasADi's shell compiler writes its generated C file and shared object into ``directory``; by
    default that is the current directory, which a library must never litter. (Each process
    compiles again: for a function used in many processes prefer :func:`compiled_function`.)
    Empty (no JIT: the function is interpreted) when that directory is not :func:`trusted`.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc, cc or clang) on PATH")
    if not trusted(cache_dir("jit")):
        return {}
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": True,
            "jit_options": {"compiler": cc, "flags": list(flags), "verbose": False,
                            "directory": str(cache_dir("jit")) + os.sep}}


def compile_library(source: Path, library: Path, flags: tuple[str, ...] | None = None,
                    nice: bool = False) -> None:
    """Compile the C file ``source`` into the shared library ``library`` (written atomically).

    ``flags`` default to :data:`COMPILE_FLAGS`; ``nice`` runs the compiler at the lowest priority.

    Raises
    ------
    RuntimeError
        No compiler, or it failed (with its first lines of output).
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc, cc or clang) on PATH")
    library = Path(library)
    flags = COMPILE_FLAGS if flags is None else tuple(flags)
    tmp = library.with_name(f".{library.name}.{os.getpid()}.tmp")
    cmd = [cc, *flags, "-fPIC", "-shared", str(source), "-o", str(tmp), "-lm"]
    # The compiler runs in the entry's own directory: it never writes to the caller's cwd.
    proc = subprocess.run(cmd, cwd=str(Path(source).parent), capture_output=True, text=True,
                          preexec_fn=(lambda: os.nice(19)) if nice and hasattr(os, "nice") else None)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        lines = (proc.stderr or proc.stdout).strip().splitlines()[:5]
        raise RuntimeError(f"{cc} failed: {' / '.join(lines)}")
    os.replace(tmp, library)


def compiled_function(name: str, kind: str, key: str, build: Callable[[], casadi.Function],
                      flags: tuple[str, ...] | None = None, nice: bool = False) -> casadi.Function:
    """The casadi.Function ``name`` compiled to C once per ``key``, then loaded from the cache.

    The first call (per machine and key) builds the function (``build()``), generates C for it
    and compiles it into ``cache_dir(kind)/KEY.so`` (with a manifest ``KEY.json`` holding its
    digest, written last); every later call, in any process, loads the library (milliseconds)
    without building anything. ``key`` must digest everything the function depends on (include
    :func:`dynshape.cache.code_version`). ``nice`` runs the compiler at the lowest priority.

    Returns the compiled function (``casadi.external``: same name, inputs and outputs), or the
    built one itself when ``cache_dir(kind)`` is not :func:`trusted` (nothing is compiled there).

    Raises
    ------
    RuntimeError
        No compiler, or it failed (callers fall back to the function itself).
    """
    import casadi as ca

    out = load_compiled(name, kind, key)
    if out is not None:
        return out
    root = cache_dir(kind)
    if not trusted(root):
        return build()
    library, manifest = root / f"{key}.so", root / f"{key}.json"
    fn = build()
    if fn.name() != name:
        raise ValueError(f"built function is named {fn.name()!r}, not {name!r}")
    staging = staging_dir(kind)  # the generated C never sits beside the published libraries
    try:
        cg = ca.CodeGenerator("fn.c", {"with_header": False})
        cg.add(fn)
        cg.generate(str(staging) + os.sep)
        compile_library(staging / "fn.c", library, flags, nice)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    write_atomic(manifest, json.dumps({"name": name, "sha256": file_digest(library)}))
    out = _load_function(library, manifest, name)
    if out is None:
        raise RuntimeError(f"compiled {name} could not be loaded from {library}")
    with _LOADED_LOCK:
        return _LOADED.setdefault(key, out)


def load_compiled(name: str, kind: str, key: str) -> casadi.Function | None:
    """The function ``name`` of a :func:`compiled_function` entry when the cache has it (loaded,
    never built or compiled), else None (a corrupt entry is removed; nothing is loaded from a
    directory that is not :func:`trusted`)."""
    with _LOADED_LOCK:
        if key in _LOADED:
            return _LOADED[key]
    root = cache_dir(kind)
    out = _load_function(root / f"{key}.so", root / f"{key}.json", name)
    if out is None:
        return None
    with _LOADED_LOCK:
        return _LOADED.setdefault(key, out)


def is_compiled(kind: str, key: str) -> bool:
    """Whether :func:`compiled_function` has ``key`` in the cache already (loading it is cheap)."""
    root = cache_dir(kind)
    return (root / f"{key}.json").is_file() and (root / f"{key}.so").is_file() and trusted(root)


def _load_function(library: Path, manifest: Path, name: str) -> casadi.Function | None:
    """The function ``name`` of a :func:`compiled_function` entry, or None (a corrupt entry is
    removed; an entry in a directory that is not :func:`trusted` is left alone, unread)."""
    import casadi as ca

    if not trusted(library.parent):
        return None
    meta = read_json(manifest)
    if meta is None:
        return None  # not compiled yet (or its manifest not written yet)
    try:
        if meta.get("name") != name or file_digest(library) != meta.get("sha256"):
            raise ValueError("stale or corrupt entry")
        out = ca.external(name, str(library))
    except (OSError, ValueError, RuntimeError):
        remove_entry(manifest)
        remove_entry(library)
        return None
    try:
        os.utime(library)  # its last use
    except OSError:
        pass
    return out
