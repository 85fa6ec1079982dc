"""First-order response of a plan's tool error to the drawn friction and model coefficients.

Friction and inertial-parameter errors enter the plant as torques linear in their coefficients
along the reference (:func:`coefficient_inputs`); the linearized closed loop's response to each
(:func:`forced_response`, the RK4 steps :mod:`.prediction` propagates the covariance with) gives,
with the draws' means and variances, the bias and the spread of the across/along error to first
order (:func:`error_parts`). Dry friction is statistically linearized (:func:`dry_friction`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import MASS_SCALE_MIN
from dynshape.measure.friction import dry_friction
from dynshape.task.problem import Problem

__all__ = ["PART_NAMES", "dry_friction", "coefficient_inputs", "forced_response", "error_parts"]

#: The parts of the predicted mean-square error, in the order they are reported.
PART_NAMES = ("noise", "friction_bias", "friction_spread", "model_bias", "model_spread", "cross")


def coefficient_inputs(problem: Problem, ref: np.ndarray, dry_shape: np.ndarray | None = None):
    """Torque input per unit of every drawn coefficient along the reference.

    Returns ``(names, G, mean, var, group)``: ``G`` (T, n, p) the joint torque the plant sees
    per unit of coefficient ``i`` at each reference sample of ``ref`` (T, 4n); ``mean``, ``var``
    (p,) the draws' mean and variance of each coefficient; ``group`` (p,) ``"friction"`` or
    ``"model"``. Friction ``-b qd - c sign(qd)`` is linear in ``b, c``; a link's mass factor
    ``s`` changes its ten dynamic parameters by ``(s - 1) pi_l`` and the payload adds a point
    mass at the tool frame, so the plant's extra torque is ``-Y(q, qd, qdd) dpi`` (the
    feedforward keeps the planning model), ``Y`` Pinocchio's joint-torque regressor.
    ``dry_shape`` (T, n): the dry friction's torque per unit level along the reference
    (:func:`dry_friction`; default ``sign(qd)``).
    """
    robot = problem.robot
    n = robot.n
    T = ref.shape[0]
    q, qd, qdd = ref[:, :n], ref[:, n:2 * n], ref[:, 2 * n:3 * n]
    dist = problem.disturbance
    cols, names, mean, var, group = [], [], [], [], []
    if dist.friction is not None:
        for kind, ranges, column in (("viscous", dist.friction.viscous, -qd),
                                     ("coulomb", dist.friction.coulomb,
                                      -(np.sign(qd) if dry_shape is None else dry_shape))):
            for j in range(n):
                lo, hi = ranges[j]
                g = np.zeros((T, n))
                g[:, j] = column[:, j]
                cols.append(g)
                names.append(f"{kind}:{robot.joint_names[j]}")
                mean.append(0.5 * (lo + hi))
                var.append((hi - lo) ** 2 / 12.0)
                group.append("friction")
    me = dist.model
    if me is not None and (me.mass > 0 or me.payload > 0):
        model = robot.model
        data = model.createData()
        Y = np.empty((T, n, 10 * (model.njoints - 1)))
        for i in range(T):
            Y[i] = pin.computeJointTorqueRegressor(model, data, q[i], qd[i], qdd[i])
        if me.mass > 0:
            pi = robot.link_parameters()
            for link in range(pi.shape[0]):
                cols.append(-Y[:, :, 10 * link:10 * link + 10] @ pi[link])
                names.append(f"mass:{model.names[link + 1]}")
                # The factor is cut at MASS_SCALE_MIN, many standard deviations out for errors
                # of tens of percent: its mean and variance are the normal's.
                mean.append(0.0 if me.mass < (1.0 - MASS_SCALE_MIN) / 3.0 else np.nan)
                var.append(me.mass ** 2)
                group.append("model")
        if me.payload > 0:
            frame = model.frames[robot.frame_id]
            link = int(frame.parentJoint) - 1
            point = pin.Inertia(1.0, np.asarray(frame.placement.translation), np.zeros((3, 3))).toDynamicParameters()
            cols.append(-Y[:, :, 10 * link:10 * link + 10] @ point)
            names.append("payload")
            mean.append(0.5 * me.payload)
            var.append(me.payload ** 2 / 12.0)
            group.append("model")
    if not cols:
        return (), np.zeros((T, n, 0)), np.zeros(0), np.zeros(0), np.array([], dtype=str)
    mean = np.array(mean)
    if not np.all(np.isfinite(mean)):
        raise DynshapeError(f"disturbance.model.mass = {me.mass:g}: the first-order prediction needs a relative "
                            f"mass error below {(1.0 - MASS_SCALE_MIN) / 3.0:.2f}")
    return tuple(names), np.stack(cols, axis=-1), mean, np.array(var), np.array(group)


def forced_response(Phi_s: np.ndarray, A3: np.ndarray, B3: np.ndarray, G3: np.ndarray, h: np.ndarray,
                     S: int) -> np.ndarray:
    """Joint-state response to unit coefficients, ``Z`` (K + 1, 2n, p), ``Z_0 = 0``.

    The RK4 step of ``dx' = A dx + B g(t)`` with ``g`` evaluated at the stage times (``G3``
    (3, N, n, p): start, midpoint, end of each of the N substeps) is ``dx_next = Phi dx + F``;
    ``F`` is the step from ``dx = 0``. ``Phi_s`` (N, 2n, 2n) the substeps' transitions, the
    response recorded every ``S`` substeps (the noise-period boundaries).
    """
    hh = h[:, None, None]
    k1 = B3[0] @ G3[0]
    k2 = B3[1] @ G3[1] + 0.5 * hh * (A3[1] @ k1)
    k3 = B3[1] @ G3[1] + 0.5 * hh * (A3[1] @ k2)
    k4 = B3[2] @ G3[2] + hh * (A3[2] @ k3)
    F = (hh / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    N = F.shape[0]
    Z = np.zeros((N // S + 1,) + F.shape[1:])
    z = Z[0].copy()
    for i in range(N):
        z = Phi_s[i] @ z + F[i]
        if (i + 1) % S == 0:
            Z[(i + 1) // S] = z
    return Z


def error_parts(proj, u_des, offset, along_ref, E, mean, var, group, across_noise, along_noise) -> dict:
    """The across and along mean-square errors split into parts (:data:`PART_NAMES`), (T,) each.

    The error at a time is ``e_ref + e_noise + E theta`` (the reference's own error, the
    white-noise response, the coefficients' first-order response; noise and coefficients
    independent), so its mean square is ``|e_ref + E mu|^2 + var_noise + tr(E diag(var) E^T)``
    projected on the across plane and on the path tangent.
    """
    out_across, out_along = {}, {}
    bias = {}
    for g in ("friction", "model"):
        sel = group == g
        Eg = E[:, :, sel]
        b = Eg @ mean[sel]  # (T, m)
        b_across = np.einsum("tij,tj->ti", proj, b)
        b_along = np.einsum("ti,ti->t", u_des, b)
        bias[g] = (b_across, b_along)
        PE = proj @ Eg
        out_across[f"{g}_bias"] = np.einsum("ti,ti->t", b_across, b_across)
        out_across[f"{g}_spread"] = np.einsum("tip,tip,p->t", PE, PE, var[sel])
        uE = np.einsum("ti,tip->tp", u_des, Eg)
        out_along[f"{g}_bias"] = b_along ** 2
        out_along[f"{g}_spread"] = np.einsum("tp,tp,p->t", uE, uE, var[sel])
    mean_across = offset + bias["friction"][0] + bias["model"][0]
    mean_along = np.einsum("ti,ti->t", u_des, along_ref) + bias["friction"][1] + bias["model"][1]
    spread_across = out_across["friction_spread"] + out_across["model_spread"]
    spread_along = out_along["friction_spread"] + out_along["model_spread"]
    total_across = (np.einsum("ti,ti->t", mean_across, mean_across) + spread_across
                    + (across_noise - np.einsum("ti,ti->t", offset, offset)))
    total_along = mean_along ** 2 + spread_along + (along_noise - np.einsum("ti,ti->t", u_des, along_ref) ** 2)
    result = {}
    for key, noise, parts, total in (("across_parts", across_noise, out_across, total_across),
                                     ("along_parts", along_noise, out_along, total_along)):
        d = {"noise": noise, **{k: parts[k] for k in PART_NAMES[1:5]}}
        d["cross"] = total - sum(d.values())
        result[key] = d
    return result
