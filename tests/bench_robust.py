"""Benchmark: the robust objective against the quintic and the covariance plan (and open loop against
the paper's criterion), on the project's Monte Carlo with friction drawn.

Per cell and plan: the Monte Carlo's across RMS (``--trials``, seed 0: the same draws for every
plan), ds.predict's across RMS and its parts, the post-check, the solve's iterations and time, and
the quasi-static friction estimate (rss over joints of the across part of ``J (Kp + G)^-1 tau_f``,
each joint's coefficient counted separately, per unit coefficient; mean over the path points) on
the plan and at the best posture of the self-motion at each point (the lower bound the issue
names). Prints a table and writes JSON.

The robust solve runs twice from the same start (the covariance plan; open loop the paper's),
in the same process, one after the other: ``nlp:robust`` as :func:`dynshape.plan` runs it (the
structured derivatives: the Gauss-Newton matrix of the robust term, exact constraint Hessians)
and ``robust:auto`` (``derivatives="auto"``: CasADi's exact Hessian of the whole program, and on
6-7 joint arms Ipopt's limited-memory approximation, at most ``--before-iter`` iterations). Open
loop the robust plan is also solved without a start from another plan (``robust:cold``: the
program's own roadmap start, ``--starts`` guesses).

Cells not tuned on (``--cells`` names from :data:`UNSEEN`): shipped cells with friction ranges
no setting was chosen for, added before any plan of them was made. ``--mujoco`` also tracks every
plan in MuJoCo (:func:`dynshape.validate`, the same draws).

    python tests/bench_robust.py [--cells paper_3r_friction,...] [--trials 200] [--mujoco] [--out bench_robust.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import dynshape as ds
from dynshape.errors import ProblemError
from dynshape.evaluate.check import post_check
from dynshape.measure.numeric import normal_basis
from dynshape.planners.nlp.costs import robust_parts, time_weights
from dynshape.planners.nlp.guess import sample_postures
from dynshape.planners.nlp.program import NLPPlanner
from dynshape.planners.nlp.transcription import Transcription
from dynshape.task.loader import problem_from_dict, read_toml

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
CELLS = ("paper_3r_friction", "ur5_seam_friction", "panda_seam_friction", "paper_3r_small_noise")
# Not tuned on: a shipped cell (with its obstacles) and friction ranges of their own.
UNSEEN = {
    "ur5_arc_friction_unseen": ("ur5_arc", {"viscous": [0.0, 0.3], "coulomb": [0.0, 1.5]}),
    "panda_arc_friction_unseen": ("panda_arc", {"viscous": [0.0, 0.3], "coulomb": [0.0, 0.6]}),
}


def load_cell(name: str):
    """A shipped problem file, or an :data:`UNSEEN` cell built from one."""
    if name not in UNSEEN:
        return ds.load_problem(PROBLEMS / f"{name}.toml")
    base, friction = UNSEEN[name]
    data = read_toml(PROBLEMS / f"{base}.toml", "problem file", ProblemError)
    data["name"] = name
    data.setdefault("disturbance", {})["friction"] = dict(friction)
    data["disturbance"]["trials"] = 200
    nlp = data.setdefault("planner", {}).setdefault("nlp", {})
    nlp.pop("objective", None)  # with friction the default objective is robust
    nlp["starts"] = 1  # one robust solve (the base cell's further starts would each be one)
    # The base file is the source: ds.validate finds the planning URDF through it.
    return problem_from_dict(data, base_dir=PROBLEMS, source=PROBLEMS / f"{base}.toml")


def quasi_static(problem, q: np.ndarray, qd: np.ndarray, tangent: np.ndarray) -> tuple[float, float, float]:
    """Across error per unit viscous / Coulomb coefficient at posture ``q`` moving at ``qd``, m
    (rss over joints of ``|Nb^T J (Kp + G)^-1 e_j tau_j|``), and the cell's friction mean square
    there (the draws' mean error squared plus their variance's), m^2."""
    robot = problem.robot
    law = problem.tracking.law(robot)
    J = np.asarray(robot.symbolic.jacobian(q))
    G = np.asarray(robot.symbolic.gravity_derivative(q))
    C = np.linalg.solve(np.diag(law.kp) + G, np.eye(robot.n))
    across = normal_basis(tangent).T @ J @ C  # (m - 1, n): across error per unit joint torque
    per = np.linalg.norm(across, axis=0)
    fr = problem.disturbance.friction
    (vlo, vhi), (clo, chi) = fr.viscous.T, fr.coulomb.T
    bias = across @ (-0.5 * (vlo + vhi) * qd - 0.5 * (clo + chi) * np.sign(qd))
    spread = np.sum(per ** 2 * ((vhi - vlo) ** 2 / 12.0 * qd ** 2 + (chi - clo) ** 2 / 12.0))
    return float(np.linalg.norm(per * np.abs(qd))), float(np.linalg.norm(per)), float(bias @ bias + spread)


def friction_estimates(problem, traj, samples: int = 256) -> dict:
    """The quasi-static estimate on the plan and its per-point minimum over the self-motion."""
    robot = problem.robot
    times = problem.point_times()
    tangents = problem.path.tangent(problem.path.point_s())
    v_des = problem.time_law.velocity(times)
    plan_v, plan_c, best_v, best_c, plan_ms, best_ms = [], [], [], [], [], []
    postures = sample_postures(robot, problem.path.points, samples, np.random.default_rng(0), problem.orientation,
                               freeze=robot.m == 3)
    for j, t in enumerate(times):
        v, c, ms = quasi_static(problem, traj(np.array([t]), 0)[0], traj(np.array([t]), 1)[0], tangents[j])
        plan_v.append(v), plan_c.append(c), plan_ms.append(ms)
        bv, bc, bms = np.inf, np.inf, np.inf
        for q in postures[j]:
            J = np.asarray(robot.symbolic.jacobian(q))
            qd = np.linalg.pinv(J) @ v_des[j]  # no self-motion velocity
            vv, cc, mm = quasi_static(problem, q, qd, tangents[j])
            bv, bc, bms = min(bv, vv), min(bc, cc), min(bms, mm)
        best_v.append(bv), best_c.append(bc), best_ms.append(bms)
    return {"viscous_plan_mm": 1e3 * float(np.mean(plan_v)), "coulomb_plan_mm": 1e3 * float(np.mean(plan_c)),
            "viscous_best_mm": 1e3 * float(np.mean(best_v)), "coulomb_best_mm": 1e3 * float(np.mean(best_c)),
            # The cell's friction error, quasi-static, RMS over the path points: on the plan and the
            # per-point minimum over the self-motion (the bound; an estimate, not a strict one).
            "friction_plan_mm": 1e3 * float(np.sqrt(np.mean(plan_ms))),
            "friction_bound_mm": 1e3 * float(np.sqrt(np.mean(best_ms)))}


def propagated_rms(problem, traj, substeps: int = 16) -> float:
    """The robust objective's measure (kinematic bias) of ``traj`` on the program's knot grid with
    ``substeps`` steps per segment (fine: the measure the refinement converges to), m."""
    tr = Transcription(problem, None, "mx")
    parts = robust_parts(problem, traj, tr.t, substeps=substeps)
    return float(np.sqrt(max(float(parts.sum(axis=0) @ time_weights(tr.t)), 0.0)))


def _solve(problem, label, second, max_iter, before_iter, starts):
    """One plan of the cell: ``(result, passed, wall s)``."""
    t0 = time.perf_counter()
    if label == "quintic":
        res = ds.plan(problem, "quintic")
    elif label == "robust:auto":
        planner = NLPPlanner(problem, objective="robust", derivatives="auto", max_iter=before_iter, cache=False)
        res = planner.solve(initial=second)
    elif label == "robust:cold":
        res = ds.plan(problem, "nlp", objective="robust", max_iter=max_iter, starts=starts, check_baseline=False)
    elif label == "nlp:robust":
        res = ds.plan(problem, "nlp", objective="robust", initial=second, max_iter=max_iter, check_baseline=False)
    else:
        objective = label.split(":")[1]
        opts = {"alignment": "penalty"} if objective == "paper" else {}
        res = ds.plan(problem, "nlp", objective=objective, check_baseline=False, **opts)
    wall = time.perf_counter() - t0
    if res.trajectory is None:
        return res, None, wall
    check = res.check if getattr(res, "check", None) is not None else post_check(problem, res)
    return res, bool(check.passed), wall


def run_cell(name: str, trials: int, max_iter: int, before_iter: int, starts: int, before: bool,
             mujoco: bool = False) -> list[dict]:
    problem = load_cell(name)
    closed = problem.tracking.closed_loop
    second_label = "nlp:covariance" if closed else "nlp:paper"
    labels = ["quintic", second_label, "nlp:robust"] + (["robust:auto"] if before else [])
    if not closed:
        labels.append("robust:cold")
    rows, second = [], None
    for label in labels:
        res, passed, wall = _solve(problem, label, second, max_iter, before_iter, starts)
        if label == second_label:
            second = res
        iters = getattr(res, "solver_iterations", 0) or 0
        row = {"cell": name, "plan": label, "status": str(res.message), "plan_s": wall, "iterations": iters,
               "check": passed, "ipopt": (res.info or {}).get("ipopt_status", "") if hasattr(res, "info") else ""}
        if res.trajectory is None:
            rows.append(row)
            continue
        pred = ds.predict(problem, res.trajectory)
        sim = ds.simulate(problem, res.trajectory, trials=trials, seed=0)
        row.update(mc_mm=1e3 * sim.across_rms_m, pred_mm=1e3 * pred.across_rms_m,
                   pred_over_mc=pred.across_rms_m / sim.across_rms_m,
                   robust_mm=1e3 * propagated_rms(problem, res.trajectory),
                   parts_mm={k: 1e3 * v for k, v in (pred.parts_rms_m() or {"noise": pred.across_rms_m}).items()},
                   substeps=(res.info or {}).get("robust_substeps"))
        if mujoco:
            row["mujoco_mm"] = 1e3 * ds.validate(problem, res.trajectory, trials=trials, seed=0).across_rms_m
        if problem.disturbance.friction is not None:
            row.update(friction_estimates(problem, res.trajectory))
        rows.append(row)
        print(f"  {name} {label}: {row.get('mc_mm', float('nan')):.4f} mm MC, {iters} it, {wall:.1f} s, "
              f"check {passed}", file=sys.stderr, flush=True)
    base = {r["plan"]: r.get("mc_mm") for r in rows}
    for r in rows:
        if r.get("mc_mm") is not None:
            r["vs_quintic"] = r["mc_mm"] / base["quintic"]
            r["vs_second"] = r["mc_mm"] / base[second_label]
            r["robust_over_mc"] = r["robust_mm"] / r["mc_mm"]
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", default=",".join(CELLS))
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--out", default="bench_robust.json")
    ap.add_argument("--max-iter", type=int, default=1000, help="Ipopt iterations of the robust solve")
    ap.add_argument("--before-iter", type=int, default=300, help="Ipopt iterations of the robust:auto solve")
    ap.add_argument("--starts", type=int, default=3, help="initial guesses of the open loop's robust:cold solve")
    ap.add_argument("--no-before", action="store_true", help="skip the robust:auto solve")
    ap.add_argument("--mujoco", action="store_true", help="also track every plan in MuJoCo (ds.validate)")
    args = ap.parse_args(argv)
    rows = []
    for cell in args.cells.split(","):
        rows += run_cell(cell, args.trials, args.max_iter, args.before_iter, args.starts, not args.no_before,
                         args.mujoco)
    head = (f"{'cell':22s} {'plan':15s} {'MC mm':>9s} {'MuJoCo':>9s} {'pred/MC':>7s} {'rob/MC':>6s} {'/quint':>6s} {'/2nd':>6s} {'check':>5s} "
            f"{'it':>5s} {'s':>6s}  parts (mm)  quasi-static visc/coul plan|best (mm/unit); cell's friction plan|bound")
    print(head)
    for r in rows:
        parts = " ".join(f"{k[:6]}={v:.3g}" for k, v in r.get("parts_mm", {}).items() if abs(v) > 0)
        qs = (f"{r['viscous_plan_mm']:.2f}/{r['coulomb_plan_mm']:.2f}|{r['viscous_best_mm']:.2f}/"
              f"{r['coulomb_best_mm']:.2f}; cell {r['friction_plan_mm']:.2f}|{r['friction_bound_mm']:.2f} mm"
              if "viscous_plan_mm" in r else "")
        print(f"{r['cell']:22s} {r['plan']:15s} {r.get('mc_mm', float('nan')):9.4f} {r.get('mujoco_mm', float('nan')):9.4f} "
              f"{r.get('pred_over_mc', float('nan')):7.3f} "
              f"{r.get('robust_over_mc', float('nan')):6.3f} "
              f"{r.get('vs_quintic', float('nan')):6.3f} {r.get('vs_second', float('nan')):6.3f} {str(r['check'])[:5]:>5s} "
              f"{r['iterations']:5d} {r['plan_s']:6.1f}  {parts}  {qs}")
    out = Path(args.out)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps({"trials": args.trials, "before_iter": args.before_iter, "rows": rows}, indent=1,
                              default=str))
    tmp.replace(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
