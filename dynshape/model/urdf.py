"""Reading serial arms from URDF with Pinocchio: continuous joints, the tool frame, the chain.

Pinocchio's continuous joints use ``(cos, sin)`` (``nq = 2``); dynshape keeps one angle per joint,
so they are read as revolute joints on ``[-2 pi, 2 pi]``. The tool frame defaults to the tip of
the chain; joints that do not move the tool frame (gripper fingers, other branches) are locked at
their neutral value.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import re
import sysconfig
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from dynshape.errors import ModelError
from dynshape.model.casadi_robot import joint_kinds

__all__ = ["load_urdf_model", "default_tip", "reduce_to_chain", "all_axes_parallel_to_z",
           "CONTINUOUS_RANGE", "resolve_urdf", "example_robot_data_dir", "EXAMPLE_ROBOT_DATA"]

#: Prefix of a URDF named inside the ``example-robot-data`` package (the ``robots`` extra):
#: ``"example-robot-data:ur_description/urdf/ur10_robot.urdf"``.
EXAMPLE_ROBOT_DATA = "example-robot-data:"
# Where the package keeps its robots, relative to site-packages (it ships no Python module).
_ERD_ROBOTS = Path("cmeel.prefix") / "share" / "example-robot-data" / "robots"

# Continuous joints become revolute joints with this range so that q stays one angle per joint.
CONTINUOUS_RANGE = 2.0 * math.pi

_TCP_PATTERNS = (r"tcp", r"^tool0$", r"tool", r"(^|_)ee(_link)?$|end_?effector", r"flange")


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed ``example-robot-data`` package.

    Raises
    ------
    ModelError
        The package is not installed (``pip install 'dynshape[robots]'``) or its folder is missing.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ModelError("example-robot-data is not installed (pip install 'dynshape[robots]')") from None
    candidates = [Path(str(dist.locate_file(_ERD_ROBOTS)))]
    candidates += [Path(sysconfig.get_paths()[k]) / _ERD_ROBOTS for k in ("purelib", "platlib")]
    for path in candidates:
        if path.is_dir():
            return path
    raise ModelError(f"example-robot-data is installed but its robots folder is missing (looked in {candidates[0]})")


def resolve_urdf(spec: str | os.PathLike, base_dir: str | os.PathLike = ".") -> Path:
    """The URDF file named by ``spec``: a path (``~`` expanded, relative to ``base_dir``) or
    ``"example-robot-data:<path inside its robots folder>"``.

    Raises
    ------
    ModelError
        No such file (the message lists the package's URDFs of that description when it can).
    """
    text = str(spec)
    if text.startswith(EXAMPLE_ROBOT_DATA):
        root = example_robot_data_dir()
        sub = text[len(EXAMPLE_ROBOT_DATA):].strip("/")
        path = root / sub
        if not path.is_file():
            top = root / sub.split("/")[0]
            known = sorted(str(p.relative_to(root)) for p in (top if top.is_dir() else root).rglob("*.urdf"))[:12]
            raise ModelError(f"example-robot-data has no {sub}" + (f" (it has: {', '.join(known)})" if known else ""))
        return path
    path = Path(os.path.expanduser(text))
    if not path.is_absolute():
        path = Path(base_dir) / path
    if not path.is_file():
        raise ModelError(f"file not found: {path}")
    return path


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
            limit.set("lower", repr(-CONTINUOUS_RANGE))
            limit.set("upper", repr(CONTINUOUS_RANGE))
            limit.set("effort", limit.get("effort", "0"))
            limit.set("velocity", limit.get("velocity", "0"))
    return ET.tostring(root, encoding="unicode")


def load_urdf_model(path: Path) -> pin.Model:
    """The ``pin.Model`` of a URDF file, continuous joints read as revolute (module docstring).

    Raises
    ------
    ModelError
        Missing file, invalid XML, or a URDF Pinocchio rejects (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"URDF file not found: {path}")
    text = _urdf_text_without_continuous(path)
    try:
        model = pin.buildModelFromXML(text)
    except Exception as exc:  # Pinocchio raises bare RuntimeErrors on bad URDFs.
        raise ModelError(f"Pinocchio cannot load URDF '{path}': {str(exc).splitlines()[0]}") from None
    if not model.name:
        model.name = path.stem
    return model


def _depth(model: pin.Model, frame) -> int:
    j, d = int(frame.parentJoint), 0
    while j > 0:
        j, d = int(model.parents[j]), d + 1
    return d


def default_tip(model: pin.Model) -> str:
    """The tool frame a user means when they name none.

    A frame named like a tool centre point wins (by these patterns, in order: ``tcp``, ``tool0``,
    ``tool``, ``ee_link`` / ``end_effector``, ``flange``), the deepest one when several match;
    else the tip of the longest chain. Raises, listing the candidates, when that is ambiguous.
    """
    frames = [f for f in list(model.frames)[1:]
              if f.type in (pin.FrameType.BODY, pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME)]
    if not frames:
        raise ModelError("the model has no frames to use as a tool: set [robot] frame = ...")
    bodies = [f for f in frames if f.type != pin.FrameType.FIXED_JOINT] or frames
    for pattern in _TCP_PATTERNS:
        named = [f for f in bodies if re.search(pattern, f.name, flags=re.IGNORECASE)]
        if named:
            deepest = max(_depth(model, f) for f in named)
            tips = [f.name for f in named if _depth(model, f) == deepest]
            if len(tips) == 1:
                return tips[0]
            raise ModelError(f"several frames look like a tool ({', '.join(tips)}): set [robot] frame = one of them")
    parents = {int(f.parentFrame) for f in model.frames}
    leaves = [f for i, f in enumerate(model.frames) if i > 0 and i not in parents and f in bodies] or bodies
    deepest = max(_depth(model, f) for f in leaves)
    tips = [f.name for f in leaves if _depth(model, f) == deepest]
    chains = {int(model.frames[model.getFrameId(t)].parentJoint) for t in tips}
    if len(tips) == 1 or len(chains) == 1:
        return tips[-1]
    raise ModelError(f"the model has several chain tips ({', '.join(tips)}): set [robot] frame = one of them")


def reduce_to_chain(model: pin.Model, frame: str) -> pin.Model:
    """``model`` with every joint that does not move ``frame`` locked at its neutral value."""
    j = int(model.frames[model.getFrameId(frame)].parentJoint)
    keep = set()
    while j > 0:
        keep.add(j)
        j = int(model.parents[j])
    lock = [jid for jid in range(1, model.njoints) if jid not in keep]
    if not lock:
        return model
    return pin.buildReducedModel(model, lock, pin.neutral(model))


def all_axes_parallel_to_z(model: pin.Model) -> bool:
    """Whether every joint is revolute about an axis parallel to world z (at ``q = neutral``)."""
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
