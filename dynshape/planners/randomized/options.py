"""The randomized planner's options: defaults filled in, the robot-dependent ones checked and resolved."""

from __future__ import annotations

import numpy as np

from dynshape.errors import ProblemError
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot
from dynshape.model.task_space import task_rows
from dynshape.task.options import check_options, default_options

__all__ = ["resolve_options", "LIMIT_MARGIN"]

#: rad inside the position limits the searches keep to: the cubic through knots at a limit
#: (Panda's joint 6 at -1 deg) overshoots them by up to a degree. The planar tasks' postures never
#: come near it.
LIMIT_MARGIN = float(np.deg2rad(1.0))


def resolve_options(robot: Robot, options: dict, orientation: Orientation | None = None) -> dict:
    """The options with defaults filled in and the robot-dependent ones resolved (rad, indices)."""
    opts = {**default_options("randomized"), **check_options("randomized", options)}
    out = {k: opts[k] for k in ("epsilon_deg", "eps_factor", "i_max", "phase1_candidates", "candidates",
                                "bound_joint_steps")}
    free = opts["free_joints"]
    rows = task_rows(robot, orientation)
    r = robot.n - rows
    if r <= 0:
        held = f" + 2 for the tool {orientation.axis} axis held by [orientation]" if orientation else ""
        raise ProblemError(f"planner randomized needs a redundant arm: robot '{robot.name}' has {robot.n} joints and "
                           f"the task {rows} equations ({robot.m} position{held}), so no joint is left free "
                           f"(planner.randomized.free_joints)")
    if free is not None:
        if not isinstance(free, (list, tuple)):
            raise ProblemError(f"planner.randomized.free_joints must be a list of joint indices or names, got {free!r}")
        idx = []
        for j in free:
            if isinstance(j, str):
                if j not in robot.joint_names:
                    raise ProblemError(f"planner.randomized.free_joints: no joint named {j!r} "
                                       f"(joints: {', '.join(robot.joint_names)})")
                idx.append(robot.joint_names.index(j))
            elif isinstance(j, (int, np.integer)) and not isinstance(j, bool) and 0 <= j < robot.n:
                idx.append(int(j))
            else:
                raise ProblemError(f"planner.randomized.free_joints: {j!r} is not a joint index "
                                   f"0..{robot.n - 1} or name")
        if len(set(idx)) != len(idx) or len(idx) != r:
            held = " - 2 (held tool axis)" if orientation else ""
            raise ProblemError(f"planner.randomized.free_joints must name {r} distinct joints (n - m{held} "
                               f"for robot '{robot.name}'), got {free!r}")
        free = sorted(idx)
    out["free_joints"] = free  # None: chosen by plan_randomized (it needs the path)

    rng_opt = opts["global_range_deg"]
    if rng_opt is None:
        ranges = None  # the free joints' limits, at most one turn: once they are known
    else:
        if not isinstance(rng_opt, (list, tuple)):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] or one [lo, hi] per free "
                               f"joint, got {rng_opt!r}")
        arr = rng_opt
        if len(arr) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in arr):
            arr = [arr] * r
        try:
            ranges = np.deg2rad(np.array(arr, dtype=float))
        except (TypeError, ValueError):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] or one [lo, hi] per free "
                               f"joint, got {rng_opt!r}") from None
        if ranges.shape != (r, 2) or not np.all(np.isfinite(ranges)) or np.any(ranges[:, 1] <= ranges[:, 0]):
            raise ProblemError(f"planner.randomized.global_range_deg must be [lo, hi] (lo < hi) or {r} such "
                               f"pairs, got {rng_opt!r}")
    out["global_range"] = ranges
    out["dtheta_max_deg"] = opts["dtheta_max_deg"]
    return out
