"""Why an Ipopt run of the NLP (:class:`~dynshape.planners.nlp.program.NLPPlanner`) did not succeed, in one line.

:func:`diagnose` names the most violated constraint row at the last iterate (term, joint, knot or
segment, time) and chooses the status code: a NaN is a numerical failure, never a binding limit;
an iteration limit proves nothing about feasibility. A run of the paper's objective on an arm with
gravity that stops at an isolated maximum of the condition number (:func:`condition_needles`) says
so: that is the criterion's doing, not the solver's.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynshape.measure.casadi_measure import symbolic_measure
from dynshape.planners.nlp.constraints import ConstraintRows
from dynshape.planners.nlp.transcription import Transcription
from dynshape.planners.result import Status

__all__ = ["diagnose", "condition_needles", "NEEDLE_RATIO"]

#: A path point whose condition number is this many times that of every neighbour is an isolated
#: maximum. With gravity N's blocks ``J K^j M^-1`` span ~1e10 and sigma_min can drop by 1e6-1e8
#: within ~1e-7 rad (UR3 seam: 1.1e8 at one point, 150-230 beside it); the paper's ``-log c``
#: reward pulls the optimizer into such a needle, where Ipopt cannot converge. The solved plans
#: measured (UR5, UR10, Panda, xArm7) change by at most ~10x between neighbouring points.
NEEDLE_RATIO = 1e3


def _beside(values: np.ndarray, k: int) -> np.ndarray:
    """The entries next to ``values[k]`` (one or two)."""
    return np.delete(values[max(k - 1, 0):k + 2], min(k, 1))


def condition_needles(log_c: np.ndarray, ratio: float = NEEDLE_RATIO) -> list[int]:
    """Indices of the points whose ``log c`` (P,) exceeds every neighbour's by ``log(ratio)``."""
    log_c = np.asarray(log_c, float)
    return [k for k in range(log_c.size)
            if _beside(log_c, k).size and np.all(log_c[k] - _beside(log_c, k) > np.log(ratio))]


def _needle_note(tr: Transcription, objective: str, xs: np.ndarray) -> str:
    """A clause naming the isolated maxima of the condition number at the path points of ``xs``
    ("" unless the objective is the paper's on an arm with gravity and there is one)."""
    if objective != "paper" or not np.all(np.isfinite(xs)):
        return ""
    measure = symbolic_measure(tr.robot)  # built already: the paper objective's cost uses it
    if not measure.gravity_acts:
        return ""
    q = tr.layout.unpack(xs)[0][tr.point_index]
    log_c = np.array([float(measure.point_measure(qk, tk)[1]) for qk, tk in zip(q, tr.point_tangents)])
    needles = condition_needles(log_c)
    if not needles:
        return ""
    k = needles[0]
    beside = " and ".join(f"{np.exp(v):.3g}" for v in _beside(log_c, k))
    return (f"; it stopped on an isolated maximum of the paper's condition number at path point {k} "
            f"({np.exp(log_c[k]):.3g}, against {beside} beside it): with gravity N has such needles, which "
            "the condition reward pulls into; objective = 'covariance' is the measure for arms with gravity")


def diagnose(tr: Transcription, objective: str, rows: ConstraintRows, g: ca.Function, xs: np.ndarray,
             ipopt_status: str) -> tuple[Status, str]:
    """The code and one line naming the most violated constraint (term, joint, knot) at ``xs``.

    ``tr``, ``objective``: the program's transcription and objective; ``rows`` its constraint
    vector and ``g`` its function ``x -> g`` (:class:`~.build.ProgramParts`). A NaN or infinite
    number in the iterate or the constraints is a numerical failure, never a binding limit.
    """
    lbg, ubg = rows.lbg, rows.ubg
    gv = np.asarray(g(xs)).ravel() if np.all(np.isfinite(xs)) else np.full(lbg.size, np.nan)
    bad = ~np.isfinite(gv)
    if bad.any():
        at = rows.locate(int(np.flatnonzero(bad)[0]))
        return Status.NUMERICAL_FAILURE, (f"numerical failure ({ipopt_status}): NaN in {at.block.label} at "
                                          f"knot {at.knot} (t = {at.time_s:.3f} s)")
    over = np.maximum(lbg - gv, 0.0) + np.maximum(gv - ubg, 0.0)
    scale = np.where(np.isfinite(ubg) & (np.abs(ubg) > 0), np.abs(ubg), 1.0)
    rel = over / scale
    if not np.any(rel > 1e-8):
        code = Status.NUMERICAL_FAILURE if ipopt_status == "Invalid_Number_Detected" else Status.NOT_CONVERGED
        return code, f"Ipopt: {ipopt_status} (constraints satisfied at the last iterate){_needle_note(tr, objective, xs)}"
    i = int(np.argmax(rel))
    at = rows.locate(i)
    block, k = at.block, at.knot
    where = f"segment {k}-{k + 1} interior" if block.interior else f"knot {k}"
    joint = f" of joint '{tr.robot.joint_names[at.joint]}'" if at.joint >= 0 else ""
    bound = ubg[i] if gv[i] > ubg[i] else lbg[i]
    detail = block.term.explain(block, float(gv[i]), float(over[i]), float(bound))
    # An iteration or time limit proves nothing about feasibility: name the worst row all the same.
    code, word = ((Status.NOT_CONVERGED, "not converged") if ipopt_status.startswith("Maximum_")
                  else (Status.INFEASIBLE, "infeasible"))
    return code, f"{word} ({ipopt_status}): {block.label}{joint} binds at {where} (t = {at.time_s:.3f} s){detail}"
