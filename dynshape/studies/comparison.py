"""Compare planners on one problem under the same disturbance draws.

:func:`compare` plans with each planner (``nlp``, ``randomized``, ``quintic`` by default),
post-checks every plan with Pinocchio numerics, simulates each under the problem's white-noise
disturbance with the same seed (so every planner meets the same noise samples) and gathers one
JSON-ready record per planner.
"""

from __future__ import annotations

from dataclasses import dataclass, field


from dynshape.evaluate import plan, simulate, trajectory_figures
from dynshape.planners import PlanResult
from dynshape.tables import format_table, mm
from dynshape.task.problem import Problem

__all__ = ["ComparisonResult", "compare", "PLANNERS"]

#: The planners compared by default, in table order.
PLANNERS = ("nlp", "randomized", "quintic")

_COLUMNS = [("planner", "planner", "{}"), ("ok", "ok", "{}"), ("solve_time_s", "solve s", "{:.3f}"),
            ("max_deviation_deg", "max dev deg", "{:.2e}"), ("min_condition_number", "min cond", "{:.3f}"),
            ("path_error_mm", "path err mm", "{:.4f}"), ("across_rms_mm", "across rms mm", "{:.3f}"),
            ("across_max_mm", "across max mm", "{:.3f}"), ("along_rms_mm", "along rms mm", "{:.3f}")]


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
        rows = []
        for name, rec in self.records.items():
            mc = rec.get("monte_carlo") or {}
            rows.append({"planner": name, "ok": "yes" if rec["success"] else "NO",
                         "solve_time_s": rec["solve_time_s"], "max_deviation_deg": rec["max_deviation_deg"],
                         "min_condition_number": rec["min_condition_number"],
                         "path_error_mm": mm(rec["nominal_path_error_m"]),
                         "across_rms_mm": mm(mc.get("across_rms_m")), "across_max_mm": mm(mc.get("across_max_m")),
                         "along_rms_mm": mm(mc.get("along_rms_m"))})
        return format_table(rows, _COLUMNS)


def _record(problem: Problem, result: PlanResult, sim) -> dict:
    rec = {
        "success": bool(result.success),
        "code": result.code.value,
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
