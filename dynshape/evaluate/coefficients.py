"""The drawn friction and model coefficients of a prediction: their torques, the dry friction's
law, the quadrature of their draws and the split of the error into parts.

Viscous friction and inertial-parameter errors enter the plant as torques linear in their
coefficients along the reference (:func:`coefficient_inputs`); the dry friction is not linear in
its level (a held joint's torque is what holds it): :func:`dry_friction` is the plant's law
averaged over the joint state's spread. :func:`dynshape.predict` propagates one mean motion per
node of :func:`quadrature` and :func:`error_parts` splits the resulting mean square into the
white noise's, the friction's and the model error's parts.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import MASS_SCALE_MIN
from dynshape.measure.friction import held_band
from dynshape.task.problem import Problem

__all__ = ["PART_NAMES", "dry_friction", "coefficient_inputs", "propagate", "error_parts"]


#: The parts of the predicted mean-square error, in the order they are reported.
PART_NAMES = ("noise", "friction_bias", "friction_spread", "model_bias", "model_spread", "cross")


def dry_friction(mu: np.ndarray, sigma: np.ndarray, gain: np.ndarray,
                 level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plant's dry friction on a joint, averaged over the joint's state: ``(torque, held)``.

    The plant's dry friction (:class:`dynshape.model.control.Plant`, MuJoCo's friction loss) on a
    joint is the torque ``-gain w`` that would hold it, clipped at ``+-level``: ``w = (a + beta
    qd) / beta`` (rad/s; ``a`` the joint's acceleration without it, the other joints' friction
    included, ``qd`` its velocity) and ``gain = beta / G_jj`` (N m s/rad, ``G`` the soft
    constraint's matrix). With ``w ~ N(mu, sigma^2)`` (the state's noise spread) it returns the
    mean torque ``E[clip(-gain w, -level, level)]`` (N m) and the fraction of the time the joint
    is held, ``P(gain |w| < level)`` (the torque's slope in ``mu`` is ``-gain`` times it). All
    arrays broadcast; a zero level gives no torque and no holding.
    """
    mu, sigma, level = np.asarray(mu, float), np.asarray(sigma, float), np.asarray(level, float)
    positive = level > 0
    safe = np.where(positive, level, 1.0)
    shape, held = held_band(gain, safe, mu, sigma, 1e-9)
    return np.where(positive, -safe * shape, 0.0), np.where(positive, held, 0.0)


def coefficient_inputs(problem: Problem, ref: np.ndarray):
    """Torque input per unit of every drawn coefficient along the reference.

    Returns ``(names, G, mean, var, group)``: ``G`` (T, n, p) the joint torque the plant sees
    per unit of coefficient ``i`` at each reference sample of ``ref`` (T, 4n); ``mean``, ``var``
    (p,) the draws' mean and variance of each coefficient; ``group`` (p,) ``"friction"`` or
    ``"model"``. The coefficients are ordered: every joint's viscous coefficient, every joint's
    dry-friction level, every link's mass factor, the payload. Viscous friction ``-b qd`` is
    linear in ``b`` (its column here at the reference velocity); the dry friction is not linear
    in its level (a held joint's torque is what holds it): its columns are zero here and
    :func:`propagate` fills them. A link's mass factor ``s`` changes its ten dynamic parameters
    by ``(s - 1) pi_l`` and the payload adds a point mass at the tool frame, so the plant's extra
    torque is ``-Y(q, qd, qdd) dpi`` (the feedforward keeps the planning model), ``Y``
    Pinocchio's joint-torque regressor.
    """
    robot = problem.robot
    n = robot.n
    T = ref.shape[0]
    q, qd, qdd = ref[:, :n], ref[:, n:2 * n], ref[:, 2 * n:3 * n]
    dist = problem.disturbance
    cols, names, mean, var, group = [], [], [], [], []
    if dist.friction is not None:
        for kind, ranges, column in (("viscous", dist.friction.viscous, -qd),
                                     ("coulomb", dist.friction.coulomb, np.zeros_like(qd))):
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


def error_parts(proj, u_des, offset, along_ref, d_friction, d_model, spread, group, across_noise,
                along_noise) -> dict:
    """The across and along mean-square errors split into parts (:data:`PART_NAMES`), (T,) each.

    The tool's error at a time is ``e_ref + d + e_noise + sum_i s_i xi_i``: the reference's own
    error, the mean error's tool displacement ``d = d_friction + d_model`` ((T, m) each: the
    friction's bias and the model error's), the white-noise response, and each coefficient's
    displacements ``spread`` (T, m, q) times standardized independent draws (noise and draws
    independent). So its mean square is ``|e_ref + d|^2 + var_noise + sum |s|^2``, projected on
    the across plane (``proj`` (T, m, m)) and on the path tangent (``u_des`` (T, m)); the cross
    part is what ``|e_ref + d|^2`` has beyond the biases' squares. ``across_noise``,
    ``along_noise`` (T,): the reference's own error squared plus the noise variance; ``group``
    (q,): ``"friction"`` or ``"model"`` per column of ``spread``.
    """
    bias = {"friction": d_friction, "model": d_model}
    d_total = d_friction + d_model
    out_across, out_along = {}, {}
    for g in ("friction", "model"):
        b_across = np.einsum("tij,tj->ti", proj, bias[g])
        out_across[f"{g}_bias"] = np.einsum("ti,ti->t", b_across, b_across)
        out_along[f"{g}_bias"] = np.einsum("ti,ti->t", u_des, bias[g]) ** 2
        s = spread[:, :, group == g]
        ps = proj @ s
        out_across[f"{g}_spread"] = np.einsum("tip,tip->t", ps, ps)
        out_along[f"{g}_spread"] = np.sum(np.einsum("ti,tip->tp", u_des, s) ** 2, axis=1)
    mean_across = offset + np.einsum("tij,tj->ti", proj, d_total)
    ref_along = np.einsum("ti,ti->t", u_des, along_ref)
    mean_along = ref_along + np.einsum("ti,ti->t", u_des, d_total)
    spread_across = out_across["friction_spread"] + out_across["model_spread"]
    spread_along = out_along["friction_spread"] + out_along["model_spread"]
    total_across = (np.einsum("ti,ti->t", mean_across, mean_across) + spread_across
                    + (across_noise - np.einsum("ti,ti->t", offset, offset)))
    total_along = mean_along ** 2 + spread_along + (along_noise - ref_along ** 2)
    result = {}
    for key, noise, parts, total in (("across_parts", across_noise, out_across, total_across),
                                     ("along_parts", along_noise, out_along, total_along)):
        d = {"noise": noise, **{k: parts[k] for k in PART_NAMES[1:5]}}
        d["cross"] = total - sum(d.values())
        result[key] = d
    return result


def quadrature(names: tuple, var: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three-point Gauss rule of every coefficient's draw about its mean.

    Link mass factors are normal (Gauss-Hermite: offsets ``+-sqrt(3) sigma``, weights 1/6 each,
    2/3 at the mean), the others uniform (Gauss-Legendre: ``+-sqrt(3/5)`` half-widths, 5/18
    each, 8/18 at the mean); both integrate polynomials up to degree five in the coefficient
    exactly. Returns ``(offset, w_side, w_mean)``, (p,) each.
    """
    var = np.asarray(var, float)
    normal = np.array([name.startswith("mass:") for name in names], dtype=bool)
    offset = np.where(normal, np.sqrt(3.0 * var), np.sqrt(3.0 / 5.0) * np.sqrt(3.0 * var))
    w_side = np.where(normal, 1.0 / 6.0, 5.0 / 18.0)
    return offset, w_side, 1.0 - 2.0 * w_side
