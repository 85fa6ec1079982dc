"""Atomic output: JSON files, PNG figures and whole output directories.

A run either replaces its outputs completely or leaves the previous ones untouched: files are
written to temporary names in the destination's own directory (same file system) and moved into
place with :func:`os.replace`, which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from dynshape.errors import DynshapeError

__all__ = ["write_json_atomic", "to_jsonable", "AtomicOutputDir", "save_figure"]


def to_jsonable(x: Any) -> Any:
    """``x`` with numpy arrays / scalars turned into lists / Python numbers and NaN, inf into None.

    JSON has no NaN or infinity; writing them as ``null`` keeps the files readable by any strict
    parser (``json.loads`` of other languages, ``jq``). A ``null`` number therefore means "not a
    number or infinite" (e.g. the condition number of a singular posture).
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "to_dict"):
        return to_jsonable(x.to_dict())
    return x


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_name(path: Path, suffix: str = "") -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{suffix}", dir=path.parent)
    os.close(fd)
    # mkstemp creates 0600 files; published files get the usual permissions (0666 minus umask).
    os.chmod(name, 0o666 & ~_umask())
    return Path(name)


def write_json_atomic(path: str | os.PathLike, data: Any, indent: int = 2) -> Path:
    """Write ``data`` as JSON to ``path`` atomically.

    NaN and infinite floats are written as ``null`` (see :func:`to_jsonable`); numpy arrays and
    scalars become lists and numbers. The parent directory must exist.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise DynshapeError(f"cannot write {path}: directory {path.parent} does not exist")
    text = json.dumps(to_jsonable(data), indent=indent, allow_nan=False)
    tmp = _temp_name(path)
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically (format from the suffix, PNG by default) and close it.

    The figure is released: removed from pyplot's figure manager when pyplot created it (a bare
    ``matplotlib.figure.Figure`` needs nothing more than being dropped).
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise DynshapeError(f"cannot write {path}: directory {path.parent} does not exist")
    fmt = path.suffix.lstrip(".").lower() or "png"
    tmp = _temp_name(path, suffix=f".{fmt}")
    try:
        fig.savefig(tmp, format=fmt, dpi=dpi)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt = sys.modules.get("matplotlib.pyplot")  # never import pyplot just to close a figure
        if plt is not None:
            plt.close(fig)
    return path


class AtomicOutputDir:
    """Write a run's files into a temporary directory; publish them into ``path`` on success.

    ``with AtomicOutputDir(out) as tmp:`` gives a fresh, empty directory ``tmp`` next to ``out``
    (same parent, so moves are atomic renames). When the block finishes without an exception
    every file under ``tmp`` (sub-directories included) is moved into ``out`` (created if
    needed), replacing older files of the same names; other files already in ``out`` are kept.
    When the block raises, ``tmp`` is deleted and ``out`` is left exactly as it was (as are its
    parents: directories created for the temporary directory are removed again).

    Each file is replaced atomically; the set of files is published one file after another, after
    the whole run has succeeded, so a crash of the run itself can never leave a mixture of old
    and new files.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.tmp: Path | None = None
        self._created: list[Path] = []

    def __enter__(self) -> Path:
        if self.path.exists() and not self.path.is_dir():
            raise DynshapeError(f"output directory {self.path} exists and is not a directory")
        parent = self.path.absolute().parent
        missing = []
        p = parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        for d in reversed(missing):
            try:
                d.mkdir()
            except OSError as exc:
                self._remove_created()
                raise DynshapeError(f"cannot create directory {d}: {exc.strerror}") from None
            self._created.append(d)
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=parent))
        except OSError as exc:
            self._remove_created()
            raise DynshapeError(f"cannot write next to {self.path}: {exc.strerror}") from None
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        assert self.tmp is not None
        try:
            if exc_type is None:
                self._publish()
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
            if exc_type is not None:
                self._remove_created()
        return False

    def _publish(self) -> None:
        assert self.tmp is not None
        self.path.mkdir(parents=True, exist_ok=True)
        for src in sorted(self.tmp.rglob("*")):
            if src.is_dir():
                continue
            dst = self.path / src.relative_to(self.tmp)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)

    def _remove_created(self) -> None:
        for d in reversed(self._created):
            try:
                d.rmdir()
            except OSError:
                break
        self._created.clear()
