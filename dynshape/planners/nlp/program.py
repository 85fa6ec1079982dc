"""The NLP program: direct transcription over joint knots with CasADi, solved by Ipopt.

The program (:class:`NLPPlanner`) is assembled from terms (:mod:`.terms`) on a transcription
(:mod:`.transcription`): the tool on the path at every knot to second order, rest to rest, torque
limits at the knots and segment midpoints, joint position and velocity limits, and, with
``alignment="constraint"``, ``u_max`` along the path at every path point.

Objectives
----------
``"paper"``: ``w_dev * sum_k sin^2(dev_k) - w_cond * sum_k log c_k + w_smooth * int |qdd|^2 dt``
over the path points (the deviation term only with ``alignment="penalty"``).

``"across"``: ``w_across * (time-averaged across-path variance) / v_ref + w_smooth * int |qdd|^2``
(:class:`~.terms.AcrossCost`).

Defaults: :data:`dynshape.task.options.PLANNER_OPTIONS` (``w_dev = 100``, ``w_cond = 1``,
``w_smooth = 1e-3`` s^3/rad^2, ``w_across = 1``). Weights are NLP parameters: changing them
re-solves without rebuilding. The program is built once per problem content and structure
(:func:`dynshape.planners.nlp.get_planner`), as Drake's builder owns its program:
:meth:`NLPPlanner.solve` runs it and decodes the result into a trajectory.

Built once per machine
----------------------
A program is loaded from the disk cache when it was compiled there (milliseconds,
:mod:`.program_cache`), else built (:mod:`.build`): either way its parts are one
:class:`~.build.ProgramParts`; ``get_planner`` schedules the compilation of a built program
(:func:`dynshape.cache.compile_policy`: by default in a detached background process, the second
time a process builds it), so the first processes solve in CasADi's virtual machine while the
compiler runs and the next ones load. :attr:`NLPPlanner.source` says which. A 6-7 joint arm's program
is never compiled whole: its per-point functions are, one by one, by content
(:attr:`.transcription.Transcription.kernels`, :func:`dynshape.cache.kernel`).

A cell's pairs
--------------
With obstacles (:mod:`.clearance`) a program has the clearance rows of the pairs its start comes
near (``clearance_pairs``); :meth:`NLPPlanner.solve` checks the other pairs at the solution and,
where one is broken, solves again with the program that has its rows too (one per set of pairs,
built when first needed), warm from the solution. The plans are those of the program with every
pair; a problem without obstacles has one program, as before.

Warm re-solves
--------------
:meth:`NLPPlanner.solve` returns an :class:`NLPResult` carrying Ipopt's primal-dual solution
(:class:`WarmStart`); ``solve(initial=prev)`` with such a plan of the same program starts Ipopt
from it with warm-start options (multipliers kept, bound pushes and barrier parameter small), which
converges in one or two iterations after a weight change instead of six or more. A warm run that
does not succeed is repeated from the same point as a cold run.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import casadi as ca
import numpy as np

from dynshape.cache import content_key
from dynshape.errors import InfeasibleError, ProblemError
from dynshape.measure.numeric import PostureMeasure
from dynshape.model.casadi_call import call_dense
from dynshape.planners.nlp.build import ProgramParts, build_program
from dynshape.planners.nlp.constraints import Bounds, ConstraintRows
from dynshape.planners.nlp.dense_limits import DenseLimits
from dynshape.planners.nlp.derivatives import DERIVATIVES
from dynshape.planners.nlp.diagnosis import diagnose
from dynshape.planners.nlp.aligned import can_search
from dynshape.planners.nlp.clearance import SCREEN_DISTANCE, ClearanceConstraint, PairScreen
from dynshape.planners.nlp.guess import aligned_guess, initial_guesses, mid_track, prepare, roadmap_guess
from dynshape.planners.nlp.program_cache import (compile_program, load_program, program_entry, program_key,
                                                 schedule_compile)
from dynshape.planners.nlp.solution import IpoptRun, NLPResult, QuinticMotion, WarmStart
from dynshape.planners.nlp.terms import select_terms
from dynshape.planners.nlp.transcription import Transcription, large_arm
from dynshape.planners.result import GlobalStart, Knot, PlanResult, Status
from dynshape.task.options import NLP_WEIGHTS, check_options, default_options
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["NLPPlanner", "NLPResult", "WarmStart", "QuinticMotion", "program_key", "DEFAULT_WEIGHTS",
           "DEFAULT_STARTS"]

_DEFAULTS = default_options("nlp")
DEFAULT_WEIGHTS = {k: _DEFAULTS[k] for k in NLP_WEIGHTS}
DEFAULT_STARTS = _DEFAULTS["starts"]
_REFINE_ROUNDS = 6  # dense-grid limit refinements (re-solves) at most

# Ipopt settings of a warm start from a previous primal-dual solution: keep its multipliers, do
# not push the point or the slacks off their bounds, and start the barrier parameter where a
# converged solve ends (about tol / barrier_tol_factor = tol / 10, see _warm_options); a cold
# start's mu = 0.1 would first walk away from the solution. After a weight change on the paper
# task this converges in 1-3 iterations instead of 6-7. Per-call overhead: MUMPS's permuting scaling
# (MC64, redone by every Ipopt call) is off, and the constraint block is always regularized, as Ipopt
# does anyway after the first factorization finds the (structurally) singular KKT matrix: a sizeable share of a warm call.
_WARM_OPTIONS = {
    "ipopt.mumps_permuting_scaling": 0,
    "ipopt.perturb_always_cd": "yes",
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_bound_frac": 1e-9,
    "ipopt.warm_start_slack_bound_push": 1e-9,
    "ipopt.warm_start_slack_bound_frac": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.mu_strategy": "monotone",
}


def _beats(run: IpoptRun, best: IpoptRun) -> bool:
    """Whether a later start's run replaces the best so far: a higher rank, and between two
    successes a cost lower by more than 1e-9 relative (starts ending at the same cost to rounding,
    on symmetric branches, keep the earlier: the better-ranked start)."""
    if run.ok and best.ok:
        return run.f < best.f - 1e-9 * abs(best.f)
    return run.rank > best.rank


class ProgramFamily:
    """The programs of one problem and structure that differ in the cell's pairs with rows.

    Attributes
    ----------
    programs : dict
        :class:`NLPPlanner` by its ``clearance_pairs``.
    lock : threading.Lock
        Held while a program is added.
    """

    def __init__(self):
        self.programs: dict = {}
        self.lock = threading.Lock()


class NLPPlanner:
    """A built nonlinear program for one problem; solve it many times.

    Parameters
    ----------
    problem : Problem
    knots : int, optional
        Number of knots K (default ``4 (P - 1) + 1``).
    objective : {"paper", "across", "covariance"}
    alignment : {"penalty", "constraint"}
    midpoints : bool
        Also constrain torques and velocities inside the segments (default True).
    torque_margin : float
        Fraction of the torque limit kept free (default 0: the post-check tolerates nothing).
    verbose : bool
        Let Ipopt print.
    max_iter, tol : Ipopt settings.
    graph : {"mx", "sx"}
        Expression graph of a program built in this process (:mod:`.transcription`): ``"mx"``
        builds in a fraction of the time, ``"sx"`` evaluates faster in CasADi's virtual machine.
        A program loaded from the cache is compiled code either way.
    cache : bool
        Load the program from the disk cache when it is there, and schedule its compilation into
        the cache when it is not (module docstring); False always builds (benchmarks).
    derivatives : {"structured", "auto"}
        Separable cost terms (the covariance) give Ipopt their gradient and block-diagonal Hessian
        from per-knot functions (:mod:`.derivatives`, the default), or CasADi differentiates the
        terms' reference expressions (``"auto"``: the same optimum, slower on 6-7 joints).
    substeps : int
        The robust objective's propagation steps per knot segment (:class:`.costs.RobustCost`).
    clearance_pairs : frozenset, optional
        With a cell: the keys (:attr:`.clearance.PairRows.key`) of the pairs that get clearance
        rows; default the pairs the default cold start comes near (:data:`.clearance.SCREEN_DISTANCE`).
    family : ProgramFamily, optional
        The programs of the same problem with other pairs this one joins (default: a new family).

    Attributes
    ----------
    key : str
        :func:`program_key`.
    tr : Transcription
        Symbols, knots and grids.
    constraints, costs : list
        The program's terms (:func:`.terms.select_terms`).
    parts : ProgramParts
        Its functions, bounds and constraint rows, built or loaded.
    limits : DenseLimits
        Its limits on the post-check's dense grid (the refinement after a solve).
    source : str
        ``"cache"`` or ``"built"`` (:attr:`NLPResult.program_source`).
    build_time_s : float
        Wall time of building (or loading) the program, s.
    compile_scheduled : str
        What was done about compiling a built program (:func:`.program_cache.schedule_compile`).
    screen : PairScreen or None
        Every pair of the cell and its rows (:class:`.clearance.PairScreen`); None without a cell.
    clearance_pairs : frozenset or None
        The pairs this program has rows for (None without a cell).
    family : ProgramFamily
        This program and those of other pairs, built as solves needed them.
    """

    def __init__(self, problem: Problem, knots: int | None = None, objective: str = "paper",
                 alignment: str = "penalty", midpoints: bool = True, torque_margin: float = 0.0,
                 verbose: bool = False, max_iter: int = 1000, tol: float = 1e-8, graph: str = "mx",
                 cache: bool = True, derivatives: str = "structured", substeps: int = 1,
                 clearance_pairs: frozenset | None = None, family: ProgramFamily | None = None):
        check_options("nlp", {"objective": objective, "alignment": alignment, "graph": graph,
                              "torque_margin": torque_margin, "max_iter": max_iter, "tol": tol})
        if derivatives not in DERIVATIVES:
            raise ProblemError(f"derivatives must be one of {', '.join(DERIVATIVES)}, got {derivatives!r}")
        t0 = time.perf_counter()
        self.problem = problem
        self.robot = problem.robot
        self.objective, self.alignment, self.graph, self.derivatives = objective, alignment, graph, derivatives
        self.midpoints, self.torque_margin = bool(midpoints), float(torque_margin)
        self.substeps = int(substeps)
        self.tr = tr = Transcription(problem, knots, graph, self.substeps)
        self.t, self.point_index, self.K = tr.t, tr.point_index, tr.K
        self.constraints, self.costs = select_terms(objective, alignment, midpoints, torque_margin)
        self.key = program_key(problem, objective, alignment, midpoints, torque_margin, self.K, derivatives,
                               self.substeps if objective == "robust" else 1)
        # A cell: rows for the pairs the starts come near; a solve checks the others (solve).
        self.screen = PairScreen(tr) if getattr(problem, "cell", None) is not None else None
        self.clearance_pairs = None
        if self.screen is not None:
            self.clearance_pairs = self.start_pairs() if clearance_pairs is None else frozenset(clearance_pairs)
            self.constraints = [ClearanceConstraint(self.clearance_pairs) if isinstance(term, ClearanceConstraint)
                                else term for term in self.constraints]
            self.key = content_key("nlp-clearance", self.key, sorted(self.clearance_pairs))
        self._settings = {"verbose": verbose, "max_iter": max_iter, "tol": tol, "cache": cache,
                          "substeps": self.substeps}
        self.family = family if family is not None else ProgramFamily()
        self.family.programs.setdefault(self.clearance_pairs, self)
        self._opts = self._ipopt_options(verbose, max_iter, tol)
        self._opts.update({k: v for term in self.costs for k, v in term.solver_options(tr, derivatives).items()})
        if tr.kernels:
            # Compiled kernels have no derivatives, and Ipopt gets every derivative it uses from the
            # program's own oracles: skip CasADi's AD of the whole Lagrangian for lam_p (unused).
            self._opts.update({"no_nlp_grad": True, "calc_lam_p": False})
        self._lock, self._warm_solver_fn = threading.Lock(), None
        self._measure = PostureMeasure(self.robot)
        parts = load_program(tr, self.constraints, self.key, self._opts) if cache else None
        self.source = "built" if parts is None else "cache"
        if parts is None:
            parts = build_program(tr, self.constraints, self.costs, derivatives, self._opts)
            prepare(tr, objective, DEFAULT_WEIGHTS)  # what every cold solve's guess builds (.guess)
        self.parts: ProgramParts = parts
        self.limits = DenseLimits(tr, self.constraints, parts.rows, parts.dense_tau)
        self.build_time_s = time.perf_counter() - t0
        self.compile_scheduled = (schedule_compile(self.key, self.robot, self.compile)
                                  if cache and self.source == "built" else "")

    # ..........................................................................................
    @staticmethod
    def _ipopt_options(verbose: bool, max_iter: int, tol: float) -> dict:
        return {
            "ipopt.print_level": 5 if verbose else 0, "print_time": bool(verbose),
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.mu_strategy": "adaptive",
            # Initial guesses are feasible (on the path, inside the limits): keep them there.
            "ipopt.bound_push": 1e-6, "ipopt.bound_frac": 1e-6,
            # CasADi's per-iteration callback (stats()["iterations"], unused) fetches the iterate, which
            # with fixed variables (rest to rest) costs Ipopt a second grad_f per iterate: iteration 0 only.
            "error_on_fail": False, "iteration_callback_step": 1 << 30,
        }

    # --- the disk cache (.program_cache) -----------------------------------------------------
    @property
    def entry(self) -> Path:
        """This program's directory in the disk cache (it may not exist)."""
        return program_entry(self.key)

    def compile(self, nice: bool = False) -> Path:
        """Compile this program to C into the disk cache now (seconds to a minute); its entry.

        The C is generated from the program's ``"mx"`` graph: a program loaded from the cache or
        built on ``"sx"`` is built again on ``"mx"`` first. ``nice``: the compiler runs at low priority.

        Raises RuntimeError without a C compiler or when it fails, and for a program of a large arm
        (never compiled whole: :func:`.transcription.large_arm`).
        """
        if large_arm(self.robot):
            raise RuntimeError(f"{self.problem.name}: a program with kernels is not compiled whole; its per-point "
                               "functions are compiled one by one (DYNSHAPE_COMPILE=sync compiles them at once)")
        source = self
        if self.graph != "mx" or self.source != "built":
            source = NLPPlanner(self.problem, knots=self.K, objective=self.objective, alignment=self.alignment,
                                midpoints=self.midpoints, torque_margin=self.torque_margin, graph="mx",
                                cache=False, derivatives=self.derivatives, substeps=self.substeps,
                                clearance_pairs=self.clearance_pairs)
        return compile_program(source.parts, source.tr, source.constraints, self.key, nice=nice)

    # ..........................................................................................
    @property
    def rows(self) -> ConstraintRows:
        """The constraint vector: blocks, row bounds, where every row sits."""
        return self.parts.rows

    @property
    def solver(self) -> ca.Function:
        """Ipopt through ``nlpsol``, with the cold-start options."""
        return self.parts.solver

    def term_values(self, x: np.ndarray) -> dict[str, float]:
        """Unweighted value of every cost term at the decision vector ``x``."""
        return {k: float(v[0]) for k, v in zip(self.parts.term_names, call_dense(self.parts.terms, x)[0])}

    def pack(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Knot data ``(q, qd, qdd)`` each (K, n) -> the decision vector, clipped into the variable bounds."""
        return np.clip(self.tr.layout.pack(q, qd, qdd), self.parts.lbx, self.parts.ubx)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decision vector -> ``(q, qd, qdd)`` each (K, n)."""
        return self.tr.layout.unpack(x)

    def initial_guesses(self, initial: PlanResult | None, starts: int, seed: int,
                        weights: dict | None = None) -> list[np.ndarray]:
        """Initial decision vectors (:func:`dynshape.planners.nlp.guess.initial_guesses`)."""
        return initial_guesses(self, initial, starts, seed, weights or DEFAULT_WEIGHTS)

    def rank(self, x: np.ndarray, scales: dict[str, float] | None = None) -> float:
        """A score of a candidate start ``x``: the cost at the default weights plus 1e3 x the
        largest constraint violation (lower is better). ``scales``: the normalization parameters'
        values (default: :meth:`scale_values` at ``x``); pass one set to compare several starts."""
        pvec = self.tr.parameter_values(DEFAULT_WEIGHTS, self.scale_values(x) if scales is None else scales)
        return float(self.parts.cost(x, pvec)) + 1e3 * self.violation(x)

    def scale_values(self, x0: np.ndarray, given: float | None = None) -> dict[str, float]:
        """Values of the normalization parameters: ``given``, else the terms' values at ``x0``."""
        if not self.tr.scales:
            return {}
        values = self.term_values(x0)
        return {name: max(float(given) if given is not None else values[name], 1e-300) for name in self.tr.scales}

    def violation(self, x: np.ndarray, bounds: Bounds | None = None) -> float:
        """The largest constraint-row violation at ``x`` beyond ``bounds`` (default: the program's own),
        with the rows of the cell's pairs this program has no rows for."""
        gv = call_dense(self.parts.g, x)[0][0]
        rows = self.rows.violation(gv) if bounds is None else self.rows.violation(gv, bounds.lbg, bounds.ubg)
        if self.screen is None:
            return rows
        return max(rows, self.screen.violation(x, self.clearance_pairs))

    def diagnose(self, x: np.ndarray, ipopt_status: str) -> tuple[Status, str]:
        """The status and one line on why the run ending at ``x`` failed (:func:`.diagnosis.diagnose`)."""
        return diagnose(self.tr, self.objective, self.rows, self.parts.g, x, ipopt_status)

    def warm_start_of(self, initial: PlanResult | None) -> WarmStart | None:
        """The primal-dual solution of ``initial`` when it is a plan of this very program, else None."""
        warm = getattr(initial, "warm_start", None)
        if (isinstance(warm, WarmStart) and warm.program == self.key and warm.x.shape == self.parts.lbx.shape
                and warm.lam_g.shape == self.rows.lbg.shape):
            return warm
        return None

    # ..........................................................................................
    def solve(self, initial: PlanResult | None = None, seed: int = 0, starts: int | None = None,
              v_ref: float | None = None, **weights: float) -> NLPResult:
        """Solve for the given weights (defaults: :data:`DEFAULT_WEIGHTS`) from ``initial``.

        ``initial``: a previous plan; a plan of this program (:class:`NLPResult`) warm-starts
        Ipopt from its primal-dual solution, any other plan's trajectory is a cold start.
        ``v_ref`` fixes the normalization of the across objective (default: its value at the
        first initial guess); pass the same value to compare solutions from different starts.
        With a cell, the program of a wider set of pairs solves where the starts come near pairs
        this one has no rows for, and again where the solution breaks one (module docstring).

        Returns an :class:`NLPResult` whose status is Ipopt's outcome; :func:`dynshape.plan` adds
        the post-check.
        """
        for key in weights:
            if key not in DEFAULT_WEIGHTS:
                raise ProblemError(f"unknown weight 'planner.nlp.{key}' (allowed: {', '.join(DEFAULT_WEIGHTS)})")
        wv = {**DEFAULT_WEIGHTS, **{k: float(v) for k, v in weights.items()}}
        starts = DEFAULT_STARTS if starts is None else int(starts)
        owner = next((p for p in list(self.family.programs.values()) if p.warm_start_of(initial) is not None), self)
        if owner is not self:  # a plan of the program of other pairs: that program goes on from it
            return owner.solve(initial, seed, starts, v_ref, **weights)
        record = dict(planner="nlp", claims_path=True, alignment=self.alignment if self.objective == "paper" else "",
                      build_time_s=self.build_time_s, program_source=self.source)
        t0 = time.perf_counter()
        warm = self.warm_start_of(initial)
        if warm is not None:
            guesses = [np.clip(warm.x, self.parts.lbx, self.parts.ubx)]
            record["global_start"] = GlobalStart(method="warm start", starts=1)
        else:
            try:
                guesses = self.initial_guesses(initial, starts, seed, wv)
            except InfeasibleError as exc:
                return NLPResult(**record, status=Status.INFEASIBLE, message=str(exc),
                                 solve_time_s=time.perf_counter() - t0)
            record["global_start"] = getattr(guesses, "record", None)  # how the guesses were found
        # One normalization for every start, so that their costs compare.
        scales = self.scale_values(guesses[0], v_ref)
        program = self
        if warm is None and self.screen is not None:  # the rows of every pair the starts come near
            near = frozenset().union(*(self.screen.near(x) for x in guesses))
            if not near <= self.clearance_pairs:
                program = self.with_pairs(self.clearance_pairs | near)
        runs: list = []
        best, refinements = program.optimize(guesses, wv, scales, warm, runs)
        # A program without some pairs' rows: its solution must keep those pairs too, else the
        # program with their rows solves again from it (warm) or, where that fails (the solution
        # can be hemmed in by the pair), from the starts, until a solution keeps them all.
        resolves = 0
        while best is not None and best.ok and program.screen is not None:
            missing = program.broken_pairs(best.x)
            if not missing:
                break
            wider = program.with_pairs(program.clearance_pairs | missing)
            best, more = wider.optimize([best.x], wv, scales, wider.carried(program, best), runs)
            if best is None or not best.ok:
                best, again = wider.optimize(guesses, wv, scales, None, runs)
                more += again
            program, refinements, resolves = wider, refinements + more, resolves + 1
        return program.plan_of(best, runs, refinements, resolves, len(guesses), warm is not None, wv, scales,
                               record, time.perf_counter() - t0)

    def optimize(self, guesses: list[np.ndarray], wv: dict, scales: dict, warm: WarmStart | None,
                  runs: list) -> tuple[IpoptRun | None, int]:
        """Ipopt from every guess (the first warm-started from ``warm``) and the dense-grid limit
        refinement of the best run: ``(best run or None, refinements)``; the runs' records in ``runs``."""
        pvec = self.tr.parameter_values(wv, scales)
        best = None
        bounds = self.parts.bounds
        with self._lock:  # one Ipopt run at a time per built program
            for i, x0 in enumerate(guesses):
                run = self._run_from(x0, pvec, bounds, warm if i == 0 else None, runs)
                if run.x is not None and (best is None or _beats(run, best)):
                    best = run
            # Limits are sampled on a grid; check them on the dense grid and tighten where the
            # motion exceeds them between samples (at most a few rounds, each a warm re-solve: a
            # cold one from the optimum leaves it, xArm7 seam: 40 iterations back, once 578 to
            # another optimum, for a bound moved by 1e-6 rad).
            refinements = 0
            while best is not None and best.ok and refinements < _REFINE_ROUNDS:
                tightened = self.limits.tighten(best.x, bounds)
                if tightened is None:
                    break
                bounds = tightened
                refinements += 1
                run = self._run_from(best.x, pvec, bounds, best.warm_start(self.key), runs)
                if run.x is None:
                    break
                best = run
        return best, refinements

    def plan_of(self, best: IpoptRun | None, runs: list, refinements: int, resolves: int, starts: int, warm: bool,
                wv: dict, scales: dict, record: dict, solve_time: float) -> NLPResult:
        """The plan of ``best``, the run of this program that a solve ends with."""
        if best is None:
            return NLPResult(**record, status=Status.NUMERICAL_FAILURE,
                             message=f"numerical failure: {runs[-1]['status']}",
                             solve_time_s=solve_time, starts=len(runs), info={"runs": runs})
        xs, f = best.x, best.f
        q, qd, qdd = self.unpack(xs)
        if best.ok:
            code, status = Status.SOLVED, "solved"
        else:
            code, status = self.diagnose(xs, best.status)
        finite = bool(np.all(np.isfinite(xs)))
        iters = sum(r.get("iterations", 0) for r in runs)
        info = {"objective": self.objective, "knots": self.K, "weights": wv, "cost": f,
                "limit_refinements": refinements, "program": self.source, "warm_start": warm,
                "scales": scales, "terms": self.term_values(xs) if finite else {},
                "ipopt_status": best.status, "runs": runs}
        if self.screen is not None:
            info["clearance"] = {"pairs": len(self.screen.keys), "pairs_with_rows": len(self.clearance_pairs),
                                 "resolves": resolves}
        return NLPResult(
            **record, status=code, message=status,
            knots=self._knots(q) if finite else [],
            trajectory=self.trajectory(q, qd, qdd) if finite else None,
            solve_time_s=solve_time, objective=f,
            solver_iterations=iters, starts=starts,
            iterations={"ipopt": iters, "starts": starts},
            warm_start=best.warm_start(self.key) if finite else None,
            info=info,
        )

    # --- a cell: the programs with the rows of some pairs (.clearance.PairScreen) --------------
    def start_pairs(self) -> frozenset:
        """The pairs that the default cold start (seed 0, the default weights) comes near.

        Its candidates as :func:`~.guess.initial_guesses` makes them (the aligned chain for the
        paper objective, the roadmap, the mid track for the others), those that keep every pair
        when one does (the ranking of the starts puts a colliding one last)."""
        tr, starts = self.tr, []
        if self.objective == "paper" and can_search(self.problem):
            starts.append(aligned_guess(self)[0])
        if not starts or starts[0] is None:
            starts.append(roadmap_guess(tr, self.objective, DEFAULT_WEIGHTS, 0))
        if self.objective != "paper":
            starts.append(mid_track(tr))
        xs = [tr.layout.pack(*start) for start in starts if start is not None]
        clear = [x for x in xs if self.screen.violation(x, frozenset()) == 0.0]
        return frozenset().union(*(self.screen.near(x) for x in (clear or xs)))

    def broken_pairs(self, x: np.ndarray) -> frozenset:
        """The pairs without rows whose rows ``x`` would break, with every pair without rows that
        ``x`` brings near (:meth:`~.clearance.PairScreen.near`); empty when ``x`` keeps them all."""
        least = dict(zip(self.screen.keys, self.screen.least(x)))
        dropped = [k for k in self.screen.keys if k not in self.clearance_pairs]
        broken = [k for k in dropped if least[k] < -self._opts["ipopt.constr_viol_tol"]]
        if not broken:
            return frozenset()
        return frozenset(broken).union(k for k in dropped if least[k] < SCREEN_DISTANCE)

    def with_pairs(self, pairs: frozenset) -> "NLPPlanner":
        """The program of this problem and structure with the rows of ``pairs`` (built once)."""
        family = self.family
        with family.lock:
            if pairs not in family.programs:
                NLPPlanner(self.problem, knots=self.K, objective=self.objective, alignment=self.alignment,
                           midpoints=self.midpoints, torque_margin=self.torque_margin, graph=self.graph,
                           derivatives=self.derivatives, clearance_pairs=pairs, family=family, **self._settings)
            return family.programs[pairs]

    def carried(self, other: "NLPPlanner", run: IpoptRun) -> WarmStart | None:
        """``run`` of the program ``other`` as a warm start of this one: the same decision vector,
        the multipliers of the rows both programs have, zero for the others."""
        if run.lam_g is None:
            return None
        old = {}
        for start, block in zip(other.rows.starts, other.rows.blocks):
            old.setdefault((block.label, block.interior, block.frac), []).append((start, block.size))
        lam_g = np.zeros(self.rows.size)
        for start, block in zip(self.rows.starts, self.rows.blocks):
            same = old.get((block.label, block.interior, block.frac))
            if same:
                at, size = same.pop(0)
                if size == block.size:
                    lam_g[start:start + size] = run.lam_g[at:at + size]
        return WarmStart(run.x.copy(), run.lam_x, lam_g, self.key)

    def trajectory(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Trajectory:
        """The plan's motion through knot data (K, n) each: quintic Hermite pieces (:class:`QuinticMotion`)."""
        return Trajectory(self.robot, QuinticMotion(self.t, q, qd, qdd), float(self.t[-1] - self.t[0]),
                          kind="quintic Hermite",
                          knots={"kind": "quintic Hermite", "t": self.t, "q": q, "qd": qd, "qdd": qdd})

    def _warm_solver(self):
        """The solver with warm-start options (made on first use: milliseconds from the cache)."""
        if self._warm_solver_fn is None:
            opts = {**self._opts, **_WARM_OPTIONS, "ipopt.mu_init": 0.1 * self._opts["ipopt.tol"]}
            parts = self.parts
            if parts.library is not None:  # the library holds the oracle's derivatives
                self._warm_solver_fn = ca.nlpsol("dynshape_nlp_warm", "ipopt", str(parts.library), opts)
            else:
                self._warm_solver_fn = ca.nlpsol("dynshape_nlp_warm", "ipopt", parts.nlp,
                                                 {**opts, **parts.oracle_options})
        return self._warm_solver_fn

    def _run_from(self, x0: np.ndarray, pvec: np.ndarray, bounds: Bounds, warm: WarmStart | None,
                  runs: list) -> IpoptRun:
        """:meth:`_run`, again cold from the same point when the warm run fails; records in ``runs``."""
        run = self._run(x0, pvec, bounds, warm)
        if warm is not None and not run.ok:
            runs.append(run.record)
            run = self._run(x0, pvec, bounds)
        runs.append(run.record)
        return run

    def _run(self, x0: np.ndarray, pvec: np.ndarray, bounds: Bounds, warm: WarmStart | None = None) -> IpoptRun:
        """One Ipopt run within ``bounds``, warm-started from ``warm``."""
        lbx, ubx, lbg, ubg = bounds
        solver = self.parts.solver if warm is None else self._warm_solver()
        lam = (np.zeros(lbx.size), np.zeros(lbg.size)) if warm is None else (warm.lam_x, warm.lam_g)
        try:  # inputs x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0; outputs x, f, g, lam_x, lam_g, lam_p
            (xs, f, _, lam_x, lam_g, _), buf = call_dense(solver, np.clip(x0, lbx, ubx), pvec, lbx, ubx, lbg, ubg, *lam)
        except RuntimeError as exc:  # casadi wraps evaluation crashes (NaN in a function...)
            return IpoptRun({"status": f"Ipopt error: {str(exc).splitlines()[0]}", "success": False, "warm": warm is not None})
        stats, f = buf.stats(), float(f[0])
        viol = self.violation(xs, bounds)
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(xs)))
        status = stats.get("return_status", "?")
        record = {"status": status, "success": ok, "f": f, "iterations": int(stats.get("iter_count", 0)),
                  "max_violation": viol, "warm": warm is not None}
        return IpoptRun(record, ok=ok, x=xs, f=f, violation=viol, lam_x=lam_x, lam_g=lam_g, status=status)

    def _knots(self, q: np.ndarray) -> list[Knot]:
        """The plan's postures at the path points with their measure (:class:`PostureMeasure`:
        the SVD of N, or of ``J M^-1`` when gravity does not act, which has N's singular values)."""
        out = []
        points = self.problem.path.points
        for j, k in enumerate(self.point_index):
            dev, cond = self._measure(q[k], self.tr.point_tangents[j])
            out.append(Knot(index=j, t=float(self.t[k]), point=points[j], q=q[k].copy(),
                            deviation_deg=float(np.rad2deg(dev)), condition_number=float(cond)))
        return out
