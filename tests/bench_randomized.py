"""The randomized planner against a plain implementation of the paper's phases 1-2 (Sec. III-A/B).

The plain implementation (:func:`plain_phases_1_2`) is the paper's search written out directly
for a planar arm whose last two joints are solved: theta_1 (the free joints) drawn at random, the
two solved joints in closed form on the elbow branch (law of cosines, no Newton), the deviation
angle ``q`` between u_max and ``u_t`` and the condition number of ``N = J M^-1`` (the robot's
Jacobian, Pinocchio's ``M^-1``, no gravity; the 2 x 2 ``N N^T``'s eigenvectors in closed form), the local step ``{-eps, 0, +eps}`` with
``eps = eps_factor * q``, both elbow branches in phase 1 and the largest condition number among
the converged searches. It adds what the planner adds on the paper task and nothing else: the
1 deg margin inside the position limits and, with ``bound_joint_steps``, no joint moving further
than its velocity limit times the time between two points. It draws from one generator seeded
like the planner's, in the same order, so both find the same postures (to the IK tolerance:
the planner's Newton stops within 1e-10 m).

The planner (:func:`dynshape.planners.plan`, phases 1-3 with the free-joint choice, the reach
check and the spline) and ``dynshape.plan`` (the same and the Pinocchio post-check) are timed in
the same process, interleaved with the plain implementation, same seed; the planner's own clock
around its phases 1 and 2 (``info["phase1_s"] + info["phase2_s"]``) is listed too.

Usage::

    python tests/bench_randomized.py [--problem problems/paper_3r.toml] [--repeats 7] [--seed 0] [--out f.json]

Prints a table (median and min per implementation, ratios to the plain one of the medians and of
the mins) and checks that the results agree; ``--out`` writes the same numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

import dynshape
from dynshape.planners import run_planner as plan_planner
from dynshape.task.options import default_options

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_3r.toml"

# rad inside the position limits (the planner's margin: its spline overshoots knots at a limit),
# and the rounding slack of a limit test.
_MARGIN, _TOL = math.radians(1.0), 1e-12
# Phase-2 draw range when a free joint has no velocity limit, deg (as the planner).
_NO_VELOCITY_LIMIT_DEG = 20.0


def _angle(v: np.ndarray) -> float:
    return math.atan2(v[1], v[0])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass
class _Posture:
    q: np.ndarray
    dev: float  # rad
    cond: float


class PlainPaperSearch:
    """Phases 1-2 of the paper for a planar arm (revolute joints about z, task xy), the last two joints solved.

    Parameters
    ----------
    problem : Problem
        Its robot, path, time law and ``[planner.randomized]`` options (defaults filled in).
    """

    def __init__(self, problem):
        robot = problem.robot
        self.problem, self.robot = problem, robot
        n = robot.n
        model = robot.model
        if robot.m != 2 or n < 3 or any(model.joints[j].shortname() != "JointModelRZ" for j in range(1, n + 1)):
            raise ValueError("the plain search is for planar arms: revolute joints about z, task xy, n >= 3")
        if np.abs(robot.gravity(robot.mid_configuration())).max() > 1e-12:
            raise ValueError("the plain search measures J M^-1: no gravity in the task plane")
        # Link vectors in the plane: each joint's placement in the previous joint's frame, then the tool.
        self.links = [np.array(model.jointPlacements[j].translation[:2]) for j in range(1, n + 1)]
        self.links.append(np.array(model.frames[robot.frame_id].placement.translation[:2]))
        self.r = n - 2
        self._lower = np.tril_indices(n, -1)
        a, b = self.links[self.r + 1], self.links[self.r + 2]
        self.a, self.b = float(np.linalg.norm(a)), float(np.linalg.norm(b))
        self.alpha = _angle(b) - _angle(a)
        opts = {**default_options("randomized"), **problem.options("randomized")}
        self.epsilon = math.radians(opts["epsilon_deg"])
        self.eps_factor = opts["eps_factor"]
        self.i_max = int(opts["i_max"])
        self.phase1_candidates = int(opts["phase1_candidates"])
        self.candidates = int(opts["candidates"])
        self.bound_joint_steps = bool(opts["bound_joint_steps"])
        self.dtheta_max_deg = opts["dtheta_max_deg"]
        lo, hi = robot.position_limits.T
        self.lo, self.hi = lo + _MARGIN - _TOL, hi - _MARGIN + _TOL
        slo, shi = robot.sampling_range()
        self.range_lo, self.range_hi = slo[:self.r], shi[:self.r]
        mid = 0.5 * (self.range_lo + self.range_hi)  # at most one turn
        wide = self.range_hi - self.range_lo > 2.0 * math.pi + 1e-9
        self.range_lo = np.where(wide, mid - math.pi, self.range_lo)
        self.range_hi = np.where(wide, mid + math.pi, self.range_hi)
        self.step_bound: tuple[np.ndarray, np.ndarray] | None = None
        self.evaluations = 0

    def ik(self, p: np.ndarray, z: np.ndarray, elbow: int) -> np.ndarray | None:
        """The posture with the free joints at ``z`` putting the tool at ``p``, on the branch
        ``sign(det J_s) = elbow`` (closed form: law of cosines); None when out of reach."""
        cx, cy = float(self.links[0][0]), float(self.links[0][1])
        phi = 0.0
        for i in range(self.r):  # the free joints' chain: where the first solved joint sits
            phi += float(z[i])
            lx, ly = self.links[i + 1]
            cx += math.cos(phi) * lx - math.sin(phi) * ly
            cy += math.sin(phi) * lx + math.cos(phi) * ly
        dx, dy = float(p[0]) - cx, float(p[1]) - cy
        wx, wy = math.cos(phi) * dx + math.sin(phi) * dy, -math.sin(phi) * dx + math.cos(phi) * dy
        cos_beta = (wx * wx + wy * wy - self.a ** 2 - self.b ** 2) / (2.0 * self.a * self.b)
        if abs(cos_beta) > 1.0:
            return None
        # det J_s = a b sin(beta), beta the angle between the two solved links.
        qb = _wrap(elbow * math.acos(cos_beta) - self.alpha)
        (ax, ay), (bx, by) = self.links[self.r + 1], self.links[self.r + 2]
        vx, vy = ax + math.cos(qb) * bx - math.sin(qb) * by, ay + math.sin(qb) * bx + math.cos(qb) * by
        qa = _wrap(math.atan2(wy, wx) - math.atan2(vy, vx))
        return np.array([*z, qa, qb])

    def measure(self, q: np.ndarray, u_t: np.ndarray) -> tuple[float, float]:
        """``(deviation angle rad, condition number)`` of ``N = J M^-1``: the eigenvectors of the
        2 x 2 ``N N^T`` in closed form (u_max at the angle ``atan2(2 b, a - c) / 2``)."""
        robot = self.robot
        J = robot.jacobian(q)
        # M^-1 from Pinocchio's ABA-based routine (the robot's mass_matrix symmetrizes with np.triu,
        # many times the cost at n = 3); it fills the upper triangle.
        Minv = pin.computeMinverse(robot.model, robot.data, q)
        Minv[self._lower] = Minv.T[self._lower]
        X = J @ Minv
        (a, b), (_, c) = X @ X.T
        half, mean = math.hypot(0.5 * (a - c), b), 0.5 * (a + c)
        d = (0.5 * math.atan2(2.0 * b, a - c) - math.atan2(float(u_t[1]), float(u_t[0]))) % math.pi
        return min(d, math.pi - d), math.sqrt((mean + half) / (mean - half))

    def posture(self, p: np.ndarray, u_t: np.ndarray, z: np.ndarray, elbow: int) -> _Posture | None:
        """The measured posture at ``z`` on the branch, None outside the limits or the step bound."""
        self.evaluations += 1
        q = self.ik(p, z, elbow)
        if q is None or ((q < self.lo) | (q > self.hi)).any():
            return None
        if self.step_bound is not None and (np.abs(q - self.step_bound[0]) > self.step_bound[1]).any():
            return None
        return _Posture(q, *self.measure(q, u_t))

    def search(self, p: np.ndarray, u_t: np.ndarray, elbow: int, draw) -> tuple[_Posture | None, bool, int, int]:
        """Steps 1-5 at ``p``: ``(best posture, converged, trials, iterations)``; ``draw()`` gives step 1's ``z``."""
        best, trials, i = None, 0, 0
        while i < self.i_max:
            trials += 1
            center = self.posture(p, u_t, draw(), elbow)  # step 1
            if center is None:
                i += 1
                continue
            while i < self.i_max:
                i += 1
                eps = self.eps_factor * center.dev  # step 2
                trial = [center]
                for j in range(self.r):
                    for sign in (-1.0, 1.0):
                        z = center.q[:self.r].copy()
                        z[j] += sign * eps
                        cand = self.posture(p, u_t, z, elbow)
                        if cand is not None:
                            trial.append(cand)
                m = min(trial, key=lambda c: c.dev)  # step 3
                if best is None or m.dev < best.dev:
                    best = center = m
                    if m.dev < self.epsilon:  # step 4
                        return best, True, trials, i
                else:
                    break  # back to step 1
        return best, False, trials, i  # step 5

    @staticmethod
    def choose(searches: list) -> tuple | None:
        """The paper's choice: the converged search with the largest condition number (else the least deviation)."""
        done = [s for s in searches if s[1]]
        if done:
            return max(done, key=lambda s: s[0].cond)
        found = [s for s in searches if s[0] is not None]
        return min(found, key=lambda s: s[0].dev) if found else None

    def run(self, seed: int = 0) -> dict:
        """Phases 1-2 from a generator seeded with ``seed``; the postures, their figures, the search counts."""
        problem, robot = self.problem, self.robot
        rng = np.random.default_rng(int(seed))
        points = problem.path.points
        tangents = problem.path.tangent(problem.path.point_s())
        t = problem.point_times()
        # Phase 1: both elbow branches, the largest condition number among the converged.
        searches = []
        for elbow in (1, -1):
            for _ in range(self.phase1_candidates):
                s = self.search(points[0], tangents[0], elbow,
                                lambda: rng.uniform(self.range_lo, self.range_hi))
                searches.append((*s, elbow))
        first = self.choose(searches)
        if first is None:
            raise RuntimeError("phase 1 found no posture")
        chain, elbow = [first], first[4]
        vlim = robot.velocity_limits
        # Phase 2: each point's draws around the previous point's free joints, on its branch.
        for k in range(1, len(points)):
            prev = chain[-1][0].q
            dt = t[k] - t[k - 1]
            if self.dtheta_max_deg is not None:
                dmax = np.full(self.r, math.radians(self.dtheta_max_deg))
            else:
                dmax = np.where(np.isfinite(vlim[:self.r]), vlim[:self.r] * dt, math.radians(_NO_VELOCITY_LIMIT_DEG))
            self.step_bound = (prev, vlim * dt) if self.bound_joint_steps else None
            found = [(*self.search(points[k], tangents[k], elbow,
                                   lambda: prev[:self.r] + rng.uniform(-dmax, dmax)), elbow)
                     for _ in range(self.candidates)]
            best = self.choose(found)
            if best is None:
                held = self.posture(points[k], tangents[k], prev[:self.r], elbow)
                if held is None:
                    raise RuntimeError(f"phase 2 found no posture at path point {k}")
                best = (held, False, 0, 0, elbow)
            chain.append(best)
        self.step_bound = None
        return {"q": np.array([s[0].q for s in chain]), "deviation_deg": np.rad2deg([s[0].dev for s in chain]),
                "condition_number": np.array([s[0].cond for s in chain]), "converged": [s[1] for s in chain],
                "phase1_trials": first[2], "phase1_iterations": first[3],
                "phase2_trials": [s[2] for s in chain[1:]], "phase2_iterations": [s[3] for s in chain[1:]],
                "elbow": elbow}


def plain_phases_1_2(problem, seed: int = 0) -> dict:
    """:meth:`PlainPaperSearch.run` on ``problem``: ``q`` (K, n) rad, ``deviation_deg`` (K,),
    ``condition_number`` (K,), ``converged``, the chosen searches' trials and iterations."""
    return PlainPaperSearch(problem).run(seed)


def _time(call) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = call()
    return time.perf_counter() - t0, out


def bench(problem_path: Path = PAPER, repeats: int = 7, seed: int = 0) -> dict:
    """Interleaved repeats of the plain phases 1-2, the planner and ``dynshape.plan``, one warm-up each.

    Returns the times (s) per implementation, their medians and mins, the ratios to the plain
    implementation, and the agreement of the results (largest posture difference, rad; the
    figures of both).
    """
    problem = dynshape.load_problem(problem_path)
    runs = {
        "plain phases 1-2": lambda: plain_phases_1_2(problem, seed),
        "planner (phases 1-3)": lambda: plan_planner(problem, "randomized", seed=seed),
        "dynshape.plan (+ post-check)": lambda: dynshape.plan(problem, "randomized", seed=seed, check_baseline=False),
    }
    outs = {name: call() for name, call in runs.items()}  # warm-up: imports, Pinocchio data, kernels
    times: dict[str, list[float]] = {name: [] for name in runs}
    inner = "planner: its phases 1-2"  # the planner's own clock around its phases 1 and 2
    times[inner] = []
    for _ in range(repeats):
        for name, call in runs.items():
            dt, outs[name] = _time(call)
            times[name].append(dt)
        info = outs["planner (phases 1-3)"].info
        times[inner].append(info["phase1_s"] + info["phase2_s"])
    plain, planned = outs["plain phases 1-2"], outs["planner (phases 1-3)"]
    base_med = statistics.median(times["plain phases 1-2"])
    base_min = min(times["plain phases 1-2"])
    rows = {name: {"median_s": statistics.median(t), "min_s": min(t), "times_s": t,
                   "median_ratio": statistics.median(t) / base_med, "min_ratio": min(t) / base_min}
            for name, t in times.items()}
    return {
        "problem": str(problem_path), "seed": seed, "repeats": repeats, "rows": rows,
        "agreement": {
            "max_abs_q_diff_rad": float(np.abs(plain["q"] - planned.knot_q).max()),
            "plain_max_deviation_deg": float(plain["deviation_deg"].max()),
            "planner_max_deviation_deg": float(planned.max_deviation_deg),
            "plain_min_condition_number": float(plain["condition_number"].min()),
            "planner_min_condition_number": float(min(k.condition_number for k in planned.knots)),
            "same_search_counts": (plain["phase2_trials"] == planned.iterations["phase2_trials"]
                                   and plain["phase2_iterations"] == planned.iterations["phase2_iterations"]),
        },
        "planner_status": planned.message,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problem", type=Path, default=PAPER)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the numbers as JSON")
    args = ap.parse_args(argv)
    out = bench(args.problem, args.repeats, args.seed)
    print(f"{out['problem']}, seed {out['seed']}, {out['repeats']} interleaved repeats")
    print(f"{'':30s} {'median ms':>10s} {'min ms':>8s} {'x plain (median)':>17s} {'x plain (min)':>14s}")
    for name, row in out["rows"].items():
        print(f"{name:30s} {1e3 * row['median_s']:10.1f} {1e3 * row['min_s']:8.1f} "
              f"{row['median_ratio']:17.2f} {row['min_ratio']:14.2f}")
    a = out["agreement"]
    print(f"agreement: max |q_plain - q_planner| = {a['max_abs_q_diff_rad']:.2e} rad; max deviation "
          f"{a['plain_max_deviation_deg']:.3g} / {a['planner_max_deviation_deg']:.3g} deg; min condition number "
          f"{a['plain_min_condition_number']:.3g} / {a['planner_min_condition_number']:.3g}; same search counts: "
          f"{a['same_search_counts']}")
    if args.out is not None:
        tmp = args.out.with_name(args.out.name + ".tmp")
        tmp.write_text(json.dumps(out, indent=1))
        tmp.replace(args.out)  # atomically
    return 0


if __name__ == "__main__":
    sys.exit(main())
