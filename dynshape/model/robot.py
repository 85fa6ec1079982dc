"""Robot model: a serial arm loaded with Pinocchio, with Pinocchio-backed numerics.

:class:`Robot` owns the numeric model (``pin.Model`` reduced to the chain that moves the tool
frame) and lazily builds its CasADi mirror (:mod:`dynshape.model.casadi_robot`).

Model/Data split (as in Pinocchio and crocoddyl): a ``Robot`` is immutable after construction
(limits are read-only arrays; :meth:`Robot.with_limits` makes a new robot), and the scratch space
of Pinocchio's algorithms, ``pin.Data``, is per thread (:attr:`Robot.data`), so one robot can be
used from several threads at once. :attr:`Robot.fingerprint` is a digest of everything that
defines the robot's numbers; caches key on it, never on the object.
"""

from __future__ import annotations

import os
import threading
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

from dynshape.cache import content_key
from dynshape.errors import DynshapeError, ModelError
from dynshape.model.casadi_robot import SymbolicRobot, build_symbolic, joint_kinds
from dynshape.model.urdf import all_axes_parallel_to_z, default_tip, load_urdf_model, reduce_to_chain

__all__ = ["Robot", "TASK_ROWS"]

TASK_ROWS = {"xy": [0, 1], "xyz": [0, 1, 2]}

# Sampling range of a joint without position limits: one turn for revolute joints, +-1 m for
# prismatic ones (planners draw random postures there).
_FREE_REVOLUTE = np.pi
_FREE_PRISMATIC = 1.0


def _positive_or_inf(values) -> np.ndarray:
    values = np.array(values, dtype=float)
    values[~(values > 0)] = np.inf
    return values


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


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
    kinds : list of str
        ``"R"`` (revolute) or ``"P"`` (prismatic) per joint.
    torque_limits : ndarray (n,)
        N m (N for prismatic joints); ``inf`` where the URDF gives none. Read-only.
    position_limits : ndarray (n, 2)
        Lower and upper joint limits, rad (m). Read-only.
    velocity_limits : ndarray (n,)
        rad/s (m/s); ``inf`` where the URDF gives none. Read-only.
    """

    def __init__(self, model: pin.Model, frame: str, task: str, name: str = "robot",
                 torque_limits=None, velocity_limits=None, position_limits=None):
        if task not in TASK_ROWS:
            raise ModelError(f"task must be 'xy' or 'xyz', got {task!r}")
        self.model = model
        self._local = threading.local()
        self._memo: dict = {}
        self._memo_lock = threading.RLock()
        self.name = name
        self.frame = frame
        self.frame_id = int(model.getFrameId(frame))
        self.task = task
        self.rows = TASK_ROWS[task]
        self.n = int(model.nv)
        self.m = len(self.rows)
        self.kinds = [k for k, _ in joint_kinds(model)]
        self.joint_names = [str(model.names[j]) for j in range(1, model.njoints)]
        tau = model.effortLimit if torque_limits is None else torque_limits
        vel = model.velocityLimit if velocity_limits is None else velocity_limits
        self._torque_limits = _readonly(_positive_or_inf(tau))
        self._velocity_limits = _readonly(_positive_or_inf(vel))
        if self._torque_limits.shape != (self.n,) or self._velocity_limits.shape != (self.n,):
            raise ModelError(f"robot '{name}': limits need {self.n} values, one per joint")
        pos = (np.column_stack([model.lowerPositionLimit, model.upperPositionLimit]) if position_limits is None
               else position_limits)
        self._position_limits = _readonly(pos)
        if self._position_limits.shape != (self.n, 2) or np.any(self._position_limits[:, 0] > self._position_limits[:, 1]):
            raise ModelError(f"robot '{name}': position limits need {self.n} pairs (lower <= upper)")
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
        model = load_urdf_model(Path(path))
        return cls.from_model(model, frame=frame, task=task, name=model.name)

    @classmethod
    def from_model(cls, model: pin.Model, frame: str | None = None, task: str | None = None,
                   name: str | None = None) -> "Robot":
        """Wrap a ``pin.Model``; joints that do not move ``frame`` are locked at neutral."""
        if frame is None:
            frame = default_tip(model)
        if not model.existFrame(frame):
            names = [f.name for f in model.frames][1:]
            raise ModelError(f"frame '{frame}' not in the model (frames: {', '.join(names)})")
        model = reduce_to_chain(model, frame)
        if task is None:
            task = "xy" if all_axes_parallel_to_z(model) else "xyz"
        return cls(model, frame, task, name=name or model.name or "robot")

    @property
    def torque_limits(self) -> np.ndarray:
        """N m (N for prismatic joints), (n,); ``inf`` where the URDF gives none. Read-only."""
        return self._torque_limits

    @property
    def velocity_limits(self) -> np.ndarray:
        """rad/s (m/s), (n,); ``inf`` where the URDF gives none. Read-only."""
        return self._velocity_limits

    @property
    def position_limits(self) -> np.ndarray:
        """Lower and upper joint limits, rad (m), (n, 2). Read-only."""
        return self._position_limits

    def with_tool(self, offset=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0), frame: str | None = None,
                  name: str = "tcp") -> "Robot":
        """A new robot whose tool point is a tool centre point (TCP) fixed to ``frame``.

        Parameters
        ----------
        offset : (3,)
            TCP position in ``frame``, m.
        rpy_deg : (3,)
            TCP axes relative to ``frame``: roll, pitch, yaw about x, y, z, deg (the URDF
            convention, ``R = Rz(yaw) Ry(pitch) Rx(roll)``).
        frame : str, optional
            The frame the tool is mounted on (default: this robot's tool frame); it must be on
            the chain this robot models.
        name : str
            Name of the new frame (added to the model as an operational frame).

        As a robot controller's TCP: the point that follows the path, and the axes an
        orientation constraint applies to. Kinematics, Jacobians, the CasADi mirror and the
        measures all use it.
        """
        model = pin.Model(self.model)
        base = self.frame if frame is None else frame
        if not model.existFrame(base):
            raise ModelError(f"tool frame '{base}' is not on the chain of robot '{self.name}'")
        fid = int(model.getFrameId(base))
        parent = model.frames[fid]
        offset = np.asarray(offset, dtype=float).reshape(-1)
        rpy = np.deg2rad(np.asarray(rpy_deg, dtype=float).reshape(-1))
        if offset.shape != (3,) or rpy.shape != (3,) or not (np.all(np.isfinite(offset)) and np.all(np.isfinite(rpy))):
            raise ModelError("tool offset and rpy_deg must be 3 finite numbers each")
        placement = parent.placement * pin.SE3(pin.rpy.rpyToMatrix(*rpy), offset)
        if model.existFrame(name):
            raise ModelError(f"robot '{self.name}' already has a frame named '{name}'")
        model.addFrame(pin.Frame(name, int(parent.parentJoint), fid, placement, pin.FrameType.OP_FRAME))
        return Robot(model, name, self.task, self.name, torque_limits=self.torque_limits,
                     velocity_limits=self.velocity_limits, position_limits=self.position_limits)

    def with_limits(self, torque=None, velocity=None, position=None) -> "Robot":
        """A new robot with other torque (N m), velocity (rad/s) or position (rad, (n, 2)) limits.

        Robots are immutable: overriding a limit makes a new robot with its own fingerprint, so
        nothing built for this one (a cached program, a compiled function) is reused by mistake.
        """
        return Robot(self.model, self.frame, self.task, self.name,
                     torque_limits=self.torque_limits if torque is None else torque,
                     velocity_limits=self.velocity_limits if velocity is None else velocity,
                     position_limits=self.position_limits if position is None else position)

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

    @property
    def data(self) -> pin.Data:
        """Pinocchio's scratch space for the calling thread (created on first use)."""
        data = getattr(self._local, "data", None)
        if data is None:
            data = self._local.data = self.model.createData()
        return data

    @cached_property
    def fingerprint(self) -> str:
        """Digest of what defines the robot's numbers (kinematics, inertias, limits, tool, task)."""
        model = self.model
        joints = []
        for j in range(1, model.njoints):
            M, Y = model.jointPlacements[j], model.inertias[j]
            joints.append([model.joints[j].shortname(), int(model.parents[j]), M.homogeneous,
                           float(Y.mass), Y.lever, Y.inertia])
        frame = model.frames[self.frame_id]
        return content_key("robot", joints, model.gravity.linear, int(frame.parentJoint),
                           frame.placement.homogeneous, self.rows, self.torque_limits,
                           self.velocity_limits, self.position_limits, joint_kinds(model))

    def mid_configuration(self) -> np.ndarray:
        """Midpoint of the (finite) joint limits, zero where a limit is infinite, rad (n,)."""
        lo, hi = self.position_limits.T
        mid = 0.5 * (lo + hi)
        return np.where(np.isfinite(mid), mid, 0.0)

    def sampling_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds (n,) for drawing random postures, rad (m).

        The joint limits, with an infinite limit replaced by one turn (revolute) or 1 m
        (prismatic) around zero.
        """
        lo, hi = self.position_limits.T
        free = np.where(np.array(self.kinds) == "R", _FREE_REVOLUTE, _FREE_PRISMATIC)
        return np.where(np.isfinite(lo), lo, -free), np.where(np.isfinite(hi), hi, free)

    def cached(self, key, build):
        """``build()`` once per ``key`` for this robot, then the stored value (thread-safe).

        For things derived from the robot alone (mapped CasADi functions, symbolic measures):
        the robot is immutable, so they never go stale, and they live and die with it.
        """
        with self._memo_lock:
            if key not in self._memo:
                self._memo[key] = build()
            return self._memo[key]

    def mapped(self, name: str, size: int):
        """The CasADi mirror's function ``name`` mapped over ``size`` inputs (built once)."""
        return self.cached(("mapped", name, int(size)), lambda: getattr(self.symbolic, name).map(int(size)))

    @property
    def symbolic(self) -> SymbolicRobot:
        """The CasADi mirror (built on first access, then kept with this immutable robot)."""
        return self.cached("symbolic", lambda: build_symbolic(self.model, self.frame_id, self.rows))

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
        q, data = self._q(q), self.data
        pin.forwardKinematics(self.model, data, q)
        pin.updateFramePlacement(self.model, data, self.frame_id)
        return data.oMf[self.frame_id].translation[self.rows].copy()

    def jacobian(self, q) -> np.ndarray:
        """Tool position Jacobian ``dp/dq``, shape (m, n)."""
        J = pin.computeFrameJacobian(self.model, self.data, self._q(q), self.frame_id,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return J[self.rows, :].copy()

    def tool_rotation(self, q) -> np.ndarray:
        """Orientation of the tool frame in the world, (3, 3): its columns are the tool's x, y, z axes."""
        q, data = self._q(q), self.data
        pin.forwardKinematics(self.model, data, q)
        pin.updateFramePlacement(self.model, data, self.frame_id)
        return data.oMf[self.frame_id].rotation.copy()

    def tool_jacobian(self, q) -> np.ndarray:
        """Full tool Jacobian ``[v; w]`` in world-aligned axes at the tool point, (6, n)."""
        return pin.computeFrameJacobian(self.model, self.data, self._q(q), self.frame_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    def jacobian_derivative(self, q, qd, full: bool = False) -> np.ndarray:
        """Time derivative ``dJ/dt`` of the tool position Jacobian at ``(q, qd)``, shape (m, n).

        ``full``: of the whole tool Jacobian ``[v; w]``, (6, n).
        """
        data = self.data
        pin.computeJointJacobiansTimeVariation(self.model, data, self._q(q), self._q(qd))
        pin.updateFramePlacement(self.model, data, self.frame_id)
        dJ = pin.getFrameJacobianTimeVariation(self.model, data, self.frame_id,
                                               pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return dJ.copy() if full else dJ[self.rows, :].copy()

    def link_parameters(self) -> np.ndarray:
        """The dynamic parameters of every moving link, (n_links, 10).

        Pinocchio's order ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` (kg,
        kg m, kg m^2), the inertia about the body frame's origin, in the body frame: what the
        joint-torque regressor multiplies.
        """
        return np.array([self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)])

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
