"""``dynshape sensitivity``: the measure at a posture, or the self-motion report at a tool point."""

from __future__ import annotations

import argparse

import numpy as np

from dynshape.cli.common import figure_path, load, sibling, vec
from dynshape.errors import DynshapeError
from dynshape.task import Problem, default_problem_path

NAME = "sensitivity"
HELP = "Print the sensitivity measure at a posture, or the self-motion report at a tool point."


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--problem", metavar="TOML", help="problem file (default: the paper's arm and path, "
                   f"{default_problem_path().name})")
    p.add_argument("--q", nargs="+", type=float, metavar="Q",
                   help="posture, one value per joint (deg unless --rad; prismatic joints in m)")
    unit = p.add_mutually_exclusive_group()
    unit.add_argument("--deg", dest="rad", action="store_false", help="--q in degrees (default)")
    unit.add_argument("--rad", dest="rad", action="store_true", help="--q in radians")
    p.set_defaults(rad=False)
    p.add_argument("--point", nargs="+", type=float, metavar="X",
                   help="tool point of the self-motion report (default: the path start), m")
    p.add_argument("--samples", type=int, default=720,
                   help="tool-link angles per elbow branch in the self-motion sweep (default 720)")
    p.add_argument("--out", metavar="PNG", help="write the arm figure (Fig. 3a style) to PNG")
    p.add_argument("--sweep", action="store_true",
                   help="with --out, also write the self-motion sweep (Fig. 5 style) to PNG-sweep.png")


def _q_from_args(args: argparse.Namespace, problem: Problem) -> np.ndarray:
    robot = problem.robot
    values = np.asarray(args.q, float)
    if values.size != robot.n:
        raise DynshapeError(f"--q has {values.size} values but robot '{robot.name}' has {robot.n} joints "
                            f"({', '.join(robot.joint_names)})")
    if not np.all(np.isfinite(values)):
        raise DynshapeError("--q values must be finite numbers")
    if args.rad:
        return values
    rev = np.array(robot.kinds) == "R"
    return np.where(rev, np.deg2rad(values), values)


def run(args: argparse.Namespace) -> int:
    from dynshape.model.planar import supports_self_motion

    problem = load(args.problem)
    robot = problem.robot
    out = figure_path(args.out) if args.out else None
    if args.sweep and out is None:
        raise DynshapeError("--sweep writes a figure: give --out PNG as well")
    if args.sweep and not supports_self_motion(robot):
        raise DynshapeError(f"--sweep needs a planar 3R arm; robot '{robot.name}' has {robot.n} joints "
                            f"and task '{robot.task}'")
    print(f"problem: {problem.name} ({problem.source})")
    print(f"robot: {robot.name}, {robot.n} joints ({', '.join(robot.joint_names)}), task {robot.task}, "
          f"tool frame '{robot.frame}'")
    if args.q is not None:
        q = _q_from_args(args, problem)
        point = robot.position(q)
        _print_posture(problem, q)
    else:
        point = _point_from_args(args, problem)
        q = _self_motion_report(problem, point, args.samples)
    if out is not None:
        from dynshape.output import plot  # matplotlib only when a figure is asked for
        from dynshape.output.files import save_figure

        out.parent.mkdir(parents=True, exist_ok=True)
        save_figure(plot.arm(robot, q, path=problem.path), out)
        print(f"wrote {out}")
        if args.sweep:
            s, _ = problem.path.project(point[None, :])
            sweep = sibling(out, "sweep")
            save_figure(plot.self_motion_sweep(robot, point, direction=problem.path.tangent(s[0]),
                                               samples=args.samples), sweep)
            print(f"wrote {sweep}")
    return 0


def _point_from_args(args: argparse.Namespace, problem: Problem) -> np.ndarray:
    if args.point is None:
        return problem.path.start
    point = np.asarray(args.point, float)
    if point.size != problem.robot.m:
        raise DynshapeError(f"--point has {point.size} coordinates but the task '{problem.robot.task}' "
                            f"has {problem.robot.m}")
    return point


def _print_posture(problem: Problem, q: np.ndarray) -> None:
    from dynshape.measure.numeric import normal_basis, sensitivity

    robot = problem.robot
    sens = sensitivity(robot, q)
    p = robot.position(q)
    s, dist = problem.path.project(p[None, :])
    t = problem.path.tangent(s[0])
    print(f"posture q: {vec(np.rad2deg(q), '.2f')} deg")
    print(f"tool position: {vec(p)} m (closest path point at s = {s[0]:.4f} m, {dist[0] * 1e3:.2f} mm away)")
    print(f"singular values: {', '.join(f'{v:.6g}' for v in sens.singular_values)}")
    print(f"u_max: {vec(sens.u_max)}")
    print(f"u_min: {vec(sens.u_min)}")
    print(f"condition number: {sens.condition_number:.2f}")
    print(f"path direction u_t: {vec(t)}")
    print(f"deviation of u_max from the path direction: {np.rad2deg(sens.deviation_angle(t)):.3f} deg")
    across = float(np.linalg.norm(normal_basis(t).T @ sens.N))
    print(f"across-path gain |n^T N|: {across:.6g}")


def _self_motion_report(problem: Problem, point: np.ndarray, samples: int) -> np.ndarray:
    """Print the self-motion summary at ``point``; return the posture to draw (best aligned)."""
    from dynshape.measure.selfmotion import self_motion
    from dynshape.model.planar import supports_self_motion

    robot = problem.robot
    s, dist = problem.path.project(point[None, :])
    t = problem.path.tangent(s[0])
    if not supports_self_motion(robot):
        from dynshape.model.ik import closest_ik

        res = closest_ik(robot, point, robot.mid_configuration())
        if not res.success:
            raise DynshapeError(f"no posture of robot '{robot.name}' reaches {vec(point)} m: {res.message}")
        print(f"self-motion sweep needs a planar 3R arm; posture closest to the mid configuration "
              f"reaching {vec(point)} m:")
        _print_posture(problem, res.q)
        return res.q
    sm = self_motion(robot, point, samples=samples, direction=t)
    best = self_motion(robot, point, samples=samples, direction=t, refine=True)
    print(f"self-motion at {vec(point)} m (path direction {vec(t)}): {len(sm)} of {2 * samples} "
          f"sampled postures inside the joint limits")
    print(f"  condition number over the self-motion: {sm.condition_number.min():.2f} .. "
          f"{sm.condition_number.max():.2f}")
    print(f"  deviation of u_max from the path: {np.nanmin(sm.deviation_deg):.3f} .. "
          f"{np.nanmax(sm.deviation_deg):.3f} deg (sampled)")
    print(f"  across-path gain |n^T N|: min {np.nanmin(sm.across_gain):.4g}, median "
          f"{np.nanmedian(sm.across_gain):.4g}")
    print("best aligned postures (local minima of the deviation, refined; aligned by c first):")
    header = f"  {'q [deg]':<28} {'dev [deg]':>10} {'c':>7} {'|n^T N|':>9} {'branch':>6}"
    print(header)
    for i in range(len(best)):
        print(f"  {vec(np.rad2deg(best.q[i]), '.2f'):<28} {best.deviation_deg[i]:>10.2g} "
              f"{best.condition_number[i]:>7.2f} {best.across_gain[i]:>9.4g} {int(best.branch[i]):>+6d}")
    pick = 0  # refined postures are ranked: the aligned one with the largest c first
    j = int(np.nanargmin(sm.across_gain))
    label = "aligned, largest c" if best.deviation_deg[pick] < 1e-3 else "none aligned: least deviation"
    print(f"paper's choice ({label}): {vec(np.rad2deg(best.q[pick]), '.2f')} deg, "
          f"c = {best.condition_number[pick]:.2f}")
    print(f"lowest across-path gain (sampled): {vec(np.rad2deg(sm.q[j]), '.2f')} deg, "
          f"|n^T N| = {sm.across_gain[j]:.4g}, deviation {sm.deviation_deg[j]:.2f} deg, "
          f"c = {sm.condition_number[j]:.2f}")
    return best.q[pick]
