"""Where dynshape keeps files it makes for itself: compiled functions, cached results.

Nothing is ever written to the current directory. The cache lives in the per-user cache directory
(``platformdirs.user_cache_dir("dynshape")``, e.g. ``~/.cache/dynshape`` on Linux), or in the
directory named by the environment variable ``DYNSHAPE_CACHE_DIR``. Everything in it can be deleted
at any time: it is rebuilt on demand.

Entries are keyed by content (:func:`content_key`, with :func:`code_version` so that another
dynshape or CasADi, or an edited source file, never reads a stale entry) and published atomically
(:mod:`.store`): a file is written under a temporary name and renamed, a directory entry is
assembled in a staging directory and renamed as a whole, so that a concurrent process sees
either nothing or the complete entry. Readers verify what they load (digests in the entry's
manifest) and treat anything unreadable as a miss: a corrupt entry is removed and rebuilt, never
a crash. Compiled code is loaded only from directories private to this user (owned by them,
writable by no one else: :func:`trusted`); the cache creates its directories with mode 0700.

Compiled functions (:mod:`.compiled`): generated C compiled into a shared library with the shell
compiler, once per machine, then loaded in milliseconds by every later process; small functions
keyed by their own content (:mod:`.kernels`), shared by every program that uses them. Work that should
not block the caller (compiling a large program, the randomized baseline) runs in a detached child
process (:mod:`.child_process`).

Environment
-----------
``DYNSHAPE_CACHE_DIR``
    The cache root.
``DYNSHAPE_COMPILE``
    When the NLP program, or a kernel (:mod:`.kernels`), is compiled to C into the cache
    (:func:`compile_policy`): ``auto`` (default: in the background, the second time a process
    builds the same program or asks for the same kernel, so that one-off programs never cost a
    compile), ``background`` (the first time), ``sync`` (at once, in the caller) or ``never``.
``DYNSHAPE_BACKGROUND``
    ``0`` disables detached child processes (work then runs in the caller, or not at all).
``DYNSHAPE_CFLAGS``
    The C compiler's flags for compiled functions (default ``-O1``).
"""

from dynshape.cache.compiled import (COMPILE_FLAGS, compile_library, compiled_function, compiler, compiler_slot,
                                     is_compiled, jit_options)
from dynshape.cache.child_process import Worker, can_fork, run_detached
from dynshape.cache.kernels import compile_queue, kernel, kernel_key
from dynshape.cache.store import (Claim, UntrustedCacheWarning, cache_dir, code_version, compile_policy, content_key,
                                  file_digest, prune, publish_dir, read_json, remove_entry, seen_before, staging_dir,
                                  trusted, write_atomic)

__all__ = ["cache_dir", "content_key", "code_version", "jit_options", "compiler", "compile_policy",
           "write_atomic", "read_json", "file_digest", "staging_dir", "publish_dir", "remove_entry", "prune",
           "Claim", "compile_library", "compiled_function", "is_compiled", "can_fork", "run_detached", "Worker",
           "COMPILE_FLAGS", "compiler_slot", "kernel", "kernel_key", "compile_queue", "seen_before",
           "trusted", "UntrustedCacheWarning"]
