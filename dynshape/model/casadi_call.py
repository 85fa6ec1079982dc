"""Evaluating CasADi functions on numpy arrays through the buffer interface.

:func:`call_dense` hands raw memory in and out: no conversion to and from casadi matrices, which
costs more than a compiled evaluation. Callers that evaluate the same function over and over keep
their own buffers instead (:mod:`dynshape.evaluate.integrate`, the aligned chain's maps).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["call_dense"]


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
