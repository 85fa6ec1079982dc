"""MuJoCo as an independent plant: the arm a plan is validated on.

The planning URDF (or a user's MJCF / URDF model) is compiled by MuJoCo; the joints of the
planning chain are matched by name, every other joint is locked (URDF: made fixed; MJCF: removed
with the equality constraints naming it), the problem's tool centre point becomes a site on the
body of the chain's last joint (at the planning frame's placement in that joint's frame), and a
massless body at the TCP carries the per-trial payload. Contacts are disabled and the model's own
actuators removed; one actuator per chain joint, ``force = ctrl - kp q - kd qd`` clipped at the
torque limit (:meth:`MujocoPlant.set_law`), carries the controller's torque: with ``kp = kd = 0``
the torque itself, else the joint PD inside the integrator's stages (a continuous controller).
The white noise goes in through ``qfrc_applied``; the integrator is RK4.

Per trial, unmodelled joint friction sets ``dof_damping`` (viscous, N m s/rad) and
``dof_frictionloss`` (MuJoCo's dry-friction constraint, N m), added to the model's own values; the
model error scales every moving body's mass and rotational inertia by the factor of the planning
link it moves with (its centre of mass stays, so the first moment scales too) and sets the payload
mass. On the planning URDF the model's own damping and friction are zeroed: the planning model has
none, so the engine then differs from the planning model by the drawn disturbances only.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot

__all__ = ["MujocoPlant", "load_plant", "import_mujoco"]

_TCP_SITE = "dynshape_tcp"
_PAYLOAD_BODY = "dynshape_payload"


def import_mujoco():
    """The ``mujoco`` module, or a one-line DynshapeError saying how to install it."""
    try:
        import mujoco
    except ImportError:
        raise DynshapeError("validation needs MuJoCo: pip install 'dynshape[mujoco]'") from None
    return mujoco


@dataclass(frozen=True, eq=False)
class MujocoPlant:
    """A compiled MuJoCo model of the arm with the planning chain's joints located in it.

    Attributes
    ----------
    model : mujoco.MjModel
        The base model (no drawn disturbance); :meth:`trial_model` copies it.
    source : str
        What it was compiled from.
    qpos_adr, dof_adr : ndarray (n,)
        Address of each planning joint (planning order) in ``qpos`` and in the dofs.
    site : int
        Id of the TCP site.
    payload_body : int
        Id of the massless body at the TCP that carries the payload.
    link_of_body : ndarray (nbody,)
        Index of the planning link (joint) each body moves with, -1 for the fixed base.
    damping, frictionloss : ndarray (n,)
        The model's own viscous and dry friction at the chain's dofs, N m s/rad and N m.
    actuators : ndarray (n,)
        Id of the actuator on each planning joint.
    """

    model: Any
    source: str
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    site: int
    payload_body: int
    link_of_body: np.ndarray
    damping: np.ndarray
    frictionloss: np.ndarray
    actuators: np.ndarray

    @staticmethod
    def set_law(model, actuators: np.ndarray, kp, kd, limit) -> None:
        """Set ``model``'s chain actuators to ``ctrl - kp q - kd qd`` clipped at ``+-limit`` (N m; inf: none)."""
        model.actuator_biasprm[actuators, :3] = np.column_stack([np.zeros(len(actuators)), -np.asarray(kp, float),
                                                                 -np.asarray(kd, float)])
        lim = np.where(np.isfinite(limit), limit, 1e300)
        model.actuator_forcerange[actuators] = np.column_stack([-lim, lim])

    def trial_model(self, viscous=None, coulomb=None, mass_scale=None, payload: float = 0.0):
        """A copy of the model carrying one trial's friction (n,), link mass factors (n,) and payload (kg)."""
        m = copy.copy(self.model)
        if viscous is not None:
            m.dof_damping[self.dof_adr] = self.damping + np.asarray(viscous, dtype=float)
        if coulomb is not None:
            m.dof_frictionloss[self.dof_adr] = self.frictionloss + np.asarray(coulomb, dtype=float)
        if mass_scale is not None:
            moving = self.link_of_body >= 0
            factor = np.ones(m.nbody)
            factor[moving] = np.asarray(mass_scale, dtype=float)[self.link_of_body[moving]]
            m.body_mass[:] = self.model.body_mass * factor
            m.body_inertia[:] = self.model.body_inertia * factor[:, None]
        m.body_mass[self.payload_body] = float(payload)
        return m


def _urdf_spec(mujoco, path: FsPath, robot: Robot):
    """The URDF as an MjSpec: visuals and collisions dropped, non-chain joints fixed, mimics removed."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DynshapeError(f"plant {path}: cannot read URDF: {exc}") from None
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    keep = set(robot.joint_names)
    for joint in root.iter("joint"):
        if joint.get("name") not in keep and joint.get("type") != "fixed":
            joint.set("type", "fixed")
        for mimic in joint.findall("mimic"):
            joint.remove(mimic)
    for tag in ("transmission", "gazebo"):
        for el in root.findall(tag):
            root.remove(el)
    try:
        return mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    except Exception as exc:  # noqa: BLE001 - MuJoCo raises ValueError with multi-line text
        raise DynshapeError(f"plant {path}: MuJoCo cannot compile it: {_first_line(exc)}") from None


def _mjcf_spec(mujoco, path: FsPath, robot: Robot):
    """A user's MJCF as an MjSpec with every joint not in the planning chain removed."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # noqa: BLE001
        raise DynshapeError(f"plant {path}: MuJoCo cannot read it: {_first_line(exc)}") from None
    keep = set(robot.joint_names)
    extra = {j.name for j in spec.joints if j.name not in keep}
    for eq in list(spec.equalities):
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and (eq.name1 in extra or eq.name2 in extra):
            spec.delete(eq)
    for j in [j for j in spec.joints if j.name in extra]:
        spec.delete(j)
    for a in list(spec.actuators):
        spec.delete(a)
    return spec


def _first_line(exc: BaseException) -> str:
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def load_plant(robot: Robot, path: str | FsPath, planning: bool = False) -> MujocoPlant:
    """Compile ``path`` (URDF, or MJCF ``.xml``) with MuJoCo as the plant of ``robot``'s plans.

    Parameters
    ----------
    robot : Robot
        The planning model: its joint names, tool frame and gravity.
    path : path-like
        A URDF (``.urdf``) or an MJCF file.
    planning : bool
        ``path`` is the planning URDF itself: its own damping and friction are zeroed (the
        planning model has none).

    Raises
    ------
    DynshapeError
        Missing mujoco, a file MuJoCo cannot compile, or a planning joint missing from it (one line).
    """
    mujoco = import_mujoco()
    path = FsPath(path)
    if not path.is_file():
        raise DynshapeError(f"plant file not found: {path}")
    spec = (_urdf_spec if path.suffix.lower() == ".urdf" else _mjcf_spec)(mujoco, path, robot)
    joints = {j.name: j for j in spec.joints}
    missing = [name for name in robot.joint_names if name not in joints]
    if missing:
        raise DynshapeError(f"plant {path}: joint '{missing[0]}' of robot '{robot.name}' is not in the model")
    # Fused static bodies would swallow the payload body; every body keeps its own frame.
    spec.compiler.fusestatic = False
    frame = robot.model.frames[robot.frame_id]
    last = robot.joint_names[int(frame.parentJoint) - 1]
    body = joints[last].parent
    placement = frame.placement
    quat = pin.Quaternion(placement.rotation).coeffs()[[3, 0, 1, 2]]  # (w, x, y, z)
    if not any(s.name == robot.frame for s in spec.sites):
        body.add_site(name=_TCP_SITE, pos=placement.translation.tolist(), quat=quat.tolist())
    # Its inertial frame given explicitly at its origin (else the compiler places it by itself).
    payload = body.add_body(name=_PAYLOAD_BODY, pos=placement.translation.tolist())
    payload.explicitinertial = True
    payload.mass, payload.ipos, payload.inertia = 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.gravity = np.asarray(robot.model.gravity.linear, dtype=float).tolist()
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    for name in robot.joint_names:
        act = spec.add_actuator(name=f"dynshape_motor_{name}", target=name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm[0] = 1.0
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.forcelimited = True
        act.forcerange = [-1e300, 1e300]
    try:
        model = spec.compile()
    except Exception as exc:  # noqa: BLE001
        raise DynshapeError(f"plant {path}: MuJoCo cannot compile it: {_first_line(exc)}") from None
    site_name = robot.frame if any(model.site(i).name == robot.frame for i in range(model.nsite)) else _TCP_SITE
    jids = [int(model.joint(name).id) for name in robot.joint_names]
    bad = [robot.joint_names[i] for i, j in enumerate(jids)
           if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))]
    if bad:
        raise DynshapeError(f"plant {path}: joint '{bad[0]}' is not a hinge or slide joint")
    dof_adr = np.array([model.jnt_dofadr[j] for j in jids], dtype=int)
    # Each body moves with the deepest chain joint among its ancestors (itself included).
    link_of_joint_body = {int(model.jnt_bodyid[j]): i for i, j in enumerate(jids)}
    link_of_body = np.full(model.nbody, -1, dtype=int)
    for b in range(1, model.nbody):  # parents come before children
        link_of_body[b] = link_of_joint_body.get(b, link_of_body[model.body_parentid[b]])
    damping = np.zeros(robot.n) if planning else model.dof_damping[dof_adr].copy()
    friction = np.zeros(robot.n) if planning else model.dof_frictionloss[dof_adr].copy()
    if planning:
        model.dof_damping[:] = 0.0
        model.dof_frictionloss[:] = 0.0
        model.dof_armature[:] = 0.0
    return MujocoPlant(model=model, source=("planning URDF " if planning else "") + str(path),
                       qpos_adr=np.array([model.jnt_qposadr[j] for j in jids], dtype=int), dof_adr=dof_adr,
                       site=int(model.site(site_name).id), payload_body=int(model.body(_PAYLOAD_BODY).id),
                       link_of_body=link_of_body, damping=damping, frictionloss=friction,
                       actuators=np.array([model.actuator(f"dynshape_motor_{name}").id for name in robot.joint_names]))
