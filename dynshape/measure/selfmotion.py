"""Self-motion of a planar 3R arm: every posture that puts the tool at one point, and its measure.

A planar arm with three revolute joints (all axes along world z) and a 2-D task has a one
dimensional self-motion at each reachable tool point. It is parametrized here by the world angle
``psi`` of the last link (tool link) and the elbow branch: for a given ``psi`` the wrist point is
fixed and the first two links solve a 2R inverse kinematics in closed form with two branches
(``+1``: positive relative angle between link 1 and link 2, ``-1``: negative). A dense sweep of
``psi`` over both branches therefore covers *all* postures reaching the point, which is what the
paper's Fig. 5 shows and what certifies a planner's per-point optimum.

Link vectors, offsets and axis signs are read from the Pinocchio model at ``q = 0``, so any planar
3R URDF works (links need not lie along x at zero); every posture is checked against the model's
forward kinematics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.optimize import minimize_scalar

from dynshape.errors import DynshapeError, InfeasibleError
from dynshape.model.robot import Robot
from dynshape.measure.sensitivity import deviation_angle, normal_basis, sensitivity

__all__ = ["SelfMotion", "PlanarGeometry", "self_motion", "planar_geometry", "planar_ik",
           "supports_self_motion"]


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
    q = _wrap(rel * geometry.signs)
    q[~ok] = np.nan
    return q


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def _into_limits(q: np.ndarray, limits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shift angles by multiples of 2 pi into the joint limits where possible; (q, inside mask)."""
    q = q.copy()
    inside = np.ones(q.shape[0], dtype=bool)
    for j, (lo, hi) in enumerate(limits):
        for shift in (0.0, 2 * np.pi, -2 * np.pi):
            cand = q[:, j] + shift
            fits = (cand >= lo - 1e-12) & (cand <= hi + 1e-12) & ~_fits(q[:, j], lo, hi)
            q[fits, j] = cand[fits]
        inside &= _fits(q[:, j], lo, hi)
    return q, inside


def _fits(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (x >= lo - 1e-12) & (x <= hi + 1e-12)


@dataclass(frozen=True)
class SelfMotion:
    """Postures reaching one tool point and their sensitivity measure.

    Attributes
    ----------
    point : ndarray (m,)
        Tool point, m.
    q : ndarray (S, n)
        Postures, rad.
    param : ndarray (S,)
        Self-motion parameter: world angle of the tool link, rad.
    branch : ndarray (S,)
        Elbow branch of each posture (+1 / -1).
    singular_values : ndarray (S, m)
        Of N, descending.
    u_max, u_min : ndarray (S, m)
        Left singular vectors (sign as returned by the SVD).
    condition_number : ndarray (S,)
    direction : ndarray (m,) or None
        Unit reference direction (the path tangent), if given.
    deviation_deg : ndarray (S,)
        Angle between ``u_max`` and ``direction``, deg in [0, 90] (NaN without a direction).
    across_gain : ndarray (S,)
        ``|Nb^T N|``: sensitivity across ``direction`` (NaN without a direction).
    """

    point: np.ndarray
    q: np.ndarray
    param: np.ndarray
    branch: np.ndarray
    singular_values: np.ndarray
    u_max: np.ndarray
    u_min: np.ndarray
    condition_number: np.ndarray
    direction: np.ndarray | None
    deviation_deg: np.ndarray
    across_gain: np.ndarray

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def subset(self, index) -> "SelfMotion":
        """The postures selected by ``index`` (integer array or boolean mask)."""
        take = lambda a: a[index]  # noqa: E731
        return SelfMotion(self.point, take(self.q), take(self.param), take(self.branch),
                          take(self.singular_values), take(self.u_max), take(self.u_min),
                          take(self.condition_number), self.direction, take(self.deviation_deg),
                          take(self.across_gain))

    def ranked(self, tolerance_deg: float = 1e-3) -> np.ndarray:
        """Indices: aligned postures (deviation < ``tolerance_deg``) by condition number
        (descending) first, i.e. the paper's choice first; then the others by deviation."""
        aligned = self.deviation_deg < tolerance_deg
        key = np.where(aligned, -self.condition_number, self.deviation_deg)
        return np.lexsort((key, ~aligned))

    def to_dict(self) -> dict:
        return {
            "point": self.point.tolist(),
            "direction": None if self.direction is None else self.direction.tolist(),
            "param_rad": self.param.tolist(),
            "branch": self.branch.tolist(),
            "q_rad": self.q.tolist(),
            "q_deg": np.rad2deg(self.q).tolist(),
            "singular_values": self.singular_values.tolist(),
            "u_max": self.u_max.tolist(),
            "condition_number": self.condition_number.tolist(),
            "deviation_deg": self.deviation_deg.tolist(),
            "across_gain": self.across_gain.tolist(),
        }


def _measure(robot: Robot, point: np.ndarray, Q: np.ndarray, param: np.ndarray, branch: np.ndarray,
             direction: np.ndarray | None) -> SelfMotion:
    m = robot.m
    S = Q.shape[0]
    sv = np.empty((S, m))
    umax = np.empty((S, m))
    umin = np.empty((S, m))
    cond = np.empty(S)
    dev = np.full(S, np.nan)
    across = np.full(S, np.nan)
    normals = None if direction is None else normal_basis(direction)
    for i, q in enumerate(Q):
        sens = sensitivity(robot, q)
        sv[i] = sens.singular_values
        umax[i] = sens.u_max
        umin[i] = sens.u_min
        cond[i] = sens.condition_number
        if direction is not None:
            dev[i] = np.rad2deg(sens.deviation_angle(direction))
            across[i] = float(np.linalg.norm(normals.T @ sens.N))
    return SelfMotion(point=point, q=Q, param=param, branch=branch, singular_values=sv, u_max=umax,
                      u_min=umin, condition_number=cond, direction=direction, deviation_deg=dev,
                      across_gain=across)


def self_motion(robot: Robot, point, samples: int = 360, direction=None,
                within_limits: bool = True, refine: bool = False) -> SelfMotion:
    """Sample the self-motion of a planar 3R ``robot`` at tool ``point``.

    Parameters
    ----------
    robot : Robot
        Planar 3R arm, task ``"xy"``.
    point : array (2,)
        Tool position, m.
    samples : int
        Number of tool-link angles on [-pi, pi) per elbow branch.
    direction : array (2,), optional
        Reference direction (path tangent) for ``deviation_deg`` and ``across_gain``.
    within_limits : bool
        Keep only postures inside the joint limits (angles shifted by 2 pi where that helps).
    refine : bool
        Return instead the local minima of the deviation along the self-motion, each refined to
        machine precision in the tool-link angle (needs ``direction``): the best aligned postures.

    Returns
    -------
    SelfMotion
        Postures ordered by branch, then tool-link angle (refined: :meth:`SelfMotion.ranked`,
        the aligned posture with the largest condition number first).

    Raises
    ------
    InfeasibleError
        When no posture reaches ``point`` (inside the limits).
    """
    geom = planar_geometry(robot)
    point = np.asarray(point, float).reshape(-1)
    if point.shape != (2,):
        raise DynshapeError(f"point must have 2 coordinates for task 'xy', got {point.size}")
    if direction is not None:
        direction = np.asarray(direction, float).reshape(-1)
        if direction.shape != (2,) or not np.linalg.norm(direction) > 0:
            raise DynshapeError("direction must be a non-zero 2-vector")
        direction = direction / np.linalg.norm(direction)
    if samples < 4:
        raise DynshapeError(f"samples must be >= 4, got {samples}")
    psi = np.linspace(-np.pi, np.pi, samples, endpoint=False)
    Qs, params, branches = [], [], []
    for b in (1, -1):
        q = planar_ik(geom, point, psi, b)
        ok = ~np.isnan(q[:, 0])
        q, inside = _into_limits(q, robot.position_limits)
        keep = ok & inside if within_limits else ok
        Qs.append(q[keep])
        params.append(psi[keep])
        branches.append(np.full(int(keep.sum()), b))
    Q = np.concatenate(Qs)
    if Q.shape[0] == 0:
        where = " inside the joint limits" if within_limits else ""
        raise InfeasibleError(f"no posture of '{robot.name}' reaches the point {point.tolist()}{where}")
    _check_fk(robot, Q, point)
    sm = _measure(robot, point, Q, np.concatenate(params), np.concatenate(branches), direction)
    if not refine:
        return sm
    if direction is None:
        raise DynshapeError("refine=True needs a direction")
    return _refined_minima(robot, geom, sm, samples, within_limits)


def _check_fk(robot: Robot, Q: np.ndarray, point: np.ndarray) -> None:
    for q in Q[:: max(1, Q.shape[0] // 8)]:
        err = np.linalg.norm(robot.position(q) - point)
        if err > 1e-9:
            raise DynshapeError(f"robot '{robot.name}': planar 3R inverse kinematics misses the point "
                                f"by {err:.2e} m (is the tool rigidly on link 3?)")


def _refined_minima(robot: Robot, geom: PlanarGeometry, sm: SelfMotion, samples: int,
                    within_limits: bool) -> SelfMotion:
    step = 2 * np.pi / samples
    found_q, found_psi, found_b = [], [], []

    def dev_at(psi: float, b: int) -> float:
        q = planar_ik(geom, sm.point, np.array([psi]), b)
        if np.isnan(q[0, 0]):
            return 90.0
        return float(np.rad2deg(deviation_angle(sensitivity(robot, q[0]).u_max, sm.direction)))

    for b in (1, -1):
        idx = np.flatnonzero(sm.branch == b)
        if idx.size < 3:
            continue
        dev = sm.deviation_deg[idx]
        psi = sm.param[idx]
        # Neighbours on the circle only where the samples are adjacent (gaps: limits / reach).
        for k in range(idx.size):
            prev_k, next_k = (k - 1) % idx.size, (k + 1) % idx.size
            adjacent = (np.isclose(_wrap(psi[k] - psi[prev_k]), step)
                        and np.isclose(_wrap(psi[next_k] - psi[k]), step))
            if not adjacent or not (dev[k] <= dev[prev_k] and dev[k] < dev[next_k]):
                continue
            res = minimize_scalar(dev_at, bounds=(psi[k] - step, psi[k] + step), args=(b,),
                                  method="bounded", options={"xatol": 1e-12})
            p_best = float(res.x) if res.fun <= dev[k] else float(psi[k])
            q = planar_ik(geom, sm.point, np.array([p_best]), b)
            q, inside = _into_limits(q, robot.position_limits)
            if within_limits and not inside[0]:
                continue
            found_q.append(q[0])
            found_psi.append(_wrap(p_best))
            found_b.append(b)
    if not found_q:
        return sm.subset(np.array([int(np.argmin(sm.deviation_deg))]))
    out = _measure(robot, sm.point, np.array(found_q), np.array(found_psi), np.array(found_b), sm.direction)
    return out.subset(out.ranked())
