"""The cache's directory, keys and entries: atomic files, published directories, claims.

See :mod:`dynshape.cache` for what lives where.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import stat
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import platformdirs

__all__ = ["cache_dir", "trusted", "UntrustedCacheWarning", "content_key", "code_version", "compile_policy", "seen_before", "by_age", "write_atomic",
           "read_json", "file_digest", "staging_dir", "publish_dir", "remove_entry", "prune", "Claim"]

ENV_VAR = "DYNSHAPE_CACHE_DIR"
COMPILE_ENV = "DYNSHAPE_COMPILE"
COMPILE_POLICIES = ("auto", "background", "sync", "never")


class UntrustedCacheWarning(UserWarning):
    """Compiled code in the cache was not loaded: its directory is not private to this user."""


_WARNED: set[str] = set()  # directories warned about (one warning per directory and process)
_WARNED_LOCK = threading.Lock()


def _root() -> Path:
    root = os.environ.get(ENV_VAR) or platformdirs.user_cache_dir("dynshape", appauthor=False)
    return Path(root).expanduser()


def cache_dir(*parts: str) -> Path:
    """The cache directory (or a sub-directory of it), created if needed.

    Directories it creates (the root, its missing parents, the sub-directories) are private:
    mode 0700, so that no other user can place files in them (:func:`trusted`).

    Parameters
    ----------
    *parts : str
        Sub-directory names below the cache root.
    """
    path = _root().joinpath(*parts)
    _make_private_dirs(path)
    return path


def _make_private_dirs(path: Path) -> None:
    """``mkdir -p`` with mode 0700 for every directory created (``Path.mkdir(parents=True)``
    gives the parents the default mode)."""
    if path.is_dir():
        return
    if path.parent != path:
        _make_private_dirs(path.parent)
    path.mkdir(mode=0o700, exist_ok=True)


def trusted(path: Path) -> bool:
    """Whether compiled code may be loaded from ``path``, a directory in the cache.

    It may when ``path`` and every directory between it and the cache root (both included) are
    owned by this user and writable by no one else: the digests in an entry's manifest prove that
    the library is the one the manifest names, not who wrote both. Otherwise this warns once per
    directory (:class:`UntrustedCacheWarning`, one line) and returns False: callers then use the
    interpreted functions. Where the system has no user ids (not POSIX) every directory is trusted.
    """
    if not hasattr(os, "getuid"):
        return True
    path, root = Path(path), _root()
    chain = [path, *path.parents]
    if root in chain:
        chain = chain[:chain.index(root) + 1]
    else:
        chain = [path]
    uid = os.getuid()
    for directory in reversed(chain):  # from the root down: the warning names the outermost culprit
        try:
            st = directory.stat()
        except OSError:
            continue  # not there (yet): nothing to load from it
        if st.st_uid != uid:
            why = f"owned by another user (uid {st.st_uid})"
        elif st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            why = f"writable by others (mode {stat.S_IMODE(st.st_mode):04o})"
        else:
            continue
        _warn_once(directory, f"dynshape: not loading compiled code from the cache: {directory} is {why}; "
                              f"using the interpreted functions (chmod 700 it, or set {ENV_VAR} to a private directory)")
        return False
    return True


def _warn_once(directory: Path, message: str) -> None:
    with _WARNED_LOCK:
        if str(directory) in _WARNED:
            return
        _WARNED.add(str(directory))
    warnings.warn(message, UntrustedCacheWarning, stacklevel=3)


def content_key(*items: Any) -> str:
    """A stable hex digest (sha256, 24 hex digits) of JSON-serializable ``items``.

    Floats are written with ``repr`` precision by :mod:`json`, so two keys agree exactly when the
    contents agree to the last bit.
    """
    text = json.dumps(items, sort_keys=True, separators=(",", ":"), default=_default)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _default(obj: Any) -> Any:
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):  # numpy arrays and scalars
        return tolist()
    raise TypeError(f"content_key cannot hash {type(obj).__name__}")


@functools.cache
def code_version(*parts: str) -> str:
    """Digest of the code that makes cached entries: dynshape's version and sources, CasADi's version.

    Parameters
    ----------
    *parts : str
        Sub-packages or modules of dynshape (paths relative to the package, e.g. ``"model"``,
        ``"planners/nlp"``, ``"trajectory.py"``) whose sources the entry depends on; default:
        all of them. Every ``.py`` file among them is hashed (milliseconds, once per process), so
        that an edited constraint or planner never reads an entry made by the code before the
        edit, while an edit elsewhere (a report, a command) keeps the entries.
    """
    import casadi

    from dynshape.version import __version__

    package = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    roots = [package / p for p in parts] if parts else [package]
    files = sorted({f for root in roots for f in _sources(root)})
    for path in files:
        h.update(str(path.relative_to(package)).encode())
        h.update(_source_digest(path))
    return content_key("code", __version__, casadi.__version__, sys.version_info[:2], sorted(parts), h.hexdigest())


@functools.cache
def _sources(root: Path) -> tuple[Path, ...]:
    """The ``.py`` files of a package part (once per process: keys of several entries share them)."""
    return (root,) if root.is_file() else tuple(root.rglob("*.py"))


@functools.cache
def _source_digest(path: Path) -> bytes:
    return hashlib.sha256(path.read_bytes()).digest()


def compile_policy() -> str:
    """``$DYNSHAPE_COMPILE`` (:mod:`dynshape.cache`), ``"auto"`` when unset or not understood."""
    value = os.environ.get(COMPILE_ENV, "auto").strip().lower()
    return value if value in COMPILE_POLICIES else "auto"


def seen_before(kind: str, key: str, keep: int = 256) -> bool:
    """Whether another process asked for the entry ``key`` of ``kind`` before (and record this sighting).

    The ``auto`` compile policy compiles what a second process asks for, so that one-off programs
    and functions never cost a compile; the sightings live in ``cache_dir(kind + "-seen")``.
    """
    marker = cache_dir(f"{kind}-seen") / key
    first = read_json(marker)
    if isinstance(first, dict) and first.get("pid") != os.getpid():
        return True
    if first is None:
        write_atomic(marker, json.dumps({"pid": os.getpid(), "time": time.time()}))
        prune(f"{kind}-seen", keep=keep)
    return False


def write_atomic(path: Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` under a temporary name, then rename it into place.

    Readers never see a partial file; of two concurrent writers the last rename wins (both wrote
    the same content, as entries are keyed by content).
    """
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_json(path: Path) -> Any | None:
    """The JSON content of ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def staging_dir(kind: str) -> Path:
    """A fresh private directory under ``cache_dir(kind)`` to assemble an entry in."""
    return Path(tempfile.mkdtemp(dir=cache_dir(kind), prefix=".staging-"))


def publish_dir(staging: Path, final: Path) -> bool:
    """Rename the assembled ``staging`` directory to ``final`` (atomic on one file system).

    Returns False (and removes ``staging``) when ``final`` already exists: another process
    published the same content first.
    """
    try:
        os.rename(staging, final)
        return True
    except OSError:
        shutil.rmtree(staging, ignore_errors=True)
        return False


def remove_entry(path: Path) -> None:
    """Remove a cache entry (file or directory); a concurrent removal is not an error.

    A directory is first renamed aside, so that no reader finds it half removed.
    """
    path = Path(path)
    if path.is_dir():
        aside = path.with_name(f".removed-{path.name}-{os.getpid()}-{time.monotonic_ns()}")
        try:
            os.rename(path, aside)
        except OSError:
            return
        shutil.rmtree(aside, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def by_age(paths) -> list[tuple[float, Path]]:
    """``(modification time, path)`` of those ``paths`` that still exist (another process may
    remove an entry meanwhile), in the given order."""
    out = []
    for path in paths:
        try:
            out.append((path.stat().st_mtime, path))
        except OSError:
            continue
    return out


def prune(kind: str, keep: int, stale_s: float = 3600.0) -> None:
    """Keep the ``keep`` most recently used entries of ``cache_dir(kind)``, remove the others.

    An entry is a directory, a file, or the files that share a name up to the first dot (a compiled
    library ``KEY.so`` and its manifest ``KEY.json``: the manifest goes first, so that a reader
    never finds an entry without its library). Entries are touched when loaded (their newest
    modification time is their last use). Hidden files (staging directories, temporary files)
    older than ``stale_s`` are a crashed writer's: removed.
    """
    now = time.time()
    entries: dict[str, list[tuple[float, Path]]] = {}
    for mtime, path in by_age(cache_dir(kind).iterdir()):
        if path.name.startswith("."):
            if now - mtime > stale_s:
                remove_entry(path)
            continue
        entries.setdefault(path.name.split(".", 1)[0], []).append((mtime, path))
    ranked = sorted(entries.values(), key=lambda files: max(files)[0], reverse=True)
    for files in ranked[keep:]:
        for _, path in sorted(files, key=lambda f: f[1].suffix != ".json"):
            remove_entry(path)


class Claim:
    """An exclusive claim on some work across processes (a lock file, taken without waiting).

    ``Claim(path).acquire()`` is True for exactly one process; a claim whose owner died, or older
    than ``stale_s``, is broken. Used so that one process, not all, compiles a given program.
    """

    def __init__(self, path: Path, stale_s: float = 1800.0):
        self.path = Path(path)
        self.stale_s = float(stale_s)

    def _stale(self) -> bool:
        try:
            age = time.time() - self.path.stat().st_mtime
            pid = int(self.path.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            return False  # released meanwhile, or being written: not stale
        if age > self.stale_s:
            return True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except OSError:
            pass  # alive (another user's process)
        return False

    def held(self) -> bool:
        """Whether a live process holds the claim now."""
        return self.path.exists() and not self._stale()

    def acquire(self) -> bool:
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if not self._stale():
                    return False
                self.path.unlink(missing_ok=True)
                continue
            except OSError:
                return False
            with os.fdopen(fd, "w") as fh:
                fh.write(f"{os.getpid()}\n")
            return True
        return False

    def release(self) -> None:
        self.path.unlink(missing_ok=True)
