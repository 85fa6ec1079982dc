"""Joint trajectories a robot controller reads: a CSV table, a ROS JointTrajectory, a UR script.

Every format samples the plan at a controller rate ``rate`` (Hz): rows at ``t_k = k / rate``,
``k = 0 .. ceil(duration * rate)`` (the last row at or just past the end holds the final rest
posture), positions, velocities and accelerations from the plan's interpolant and torques from
Pinocchio's RNEA.

* ``csv``: a header ``t, q1..qn, qd1..qdn, qdd1..qddn, tau1..taun`` (s, rad, rad/s, rad/s^2,
  N m), then one row per period, every number with 17 significant digits (exact doubles).
* ``jointtrajectory``: a ``trajectory_msgs/JointTrajectory`` as JSON: ``header``,
  ``joint_names`` (the URDF's), ``points`` with ``positions``, ``velocities``, ``accelerations``,
  ``effort`` and ``time_from_start`` ``{sec, nanosec}``.
* ``urscript``: for a Universal Robots arm (its six joints named as in the URDFs of
  ``ur_description``), a program that moves to the start posture with ``movej`` and then streams
  one ``servoj`` per period (``t = 1 / rate``; 125 Hz on CB3 controllers, 500 Hz on e-Series),
  joints in the controller's order (base, shoulder, elbow, wrist 1-3). It assumes the URDF's joint
  angles are the controller's (true of ``ur_description``'s URDFs).

It renders a :class:`~dynshape.trajectory.Trajectory` and nothing else, so it sits with the
trajectories, before the planners (:meth:`~dynshape.planners.result.PlanResult.export`) and the
command line (``dynshape export``) that use it.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from dynshape.cache.store import write_atomic
from dynshape.errors import DynshapeError
from dynshape.trajectory import Trajectory

__all__ = ["FORMATS", "UR_JOINTS", "controller_times", "render", "export_trajectory"]

FORMATS = ("csv", "jointtrajectory", "urscript")
UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
             "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")


def controller_times(duration: float, rate: float) -> np.ndarray:
    """Row times ``k / rate``, ``k = 0 .. ceil(duration * rate)``, s."""
    if isinstance(rate, bool) or not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise DynshapeError(f"export rate must be a positive number of Hz, got {rate!r}")
    steps = max(1, int(math.ceil(duration * rate - 1e-9)))
    return np.arange(steps + 1) / float(rate)


def _samples(traj: Trajectory, rate: float) -> tuple[np.ndarray, ...]:
    t = controller_times(traj.duration, rate)
    te = np.minimum(t, traj.duration)
    return t, traj(te, 0), traj(te, 1), traj(te, 2), traj.torques(te)


def _csv(traj: Trajectory, rate: float) -> str:
    t, q, qd, qdd, tau = _samples(traj, rate)
    n = q.shape[1]
    header = ["t"] + [f"{name}{j + 1}" for name in ("q", "qd", "qdd", "tau") for j in range(n)]
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([t, q, qd, qdd, tau]), fmt="%.17g", delimiter=",",
               header=",".join(header), comments="")
    return buf.getvalue()


def _time_msg(t: float) -> dict:
    sec, nanosec = divmod(int(round(t * 1e9)), 10 ** 9)
    return {"sec": int(sec), "nanosec": int(nanosec)}


def _joint_trajectory(traj: Trajectory, rate: float) -> str:
    t, q, qd, qdd, tau = _samples(traj, rate)
    msg = {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "joint_names": list(traj.robot.joint_names),
        "points": [{"positions": q[k].tolist(), "velocities": qd[k].tolist(), "accelerations": qdd[k].tolist(),
                    "effort": tau[k].tolist(), "time_from_start": _time_msg(float(t[k]))}
                   for k in range(t.size)],
    }
    return json.dumps(msg, indent=1) + "\n"


def _urscript(traj: Trajectory, rate: float) -> str:
    names = list(traj.robot.joint_names)
    if sorted(names) != sorted(UR_JOINTS):
        raise DynshapeError(f"urscript export needs a Universal Robots arm (joints {', '.join(UR_JOINTS)}), "
                            f"this robot has {', '.join(names)}")
    order = [names.index(j) for j in UR_JOINTS]
    t, q, _, _, _ = _samples(traj, rate)
    q = q[:, order]
    dt = 1.0 / rate

    def vec(x):
        return "[" + ", ".join(repr(float(v)) for v in x) + "]"  # shortest exact decimal

    lines = ["def dynshape_trajectory():",
             f"  # {t.size} servoj set points at {rate:g} Hz ({traj.duration:.6g} s), joints {', '.join(UR_JOINTS)}",
             f"  movej({vec(q[0])}, a=0.5, v=0.25)",
             *(f"  servoj({vec(qk)}, t={dt!r}, lookahead_time=0.03, gain=300)" for qk in q),
             "  stopj(2.0)",
             "end",
             "dynshape_trajectory()"]
    return "\n".join(lines) + "\n"


def render(traj: Trajectory, format: str, rate: float) -> str:
    """The text of ``traj`` in ``format`` (:data:`FORMATS`) sampled at ``rate`` Hz."""
    writers = {"csv": _csv, "jointtrajectory": _joint_trajectory, "urscript": _urscript}
    if format not in writers:
        raise DynshapeError(f"export format must be one of {', '.join(FORMATS)}, got {format!r}")
    return writers[format](traj, rate)


def export_trajectory(traj: Trajectory, path: str | os.PathLike, format: str, rate: float) -> Path:
    """Write ``traj`` to ``path`` in ``format`` at ``rate`` Hz (atomically); returns the path."""
    path = Path(path)
    text = render(traj, format, rate)
    if not path.parent.is_dir():
        raise DynshapeError(f"cannot write {path}: directory {path.parent} does not exist")
    write_atomic(path, text)
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)  # write_atomic's temporary file is private (0600)
    return path
