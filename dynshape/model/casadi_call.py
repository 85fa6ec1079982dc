"""Evaluating CasADi functions fast: through the buffer interface, with CasADi's BLAS on one thread.

:func:`call_dense` hands raw memory in and out: no conversion to and from casadi matrices, which
costs more than a compiled evaluation. Callers that evaluate the same function over and over keep
their own buffers instead (:mod:`dynshape.evaluate.integrate`, the aligned chain's maps).

:func:`single_threaded_casadi_blas` keeps CasADi's own OpenBLAS on one thread.
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["call_dense", "single_threaded_casadi_blas"]


@functools.cache
def single_threaded_casadi_blas() -> bool:
    """Run CasADi's bundled OpenBLAS (LAPACK of the ``lapacklu`` solves, MUMPS inside Ipopt) on one
    thread, once per process; whether it was found.

    The matrices are small (49 x 49 solves, an Ipopt KKT system of a few thousand rows): OpenBLAS's
    threads only spin, adding system time to every function evaluation and slowing the solve (a
    7-joint seam on 2 cores). The planar plans are the same to
    the last bit either way. numpy's OpenBLAS is another library, untouched. (Mapping the per-point
    functions over threads, CasADi's ``map(..., "thread")``, was slower still on 2 cores, with
    compiled kernels and without.)
    """
    for name in ("libcasadi-tp-openblas.so.0", "libcasadi-tp-openblas.so", "libcasadi-tp-openblas.dylib"):
        path = Path(ca.__file__).resolve().parent / name
        if path.is_file():
            try:
                ctypes.CDLL(str(path)).openblas_set_num_threads(1)
            except (OSError, AttributeError):
                return False
            return True
    return False


def call_dense(fn, *args: np.ndarray) -> tuple[list[np.ndarray], object]:
    """``fn`` (dense vector inputs and outputs) at ``args``: its outputs as flat arrays and the
    buffer (``.stats()``), through CasADi's buffer interface: raw memory in and out, no conversion
    to and from casadi matrices (which costs more than a compiled evaluation). Every input is given;
    outputs are column-major (a mapped function's (rows, S) output is a C-ordered (S, rows) array)."""
    if not all(fn.sparsity_out(i).is_dense() for i in range(fn.n_out())):  # sparse: the ordinary call
        return [np.asarray(ca.densify(r)).ravel(order="F") for r in fn.call(list(args))], fn
    buf, evaluate = fn.buffer()
    ins = [np.ascontiguousarray(a, dtype=float) for a in args]
    outs = [np.empty(fn.nnz_out(i)) for i in range(fn.n_out())]
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    for i, o in enumerate(outs):
        buf.set_res(i, memoryview(o))
    evaluate()
    if buf.ret():
        raise RuntimeError(f"{fn.name()} returned {buf.ret()}")
    return outs, buf
