"""Compare planners on one problem under the same disturbance draws.

:func:`compare` plans with each planner (``nlp``, ``randomized``, ``quintic`` by default),
post-checks every plan with Pinocchio numerics, simulates each under the problem's white-noise
disturbance with the same seed (so every planner meets the same noise samples) and gathers one
JSON-ready record per planner.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynshape.evaluate.check import plan, trajectory_figures
from dynshape.planners import PlanResult
from dynshape.task.problem import Problem
from dynshape.evaluate.simulate import simulate

__all__ = ["ComparisonResult", "compare", "PLANNERS"]

PLANNERS = ("nlp", "randomized", "quintic")


@dataclass
class ComparisonResult:
    """Plans, simulations and per-planner records of :func:`compare`."""

    problem: Problem
    results: dict[str, PlanResult]
    simulations: dict = field(default_factory=dict)
    records: dict[str, dict] = field(default_factory=dict)
    trials: int = 0
    seed: int = 0

    def to_dict(self) -> dict:
        return {"problem": self.problem.to_dict(), "trials": self.trials, "seed": self.seed,
                "planners": self.records}

    def table(self) -> str:
        """A plain-text table of the main figures, one row per planner."""
        cols = [("planner", "{}"), ("ok", "{}"), ("solve s", "{:.3f}"), ("max dev deg", "{:.2e}"),
                ("min cond", "{:.3f}"), ("path err mm", "{:.4f}"), ("across rms mm", "{:.3f}"),
                ("across max mm", "{:.3f}"), ("along rms mm", "{:.3f}")]
        rows = []
        for name, rec in self.records.items():
            mc = rec.get("monte_carlo") or {}
            vals = [name, "yes" if rec["success"] else "NO", rec["solve_time_s"], rec["max_deviation_deg"],
                    rec["min_condition_number"], _mm(rec["nominal_path_error_m"]),
                    _mm(mc.get("across_rms_m")), _mm(mc.get("across_max_m")), _mm(mc.get("along_rms_m"))]
            rows.append([_fmt(f, v) for (_, f), v in zip(cols, vals)])
        head = [c for c, _ in cols]
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
        lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths)),
                 "  ".join("-" * w for w in widths)]
        lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in rows]
        return "\n".join(lines)


def _mm(x):
    return None if x is None else 1e3 * x


def _fmt(f: str, v) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    try:
        return f.format(v)
    except (TypeError, ValueError):
        return str(v)


def _record(problem: Problem, result: PlanResult, sim) -> dict:
    rec = {
        "success": bool(result.success),
        "status": result.status,
        "solve_time_s": result.solve_time_s,
        "build_time_s": result.build_time_s,
        "max_deviation_deg": result.max_deviation_deg,
        "min_condition_number": result.min_condition_number,
        "nominal_path_error_m": None,
        "iterations": result.iterations,
        "knots": [k.to_dict() for k in result.knots],
        "check": None,
        "monte_carlo": None,
    }
    if result.trajectory is not None:
        figs = result.check.figures if result.check is not None else trajectory_figures(problem, result)
        rec["nominal_path_error_m"] = figs["nominal_path_error_m"]
        rec["max_torque_ratio"] = figs["max_torque_ratio"]
    if result.check is not None:
        rec["check"] = {"passed": result.check.passed, "failures": result.check.failures}
    if sim is not None:
        rec["monte_carlo"] = sim.to_dict()
    return rec


def compare(problem: Problem, trials: int | None = None, seed: int = 0,
            planners: tuple[str, ...] = PLANNERS, options: dict[str, dict] | None = None,
            progress: bool | None = None) -> ComparisonResult:
    """Plan with each of ``planners``, check, and simulate under the same disturbance draws.

    Parameters
    ----------
    trials : int, optional
        Monte Carlo trials (default: the problem's ``disturbance.trials``).
    seed : int
        Seeds the planners and the disturbance (the same noise for every planner).
    options : dict, optional
        Planner name -> extra options for that planner.
    """
    options = options or {}
    trials = problem.disturbance.trials if trials is None else int(trials)
    results, sims, records = {}, {}, {}
    for name in planners:
        # The NLP's check runs the randomized baseline itself; here that is the next row.
        res = plan(problem, planner=name, seed=seed, check_baseline=False, **options.get(name, {}))
        sim = None
        if res.trajectory is not None:
            sim = simulate(problem, res.trajectory, trials=trials, seed=seed, progress=progress)
        results[name], sims[name] = res, sim
        records[name] = _record(problem, res, sim)
    return ComparisonResult(problem, results, sims, records, trials, seed)
