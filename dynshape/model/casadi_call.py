"""Evaluating CasADi functions fast: through the buffer interface, and mapped over threads.

:func:`call_dense` hands raw memory in and out: no conversion to and from casadi matrices, which
costs more than a compiled evaluation. Callers that evaluate the same function over and over keep
their own buffers instead (:mod:`dynshape.evaluate.integrate`, the aligned chain's maps).

:func:`parallel_map` maps an expensive per-point function over the machine's cores.
"""

from __future__ import annotations

import os

import casadi as ca
import numpy as np

__all__ = ["call_dense", "parallel_map", "workers"]


def workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def parallel_map(fn: ca.Function, count: int) -> ca.Function:
    """``fn`` mapped over ``count`` points, the points shared out among :func:`workers` threads.

    For functions whose one evaluation is worth a thread (tens of microseconds and more: the
    per-point Hessians of a 6-7 joint arm); each column is computed by the same code either way,
    so the numbers do not depend on the number of threads.
    """
    threads = min(workers(), int(count))
    return fn.map(count, "thread", threads) if threads > 1 else fn.map(count)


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
