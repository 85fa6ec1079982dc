"""Planar 3R arms: closed-form inverse kinematics along the one-dimensional self-motion.

A planar arm with three revolute joints (all axes along world z) and a 2-D task has a one
dimensional self-motion at each reachable tool point. It is parametrized here by the world angle
``psi`` of the last link (tool link) and the elbow branch: for a given ``psi`` the wrist point is
fixed and the first two links solve a 2R inverse kinematics in closed form with two branches
(``+1``: positive relative angle between link 1 and link 2, ``-1``: negative). A dense sweep of
``psi`` over both branches therefore covers *all* postures reaching the point.

Link vectors, offsets and axis signs are read from the Pinocchio model at ``q = 0``, so any planar
3R URDF works (links need not lie along x at zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError
from dynshape.model.angles import wrap_angle
from dynshape.model.robot import Robot

__all__ = ["PlanarGeometry", "planar_geometry", "planar_ik", "supports_self_motion"]


@dataclass(frozen=True)
class PlanarGeometry:
    """Planar 3R link geometry read from a model at ``q = 0``.

    Attributes
    ----------
    base : ndarray (2,)
        World x-y position of joint 1, m.
    links : ndarray (3, 2)
        Vectors joint 1 -> joint 2, joint 2 -> joint 3, joint 3 -> tool at ``q = 0``, m.
    signs : ndarray (3,)
        +1 when a joint axis points along +z, -1 along -z.
    """

    base: np.ndarray
    links: np.ndarray
    signs: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        """Link lengths (projected on the x-y plane), m (3,)."""
        return np.linalg.norm(self.links, axis=1)

    @property
    def offsets(self) -> np.ndarray:
        """World angle of each link vector at ``q = 0``, rad (3,)."""
        return np.arctan2(self.links[:, 1], self.links[:, 0])


def supports_self_motion(robot: Robot) -> bool:
    """Whether :func:`self_motion` handles ``robot`` (a planar 3R arm with an x-y task)."""
    return robot.task == "xy" and robot.n == 3 and all(k == "R" for k in robot.kinds) and _axes_z(robot)


def _axes_z(robot: Robot) -> bool:
    return _axis_signs(robot) is not None


def _axis_signs(robot: Robot) -> np.ndarray | None:
    model, data = robot.model, robot.model.createData()
    pin.forwardKinematics(model, data, np.zeros(robot.n))
    signs = []
    for jid in range(1, model.njoints):
        axis_local = _joint_axis(model, jid)
        world = data.oMi[jid].rotation @ axis_local
        if np.linalg.norm(world[:2]) > 1e-9:
            return None
        signs.append(np.sign(world[2]))
    return np.array(signs)


def _joint_axis(model: pin.Model, jid: int) -> np.ndarray:
    """Rotation axis of joint ``jid`` in its own frame (zero for a joint that only translates)."""
    data = model.createData()
    v = np.zeros(model.nv)
    v[model.joints[jid].idx_v] = 1.0
    pin.forwardKinematics(model, data, pin.neutral(model), v)
    return np.array(data.v[jid].angular)


def planar_geometry(robot: Robot) -> PlanarGeometry:
    """Link vectors and axis signs of a planar 3R ``robot`` (see :class:`PlanarGeometry`)."""
    if not supports_self_motion(robot):
        raise DynshapeError(
            f"self-motion sampling needs a planar 3R arm with task 'xy'; robot '{robot.name}' has "
            f"{robot.n} joints ({''.join(robot.kinds)}) and task '{robot.task}'")
    model, data = robot.model, robot.data
    q0 = np.zeros(robot.n)
    pin.forwardKinematics(model, data, q0)
    pin.updateFramePlacement(model, data, robot.frame_id)
    origins = [np.array(data.oMi[j].translation[:2]) for j in range(1, model.njoints)]
    origins.append(np.array(data.oMf[robot.frame_id].translation[:2]))
    links = np.diff(np.array(origins), axis=0)
    signs = _axis_signs(robot)
    assert signs is not None
    if np.any(np.linalg.norm(links, axis=1) < 1e-9):
        raise DynshapeError(f"robot '{robot.name}': two joints (or the tool) coincide in the x-y plane")
    return PlanarGeometry(base=origins[0], links=links, signs=signs)


def planar_ik(geometry: PlanarGeometry, point: np.ndarray, psi: np.ndarray, branch: int) -> np.ndarray:
    """Joint angles putting the tool at ``point`` with tool-link angle ``psi``.

    Parameters
    ----------
    geometry : PlanarGeometry
    point : ndarray (2,)
        Tool position, m.
    psi : ndarray (S,)
        World angle of the tool link, rad.
    branch : {+1, -1}
        Sign of the angle between link 1 and link 2.

    Returns
    -------
    ndarray (S, 3)
        Joint angles in (-pi, pi], rad; rows are NaN where the wrist point is out of reach.
    """
    psi = np.atleast_1d(np.asarray(psi, float))
    l1, l2, l3 = geometry.lengths
    a1, a2, a3 = geometry.offsets
    w = np.asarray(point, float)[None, :] - geometry.base - l3 * np.column_stack([np.cos(psi), np.sin(psi)])
    d2 = np.sum(w * w, axis=1)
    c = (d2 - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
    ok = np.abs(c) <= 1.0
    gamma = branch * np.arccos(np.clip(c, -1.0, 1.0))
    phi1 = np.arctan2(w[:, 1], w[:, 0]) - np.arctan2(l2 * np.sin(gamma), l1 + l2 * np.cos(gamma))
    phi2 = phi1 + gamma
    # phi_i = offset_i + sum_{j <= i} s_j q_j (absolute world angle of link i).
    rel = np.column_stack([phi1 - a1, phi2 - phi1 - (a2 - a1), psi - phi2 - (a3 - a2)])
    q = wrap_angle(rel * geometry.signs)
    q[~ok] = np.nan
    return q
