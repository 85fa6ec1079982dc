"""CasADi functions evaluated for a whole batch of trials in SIMD lanes, compiled to C.

CasADi's mapped functions evaluate the trials one after another, each a scalar walk through the
expression graph. A Monte Carlo batch does the same arithmetic for every trial, so here the
graph's instruction list (``Function.instruction_*``) is written out once as C on GCC/Clang
vector types: every instruction acts on ``LANES`` trials at once, the compiler emits vector
instructions for it, and the generated code stays straight-line (it compiles about as fast as
CasADi's own code generation). The arithmetic is the same IEEE operations in the same order
(floating-point contraction off), so every result is bit-identical to the CasADi function's:

* square roots are the vector instruction (IEEE: correctly rounded, as libm's);
* other elementwise library functions (``sin``, ``cos``, ``tan``, ``exp``...) are called lane by lane:
  the same libm calls CasADi's generated code makes. A sine and a cosine of the same value are
  one ``sincos`` call (what GCC itself makes of such a pair: glibc's ``sincos`` returns the
  values ``sin`` and ``cos`` return);
* ``fmin``/``fmax`` are vector selects with the rule of CasADi's virtual machine: of two equal
  values the first (``fmin(-0., 0.)`` is ``-0.``; the x86-64 glibc ``fmin`` gives ``0.``), a NaN
  argument yields the other argument (quiet NaNs).

Two kinds of library come out of this:

* :func:`vector_kernel`: one function evaluated for a batch (``kernel(B, args, results)``);
* :func:`run_kernel`: a whole fixed-step run of a batch (:mod:`.integrate`'s loop in C): the RK4
  step, and a digital controller's sample-and-hold, integrated over all periods for each block
  of ``LANES`` trials, states kept in registers, the per-trial noise and plant read in place,
  the states and tool positions written trial by trial. The same steps in the same order as
  the Python loop over the CasADi step, so the same numbers to the last bit.

Libraries live in the per-user cache (:mod:`dynshape.cache`, beside the compiled CasADi functions),
keyed by what the caller digests, and are loaded with :mod:`ctypes`. Functions with an
instruction this module does not translate (or without a C compiler) get None: the caller keeps
CasADi.
"""

from __future__ import annotations

import collections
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

__all__ = ["VectorKernel", "RunKernel", "vector_kernel", "run_kernel", "is_kernel_compiled", "LANES"]


def _cpu_tag() -> str:
    """The processor's identity for the cache key: its feature flags where the OS lists them."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


#: Trials per vector: 8 doubles (one AVX-512 register) where the processor has AVX-512, else 4.
LANES = 8 if "avx512f" in _cpu_tag().split() else 4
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

_HEAD = """#define _GNU_SOURCE
#include <math.h>
#include <stdlib.h>
typedef double v __attribute__((vector_size({bytes})));
typedef long long vi __attribute__((vector_size({bytes})));
#define W {lanes}
#define BCAST(s) ((v){{{bcast}}})
#define MAP1(name, f) static inline v name(v a) {{ v r; for (int l = 0; l < W; l++) r[l] = f(a[l]); return r; }}
#define MAP2(name, f) static inline v name(v a, v b) {{ v r; for (int l = 0; l < W; l++) r[l] = f(a[l], b[l]); return r; }}
MAP1(vsin, sin) MAP1(vcos, cos) MAP1(vtan, tan) MAP1(vexp, exp) MAP1(vlog, log)
MAP1(vfabs, fabs) MAP1(vtanh, tanh)
/* IEEE square roots are correctly rounded: the vector instruction gives libm's values */
#if defined(__AVX512F__) && W == 8
#include <immintrin.h>
static inline v vsqrt(v a) {{ return (v)_mm512_sqrt_pd((__m512d)a); }}
#elif defined(__AVX__) && W == 4
#include <immintrin.h>
static inline v vsqrt(v a) {{ return (v)_mm256_sqrt_pd((__m256d)a); }}
#else
MAP1(vsqrt, sqrt)
#endif
MAP2(vpow, pow) MAP2(vatan2, atan2) MAP2(vcopysign, copysign)
static inline void vsincos(v a, v* s, v* c) {{
  for (int l = 0; l < W; l++) {{ double x, y; sincos(a[l], &x, &y); (*s)[l] = x; (*c)[l] = y; }}
}}
/* CasADi's fmin/fmax as lane-wise selects: a <= b -> a, a > b -> b (fmax: a >= b -> a, a < b -> b),
   unordered -> a if b is NaN, else b */
#define SEL(m, x, y) ((v)((((vi)(x)) & (m)) | (((vi)(y)) & ~(m))))
static inline v vmin(v a, v b) {{ return SEL(a <= b, a, SEL(a > b, b, SEL(b != b, a, b))); }}
static inline v vmax(v a, v b) {{ return SEL(a >= b, a, SEL(a < b, b, SEL(b != b, a, b))); }}
/* comparisons give -1 (true) or 0 per lane: as doubles, 1 or 0 like CasADi's */
#define vcmp(c) (-__builtin_convertvector((c), v))
static inline v vifz(v c, v x) {{ v r; for (int l = 0; l < W; l++) r[l] = c[l] ? x[l] : 0.; return r; }}
"""

_LOADED: dict[str, object] = {}
_LOCK = threading.Lock()


def _library_key(key: str) -> str:
    return content_key("vector-kernel", key, _cpu_tag(), _FLAGS, LANES)


def is_kernel_compiled(key: str) -> bool:
    """Whether :func:`vector_kernel` or :func:`run_kernel` has ``key`` in the cache already
    (loading it is cheap)."""
    full = _library_key(key)
    root = cache_dir("jit")
    return trusted(root) and (root / f"{full}.json").is_file() and (root / f"{full}.so").is_file()


def _literal(c: float) -> str:
    if math.isnan(c):
        return "NAN"
    if math.isinf(c):
        return "INFINITY" if c > 0 else "-INFINITY"
    return repr(float(c))


def _head() -> str:
    return _HEAD.format(bytes=8 * LANES, lanes=LANES, bcast=", ".join(["(s)"] * LANES))


def _carried_trig(fn: ca.Function) -> list[tuple[int, int]]:
    """The sines and cosines of the state a step shares with the next step: ``(j, op)`` where
    ``fn`` takes ``op`` (sin or cos) of both its input 0's element ``j`` and the value it writes
    to output 0's element ``j`` (the next step's input ``j``: e.g. the tool position at the new
    state and the dynamics at the start of the next step)."""
    version = collections.defaultdict(int)
    loaded: dict[tuple[int, int], int] = {}  # (slot, version) -> element of input 0
    trig_in, trig_at = set(), collections.defaultdict(set)
    written: dict[tuple[int, int], int] = {}  # (slot, version) -> element of output 0
    for k in range(fn.n_instructions()):
        op, i, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_OUTPUT:
            if o[0] == 0:
                written[(i[0], version[i[0]])] = o[1]
            continue
        if op in (ca.OP_SIN, ca.OP_COS):
            key = (i[0], version[i[0]])
            if key in loaded:
                trig_in.add((loaded[key], op))
            trig_at[key].add(op)
        version[o[0]] += 1
        if op == ca.OP_INPUT and i[0] == 0:
            loaded[(o[0], version[o[0]])] = i[1]
    trig_out = {(j, op) for key, j in written.items() for op in trig_at.get(key, ())}
    return sorted(trig_in & trig_out)


def _function(fn: ca.Function, name: str, mapped: list[bool], carried: list[tuple[int, int]] = ()) -> str | None:
    """C of ``static inline void name(a0, ..., r0, ...)`` evaluating ``fn`` in lanes, or None
    when an instruction is not supported.

    Argument ``i`` is ``const v*`` (one vector per nonzero) where ``mapped[i]``, else
    ``const double*`` (shared by the lanes); results are ``v*``. With ``carried``
    (:func:`_carried_trig`) two more arguments ``ci``, ``co`` follow: the carried sines and
    cosines of the input state (read instead of computed) and of the output state (written).
    """
    carried = list(carried)
    index = {jo: c for c, jo in enumerate(carried)}
    version = collections.defaultdict(int)
    loaded: dict[tuple[int, int], int] = {}
    written: dict[tuple[int, int], int] = {}
    for k in range(fn.n_instructions()):  # the values written to output 0, by (slot, version)
        op, i, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_OUTPUT:
            if o[0] == 0:
                written[(i[0], version[i[0]])] = o[1]
        else:
            version[o[0]] += 1
    read, store = {}, {}  # instruction -> carried index
    version.clear()
    trig: dict[tuple[int, int], dict[int, int]] = {}
    for k in range(fn.n_instructions()):
        op, i, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op in (ca.OP_SIN, ca.OP_COS):
            key = (i[0], version[i[0]])
            if key in written and (written[key], op) in index:
                store[k] = index[(written[key], op)]
            if key in loaded and (loaded[key], op) in index:
                read[k] = index[(loaded[key], op)]
            else:
                # A sine and a cosine of one work value (same slot, not written in between): one sincos.
                trig.setdefault(key, {})[op] = k
        if op != ca.OP_OUTPUT:
            version[o[0]] += 1
            if op == ca.OP_INPUT and i[0] == 0:
                loaded[(o[0], version[o[0]])] = i[1]
    first = {min(d.values()): d for d in trig.values() if len(d) == 2}
    second: dict[int, str] = {}
    temps: list[str] = []
    body = []
    for k in range(fn.n_instructions()):
        op, i, o = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if k in read:
            body.append(f"w{o[0]} = ci[{read[k]}];")
        elif k in second:
            body.append(f"w{o[0]} = {second[k]};")
        elif k in first:
            pair = first[k]
            s, c = f"s{k}", f"c{k}"
            temps += [s, c]
            body.append(f"vsincos(w{i[0]}, &{s}, &{c}); w{o[0]} = {s if op == ca.OP_SIN else c};")
            second[pair[ca.OP_COS] if op == ca.OP_SIN else pair[ca.OP_SIN]] = c if op == ca.OP_SIN else s
        elif op == ca.OP_INPUT:
            body.append(f"w{o[0]} = a{i[0]}[{i[1]}];" if mapped[i[0]] else f"w{o[0]} = BCAST(a{i[0]}[{i[1]}]);")
        elif op == ca.OP_OUTPUT:
            body.append(f"r{o[0]}[{o[1]}] = w{i[0]};")
        elif op == ca.OP_CONST:
            body.append(f"w{o[0]} = BCAST({_literal(float(fn.instruction_constant(k)))});")
        elif op in _BINARY:
            body.append(f"w{o[0]} = " + _BINARY[op].format(a=f"w{i[0]}", b=f"w{i[1]}") + ";")
        elif op in _UNARY:
            body.append(f"w{o[0]} = " + _UNARY[op].format(a=f"w{i[0]}") + ";")
        else:
            return None
        if k in store:
            body.append(f"co[{store[k]}] = w{o[0]};")
    params = [f"const v* restrict a{i}" if mapped[i] else f"const double* restrict a{i}" for i in range(fn.n_in())]
    params += [f"v* restrict r{o}" for o in range(fn.n_out())]
    if carried:
        params += ["const v* restrict ci", "v* restrict co"]
    decl = "v " + ", ".join([f"w{j}" for j in range(max(fn.sz_w(), 1))] + temps) + ";"
    return (f"static inline __attribute__((always_inline)) void {name}({', '.join(params)}) {{\n  {decl}\n  "
            + "\n  ".join(body) + "\n}\n")


def _batch_source(fn: ca.Function, mapped: list[bool]) -> str | None:
    """C of ``kernel(B, arg, res)``: ``fn`` over B trials, gathered into lanes and scattered back."""
    f = _function(fn, "f", mapped)
    if f is None:
        return None
    sz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
    sz_out = [fn.nnz_out(o) for o in range(fn.n_out())]
    lines = []
    for i in range(fn.n_in()):
        if mapped[i]:
            lines.append(f"v a{i}[{max(sz_in[i], 1)}];")
            lines.append(f"for (j = 0; j < {sz_in[i]}; j++) for (l = 0; l < W; l++) "
                         f"a{i}[j][l] = arg[{i}][(long)t[l]*{sz_in[i]}+j];")
        else:
            lines.append(f"const double* a{i} = arg[{i}];")
    lines += [f"v r{o}[{max(sz_out[o], 1)}];" for o in range(fn.n_out())]
    call = ", ".join([f"a{i}" for i in range(fn.n_in())] + [f"r{o}" for o in range(fn.n_out())])
    lines.append(f"f({call});")
    for o in range(fn.n_out()):
        lines.append(f"for (j = 0; j < {sz_out[o]}; j++) for (l = 0; l < nl; l++) "
                     f"res[{o}][(long)t[l]*{sz_out[o]}+j] = r{o}[j][l];")
    return (_head() + f
            + "void kernel(int B, const double** arg, double** res) {\n"
            + "  int j, l, t[W];\n"
            + "  for (int b0 = 0; b0 < B; b0 += W) {\n"
            + "    int nl = B - b0 < W ? B - b0 : W;\n"
            # Short last block: the spare lanes repeat the block's first trial and are not stored.
            + "    for (l = 0; l < W; l++) t[l] = l < nl ? b0 + l : b0;\n    "
            + "\n    ".join(lines) + "\n  }\n}\n")


# The run: every block of W trials integrated over all periods. Arguments of the step: continuous
# rk4_step(x, r0, rm, r1, d, h, kp, kd, lim, *plant) -> (x_next, p, sat); digital
# plant_step(x, u, d, h, *plant) -> (x_next, p) and controller(x, r, kp, kd, lim) -> (u, sat).
_RUN = """
#define N {n}
#define M {m}
#define NX (2 * N)
#define NR (4 * N)
#define DIGITAL {digital}
#define NC {nc}  /* sines and cosines of the state carried from one step to the next (at least 1) */
int run(int b_begin, int b_end, int K, int S, const double* x0, const double* noise, const double* ref,
        const double* hs, const double* kp, const double* kd, const double* lim, const double* const* plant,
        int every, int delay, double* qs, double* positions, double* x_end, double* saturated) {{
  int j, l, t[W];
#if DIGITAL
  v* ring = aligned_alloc(sizeof(v), sizeof(v) * N * (size_t)(delay + 1));
  if (!ring) return -1;
#endif
  for (int b0 = b_begin; b0 < b_end; b0 += W) {{
    int nl = b_end - b0 < W ? b_end - b0 : W;
    /* Short last block: the spare lanes repeat the block's first trial and are not stored. */
    for (l = 0; l < W; l++) t[l] = l < nl ? b0 + l : b0;
    v x[NX], xn[NX], p[M], sat[N], acc[N], d[N], ci[NC], co[NC];
{plant_decl}
    for (j = 0; j < NX; j++) x[j] = BCAST(x0[j]);
{carry_init}
    for (j = 0; j < N; j++) acc[j] = BCAST(0.0);
#if DIGITAL
    v u[N];
    long c = 0, i = 0;
#endif
    for (int k = 0; k < K; k++) {{
      for (j = 0; j < N; j++) for (l = 0; l < W; l++) d[j][l] = noise[((long)t[l] * K + k) * N + j];
      const double* h = hs + k;
      for (int s = 0; s < S; s++) {{
        const double* r = ref + ((long)k * S + s) * 3 * NR;
#if DIGITAL
        if (c++ % every == 0) {{
          /* sample i is applied `delay` samples later; until then sample 0 */
          v* un = ring + (i % (delay + 1)) * N;
          controller(x, r, kp, kd, lim, un, sat);
          for (j = 0; j < N; j++) acc[j] += sat[j];
          v* ua = ring + ((i < delay ? 0 : i - delay) % (delay + 1)) * N;
          for (j = 0; j < N; j++) u[j] = ua[j];
          i++;
        }}
        step(x, u, d, h{plant_args}, xn, p{carry_args});
#else
        step(x, r, r + NR, r + 2 * NR, d, h, kp, kd, lim{plant_args}, xn, p, sat{carry_args});
        for (j = 0; j < N; j++) acc[j] += sat[j];
#endif
        for (j = 0; j < NX; j++) x[j] = xn[j];
        for (j = 0; j < NC; j++) ci[j] = co[j];
      }}
      for (l = 0; l < nl; l++) {{
        double* qo = qs + ((long)t[l] * (K + 1) + k + 1) * N;
        double* po = positions + ((long)t[l] * (K + 1) + k + 1) * M;
        for (j = 0; j < N; j++) qo[j] = x[j][l];
        for (j = 0; j < M; j++) po[j] = p[j][l];
      }}
    }}
    for (l = 0; l < nl; l++) {{
      for (j = 0; j < NX; j++) x_end[(long)t[l] * NX + j] = x[j][l];
      for (j = 0; j < N; j++) saturated[(long)t[l] * N + j] = acc[j][l];
    }}
  }}
#if DIGITAL
  free(ring);
#endif
  return 0;
}}
"""


def _run_source(step: ca.Function, controller: ca.Function | None) -> str | None:
    """C of ``run(...)`` for the RK4 step ``step`` (continuous when ``controller`` is None);
    the step's arguments after the fixed ones are the per-trial plant inputs."""
    n, m = step.nnz_in(0) // 2, step.nnz_out(1)
    digital = controller is not None
    mapped = ([True, True, True, False] if digital else [True] + [False] * 3 + [True] + [False] * 4)
    plant_sizes = [step.nnz_in(i) for i in range(len(mapped), step.n_in())]
    carried = _carried_trig(step)
    f = _function(step, "step", mapped + [True] * len(plant_sizes), carried)
    g = _function(controller, "controller", [True] + [False] * 4) if digital else ""
    if f is None or g is None:
        return None
    decl = "\n".join(f"    v pl{i}[{max(sz, 1)}];\n    for (j = 0; j < {sz}; j++) for (l = 0; l < W; l++) "
                     f"pl{i}[j][l] = plant[{i}][(long)t[l] * {sz} + j];" for i, sz in enumerate(plant_sizes))
    args = "".join(f", pl{i}" for i in range(len(plant_sizes)))
    init = "\n".join(f"    ci[{c}] = {'vsin' if op == ca.OP_SIN else 'vcos'}(x[{j}]);" for c, (j, op) in enumerate(carried))
    return (_head() + f + g
            + _RUN.format(n=n, m=m, digital=int(digital), nc=max(len(carried), 1), plant_decl=decl, plant_args=args,
                          carry_init=init, carry_args=", ci, co" if carried else ""))


def _library(key: str, source: Callable[[], tuple[str, str] | None], load: Callable[[Path], object]):
    """The library of ``key`` loaded from the cache, or compiled from ``source()`` (its
    ``(name, C source)``) first; None where the source is None, no compiler is found, or the
    cache directory is not :func:`dynshape.cache.trusted`."""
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
        loaded = load(library)
    else:
        if meta is not None:
            remove_entry(manifest)
            remove_entry(library)
        if compiler() is None:
            return None
        made = source()
        if made is None:
            return None
        name, src = made
        staging = staging_dir("jit")
        try:
            (staging / "kernel.c").write_text(src)
            compile_library(staging / "kernel.c", library, _FLAGS)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        write_atomic(manifest, json.dumps({"name": name, "sha256": file_digest(library)}))
        loaded = load(library)
    try:
        os.utime(library)  # its last use, for the cache's pruning
    except OSError:
        pass
    with _LOCK:
        return _LOADED.setdefault(str(library), loaded)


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
            _check_array(a)
        arg_ptrs = (ctypes.c_void_p * len(args))(*[a.ctypes.data for a in args])
        res_ptrs = (ctypes.c_void_p * len(results))(*[r.ctypes.data for r in results])
        keep = (args, results, arg_ptrs, res_ptrs)  # the pointers must outlive the callable
        kernel, n = self._lib.kernel, ctypes.c_int(int(B))

        def evaluate(_keep=keep) -> None:
            kernel(n, arg_ptrs, res_ptrs)

        return evaluate


def _check_array(a: np.ndarray) -> None:
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise ValueError("kernel arrays must be C-contiguous float64")


class RunKernel:
    """A loaded run kernel (:func:`run_kernel`): a whole fixed-step run of a batch of trials."""

    def __init__(self, library: Path):
        self._lib = ctypes.CDLL(str(library))
        p, i = ctypes.c_void_p, ctypes.c_int
        self._lib.run.argtypes = [i, i, i, i, p, p, p, p, p, p, p, p, i, i, p, p, p, p]
        self._lib.run.restype = ctypes.c_int

    def __call__(self, trials: range, x0: np.ndarray, noise: np.ndarray, ref: np.ndarray, h: np.ndarray,
                 kp: np.ndarray, kd: np.ndarray, lim: np.ndarray, plant: list[np.ndarray], every: int, delay: int,
                 q: np.ndarray, positions: np.ndarray, x_end: np.ndarray, saturated: np.ndarray) -> None:
        """Integrate trials ``trials`` (a step-1 range of batch rows) over all periods.

        Parameters
        ----------
        x0 : (2n,)
            Initial state of every trial.
        noise : (B, K, n)
            Held disturbance of every trial and period.
        ref : (K, S, 3, 4n)
            Reference samples at the stage times of every substep.
        h : (K,)
            Step length of every period's substeps, s.
        kp, kd, lim : (n,)
            Gains and torque limits.
        plant : list of (B, k) arrays
            Per-trial plant inputs of the step.
        every, delay : int
            Digital controller: substeps per sample and samples of delay (ignored continuous).
        q : (B, K + 1, n), positions : (B, K + 1, m)
            Joint positions and tool positions at the period boundaries, written at rows 1..K
            of the run's trials (row 0 is the caller's).
        x_end : (B, 2n)
            The final states.
        saturated : (B, n)
            Per trial, the summed saturation counts of the steps (continuous) or samples.
        """
        arrays = [x0, noise, ref, h, kp, kd, lim, *plant, q, positions, x_end, saturated]
        for a in arrays:
            _check_array(a)
        K, S = ref.shape[0], ref.shape[1]
        plant_ptrs = (ctypes.c_void_p * max(len(plant), 1))(*[a.ctypes.data for a in plant])
        status = self._lib.run(trials.start, trials.stop, K, S, x0.ctypes.data, noise.ctypes.data, ref.ctypes.data,
                               h.ctypes.data, kp.ctypes.data, kd.ctypes.data, lim.ctypes.data, plant_ptrs,
                               int(every), int(delay), q.ctypes.data, positions.ctypes.data, x_end.ctypes.data,
                               saturated.ctypes.data)
        if status != 0:
            raise MemoryError("run kernel: no memory for the controller's delay line")


def vector_kernel(build: Callable[[], ca.Function], mapped: list[bool], key: str) -> VectorKernel | None:
    """The batch kernel of the function ``build()`` returns (``mapped[i]``: argument ``i``
    differs between trials), compiled once per ``key`` into the cache (``build`` is called only
    then); None when the function has an instruction not translated here, no C compiler is
    found, or the cache directory is not :func:`dynshape.cache.trusted` (the caller evaluates it
    with CasADi).

    ``key`` must digest everything ``fn`` depends on (as for
    :func:`dynshape.cache.compiled_function`) and ``mapped``.
    """
    def source():
        fn = build()
        src = _batch_source(fn, mapped)
        return None if src is None else (fn.name(), src)

    return _library(key, source, VectorKernel)


def run_kernel(build: Callable[[], tuple[ca.Function, ca.Function | None]], key: str) -> RunKernel | None:
    """The run kernel of the RK4 step (and digital controller) ``build()`` returns, compiled
    once per ``key`` into the cache (``build`` is called only then); None as for
    :func:`vector_kernel`.

    ``build()`` gives ``(step, None)`` for a continuous controller inside the step,
    ``rk4_step(x, r0, rm, r1, d, h, kp, kd, lim, *plant) -> (x_next, p, sat)``, or
    ``(step, controller)`` for a digital one, ``plant_step(x, u, d, h, *plant) -> (x_next, p)``
    and ``controller(x, r, kp, kd, lim) -> (u, sat)``; ``plant`` are the per-trial plant
    inputs. ``key`` must digest everything the functions depend on.
    """
    def source():
        step, controller = build()
        src = _run_source(step, controller)
        return None if src is None else (step.name(), src)

    return _library(key, source, RunKernel)
