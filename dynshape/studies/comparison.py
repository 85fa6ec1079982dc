"""Compare planners on one problem under the same disturbance draws and the same controller.

:func:`compare` plans with each entry of ``planners``, post-checks every plan with Pinocchio
numerics, predicts its tracking errors (:func:`dynshape.predict`) and simulates it under the
problem's white-noise disturbance and tracking controller with the same seed (so every planner
meets the same noise samples), gathering one JSON-ready record per entry.

An entry is a planner name (``"nlp"``, ``"randomized"``, ``"quintic"``) or ``"nlp:OBJECTIVE"``
for the NLP with another objective (``"nlp:covariance"``: the closed-loop across-path covariance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dynshape.errors import DynshapeError
from dynshape.evaluate import plan, simulate, trajectory_figures
from dynshape.evaluate.prediction import Prediction, predict
from dynshape.model.control import Tracking
from dynshape.planners import PlanResult
from dynshape.planners.nlp.aligned import default_objective
from dynshape.tables import format_table, mm
from dynshape.task.options import PLANNER_NAMES, PLANNER_OPTIONS
from dynshape.task.problem import Problem

__all__ = ["ComparisonResult", "compare", "PLANNERS", "default_planners", "parse_entry"]

#: The planners compared by default, in table order (closed loop adds "nlp:covariance").
PLANNERS = ("nlp", "randomized", "quintic")

# Errors to four significant digits: on real arms they are micrometres, on the paper's task millimetres.
_COLUMNS = [("planner", "planner", "{}"), ("ok", "ok", "{}"), ("solve_time_s", "solve s", "{:.3f}"),
            ("max_deviation_deg", "max dev deg", "{:.2e}"), ("min_condition_number", "min cond", "{:.4g}"),
            ("path_error_mm", "path err mm", "{:.2g}"), ("orientation_deg", "orient deg", "{:.1e}"),
            ("pred_across_mm", "pred across mm", "{:.4g}"), ("across_rms_mm", "MC across mm", "{:.4g}"),
            ("across_max_mm", "MC across max", "{:.4g}"), ("pred_along_mm", "pred along mm", "{:.4g}"),
            ("along_rms_mm", "MC along mm", "{:.4g}")]
# The predicted across RMS by disturbance (their squares, with the signed cross term, sum to the total's).
_PART_COLUMNS = [("pred_noise_mm", "pred noise mm", "{:.4g}"), ("pred_friction_mm", "pred friction mm", "{:.4g}"),
                 ("pred_model_mm", "pred model mm", "{:.4g}")]


def default_planners(problem: Problem) -> tuple[str, ...]:
    """``PLANNERS``, with the NLP's other objective after ``"nlp"`` when the problem has a controller.

    ``"nlp"`` plans on the problem's own objective (the paper's criterion without gravity, the
    closed-loop covariance with it: :func:`~dynshape.planners.nlp.aligned.default_objective`);
    the second entry is the other one of the two, so that both are always compared. With
    friction or model error in ``[disturbance]`` the robust objective and the covariance (open
    loop: the paper's criterion) are the two compared.
    """
    dist = problem.disturbance
    if dist.friction is not None or dist.model is not None:
        # The plan chosen against every disturbance, and the covariance plan it must beat.
        own = "nlp" if default_objective(problem) == "robust" else "nlp:robust"
        return (own, "nlp:covariance" if problem.tracking.closed_loop else "nlp:paper", "randomized", "quintic")
    if problem.tracking.closed_loop:
        other = "paper" if default_objective(problem) == "covariance" else "covariance"
        return ("nlp", f"nlp:{other}", "randomized", "quintic")
    return PLANNERS


def parse_entry(entry: str) -> tuple[str, dict]:
    """``"nlp:covariance"`` -> ``("nlp", {"objective": "covariance"})``; a plain name -> no options.

    Raises
    ------
    DynshapeError
        Unknown planner or objective (naming the entry).
    """
    name, _, objective = str(entry).partition(":")
    if name not in PLANNER_NAMES:
        raise DynshapeError(f"unknown planner {name!r} in {entry!r} (available: {', '.join(PLANNER_NAMES)})")
    if not objective:
        return name, {}
    choices = PLANNER_OPTIONS["nlp"]["objective"].choices
    if name != "nlp" or objective not in choices:
        raise DynshapeError(f"{entry!r}: only the NLP takes an objective after ':' ({', '.join(choices)})")
    return name, {"objective": objective}


@dataclass
class ComparisonResult:
    """Plans, predictions, simulations and per-entry records of :func:`compare`."""

    problem: Problem
    results: dict[str, PlanResult]
    simulations: dict = field(default_factory=dict)
    predictions: dict[str, Prediction | None] = field(default_factory=dict)
    records: dict[str, dict] = field(default_factory=dict)
    trials: int = 0
    seed: int = 0
    tracking: Tracking = field(default_factory=Tracking)

    def to_dict(self) -> dict:
        return {"problem": self.problem.to_dict(), "trials": self.trials, "seed": self.seed,
                "tracking": self.tracking.to_dict(), "planners": self.records}

    def table(self) -> str:
        """A plain-text table of the main figures, one row per entry."""
        rows = []
        for name, rec in self.records.items():
            mc = rec.get("monte_carlo") or {}
            pred = rec.get("prediction") or {}
            rows.append({"planner": name, "ok": "yes" if rec["success"] else "NO",
                         "solve_time_s": rec["solve_time_s"], "max_deviation_deg": rec["max_deviation_deg"],
                         "min_condition_number": rec["min_condition_number"],
                         "path_error_mm": mm(rec["nominal_path_error_m"]),
                         "orientation_deg": rec.get("orientation_error_max_deg"),
                         "pred_across_mm": mm(pred.get("across_rms_m")), "pred_along_mm": mm(pred.get("along_rms_m")),
                         "across_rms_mm": mm(mc.get("across_rms_m")), "across_max_mm": mm(mc.get("across_max_m")),
                         "along_rms_mm": mm(mc.get("along_rms_m")),
                         "clearance_mm": mm((rec.get("clearance") or {}).get("distance_m")),
                         **{f"pred_{k}_mm": mm(v) for k, v in (pred.get("across_disturbance_rms_m") or {}).items()}})
        # A cell's least distance to its obstacles: only where the problem declares one; the
        # predicted across RMS by disturbance only where there is more than the noise.
        columns = _COLUMNS + ([("clearance_mm", "clearance mm", "{:.3g}")]
                              if any(r["clearance_mm"] is not None for r in rows) else [])
        if any("pred_noise_mm" in r for r in rows):
            columns = columns + _PART_COLUMNS
        return format_table(rows, columns)


def _record(problem: Problem, result: PlanResult, prediction: Prediction | None, sim) -> dict:
    rec = {
        "planner": result.planner,
        "success": bool(result.success),
        "code": result.status.value,
        "status": result.message,
        "solve_time_s": result.solve_time_s,
        "build_time_s": result.build_time_s,
        "max_deviation_deg": result.max_deviation_deg,
        "min_condition_number": result.min_condition_number,
        "objective": result.objective,
        "nominal_path_error_m": None,
        "iterations": result.iterations,
        "knots": [k.to_dict() for k in result.knots],
        "check": None,
        "prediction": None if prediction is None else prediction.to_dict(),
        "monte_carlo": None if sim is None else sim.to_dict(),
    }
    if result.trajectory is not None:
        figs = result.check.figures if result.check is not None else trajectory_figures(problem, result)
        rec["nominal_path_error_m"] = figs["nominal_path_error_m"]
        rec["max_torque_ratio"] = figs["max_torque_ratio"]
        for key in ("orientation_error_max_deg", "tracked_path_error_m", "clearance"):  # axis; closed loop; cell
            if key in figs:
                rec[key] = figs[key]
    if result.check is not None:
        rec["check"] = {"passed": result.check.passed, "failures": result.check.failures}
    return rec


def compare(problem: Problem, trials: int | None = None, seed: int = 0,
            planners: tuple[str, ...] | None = None, options: dict[str, dict] | None = None,
            progress: bool | None = None, tracking: Tracking | None = None) -> ComparisonResult:
    """Plan with each entry of ``planners``, check, predict and simulate under the same draws.

    Parameters
    ----------
    trials : int, optional
        Monte Carlo trials (default: the problem's ``disturbance.trials``).
    seed : int
        Seeds the planners and the disturbance (the same noise for every planner).
    planners : tuple of str, optional
        Entries (module docstring); default :func:`default_planners`.
    options : dict, optional
        Entry -> extra planner options.
    tracking : Tracking, optional
        Overrides the problem's controller (for planning, prediction and simulation alike).
    """
    if tracking is not None:
        problem = problem.with_changes(tracking=tracking)
    planners = default_planners(problem) if planners is None else tuple(planners)
    parsed = {entry: parse_entry(entry) for entry in planners}
    options = options or {}
    trials = problem.disturbance.trials if trials is None else int(trials)
    out = ComparisonResult(problem, {}, trials=trials, seed=seed, tracking=problem.tracking)
    for entry, (name, opts) in parsed.items():
        # The NLP's check would run the randomized baseline itself; here that is another row.
        res = plan(problem, planner=name, seed=seed, check_baseline=False, **opts, **options.get(entry, {}))
        sim = pred = None
        if res.trajectory is not None:
            try:
                pred = predict(problem, res.trajectory)
            except DynshapeError:  # a loop unstable at the controller's rate: the check names it
                pred = None
            sim = simulate(problem, res.trajectory, trials=trials, seed=seed, progress=progress)
        out.results[entry], out.predictions[entry], out.simulations[entry] = res, pred, sim
        out.records[entry] = _record(problem, res, pred, sim)
    return out
