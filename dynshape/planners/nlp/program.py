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
"""

from __future__ import annotations

import threading
import time

import casadi as ca
import numpy as np

from dynshape.errors import InfeasibleError, ProblemError
from dynshape.measure.numeric import sensitivity
from dynshape.planners.nlp import terms as T
from dynshape.planners.nlp.guess import initial_guesses
from dynshape.planners.nlp.transcription import Transcription
from dynshape.planners.result import Knot, PlanResult, Status
from dynshape.task.options import NLP_WEIGHTS, check_options, default_options
from dynshape.task.problem import Problem
from dynshape.trajectory import DEFAULT_DT, Trajectory

__all__ = ["NLPPlanner", "DEFAULT_WEIGHTS", "DEFAULT_STARTS"]

_DEFAULTS = default_options("nlp")
DEFAULT_WEIGHTS = {k: _DEFAULTS[k] for k in NLP_WEIGHTS}
DEFAULT_STARTS = _DEFAULTS["starts"]
_ROADMAP_SAMPLES = 256
_REFINE_ROUNDS = 6  # dense-grid limit refinements (warm re-solves) at most
_DENSE_TOL = 1e-7  # relative: a limit exceeded by less on the dense grid counts as respected


class NLPPlanner:
    """A built nonlinear program for one problem; solve it many times.

    Parameters
    ----------
    problem : Problem
    knots : int, optional
        Number of knots K (default ``4 (P - 1) + 1``).
    objective : {"paper", "across"}
    alignment : {"penalty", "constraint"}
    midpoints : bool
        Also constrain torques and velocities inside the segments (default True).
    torque_margin : float
        Fraction of the torque limit kept free (default 0: the post-check tolerates nothing).
    verbose : bool
        Let Ipopt print.
    max_iter, tol : Ipopt settings.
    graph : {"sx", "mx"}
        Expression graph (:mod:`.transcription`).
    """

    def __init__(self, problem: Problem, knots: int | None = None, objective: str = "paper",
                 alignment: str = "penalty", midpoints: bool = True, torque_margin: float = 0.0,
                 verbose: bool = False, max_iter: int = 1000, tol: float = 1e-8, graph: str = "sx"):
        check_options("nlp", {"objective": objective, "alignment": alignment, "graph": graph,
                              "torque_margin": torque_margin, "max_iter": max_iter, "tol": tol})
        t0 = time.perf_counter()
        self.problem = problem
        self.robot = problem.robot
        self.objective, self.alignment, self.graph = objective, alignment, graph
        self.tr = tr = Transcription(problem, knots, graph)
        self.t, self.point_index, self.K = tr.t, tr.point_index, tr.K
        self.constraints, self.costs = T.select_terms(objective, alignment, midpoints, torque_margin)
        self._lock = threading.Lock()
        self._build(verbose, max_iter, tol)
        self.build_time_s = time.perf_counter() - t0

    # ..........................................................................................
    def _build(self, verbose: bool, max_iter: int, tol: float) -> None:
        tr = self.tr
        self.blocks = [b for term in self.constraints for b in term.blocks(tr)]
        offsets = np.cumsum([0] + [b.size for b in self.blocks])
        self._starts = offsets[:-1]
        g = ca.vertcat(*[b.expr for b in self.blocks])
        self._lbg = np.concatenate([b.lb for b in self.blocks])
        self._ubg = np.concatenate([b.ub for b in self.blocks])
        lbx, ubx = np.full(tr.layout.size, -np.inf), np.full(tr.layout.size, np.inf)
        for term in self.constraints:
            term.bounds(tr, lbx, ubx)
        self._lbx, self._ubx = lbx, ubx
        values = {}
        cost = 0
        for term in self.costs:
            value = term.expression(tr)
            values[term.name] = value
            if term.normalize:
                value = value / tr.scale(term.name)
            cost = cost + tr.weights[term.weight] * value
        x, params = tr.x, tr.parameters()
        opts = {
            "ipopt.print_level": 5 if verbose else 0,
            "print_time": bool(verbose),
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(max_iter),
            "ipopt.tol": float(tol),
            "ipopt.constr_viol_tol": 1e-10,
            "ipopt.acceptable_tol": 1e-6,
            "ipopt.mu_strategy": "adaptive",
            # Initial guesses are feasible (on the path, inside the limits): keep them there.
            "ipopt.bound_push": 1e-6,
            "ipopt.bound_frac": 1e-6,
            "error_on_fail": False,
        }
        self.solver = ca.nlpsol("dynshape_nlp", "ipopt", {"x": x, "p": params, "f": cost, "g": g}, opts)
        self._cost_fn = ca.Function("cost", [x, params], [cost])
        self._g_fn = ca.Function("g", [x], [g])
        self._term_fn = ca.Function("terms", [x], list(values.values()))
        self._term_names = list(values)

    @property
    def groups(self) -> list[T.Block]:
        """The constraint blocks, in the order of the constraint vector."""
        return self.blocks

    def term_values(self, x: np.ndarray) -> dict[str, float]:
        """Unweighted value of every cost term at the decision vector ``x``."""
        return {k: float(v) for k, v in zip(self._term_names, self._term_fn(x))}

    # ..........................................................................................
    def _pack(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        return np.clip(self.tr.layout.pack(q, qd, qdd), self._lbx, self._ubx)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decision vector -> ``(q, qd, qdd)`` each (K, n)."""
        return self.tr.layout.unpack(x)

    def initial_guesses(self, initial: PlanResult | None, starts: int, seed: int,
                        weights: dict | None = None) -> list[np.ndarray]:
        """Initial decision vectors (:func:`dynshape.planners.nlp.guess.initial_guesses`)."""
        return initial_guesses(self, initial, starts, seed, weights or DEFAULT_WEIGHTS)

    def rank(self, x: np.ndarray) -> float:
        """A score of a candidate start ``x``: the cost at the default weights plus 1e3 x the
        largest constraint violation (lower is better)."""
        pvec = self.tr.parameter_values(DEFAULT_WEIGHTS, self._scales(x, None))
        return float(self._cost_fn(x, pvec)) + 1e3 * self._violation(x)

    def _scales(self, x0: np.ndarray, given: float | None) -> dict[str, float]:
        """Values of the normalization parameters: ``given``, else the terms' values at ``x0``."""
        if not self.tr.scales:
            return {}
        values = self.term_values(x0)
        return {name: max(float(given) if given is not None else values[name], 1e-300) for name in self.tr.scales}

    # ..........................................................................................
    def solve(self, initial: PlanResult | None = None, seed: int = 0, starts: int | None = None,
              v_ref: float | None = None, **weights: float) -> PlanResult:
        """Solve for the given weights (defaults: :data:`DEFAULT_WEIGHTS`) from ``initial``.

        ``v_ref`` fixes the normalization of the across objective (default: its value at the
        first initial guess); pass the same value to compare solutions from different starts.

        Returns a PlanResult whose code is Ipopt's outcome; :func:`dynshape.plan` adds the
        post-check.
        """
        for key in weights:
            if key not in DEFAULT_WEIGHTS:
                raise ProblemError(f"unknown weight 'planner.nlp.{key}' (allowed: {', '.join(DEFAULT_WEIGHTS)})")
        wv = {**DEFAULT_WEIGHTS, **{k: float(v) for k, v in weights.items()}}
        starts = DEFAULT_STARTS if starts is None else int(starts)
        record = dict(planner="nlp", claims_path=True, alignment=self.alignment if self.objective == "paper" else "",
                      build_time_s=self.build_time_s)
        t0 = time.perf_counter()
        try:
            guesses = self.initial_guesses(initial, starts, seed, wv)
        except InfeasibleError as exc:
            return PlanResult(**record, code=Status.INFEASIBLE, status=str(exc),
                              solve_time_s=time.perf_counter() - t0)
        # One normalization for every start, so that their costs compare.
        scales = self._scales(guesses[0], v_ref)
        pvec = self.tr.parameter_values(wv, scales)
        best, runs = None, []
        bounds = (self._lbx, self._ubx, self._lbg, self._ubg)
        with self._lock:  # one Ipopt run at a time per built program
            for x0 in guesses:
                run = self._run(x0, pvec, bounds)
                runs.append(run[0])
                if run[1] is not None and (best is None or run[1][0] > best[0]):
                    best = run[1]
            # Limits are sampled on a grid; check them on the dense grid and tighten where the
            # motion exceeds them between samples (at most a few rounds, each a warm re-solve).
            refinements = 0
            while best is not None and best[0][0] and refinements < _REFINE_ROUNDS:
                tightened = self._tighten(best[1], bounds)
                if tightened is None:
                    break
                bounds = tightened
                refinements += 1
                run = self._run(best[1], pvec, bounds)
                runs.append(run[0])
                if run[1] is None:
                    break
                best = run[1]
        solve_time = time.perf_counter() - t0
        if best is None:
            return PlanResult(**record, code=Status.NUMERICAL_FAILURE, status=f"numerical failure: {runs[-1]['status']}",
                              solve_time_s=solve_time, starts=len(runs), info={"runs": runs})
        (ok, _, _), xs, stats, f = best
        q, qd, qdd = self.unpack(xs)
        ipopt_status = stats.get("return_status", "failed")
        if ok:
            code, status = Status.SOLVED, "solved"
        else:
            code, status = self.diagnose(xs, ipopt_status)
        finite = np.all(np.isfinite(xs))
        return PlanResult(
            **record, code=code, status=status,
            knots=self._knots(q) if finite else [],
            trajectory=Trajectory.hermite(self.robot, self.t, q, qd, qdd) if finite else None,
            solve_time_s=solve_time, objective=f,
            solver_iterations=sum(r.get("iterations", 0) for r in runs), starts=len(guesses),
            iterations={"ipopt": sum(r.get("iterations", 0) for r in runs), "starts": len(guesses)},
            info={"objective": self.objective, "knots": self.K, "weights": wv, "cost": f,
                  "limit_refinements": refinements,
                  "scales": scales, "terms": self.term_values(xs) if finite else {},
                  "ipopt_status": ipopt_status, "runs": runs},
        )

    def _run(self, x0: np.ndarray, pvec: np.ndarray, bounds: tuple):
        """One Ipopt run within ``bounds = (lbx, ubx, lbg, ubg)``: ``(record, best-key tuple or None)``."""
        lbx, ubx, lbg, ubg = bounds
        try:
            sol = self.solver(x0=np.clip(x0, lbx, ubx), p=pvec, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        except RuntimeError as exc:  # casadi wraps evaluation crashes (NaN in a function...)
            return {"status": f"Ipopt error: {str(exc).splitlines()[0]}", "success": False}, None
        stats = self.solver.stats()
        xs = np.asarray(sol["x"]).ravel()
        f = float(sol["f"])
        viol = self._violation(xs, lbg, ubg)
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(xs)))
        record = {"status": stats.get("return_status", "?"), "success": ok, "f": f,
                  "iterations": int(stats.get("iter_count", 0)), "max_violation": viol}
        return record, ((ok, -viol if not ok else 0.0, -f), xs, stats, f)

    def _tighten(self, xs: np.ndarray, bounds: tuple):
        """``bounds = (lbx, ubx, lbg, ubg)`` tightened where the motion of ``xs`` exceeds a limit
        on the dense grid (the post-check's), or None when it exceeds none."""
        lbx, ubx, lbg, ubg = (b.copy() for b in bounds)
        q, qd, qdd = self.unpack(xs)
        traj = Trajectory.hermite(self.robot, self.t, q, qd, qdd)
        samples = traj.sample(traj.grid(DEFAULT_DT))
        factor = np.ones_like(lbg)
        for term in self.constraints:
            if not isinstance(term, T.SymmetricLimit):
                continue
            # Per joint, the worst overshoot over all segments: a motion riding the limit would
            # otherwise just move its overshoot to the next segment at every round.
            ratio = term.dense_ratio(self.tr, samples).max(axis=0)  # (n,)
            scale = np.where(ratio > 1.0 + _DENSE_TOL, (1.0 - _DENSE_TOL) / np.maximum(ratio, 1e-300), 1.0)
            if np.all(scale == 1.0):
                continue
            term.scale_bounds(self.tr, lbx, ubx, scale)
            for b, block in enumerate(self.blocks):
                if block.term is term:
                    factor[self._starts[b]:self._starts[b] + block.size] = scale[block.joint]
        if np.all(factor == 1.0):
            return None
        return lbx, ubx, lbg * factor, ubg * factor

    def _knots(self, q: np.ndarray) -> list[Knot]:
        out = []
        points = self.problem.path.points
        for j, k in enumerate(self.point_index):
            sens = sensitivity(self.robot, q[k])
            out.append(Knot(index=j, t=float(self.t[k]), point=points[j], q=q[k].copy(),
                            deviation_deg=float(np.rad2deg(sens.deviation_angle(self.tr.point_tangents[j]))),
                            condition_number=sens.condition_number))
        return out

    def _violation(self, xs: np.ndarray, lbg: np.ndarray | None = None, ubg: np.ndarray | None = None) -> float:
        gv = np.asarray(self._g_fn(xs)).ravel()
        lbg = self._lbg if lbg is None else lbg
        ubg = self._ubg if ubg is None else ubg
        return float(max(np.max(np.maximum(lbg - gv, 0.0), initial=0.0),
                         np.max(np.maximum(gv - ubg, 0.0), initial=0.0)))

    def _locate(self, i: int) -> tuple[T.Block, int, float]:
        """The block of constraint row ``i``, the row's knot (segment) and its time, s."""
        b = int(np.searchsorted(self._starts, i, side="right") - 1)
        block = self.blocks[b]
        k = int(block.knot[i - self._starts[b]])
        tk = self.t[k] + (block.frac * (self.t[k + 1] - self.t[k]) if block.interior else 0.0)
        return block, k, tk

    def diagnose(self, xs: np.ndarray, ipopt_status: str) -> tuple[Status, str]:
        """The code and one line naming the most violated constraint (term, joint, knot) at ``xs``.

        A NaN or infinite number in the iterate or the constraints is a numerical failure, never
        a binding limit.
        """
        gv = np.asarray(self._g_fn(xs)).ravel() if np.all(np.isfinite(xs)) else np.full(self._lbg.size, np.nan)
        bad = ~np.isfinite(gv)
        if bad.any() or ipopt_status in ("Invalid_Number_Detected", "Restoration_Failed") and bad.any():
            block, k, tk = self._locate(int(np.flatnonzero(bad)[0]))
            return Status.NUMERICAL_FAILURE, (f"numerical failure ({ipopt_status}): NaN in {block.label} at "
                                              f"knot {k} (t = {tk:.3f} s)")
        over = np.maximum(self._lbg - gv, 0.0) + np.maximum(gv - self._ubg, 0.0)
        scale = np.where(np.isfinite(self._ubg) & (np.abs(self._ubg) > 0), np.abs(self._ubg), 1.0)
        rel = over / scale
        if not np.any(rel > 1e-8):
            code = Status.NUMERICAL_FAILURE if ipopt_status == "Invalid_Number_Detected" else Status.NOT_CONVERGED
            return code, f"Ipopt: {ipopt_status} (constraints satisfied at the last iterate)"
        i = int(np.argmax(rel))
        block, k, tk = self._locate(i)
        jnt = int(block.joint[i - self._starts[self.blocks.index(block)]])
        where = f"segment {k}-{k + 1} interior" if block.interior else f"knot {k}"
        joint = f" of joint '{self.robot.joint_names[jnt]}'" if jnt >= 0 else ""
        bound = self._ubg[i] if gv[i] > self._ubg[i] else self._lbg[i]
        detail = block.term.explain(block, float(gv[i]), float(over[i]), float(bound))
        return Status.INFEASIBLE, (f"infeasible ({ipopt_status}): {block.label}{joint} binds at {where} "
                                   f"(t = {tk:.3f} s){detail}")
