"""Robot model: a serial arm loaded with Pinocchio, with Pinocchio-backed numerics.

:class:`Robot` owns the numeric model (``pin.Model`` reduced to the chain that moves the tool
frame) and lazily builds its CasADi mirror (:mod:`dynshape.symbolic`).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError, ModelError
from dynshape.model.symbolic import SymbolicRobot, build_symbolic, joint_kinds

__all__ = ["Robot", "TASK_ROWS"]

TASK_ROWS = {"xy": [0, 1], "xyz": [0, 1, 2]}

# Continuous joints become revolute joints with this range so that q stays one angle per joint
# (Pinocchio's continuous joints use (cos, sin) with nq = 2).
_CONTINUOUS_RANGE = 2.0 * math.pi

_TIP_NAME_HINTS = ("tool", "tcp", "ee", "end_effector", "ee_link", "tool0", "flange")


def _urdf_text_without_continuous(path: Path) -> str:
    try:
        tree = ET.parse(path)
    except ET.ParseError as exc:
        raise ModelError(f"URDF '{path}' is not valid XML: {exc}") from None
    root = tree.getroot()
    if root.tag != "robot":
        raise ModelError(f"URDF '{path}' has root element <{root.tag}>, expected <robot>")
    for joint in root.iter("joint"):
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit")
            limit.set("lower", repr(-_CONTINUOUS_RANGE))
            limit.set("upper", repr(_CONTINUOUS_RANGE))
            limit.set("effort", limit.get("effort", "0"))
            limit.set("velocity", limit.get("velocity", "0"))
    return ET.tostring(root, encoding="unicode")


class Robot:
    """A serial arm, its tool frame and its task space.

    Use :meth:`from_urdf` or :meth:`from_model` to create one.

    Attributes
    ----------
    model : pinocchio.Model
        The chain from the base to the tool frame (other joints locked at their neutral value).
    name : str
    n : int
        Number of joints.
    m : int
        Task dimension (2 for ``"xy"``, 3 for ``"xyz"``).
    task : str
        ``"xy"`` or ``"xyz"``.
    frame : str
        Name of the tool frame.
    joint_names : list of str
    torque_limits : ndarray (n,)
        N m (N for prismatic joints); ``inf`` where the URDF gives none.
    position_limits : ndarray (n, 2)
        Lower and upper joint limits, rad (m).
    velocity_limits : ndarray (n,)
        rad/s (m/s); ``inf`` where the URDF gives none.
    """

    def __init__(self, model: pin.Model, frame: str, task: str, name: str = "robot"):
        if task not in TASK_ROWS:
            raise ModelError(f"task must be 'xy' or 'xyz', got {task!r}")
        self.model = model
        self.data = model.createData()
        self.name = name
        self.frame = frame
        self.frame_id = int(model.getFrameId(frame))
        self.task = task
        self.rows = TASK_ROWS[task]
        self.n = int(model.nv)
        self.m = len(self.rows)
        self.kinds = [k for k, _ in joint_kinds(model)]
        self.joint_names = [str(model.names[j]) for j in range(1, model.njoints)]

        def limit(values: np.ndarray) -> np.ndarray:
            values = np.asarray(values, dtype=float).copy()
            values[~(values > 0)] = np.inf
            return values

        self.torque_limits = limit(model.effortLimit)
        self.velocity_limits = limit(model.velocityLimit)
        lo = np.asarray(model.lowerPositionLimit, dtype=float)
        hi = np.asarray(model.upperPositionLimit, dtype=float)
        self.position_limits = np.column_stack([lo, hi])
        if self.m > self.n:
            raise ModelError(f"robot '{name}' has {self.n} joints, fewer than the task dimension {self.m}")
        self._check_inertia()

    # --- construction --------------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, path: str | os.PathLike, frame: str | None = None, task: str | None = None) -> "Robot":
        """Load a serial arm from a URDF file.

        Parameters
        ----------
        path : path-like
            URDF file. Continuous joints are read as revolute joints on [-2 pi, 2 pi].
        frame : str, optional
            Tool frame (a link or fixed-joint frame); defaults to the tip of the chain.
        task : {"xy", "xyz"}, optional
            Defaults to ``"xy"`` when every joint axis is parallel to world z, else ``"xyz"``.
        """
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"URDF file not found: {path}")
        text = _urdf_text_without_continuous(path)
        try:
            model = pin.buildModelFromXML(text)
        except Exception as exc:  # Pinocchio raises bare RuntimeErrors on bad URDFs.
            raise ModelError(f"Pinocchio cannot load URDF '{path}': {str(exc).splitlines()[0]}") from None
        return cls.from_model(model, frame=frame, task=task, name=model.name or path.stem)

    @classmethod
    def from_model(cls, model: pin.Model, frame: str | None = None, task: str | None = None,
                   name: str | None = None) -> "Robot":
        """Wrap a ``pin.Model``; joints that do not move ``frame`` are locked at neutral."""
        if frame is None:
            frame = _default_tip(model)
        if not model.existFrame(frame):
            names = [f.name for f in model.frames][1:]
            raise ModelError(f"frame '{frame}' not in the model (frames: {', '.join(names)})")
        model = _reduce_to_chain(model, frame)
        if task is None:
            task = "xy" if _all_axes_parallel_to_z(model) else "xyz"
        return cls(model, frame, task, name=name or model.name or "robot")

    def _check_inertia(self) -> None:
        q = self.mid_configuration()
        M = self.mass_matrix(q)
        eig = np.linalg.eigvalsh(M)
        if not eig[0] > 1e-12 * max(1.0, eig[-1]):
            diag = np.diag(M)
            j = int(np.argmin(diag))
            raise ModelError(
                f"mass matrix of '{self.name}' is singular: joint '{self.joint_names[j]}' moves no "
                "inertia (check the <inertial> elements of the links after it)"
            )

    def mid_configuration(self) -> np.ndarray:
        """Midpoint of the (finite) joint limits, zero where a limit is infinite, rad (n,)."""
        lo, hi = self.position_limits.T
        mid = 0.5 * (lo + hi)
        return np.where(np.isfinite(mid), mid, 0.0)

    @cached_property
    def symbolic(self) -> SymbolicRobot:
        """The CasADi mirror (built on first access, then cached)."""
        return build_symbolic(self.model, self.frame_id, self.rows)

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, task={self.task!r}, frame={self.frame!r})"

    # --- numerics -------------------------------------------------------------------------------
    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.n,):
            raise DynshapeError(f"expected {self.n} joint values for robot '{self.name}', got {q.size}")
        return q

    def position(self, q) -> np.ndarray:
        """Tool position in the task coordinates, m, shape (m,)."""
        q = self._q(q)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacement(self.model, self.data, self.frame_id)
        return self.data.oMf[self.frame_id].translation[self.rows].copy()

    def jacobian(self, q) -> np.ndarray:
        """Tool position Jacobian ``dp/dq``, shape (m, n)."""
        q = self._q(q)
        J = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return J[self.rows, :].copy()

    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space inertia matrix ``M(q)``, shape (n, n)."""
        M = pin.crba(self.model, self.data, self._q(q))
        # CRBA fills the upper triangle only.
        return np.triu(M) + np.triu(M, 1).T

    def gravity(self, q) -> np.ndarray:
        """Generalized gravity ``g(q)``, N m, shape (n,)."""
        return pin.computeGeneralizedGravity(self.model, self.data, self._q(q)).copy()

    def gravity_derivative(self, q) -> np.ndarray:
        """``G = dg/dq``, shape (n, n)."""
        return np.array(pin.computeGeneralizedGravityDerivatives(self.model, self.data, self._q(q)))

    def inverse_dynamics(self, q, v, a) -> np.ndarray:
        """``tau = M a + h(q, v) + g(q)``, N m, shape (n,)."""
        return pin.rnea(self.model, self.data, self._q(q), self._q(v), self._q(a)).copy()

    def forward_dynamics(self, q, v, tau) -> np.ndarray:
        """Joint accelerations for torques ``tau``, shape (n,)."""
        return pin.aba(self.model, self.data, self._q(q), self._q(v), self._q(tau)).copy()


def _default_tip(model: pin.Model) -> str:
    """The unique leaf frame of the model's frame tree (or one named like a tool)."""
    parents = {int(f.parentFrame) for f in model.frames}
    leaves = [f.name for i, f in enumerate(model.frames) if i > 0 and i not in parents
              and f.type in (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME)]
    # A body frame and the fixed joint that creates it are both leaves only when the joint is
    # the last element: keep the deepest joint's frames.
    if not leaves:
        raise ModelError("the model has no frames to use as a tool; pass frame=")
    depth = {}
    for f in model.frames:
        j, d = int(f.parentJoint), 0
        while j > 0:
            j, d = int(model.parents[j]), d + 1
        depth[f.name] = d
    deepest = max(depth[name] for name in leaves)
    tips = [name for name in leaves if depth[name] == deepest]
    if len(tips) == 1:
        return tips[0]
    for hint in _TIP_NAME_HINTS:
        if hint in tips:
            return hint
    chains = {int(model.frames[model.getFrameId(t)].parentJoint) for t in tips}
    if len(chains) == 1:
        return tips[-1]
    raise ModelError(f"the model has several chain tips ({', '.join(tips)}); pass frame=")


def _reduce_to_chain(model: pin.Model, frame: str) -> pin.Model:
    j = int(model.frames[model.getFrameId(frame)].parentJoint)
    keep = set()
    while j > 0:
        keep.add(j)
        j = int(model.parents[j])
    lock = [jid for jid in range(1, model.njoints) if jid not in keep]
    if not lock:
        return model
    return pin.buildReducedModel(model, lock, pin.neutral(model))


def _all_axes_parallel_to_z(model: pin.Model) -> bool:
    data = model.createData()
    q0 = pin.neutral(model)
    pin.forwardKinematics(model, data, q0)
    for jid, (kind, axis) in enumerate(joint_kinds(model), start=1):
        if kind != "R":
            return False
        world_axis = data.oMi[jid].rotation @ axis
        if np.linalg.norm(np.cross(world_axis, [0.0, 0.0, 1.0])) > 1e-9:
            return False
    return True
