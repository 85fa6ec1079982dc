"""Where dynshape keeps files it makes for itself: compiled functions, cached results.

Nothing is ever written to the current directory. The cache lives in the per-user cache directory
(``platformdirs.user_cache_dir("dynshape")``, e.g. ``~/.cache/dynshape`` on Linux), or in the
directory named by the environment variable ``DYNSHAPE_CACHE_DIR``. Everything in it can be deleted
at any time: it is rebuilt on demand.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import platformdirs

__all__ = ["cache_dir", "content_key", "jit_options", "compiler"]

ENV_VAR = "DYNSHAPE_CACHE_DIR"


def cache_dir(*parts: str) -> Path:
    """The cache directory (or a sub-directory of it), created if needed.

    Parameters
    ----------
    *parts : str
        Sub-directory names below the cache root.
    """
    root = os.environ.get(ENV_VAR) or platformdirs.user_cache_dir("dynshape", appauthor=False)
    path = Path(root).expanduser().joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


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


def compiler() -> str | None:
    """A C compiler on PATH for CasADi's JIT (gcc, cc or clang), or None."""
    for name in ("gcc", "cc", "clang"):
        if shutil.which(name):
            return name
    return None


def jit_options(flags: tuple[str, ...] = ("-O1",)) -> dict:
    """CasADi ``Function`` options that JIT-compile it with the shell compiler into the cache.

    CasADi's shell compiler writes its generated C file and shared object into ``directory``; by
    default that is the current directory, which a library must never litter.
    """
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler (gcc, cc or clang) on PATH")
    return {"jit": True, "compiler": "shell", "jit_temp_suffix": True,
            "jit_options": {"compiler": cc, "flags": list(flags), "verbose": False,
                            "directory": str(cache_dir("jit")) + os.sep}}
