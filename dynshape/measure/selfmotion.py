"""Self-motion of a planar 3R arm with its sensitivity measure (paper Fig. 5).

:func:`self_motion` samples every posture that puts the tool at one point
(:mod:`dynshape.model.planar`) and measures each: singular values and directions of N, condition
number, deviation of ``u_max`` from a direction, across-path gain. A dense sweep over both elbow
branches covers all postures reaching the point, which certifies a planner's per-point optimum;
``refine=True`` returns the local minima of the deviation refined to machine precision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from dynshape.errors import DynshapeError, InfeasibleError
from dynshape.model.angles import shift_into_limits, wrap_angle
from dynshape.model.limits import within_position_limits
from dynshape.model.planar import PlanarGeometry, planar_geometry, planar_ik
from dynshape.model.robot import Robot
from dynshape.measure.numeric import deviation_angle, normal_basis, sensitivity

__all__ = ["SelfMotion", "self_motion"]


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
        q = shift_into_limits(robot, q)
        inside = within_position_limits(robot, q)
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
            adjacent = (np.isclose(wrap_angle(psi[k] - psi[prev_k]), step)
                        and np.isclose(wrap_angle(psi[next_k] - psi[k]), step))
            if not adjacent or not (dev[k] <= dev[prev_k] and dev[k] < dev[next_k]):
                continue
            res = minimize_scalar(dev_at, bounds=(psi[k] - step, psi[k] + step), args=(b,),
                                  method="bounded", options={"xatol": 1e-12})
            p_best = float(res.x) if res.fun <= dev[k] else float(psi[k])
            q = planar_ik(geom, sm.point, np.array([p_best]), b)
            q = shift_into_limits(robot, q)
            inside = within_position_limits(robot, q)
            if within_limits and not inside[0]:
                continue
            found_q.append(q[0])
            found_psi.append(wrap_angle(p_best))
            found_b.append(b)
    if not found_q:
        return sm.subset(np.array([int(np.argmin(sm.deviation_deg))]))
    out = _measure(robot, sm.point, np.array(found_q), np.array(found_psi), np.array(found_b), sm.direction)
    return out.subset(out.ranked())
