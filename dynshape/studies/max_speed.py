"""The largest constant travel speed the arm's limits allow along a seam (``timing.speed = "max"``).

For a trial speed ``v`` the problem is re-timed (:func:`problem_at_speed`: the same seam and ramp
time ``accel_time``, each lead lengthened to the ramp's ``v accel_time / 2`` when it is shorter)
and planned; the plan is feasible when the planner reports success, which for the default
``"quintic"`` planner (resolved rates along the time law) means the joint velocity, torque and
position limits hold on its 1 ms grid and the tool stays on the path. The search doubles or
halves ``v`` until it brackets the boundary, then bisects (geometrically) until the bracket is
within ``margin``; the answer is the largest feasible speed found, reported with what breaks at
``(1 + margin)`` times it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dynshape.errors import ProblemError
from dynshape.planners.registry import run_planner as plan
from dynshape.planners.result import PlanResult
from dynshape.task.problem import Problem
from dynshape.task.timelaw import ConstantSpeed

__all__ = ["MaxSpeed", "max_speed", "problem_at_speed"]


@dataclass
class MaxSpeed:
    """The outcome of :func:`max_speed`.

    Attributes
    ----------
    speed : float
        Largest feasible travel speed found, m/s.
    breaks : str
        The status of the plan at ``(1 + margin) * speed``: which limit it violates.
    problem : Problem
        The problem re-timed at ``speed``.
    plan : PlanResult
        Its plan.
    trials : list of (speed, success, message)
        Every speed tried, in order.
    """

    speed: float
    breaks: str
    problem: Problem
    plan: PlanResult
    margin: float
    trials: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"speed_m_s": self.speed, "margin": self.margin, "breaks_at_speed_m_s": self.speed * (1 + self.margin),
                "breaks": self.breaks, "planner": self.plan.planner,
                "trials": [{"speed_m_s": v, "success": ok, "status": s} for v, ok, s in self.trials]}


def problem_at_speed(problem: Problem, speed: float) -> Problem:
    """``problem`` (a constant-speed one) re-timed to travel at ``speed`` m/s (module docstring)."""
    cs = problem.constant_speed
    if cs is None:
        raise ProblemError("a travel speed search needs a constant-speed problem ([timing] speed)")
    new = ConstantSpeed(float(speed), cs.accel_time)
    base = problem.path.unextended if problem.path.unextended is not None else problem.path
    ramp = new.ramp_length
    path = base.with_leads(max(problem.path.lead_in, ramp), max(problem.path.lead_out, ramp))
    return problem.with_changes(path=path, duration=new.duration(path.length), constant_speed=new)


def max_speed(problem: Problem, planner: str = "quintic", seed: int = 0, margin: float = 0.01,
              max_plans: int = 40) -> MaxSpeed:
    """The largest constant speed at which ``planner`` plans ``problem`` within the limits.

    Raises
    ------
    ProblemError
        When no speed down to a thousandth of the first guess is feasible, or none up to a
        thousand times it breaks a limit, or the search needs more than ``max_plans`` plans.
    """
    guess = problem.constant_speed.speed if problem.constant_speed is not None else None
    if guess is None:
        raise ProblemError("a travel speed search needs a constant-speed problem ([timing] speed)")
    trials: list = []
    results: dict[float, tuple[Problem, PlanResult]] = {}

    def feasible(v: float) -> bool:
        if len(trials) >= max_plans:
            raise ProblemError(f"timing.speed = \"max\": no answer within {max_plans} plans")
        prob = problem_at_speed(problem, v)
        res = plan(prob, planner=planner, seed=seed)
        trials.append((v, res.success, res.message))
        results[v] = (prob, res)
        return res.success

    lo = hi = None
    v = guess
    if feasible(v):
        lo = v
        while hi is None:
            v *= 2
            if v > 1000 * guess:
                raise ProblemError(f"timing.speed = \"max\": still feasible at {v / 2:g} m/s")
            if feasible(v):
                lo = v
            else:
                hi = v
    else:
        hi = v
        while lo is None:
            v /= 2
            if v < guess / 1000:
                raise ProblemError(f"timing.speed = \"max\": infeasible down to {v * 2:g} m/s: {trials[-1][2]}")
            if feasible(v):
                lo = v
            else:
                hi = v
    while True:
        while hi > lo * (1 + margin):
            mid = (lo * hi) ** 0.5
            if feasible(mid):
                lo = mid
            else:
                hi = mid
        top = lo * (1 + margin)
        if not (results[top][1].success if top in results else feasible(top)):
            break
        lo = hi = top  # feasible one step up (not monotone here): step on from it
    prob, res = results[lo]
    return MaxSpeed(speed=lo, breaks=results[lo * (1 + margin)][1].message, problem=prob, plan=res,
                    margin=margin, trials=trials)
