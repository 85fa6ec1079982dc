"""Weight sweeps of the NLP planner: how the cost weights trade alignment, conditioning and error.

:func:`weight_sweep` solves the NLP (:mod:`dynshape.planners.nlp`) for a series of values of one
weight (``w_dev``, ``w_cond``, ``w_smooth`` or ``w_across``), the others held fixed. The program is
built once (the weights are NLP parameters, :func:`~dynshape.planners.nlp.get_planner` caches it)
and every solve after the first is warm-started, so a sweep of 20-30 solves takes seconds. Every
point is post-checked with Pinocchio numerics (:func:`dynshape.check.post_check`) and simulated
under the same disturbance draws (the same ``seed``, :func:`dynshape.simulation.simulate`), so the
points differ by their plans only.

Warm starts (``warm``)
----------------------
* ``"previous"`` (default for the ``"paper"`` objective): continuation, each solve starts from the
  previous successful solution; the first from ``initial`` or a cold multi-start solve;
* ``"anchor"`` (default for ``"across"``): every solve starts from one plan, ``initial`` or a cold
  solve at the first value. The ``"across"`` objective is divided by its value at the initial
  guess; starting every solve from the same plan keeps that normalization, hence the meaning of
  ``w_across``, the same along the sweep (if the anchor solve yields no motion at all, e.g. an
  unreachable path, the points are solved cold);
* ``"cold"``: every point solved from scratch (multi-start, ``starts``): slower, a reference for
  the continuation.

:func:`pareto_front` picks the records that no other record beats in every one of the chosen
figures (by default: smallest max deviation, largest min condition number, smallest Monte Carlo
across-path RMS).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dynshape.errors import DynshapeError, ProblemError
from dynshape.evaluate import SimulationResult, attach_check, plan, simulate
from dynshape.measure.numeric import normal_basis
from dynshape.planners.nlp import DEFAULT_WEIGHTS, get_planner
from dynshape.planners.result import PlanResult
from dynshape.studies.pareto import DEFAULT_FRONT_KEYS, SENSE, as_float, pareto_front, records_table
from dynshape.task.options import NLP_STRUCTURE, NLP_WEIGHTS, PLANNER_OPTIONS
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = [
    "WeightSweep", "weight_sweep", "resimulate", "log_weights", "pareto_front", "records_table", "across_gain",
    "SENSE", "DEFAULT_FRONT_KEYS", "WEIGHTS", "WARM_MODES",
]

WEIGHTS = NLP_WEIGHTS
WARM_MODES = ("previous", "anchor", "cold")
#: Structural options of the NLP (a change rebuilds the program), except the objective (an argument).
STRUCTURE_OPTIONS = tuple(k for k in NLP_STRUCTURE if k != "objective")
_OBJECTIVES = PLANNER_OPTIONS["nlp"]["objective"].choices

# --- inputs ---------------------------------------------------------------------------------------

def log_weights(low: float, high: float, count: int) -> np.ndarray:
    """``count`` log-spaced weights from ``low`` to ``high`` (both included, both > 0)."""
    for name, v in (("low", low), ("high", high)):
        if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v > 0):
            raise DynshapeError(f"log_weights: {name} must be a positive number, got {v!r}")
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise DynshapeError(f"log_weights: count must be an integer >= 1, got {count!r}")
    return np.geomspace(float(low), float(high), int(count))


def _swept_and_fixed(given: dict) -> tuple[str, np.ndarray, dict]:
    swept = {k: v for k, v in given.items() if v is not None and np.ndim(v) > 0}
    if len(swept) != 1:
        which = ", ".join(swept) if swept else "none"
        raise DynshapeError(f"weight_sweep needs exactly one weight given as a sequence of values "
                            f"(one of {', '.join(WEIGHTS)}), got {which}")
    key, raw = next(iter(swept.items()))
    try:
        values = np.asarray(raw, dtype=float).ravel()
    except (TypeError, ValueError):
        raise DynshapeError(f"{key}: sweep values must be numbers, got {raw!r}") from None
    if values.size == 0:
        raise DynshapeError(f"{key}: no sweep values given")
    bad = [i for i, v in enumerate(values) if not (math.isfinite(v) and v > 0)]
    if bad:
        raise DynshapeError(f"{key}: sweep value {bad[0]} ({values[bad[0]]!r}) is not a positive number")
    fixed = {}
    for k, v in given.items():
        if k == key or v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                or not math.isfinite(v) or v < 0:
            raise DynshapeError(f"{k} must be a number >= 0, got {v!r}")
        fixed[k] = float(v)
    return key, values, fixed


# --- figures of one plan --------------------------------------------------------------------------

def across_gain(problem: Problem, trajectory: Trajectory, samples: int = 121) -> float:
    """RMS over the motion of the across-path linearized gain, m/s^2.

    At each of ``samples`` evenly spaced times ``t`` the tool's across-path acceleration response
    to one disturbance sample, ``|| Nb(t)^T J M^-1 S^(1/2) ||_F`` (``Nb`` the path normals at the
    prescribed path position, ``S`` the disturbance variance, N^2 m^2, ``J`` and ``M`` from
    Pinocchio at ``q(t)``); the RMS over ``t``. Its square is what the NLP's ``"across"``
    objective averages (the leading, short-horizon term of the error covariance), so
    this is the linearized prediction to hold against the Monte Carlo across-path RMS.
    """
    robot = problem.robot
    t = np.linspace(0.0, trajectory.duration, int(samples))
    q = trajectory(t, 0)
    tangents = problem.path.tangent(problem.time_law.s(t))
    std = np.sqrt(problem.disturbance.variance)
    total = 0.0
    for qk, tk in zip(q, tangents):
        jm = robot.jacobian(qk) @ np.linalg.inv(robot.mass_matrix(qk))
        total += float(np.sum((normal_basis(tk).T @ jm * std) ** 2))
    return math.sqrt(total / len(t))


def _record(problem: Problem, result: PlanResult, sim: SimulationResult | None, meta: dict,
            times: dict) -> dict:
    figs = result.check.figures if result.check is not None else {}
    nan = float("nan")
    rec = dict(meta)
    rec.update({
        "success": bool(result.success),
        "status": result.message,
        "check_passed": None if result.check is None else bool(result.check.passed),
        "check_failures": [] if result.check is None else list(result.check.failures),
        "max_deviation_deg": result.max_deviation_deg,
        "min_condition_number": result.min_condition_number,
        "deviation_deg": [k.deviation_deg for k in result.knots],
        "condition_number": [k.condition_number for k in result.knots],
        "across_gain": nan if result.trajectory is None else across_gain(problem, result.trajectory),
        "nominal_path_error_m": figs.get("nominal_path_error_m", nan),
        "max_torque_ratio": max(figs.get("max_torque_ratio", [nan])),
        "across_rms_m": nan if sim is None else sim.across_rms_m,
        "across_max_m": nan if sim is None else sim.across_max_m,
        "along_rms_m": nan if sim is None else sim.along_rms_m,
        "cost": result.objective,
        "ipopt_iterations": result.solver_iterations,
        "starts": result.starts,
        **times,
    })
    return rec


# --- the sweep ------------------------------------------------------------------------------------

@dataclass
class WeightSweep:
    """Result of :func:`weight_sweep`: one record (a dict) and one plan per weight value.

    Attributes
    ----------
    problem : Problem
    objective : str
    key : str
        The swept weight.
    values : ndarray (V,)
    records : list of dict
        JSON-ready figures per point (see :func:`weight_sweep`); SI units (m, s, deg).
    results : list of PlanResult
        The post-checked plans.
    simulations : list of SimulationResult or None
        Kept only with ``keep_simulations=True`` (each holds every trial's locus).
    anchor : PlanResult or None
        The plan every point started from (``warm="anchor"``).
    trials, seed : int
    warm : str
    label : str
    wall_time_s : float
        The whole sweep: solves, checks and simulations, s.
    anchor_time_s : float
        Solving the anchor plan (``warm="anchor"`` without ``initial``), s.
    """

    problem: Problem
    objective: str
    key: str
    values: np.ndarray
    records: list[dict] = field(default_factory=list)
    results: list[PlanResult] = field(default_factory=list)
    simulations: list[SimulationResult | None] | None = None
    anchor: PlanResult | None = None
    trials: int = 0
    seed: int = 0
    warm: str = "previous"
    label: str = ""
    wall_time_s: float = 0.0
    anchor_time_s: float = 0.0

    def __len__(self) -> int:
        return len(self.records)

    def column(self, name: str) -> np.ndarray:
        """One figure over the sweep as a float array (V,) (NaN where missing)."""
        return np.array([as_float(r.get(name)) for r in self.records])

    @property
    def solve_time_s(self) -> float:
        """Sum of the NLP solve times (warm-started), s."""
        return float(np.nansum(self.column("solve_time_s")))

    @property
    def simulate_time_s(self) -> float:
        return float(np.nansum(self.column("simulate_time_s")))

    def front(self, keys: Sequence[str] | Mapping[str, str] = DEFAULT_FRONT_KEYS) -> list[int]:
        """Indices of this sweep's Pareto-optimal records (:func:`pareto_front`)."""
        return pareto_front(self.records, keys)

    def nearest(self, value: float) -> int:
        """Index of the point whose weight is closest to ``value`` (in log scale)."""
        if not (math.isfinite(value) and value > 0):
            raise DynshapeError(f"{self.key}: {value!r} is not a positive weight")
        return int(np.argmin(np.abs(np.log(self.values) - math.log(value))))

    def plans(self, values: Iterable[float] | None = None) -> dict[str, PlanResult]:
        """Label -> plan for the points nearest to ``values`` (default: all), e.g. for figures."""
        idx = range(len(self.results)) if values is None else [self.nearest(v) for v in values]
        return {f"{self.label or self.key} = {self.values[i]:.3g}": self.results[i] for i in idx}

    def table(self, columns: Sequence[str] | None = None) -> str:
        """A plain-text table of the records."""
        return records_table(self.records) if columns is None else records_table(self.records, columns)

    def to_dict(self) -> dict:
        """JSON-ready summary (numbers in SI units; NaN for figures not measured)."""
        return {"problem": self.problem.to_dict(), "objective": self.objective, "swept": self.key,
                "values": self.values.tolist(), "warm": self.warm, "trials": self.trials,
                "seed": self.seed, "label": self.label, "wall_time_s": self.wall_time_s,
                "anchor_time_s": self.anchor_time_s, "solve_time_s": self.solve_time_s,
                "simulate_time_s": self.simulate_time_s, "records": self.records}


def weight_sweep(problem: Problem, w_dev=None, w_cond=None, w_smooth=None, w_across=None, *,
                 objective: str | None = None, trials: int | None = None, seed: int = 0,
                 warm: str | None = None, initial: PlanResult | None = None, starts: int | None = None,
                 run_simulation: bool = True, keep_simulations: bool = False, label: str | None = None,
                 progress: bool = False, **structure) -> WeightSweep:
    """Solve the NLP for each value of one weight, post-check and simulate every plan.

    Parameters
    ----------
    problem : Problem
    w_dev, w_cond, w_smooth, w_across : float or sequence of float
        Exactly one is a sequence (> 0, e.g. :func:`log_weights`): the swept weight, solved in the
        order given. The others are fixed values (>= 0) or None: the problem file's
        ``[planner.nlp]`` value, else :data:`~dynshape.planners.nlp.DEFAULT_WEIGHTS`.
    objective : {"paper", "across"}, optional
        Default: the problem file's ``planner.nlp.objective``, else ``"paper"``.
    trials : int, optional
        Monte Carlo trials per point (default ``problem.disturbance.trials``).
    seed : int
        Seeds the cold solves' multi-start and the disturbance: every point meets the same noise.
    warm : {"previous", "anchor", "cold"}, optional
        Warm-start scheme (module docstring); default "previous" for "paper", "anchor" for "across".
    initial : PlanResult, optional
        Start of the first solve ("previous") or of every solve ("anchor"), e.g. the randomized
        planner's plan; default a cold solve.
    starts : int, optional
        Initial guesses of a cold solve (default: the NLP's).
    run_simulation : bool
        Monte Carlo per successful point (default True); without it the across figures are NaN.
    keep_simulations : bool
        Keep the SimulationResults (memory: every trial's locus) in ``.simulations``.
    label : str, optional
        Tag of the records (default ``"<objective>: <key>"``).
    progress : bool
        A progress bar over the points (tqdm).
    **structure
        NLP structure options (``knots``, ``alignment``, ...; :data:`STRUCTURE_OPTIONS`).

    Returns
    -------
    WeightSweep
        ``records[i]`` holds: ``index``, ``label``, ``objective``, ``swept``, ``value``,
        ``weights`` (all four), ``warm_start`` (what the solve started from), ``success``
        (solver and post-check), ``status``, ``check_passed``, ``check_failures``,
        ``max_deviation_deg``, ``min_condition_number``, ``deviation_deg`` and
        ``condition_number`` per path point, ``across_gain`` (:func:`across_gain`, m/s^2),
        ``nominal_path_error_m``, ``max_torque_ratio``, ``across_rms_m``, ``across_max_m``,
        ``along_rms_m`` (Monte Carlo, m; NaN when not simulated), ``cost``,
        ``ipopt_iterations``, ``starts``, and the wall times ``solve_time_s`` (a cold solve
        includes building the program when it is not cached yet), ``check_time_s``,
        ``simulate_time_s``, s.

    Raises
    ------
    DynshapeError
        Not exactly one swept weight, a non-positive sweep value; ProblemError for an unknown
        objective, warm-start mode or structure option.
    """
    t_start = time.perf_counter()
    key, values, fixed = _swept_and_fixed({"w_dev": w_dev, "w_cond": w_cond, "w_smooth": w_smooth,
                                           "w_across": w_across})
    file_opts = problem.options("nlp")
    objective = file_opts.get("objective", "paper") if objective is None else objective
    if objective not in _OBJECTIVES:
        raise ProblemError(f"objective must be one of {', '.join(map(repr, _OBJECTIVES))}, got {objective!r}")
    warm = ("anchor" if objective == "across" else "previous") if warm is None else warm
    if warm not in WARM_MODES:
        raise ProblemError(f"warm must be one of {', '.join(WARM_MODES)}, got {warm!r}")
    for k in structure:
        if k not in STRUCTURE_OPTIONS:
            raise ProblemError(f"unknown NLP option '{k}' for a weight sweep "
                               f"(allowed: {', '.join(STRUCTURE_OPTIONS)})")
    struct = {k: file_opts[k] for k in STRUCTURE_OPTIONS if k in file_opts}
    struct.update(structure)
    base = {k: float(file_opts.get(k, v)) for k, v in DEFAULT_WEIGHTS.items()}
    base.update(fixed)
    if starts is None and "starts" in file_opts:
        starts = int(file_opts["starts"])
    trials = problem.disturbance.trials if trials is None else int(trials)
    if trials < 1:
        raise DynshapeError(f"trials must be >= 1, got {trials}")
    label = f"{objective}: {key}" if label is None else str(label)

    def cold(weights: dict) -> PlanResult:
        opts = dict(struct, **weights)
        if starts is not None:
            opts["starts"] = starts
        return plan(problem, planner="nlp", seed=seed, check=False, objective=objective, **opts)

    sweep = WeightSweep(problem=problem, objective=objective, key=key, values=values, trials=trials,
                        seed=seed, warm=warm, label=label,
                        simulations=[] if keep_simulations else None)
    nlp = None
    previous = initial
    if warm == "anchor":
        t0 = time.perf_counter()
        sweep.anchor = initial if initial is not None else cold({**base, key: float(values[0])})
        sweep.anchor_time_s = time.perf_counter() - t0
        if sweep.anchor.trajectory is None:  # nothing to start from: every point is solved cold
            sweep.anchor = None
    steps = range(len(values))
    if progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps, desc=f"sweep {key}", unit="solve")
    for i in steps:
        weights = {**base, key: float(values[i])}
        start = {"anchor": sweep.anchor, "previous": previous, "cold": None}[warm]
        if start is not None and start.trajectory is None:
            start = None
        t0 = time.perf_counter()
        if start is None:
            result, origin = cold(weights), "cold"
        else:
            if nlp is None:
                nlp = get_planner(problem, objective=objective, **struct)
            origin = "initial" if (warm == "previous" and start is initial) else warm
            result = nlp.solve(initial=start, seed=seed, **weights)
        t1 = time.perf_counter()
        attach_check(problem, result)
        t2 = time.perf_counter()
        sim = None
        if run_simulation and result.success:
            sim = simulate(problem, result.trajectory, trials=trials, seed=seed, progress=False)
        t3 = time.perf_counter()
        meta = {"index": i, "label": label, "objective": objective, "swept": key,
                "value": float(values[i]), "weights": weights, "warm_start": origin}
        times = {"solve_time_s": t1 - t0, "check_time_s": t2 - t1, "simulate_time_s": t3 - t2}
        sweep.records.append(_record(problem, result, sim, meta, times))
        sweep.results.append(result)
        if keep_simulations:
            sweep.simulations.append(sim)
        if result.success:
            previous = result
    sweep.wall_time_s = time.perf_counter() - t_start
    return sweep


def resimulate(sweep: WeightSweep, problem: Problem, trials: int | None = None, seed: int | None = None,
               label: str | None = None) -> WeightSweep:
    """The same plans simulated under ``problem``'s disturbance: a new sweep, no new solves.

    For a disturbance of another size or period on the same robot, path and duration. The plans
    of the ``"paper"`` objective do not depend on the disturbance at all, those of ``"across"``
    not on a uniform scaling of its variance (the objective is normalized), so this is the
    sweep that :func:`weight_sweep` would give for ``problem``, without solving again.
    ``across_gain`` and the Monte Carlo figures are recomputed; ``trials`` and ``seed`` default
    to the sweep's.

    Raises
    ------
    DynshapeError
        When ``problem`` has another path or duration than the sweep's problem.
    """
    old = sweep.problem
    if (problem.duration != old.duration or problem.path.points.shape != old.path.points.shape
            or not np.allclose(problem.path.points, old.path.points, rtol=0, atol=1e-12)):
        raise DynshapeError(f"resimulate: problem '{problem.name}' has another path or duration than the "
                            f"sweep's problem '{old.name}'")
    trials = sweep.trials if trials is None else int(trials)
    seed = sweep.seed if seed is None else seed
    t_start = time.perf_counter()
    out = WeightSweep(problem=problem, objective=sweep.objective, key=sweep.key, values=sweep.values.copy(),
                      results=list(sweep.results), anchor=sweep.anchor, trials=trials, seed=seed,
                      warm=sweep.warm, label=sweep.label if label is None else str(label))
    nan = float("nan")
    for rec, res in zip(sweep.records, sweep.results):
        rec = dict(rec, label=out.label)
        t0 = time.perf_counter()
        sim = simulate(problem, res.trajectory, trials=trials, seed=seed, progress=False) if rec["success"] else None
        rec.update({
            "across_gain": nan if res.trajectory is None else across_gain(problem, res.trajectory),
            "across_rms_m": nan if sim is None else sim.across_rms_m,
            "across_max_m": nan if sim is None else sim.across_max_m,
            "along_rms_m": nan if sim is None else sim.along_rms_m,
            "simulate_time_s": time.perf_counter() - t0,
        })
        out.records.append(rec)
    out.wall_time_s = time.perf_counter() - t_start
    return out


