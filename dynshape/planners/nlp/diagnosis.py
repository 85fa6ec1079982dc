"""Why an Ipopt run of :class:`~dynshape.planners.nlp.program.NLPPlanner` did not succeed, in one line.

:func:`diagnose` names the most violated constraint row at the last iterate (term, joint, knot or
segment, time) and chooses the status code: a NaN is a numerical failure, never a binding limit;
an iteration limit proves nothing about feasibility.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dynshape.planners.nlp import terms as T
from dynshape.planners.result import Status

if TYPE_CHECKING:  # the program calls this module: no import at run time
    from dynshape.planners.nlp.program import NLPPlanner

__all__ = ["diagnose"]


def _locate(program: NLPPlanner, i: int) -> tuple[T.Block, int, float]:
    """The block of constraint row ``i``, the row's knot (segment) and its time, s."""
    b = int(np.searchsorted(program._starts, i, side="right") - 1)
    block = program.blocks[b]
    k = int(block.knot[i - program._starts[b]])
    tk = program.t[k] + (block.frac * (program.t[k + 1] - program.t[k]) if block.interior else 0.0)
    return block, k, tk


def diagnose(program: NLPPlanner, xs: np.ndarray, ipopt_status: str) -> tuple[Status, str]:
    """The code and one line naming the most violated constraint (term, joint, knot) at ``xs``.

    A NaN or infinite number in the iterate or the constraints is a numerical failure, never
    a binding limit.
    """
    gv = np.asarray(program._g_fn(xs)).ravel() if np.all(np.isfinite(xs)) else np.full(program._lbg.size, np.nan)
    bad = ~np.isfinite(gv)
    if bad.any() or ipopt_status in ("Invalid_Number_Detected", "Restoration_Failed") and bad.any():
        block, k, tk = _locate(program, int(np.flatnonzero(bad)[0]))
        return Status.NUMERICAL_FAILURE, (f"numerical failure ({ipopt_status}): NaN in {block.label} at "
                                          f"knot {k} (t = {tk:.3f} s)")
    over = np.maximum(program._lbg - gv, 0.0) + np.maximum(gv - program._ubg, 0.0)
    scale = np.where(np.isfinite(program._ubg) & (np.abs(program._ubg) > 0), np.abs(program._ubg), 1.0)
    rel = over / scale
    if not np.any(rel > 1e-8):
        code = Status.NUMERICAL_FAILURE if ipopt_status == "Invalid_Number_Detected" else Status.NOT_CONVERGED
        return code, f"Ipopt: {ipopt_status} (constraints satisfied at the last iterate)"
    i = int(np.argmax(rel))
    block, k, tk = _locate(program, i)
    jnt = int(block.joint[i - program._starts[program.blocks.index(block)]])
    where = f"segment {k}-{k + 1} interior" if block.interior else f"knot {k}"
    joint = f" of joint '{program.robot.joint_names[jnt]}'" if jnt >= 0 else ""
    bound = program._ubg[i] if gv[i] > program._ubg[i] else program._lbg[i]
    detail = block.term.explain(block, float(gv[i]), float(over[i]), float(bound))
    # An iteration or time limit proves nothing about feasibility: name the worst row all the same.
    code, word = ((Status.NOT_CONVERGED, "not converged") if ipopt_status.startswith("Maximum_")
                  else (Status.INFEASIBLE, "infeasible"))
    return code, f"{word} ({ipopt_status}): {block.label}{joint} binds at {where} (t = {tk:.3f} s){detail}"
