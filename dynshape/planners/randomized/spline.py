"""Phase 3 of the randomized planner (Sec. III-C): the knots' figures and the spline through the postures.

:func:`chain_knots` turns the chosen searches into knots (with gravity, their figures by
:func:`~dynshape.measure.numeric.sensitivity`); :func:`motion_through_knots` joins them by the
paper's clamped cubic spline, or with a held tool axis by the task's postures nearest it
(:func:`~dynshape.model.redundancy.held_motion`), and lists the limits the motion breaks.
"""

from __future__ import annotations

import numpy as np

from dynshape.measure.numeric import sensitivity
from dynshape.model.limits import motion_violations
from dynshape.model.redundancy import held_motion
from dynshape.planners.randomized.point_search import Search, SearchContext, missed_criterion
from dynshape.planners.result import Knot
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["chain_knots", "motion_through_knots"]

# s: grid of the held-axis motion; the cubic between its samples keeps the axis to 1e-6 deg (a few
# 1e-6 where the reference is clipped at a limit, a kink in the motion).
_HELD_AXIS_DT = 0.005


def chain_knots(ctx: SearchContext, chosen: list[Search], t_pts, points, tangents, least: bool) -> list[Knot]:
    """The knots of the chosen searches; with gravity their figures by :func:`~dynshape.measure.numeric.sensitivity`.

    The search's lean measure agrees with :func:`sensitivity` to rounding, but rounding in the
    condition number grows with it (1e-7 relative at 1e8) and the post-check compares the two.
    """
    out = []
    for k, s in enumerate(chosen):
        dev, cond = s.best.dev, s.best.cond
        if ctx.measure.gravity:
            sens = sensitivity(ctx.robot, s.best.q)
            dev, cond = sens.deviation_angle(tangents[k]), sens.condition_number
        out.append(Knot(index=k, t=float(t_pts[k]), point=points[k].copy(), q=s.best.q.copy(),
                        deviation_deg=float(np.rad2deg(dev)), condition_number=float(cond),
                        converged=not missed_criterion(s, least)))
    return out


def _held_axis_motion(problem: Problem, ctx: SearchContext, t_pts: np.ndarray,
                      knots: list[Knot]) -> tuple[Trajectory | None, str]:
    """Phase 3 with a held axis: the task's postures nearest the paper's spline (module docstring)."""
    Qk = np.array([k.q for k in knots])
    lo, hi = ctx.robot.position_limits.T  # the reference clipped half a margin inside them
    t, Q = held_motion(ctx.equations.at, t_pts, Qk, problem.time_law.position, _HELD_AXIS_DT,
                       bounds=(lo + 0.5 * ctx.limit_margin, hi - 0.5 * ctx.limit_margin))
    if np.ndim(t) == 0:
        Q = max(int(Q), 1)  # the knot after the failure (a failure at t_0 is on the first segment)
        return None, (f"between path points {Q - 1} and {Q} no posture near the spline holds the tool axis "
                      f"at t = {t:.3f} s")
    gap = np.abs(Q[np.searchsorted(t, t_pts)] - Qk).max(axis=1)
    if gap.max() > 1e-6:
        return None, f"the held-axis motion reaches path point {np.argmax(gap)} {gap.max():.3g} rad from its posture"
    return Trajectory.cubic_spline(ctx.robot, t, Q), ""


def motion_through_knots(problem: Problem, ctx: SearchContext, t_pts: np.ndarray, knots: list[Knot]
           ) -> tuple[Trajectory, list[str], bool]:
    """The motion through ``knots`` at the times ``t_pts`` (s), the limits it breaks, and whether it
    keeps the tool on the path (the held-axis motion does; the paper's spline leaves it)."""
    traj, axis_failure = (None, "") if ctx.equations is None else _held_axis_motion(problem, ctx, t_pts, knots)
    on_path = traj is not None
    if traj is None:
        traj = Trajectory.cubic_spline(ctx.robot, t_pts, np.array([k.q for k in knots]))
    violations = [f"the tool axis is held at the path points only: {axis_failure}"] if axis_failure else []
    return traj, violations + motion_violations(ctx.robot, traj.t, traj.q, traj.qd, traj.tau), on_path
