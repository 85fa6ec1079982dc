"""A CasADi function evaluated for a whole batch of trials in SIMD lanes, compiled to C.

CasADi's mapped functions evaluate the trials one after another, each a scalar walk through the
expression graph. A Monte Carlo batch does the same arithmetic for every trial, so here the
graph's instruction list (``Function.instruction_*``) is written out once as C on GCC/Clang
vector types: every instruction acts on ``LANES`` trials at once, the compiler emits vector
instructions for it, and the generated code stays straight-line (it compiles about as fast as
CasADi's own code generation). Elementwise library functions (``sin``, ``cos``, ``sqrt``,
``fmin``...) are called lane by lane: the same libm calls CasADi's generated code makes, and
the arithmetic is the same IEEE operations in the same order (floating-point contraction off),
so every result is bit-identical to the CasADi function's.

Libraries live in the per-user cache (:mod:`dynshape.cache`, beside the compiled CasADi functions),
keyed by what the caller digests,
and are loaded with :mod:`ctypes`. Functions with an instruction this module does not translate
(or without a C compiler) get None: the caller keeps CasADi.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import platform
import shutil
import threading
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

from dynshape.cache import compiler
from dynshape.cache.compiled import compile_library
from dynshape.cache.store import (cache_dir, content_key, file_digest, read_json, remove_entry, staging_dir, trusted,
                                  write_atomic)

__all__ = ["VectorKernel", "vector_kernel", "is_kernel_compiled", "LANES"]

#: Trials per vector (4 doubles: one AVX register).
LANES = 4
# -march=native gives the vector types their registers (AVX); without contraction the compiler
# emits no fused multiply-adds, so results stay those of CasADi's scalar code. The library is
# keyed by the processor's feature flags: a cache shared between machines never loads one built
# for another instruction set.
_FLAGS = ("-O1", "-march=native", "-ffp-contract=off")

_BINARY = {ca.OP_ADD: "{a}+{b}", ca.OP_SUB: "{a}-{b}", ca.OP_MUL: "{a}*{b}", ca.OP_DIV: "{a}/{b}",
           ca.OP_FMIN: "vmin({a},{b})", ca.OP_FMAX: "vmax({a},{b})", ca.OP_LT: "vcmp({a}<{b})",
           ca.OP_LE: "vcmp({a}<={b})", ca.OP_EQ: "vcmp({a}=={b})", ca.OP_NE: "vcmp({a}!={b})",
           ca.OP_POW: "vpow({a},{b})", ca.OP_ATAN2: "vatan2({a},{b})", ca.OP_COPYSIGN: "vcopysign({a},{b})",
           ca.OP_IF_ELSE_ZERO: "vifz({a},{b})"}
_UNARY = {ca.OP_ASSIGN: "{a}", ca.OP_NEG: "-{a}", ca.OP_SQ: "{a}*{a}", ca.OP_TWICE: "2.*{a}", ca.OP_INV: "1./{a}",
          ca.OP_SQRT: "vsqrt({a})", ca.OP_SIN: "vsin({a})", ca.OP_COS: "vcos({a})", ca.OP_TAN: "vtan({a})",
          ca.OP_EXP: "vexp({a})", ca.OP_LOG: "vlog({a})", ca.OP_FABS: "vfabs({a})", ca.OP_TANH: "vtanh({a})",
          ca.OP_NOT: "vcmp({a}==0.)"}

_HEAD = """#include <math.h>
typedef double v __attribute__((vector_size({bytes})));
#define W {lanes}
#define MAP1(name, f) static inline v name(v a) {{ v r; for (int l = 0; l < W; l++) r[l] = f(a[l]); return r; }}
#define MAP2(name, f) static inline v name(v a, v b) {{ v r; for (int l = 0; l < W; l++) r[l] = f(a[l], b[l]); return r; }}
MAP1(vsin, sin) MAP1(vcos, cos) MAP1(vtan, tan) MAP1(vexp, exp) MAP1(vlog, log) MAP1(vsqrt, sqrt)
MAP1(vfabs, fabs) MAP1(vtanh, tanh)
MAP2(vmin, fmin) MAP2(vmax, fmax) MAP2(vpow, pow) MAP2(vatan2, atan2) MAP2(vcopysign, copysign)
/* comparisons give -1 (true) or 0 per lane: as doubles, 1 or 0 like CasADi's */
#define vcmp(c) (-__builtin_convertvector((c), v))
static inline v vifz(v c, v x) {{ v r; for (int l = 0; l < W; l++) r[l] = c[l] ? x[l] : 0.; return r; }}
"""

_LOADED: dict[str, "VectorKernel"] = {}
_LOCK = threading.Lock()


def _cpu_tag() -> str:
    """The processor's identity for the cache key: its feature flags where the OS lists them."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


def _library_key(key: str) -> str:
    return content_key("vector-kernel", key, _cpu_tag(), _FLAGS, LANES)


def is_kernel_compiled(key: str) -> bool:
    """Whether :func:`vector_kernel` has ``key`` in the cache already (loading it is cheap)."""
    full = _library_key(key)
    root = cache_dir("jit")
    return trusted(root) and (root / f"{full}.json").is_file() and (root / f"{full}.so").is_file()


def _literal(c: float) -> str:
    if math.isnan(c):
        return "NAN"
    if math.isinf(c):
        return "INFINITY" if c > 0 else "-INFINITY"
    return repr(float(c))


def _source(fn: ca.Function, mapped: list[bool]) -> str | None:
    """C source of ``kernel(B, arg, res)`` for ``fn``, or None when an instruction is not supported."""
    sz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
    sz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
    body = []
    for k in range(fn.n_instructions()):
        op, i, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_INPUT:
            if mapped[i[0]]:
                lanes = ", ".join(f"arg[{i[0]}][t[{l}]*{sz_in[i[0]]}+{i[1]}]" for l in range(LANES))
            else:
                lanes = ", ".join([f"arg[{i[0]}][{i[1]}]"] * LANES)
            body.append(f"w{o[0]} = (v){{{lanes}}};")
        elif op == ca.OP_OUTPUT:
            body.append(f"for (l = 0; l < nl; l++) res[{o[0]}][t[l]*{sz_out[o[0]]}+{o[1]}] = w{i[0]}[l];")
        elif op == ca.OP_CONST:
            c = _literal(float(fn.instruction_constant(k)))
            body.append(f"w{o[0]} = (v){{{', '.join([c] * LANES)}}};")
        elif op in _BINARY:
            body.append(f"w{o[0]} = " + _BINARY[op].format(a=f"w{i[0]}", b=f"w{i[1]}") + ";")
        elif op in _UNARY:
            body.append(f"w{o[0]} = " + _UNARY[op].format(a=f"w{i[0]}") + ";")
        else:
            return None
    decl = "v " + ", ".join(f"w{j}" for j in range(max(fn.sz_w(), 1))) + ";"
    return (_HEAD.format(bytes=8 * LANES, lanes=LANES)
            + "void kernel(int B, const double** arg, double** res) {\n"
            + f"  {decl}\n  int l, t[W];\n"
            + "  for (int b0 = 0; b0 < B; b0 += W) {\n"
            + "    int nl = B - b0 < W ? B - b0 : W;\n"
            # Short last block: the spare lanes repeat the block's first trial and are not stored.
            + "    for (l = 0; l < W; l++) t[l] = l < nl ? b0 + l : b0;\n    "
            + "\n    ".join(body) + "\n  }\n}\n")


class VectorKernel:
    """A loaded batch kernel: ``kernel(B, args, results)`` over C-ordered float64 arrays.

    Mapped arguments are (B, nnz) arrays (row ``b`` = trial ``b``), shared ones (nnz,) vectors;
    results are (B, nnz) arrays. :meth:`bind` fixes the arrays once; the returned callable
    evaluates all ``B`` trials.
    """

    def __init__(self, library: Path):
        self._lib = ctypes.CDLL(str(library))
        self._lib.kernel.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p]
        self._lib.kernel.restype = None

    def bind(self, B: int, args: list[np.ndarray], results: list[np.ndarray]):
        for a in (*args, *results):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError("kernel arrays must be C-contiguous float64")
        arg_ptrs = (ctypes.c_void_p * len(args))(*[a.ctypes.data for a in args])
        res_ptrs = (ctypes.c_void_p * len(results))(*[r.ctypes.data for r in results])
        keep = (args, results, arg_ptrs, res_ptrs)  # the pointers must outlive the callable
        kernel, n = self._lib.kernel, ctypes.c_int(int(B))

        def evaluate(_keep=keep) -> None:
            kernel(n, arg_ptrs, res_ptrs)

        return evaluate


def vector_kernel(build: Callable[[], ca.Function], mapped: list[bool], key: str) -> VectorKernel | None:
    """The batch kernel of the function ``build()`` returns (``mapped[i]``: argument ``i``
    differs between trials), compiled once per ``key`` into the cache (``build`` is called only
    then); None when the function has an instruction not translated here, no C compiler is
    found, or the cache directory is not :func:`dynshape.cache.trusted` (the caller evaluates it
    with CasADi).

    ``key`` must digest everything ``fn`` depends on (as for
    :func:`dynshape.cache.compiled_function`) and ``mapped``.
    """
    key = _library_key(key)
    root = cache_dir("jit")  # beside CasADi's compiled functions: one pruning for both
    if not trusted(root):  # another user could have written the library: load nothing, compile nothing
        return None
    library, manifest = root / f"{key}.so", root / f"{key}.json"
    with _LOCK:  # loaded once per library file (another cache directory is another entry)
        if str(library) in _LOADED:
            return _LOADED[str(library)]
    meta = read_json(manifest)
    if meta is not None and library.is_file() and file_digest(library) == meta.get("sha256"):
        kernel = VectorKernel(library)
    else:
        if meta is not None:
            remove_entry(manifest)
            remove_entry(library)
        if compiler() is None:
            return None
        fn = build()
        src = _source(fn, mapped)
        if src is None:
            return None
        staging = staging_dir("jit")
        try:
            (staging / "kernel.c").write_text(src)
            compile_library(staging / "kernel.c", library, _FLAGS)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        write_atomic(manifest, json.dumps({"name": fn.name(), "sha256": file_digest(library)}))
        kernel = VectorKernel(library)
    try:
        os.utime(library)  # its last use, for the cache's pruning
    except OSError:
        pass
    with _LOCK:
        return _LOADED.setdefault(str(library), kernel)
