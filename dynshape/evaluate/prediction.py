"""The linearized tool-error covariance of the arm with its tracking controller, along a plan.

About the reference ``x_ref(t) = [q_ref; qd_ref]`` the tracking error ``dx`` obeys
``dx' = A(t) dx + B(t) d`` with ``A = df/dx`` of the closed-loop dynamics (every dependence of
``M``, ``h``, ``g`` and of the control law on ``q`` and ``qd``; :func:`dynshape.model.control.linearization`)
and ``B = [0; M^-1]``, both at the reference. The noise is held over each period ``h``, so the
exact discrete model is ``dx_{k+1} = Phi_k dx_k + Gamma_k d_k`` and the covariance obeys the
discrete Lyapunov recursion::

    P_{k+1} = Phi_k P_k Phi_k^T + Gamma_k Sigma Gamma_k^T,   P_0 = 0,   Sigma = diag(variance)

(every trial starts on the reference). ``Phi_k``, ``Gamma_k`` are RK4 steps of the linear system,
the Monte Carlo's own integrator, so the prediction matches the held-noise simulation to first
order exactly; ``dP/dt = A P + P A^T + B S B^T`` with ``S = variance * period`` is its white-noise
limit. The tool error ``e_p = J dq`` has covariance ``J P_qq J^T``; its across-path part is the
projection on the plane normal to the path, its along-path part the tangential one
(:mod:`.tracking_error`'s definitions to first order).

How it relates to the paper's measure: open loop with ``G = 0`` and a short horizon ``T`` from
rest, ``P_qq(T) = (T^3/3) M^-1 S M^-1`` (:mod:`dynshape.measure.gramian`), so the tool covariance is
``(T^3/3) J M^-1 S M^-T J^T``: its principal axis is the paper's ``u_max`` of
``N = [0, J M^-1, 0, ...]`` and its axis ratio the condition number (for ``S`` proportional to
``I``). With a controller, or with gravity, the same recursion stays well posed and unit
consistent, where the paper's ``N`` is not.

A digital controller (``[tracking] rate_hz``, ``delay``): the command is a state, sampled and
held, as the simulation applies it; the reference torque's age under the hold is a forcing, so
the noise-free error carries the hold's lag.

Friction and model error (``[disturbance.friction]``, ``[disturbance.model]``): each drawn
coefficient's effect is followed by a mean motion of its own (the others at their means, the
coefficient at a node of a three-point rule of its draw: :func:`~.coefficients.quadrature`), with
the dry friction statistically linearized about that mean motion, not the reference: a joint the
reference barely moves sticks, as in the plant, instead of sliding against its full level. The
mean motions reach the tool through the exact forward kinematics. The error's mean square is
split into the white noise's, the friction's and the model error's parts
(:attr:`Prediction.across_parts`).

First order in the noise: it agrees with the Monte Carlo where the errors are small (closed loop;
open loop at small noise) and not where they are not (open loop at the paper's noise, where the
tool wanders decimetres): :attr:`Prediction.linear` says which, from the predicted joint errors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dynshape.evaluate.coefficients import PART_NAMES, coefficient_inputs, error_parts, quadrature
from dynshape.evaluate.integrate import reference_samples, stage_times
from dynshape.evaluate.linear_loop import Hold, lyapunov_recursion, propagate_runs, rk4_transition
from dynshape.evaluate.monte_carlo import check_trajectory, digital_schedule
from dynshape.evaluate.stability import stable_substeps
from dynshape.evaluate.noise import check_substeps, time_grid, variance_vector
from dynshape.model.control import Tracking, linearization, reference_inverse_inertia
from dynshape.measure.closed_loop import feedback_gain
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["Prediction", "predict", "PART_NAMES"]

# Joint-angle standard deviation (rad) above which the linearization is not to be trusted: at
# ~0.1 rad (6 deg) second-order terms reach several percent of the first-order ones.
_LINEAR_STD_RAD = 0.1


@dataclass(eq=False)
class Prediction:
    """Linearized error statistics of a plan under its controller and the problem's noise.

    Attributes
    ----------
    t : ndarray (T,)
        Noise-period boundaries, s.
    P : ndarray (T, 2n, 2n)
        Covariance of ``dx = [dq; dqd]`` about the reference, rad^2 (rad^2/s, rad^2/s^2).
    tool_cov : ndarray (T, m, m)
        ``J P_qq J^T``, m^2.
    across_var, along_var : ndarray (T,)
        Across-path variance (the tool covariance projected on the plane normal to the path;
        for m = 3 both normals) and along-path variance, m^2.
    across_mean, along_mean : ndarray (T,)
        The noise-free reference's own errors (its across distance and signed along error), m:
        the mean of the linearized error, non-zero when the plan leaves the path (splines).
    normal_var, lateral_var : ndarray (T,) or None
        3-D paths: the across variance's parts along the workpiece normal and beside the seam
        (white noise only).
    across_parts, along_parts : dict of str to ndarray (T,), or None
        With ``[disturbance.friction]`` or ``[disturbance.model]``: the mean-square error at each
        time split into its parts (:data:`PART_NAMES`), m^2: ``noise`` (the noise-free
        planning arm's own error squared, a digital controller's lag included, plus the
        white-noise variance), ``friction_bias`` (the square of the mean error the friction
        causes) and ``model_bias`` (of what the model error's mean adds to it),
        ``friction_spread`` and ``model_spread`` (the variance their draws cause), ``cross`` (the
        cross terms of the mean errors: reference x friction x model; it can be negative). They
        sum to the total.
        None without friction or model error.
    coefficients : tuple of str
        Names of the drawn coefficients the sensitivities are taken to (empty without).
    tool_sensitivity : ndarray (T, m, p) or None
        Tool error per unit of each coefficient (central difference over its quadrature nodes),
        m per unit.
    tracking : Tracking
    gains : dict
    elapsed_s : float
        Wall time of the prediction, s (building the Jacobian function excluded).
    """

    t: np.ndarray
    P: np.ndarray = field(repr=False)
    tool_cov: np.ndarray = field(repr=False)
    across_var: np.ndarray = field(repr=False)
    along_var: np.ndarray = field(repr=False)
    across_mean: np.ndarray = field(repr=False)
    along_mean: np.ndarray = field(repr=False)
    tracking: Tracking = field(default_factory=Tracking)
    gains: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    normal_var: np.ndarray | None = field(default=None, repr=False)
    lateral_var: np.ndarray | None = field(default=None, repr=False)
    across_parts: dict | None = field(default=None, repr=False)
    along_parts: dict | None = field(default=None, repr=False)
    coefficients: tuple = ()
    tool_sensitivity: np.ndarray | None = field(default=None, repr=False)

    @property
    def across_rms_m(self) -> float:
        """Predicted RMS across-path error over time, mean included: ``sqrt(mean_t(mu^2 + var))``, m.

        The same statistic as :attr:`SimulationResult.across_rms_m` (all trials and times); with
        friction or model error the sum of :attr:`across_parts`.
        """
        if self.across_parts is not None:
            return float(np.sqrt(max(np.mean(sum(self.across_parts.values())), 0.0)))
        return float(np.sqrt(np.mean(self.across_mean ** 2 + self.across_var)))

    @property
    def along_rms_m(self) -> float:
        """Predicted RMS along-path error over time, mean included, m."""
        if self.along_parts is not None:
            return float(np.sqrt(max(np.mean(sum(self.along_parts.values())), 0.0)))
        return float(np.sqrt(np.mean(self.along_mean ** 2 + self.along_var)))

    def parts_rms_m(self, which: str = "across") -> dict[str, float] | None:
        """Each part's time-averaged RMS, m: ``sqrt(mean_t(part))`` (``cross`` signed:
        ``sign * sqrt(|mean|)``); their squares sum to the total's square. None without parts."""
        parts = self.across_parts if which == "across" else self.along_parts
        if parts is None:
            return None
        out = {}
        for name, v in parts.items():
            ms = float(np.mean(v))
            out[name] = float(np.copysign(np.sqrt(abs(ms)), ms))
        return out

    def disturbance_rms_m(self, which: str = "across") -> dict[str, float] | None:
        """The predicted RMS by disturbance, m: ``noise`` (the white noise with the reference's own
        error), ``friction`` (its bias and spread), ``model`` (the model error's) and ``cross``
        (signed, as in :meth:`parts_rms_m`); their squares sum to the total's square. None
        without friction or model error."""
        parts = self.across_parts if which == "across" else self.along_parts
        if parts is None:
            return None
        groups = {"noise": ("noise",), "friction": ("friction_bias", "friction_spread"),
                  "model": ("model_bias", "model_spread"), "cross": ("cross",)}
        out = {}
        for name, keys in groups.items():
            ms = float(np.mean(sum(parts[k] for k in keys)))
            out[name] = float(np.copysign(np.sqrt(abs(ms)), ms))
        return out

    @property
    def across_normal_rms_m(self) -> float | None:
        """Predicted RMS of the across error along the workpiece normal (3-D paths), m."""
        return None if self.normal_var is None else float(np.sqrt(np.mean(self.normal_var)))

    @property
    def across_lateral_rms_m(self) -> float | None:
        """Predicted RMS of the across error beside the seam (3-D paths), m."""
        return None if self.lateral_var is None else float(np.sqrt(np.mean(self.lateral_var)))

    @property
    def across_std_m(self) -> np.ndarray:
        """Across-path standard deviation over time, m (T,)."""
        return np.sqrt(np.maximum(self.across_var, 0.0))

    @property
    def along_std_m(self) -> np.ndarray:
        """Along-path standard deviation over time, m (T,)."""
        return np.sqrt(np.maximum(self.along_var, 0.0))

    @property
    def joint_std_max_rad(self) -> float:
        """Largest joint-angle standard deviation over the motion, rad."""
        n = self.P.shape[1] // 2
        return float(np.sqrt(np.max(np.diagonal(self.P[:, :n, :n], axis1=1, axis2=2))))

    @property
    def linear(self) -> bool:
        """Whether the errors are small enough for the linearization to describe them
        (largest joint standard deviation below 0.1 rad)."""
        return self.joint_std_max_rad < _LINEAR_STD_RAD

    def to_dict(self, arrays: bool = False) -> dict:
        d = {"across_rms_m": self.across_rms_m, "along_rms_m": self.along_rms_m,
             "across_normal_rms_m": self.across_normal_rms_m, "across_lateral_rms_m": self.across_lateral_rms_m,
             "joint_std_max_rad": self.joint_std_max_rad, "linear": self.linear,
             "tracking": {**self.tracking.to_dict(), **self.gains}, "elapsed_s": self.elapsed_s}
        if self.across_parts is not None:
            d.update(across_parts_rms_m=self.parts_rms_m("across"), along_parts_rms_m=self.parts_rms_m("along"),
                     across_disturbance_rms_m=self.disturbance_rms_m("across"),
                     along_disturbance_rms_m=self.disturbance_rms_m("along"))
        if arrays:
            d.update(t=self.t.tolist(), across_std_m=self.across_std_m.tolist(),
                     along_std_m=self.along_std_m.tolist())
        return d


def _mapped_linearization(problem: Problem, kind: str, count: int):
    robot = problem.robot
    return robot.cached(("linearization_map", kind, count),
                        lambda: linearization(robot, kind).map("linearization_map", "serial", count, [2, 3, 4], []))


def predict(problem: Problem, trajectory: Trajectory, tracking: Tracking | None = None,
            substeps: int | None = None) -> Prediction:
    """Linearized across- and along-path errors of ``trajectory`` under the problem's noise.

    Parameters
    ----------
    problem : Problem
        Robot, path and time law, disturbance (variance, period) and controller.
    trajectory : Trajectory
        The plan (for ``problem.robot``, lasting ``problem.duration``).
    tracking : Tracking, optional
        Overrides the problem's controller.
    substeps : int, optional
        RK4 steps per noise period, as in :func:`dynshape.simulate` (default: what the
        controller's fastest mode needs, the simulation's default too).

    Returns
    -------
    Prediction
        Across/along RMS (the Monte Carlo's statistics), their histories and the covariances.

    Raises
    ------
    DynshapeError
        A trajectory of another robot or duration, or a loop whose linearized error diverges
        along the plan (a digital controller unstable at its rate).
    """
    check_trajectory(problem, trajectory)
    robot = problem.robot
    n, m = robot.n, robot.m
    tracking = problem.tracking if tracking is None else tracking
    law = tracking.law(robot)
    if tracking.digital:
        # As the simulation: the plant alone is not stiff, one substep per controller period or
        # noise period, whichever is shorter.
        substeps, digital = digital_schedule(tracking, problem.disturbance.period,
                                             check_substeps(1 if substeps is None else substeps))
    else:
        digital = None
        substeps = check_substeps(stable_substeps(robot, law, trajectory, problem.disturbance.period)
                                  if substeps is None else substeps)
    variance = variance_vector(problem.disturbance.variance, n)
    t = time_grid(problem.duration, problem.disturbance.period)
    K, S = t.size - 1, substeps
    N = K * S
    stages = stage_times(t, S).reshape(N, 3)
    # The end of a substep is the start of the next: 2N + 1 distinct reference samples.
    times = np.concatenate([stages[:, 0], stages[-1:, 2], stages[:, 1]])
    lin = _mapped_linearization(problem, law.kind, times.size)
    t0 = time.perf_counter()
    ref = reference_samples(robot, trajectory(times, 0), trajectory(times, 1), trajectory(times, 2))
    lim = robot.torque_limits if law.saturate else np.full(n, np.inf)
    A_all, B_all = lin(ref[:, :2 * n].T, ref.T, law.kp, law.kd, np.where(np.isfinite(lim), lim, 1e300))
    A_all = np.asarray(A_all).reshape(2 * n, times.size, 2 * n).transpose(1, 0, 2)
    B_all = np.asarray(B_all).reshape(2 * n, times.size, n).transpose(1, 0, 2)
    A3 = np.stack([A_all[:N], A_all[N + 1:], A_all[1:N + 1]])
    B3 = np.stack([B_all[:N], B_all[N + 1:], B_all[1:N + 1]])
    h_sub = stages[:, 2] - stages[:, 0]

    def covariance(A3):
        Phi_sub, Gam_s = rk4_transition(A3, B3, h_sub)
        # Chain the substeps of each period under the same held sample.
        Phi_s, Gam_s = Phi_sub.reshape(K, S, 2 * n, 2 * n), Gam_s.reshape(K, S, 2 * n, n)
        Phi, Gam = Phi_s[:, 0], Gam_s[:, 0]
        for s in range(1, S):
            Phi, Gam = Phi_s[:, s] @ Phi, Phi_s[:, s] @ Gam + Gam_s[:, s]
        return Phi_sub, lyapunov_recursion(Phi, (Gam * variance) @ np.swapaxes(Gam, 1, 2))

    dist = problem.disturbance
    names, G, mean, var, group = coefficient_inputs(problem, ref)
    hold = None
    if digital is not None:
        # The plant with its torque held: the closed loop's linearization less the feedback.
        if law.kind == "pd":
            gain = np.broadcast_to(feedback_gain(robot, None, None, None, law), (times.size, n, 2 * n))
        else:
            gain = np.stack([feedback_gain(robot, r[:n], r[n:2 * n], r[2 * n:3 * n], law) for r in ref])
        gain3 = np.stack([gain[:N], gain[N + 1:], gain[1:N + 1]])
        A3 = A3 - B3 @ gain3
        tau_ff = ref[:, 3 * n:]
        hold = Hold(gain=gain[:N], tau=np.stack([tau_ff[:N], tau_ff[N + 1:], tau_ff[1:N + 1]]),
                     every=digital.every, delay=digital.delay)
    if not names and hold is None:
        Phi_sub, P = covariance(A3)
    elif not names:
        # The noise-free run's own error under the hold (its lag) and the noise covariance.
        lag_runs, P = propagate_runs(A3, B3, h_sub, S, ref[:N:S], np.zeros((3, N, n, 0)), np.zeros((1, 0)),
                                 None, None, variance, None, hold)
    else:
        viscous = coulomb = None
        if dist.friction is not None:
            viscous, coulomb = np.arange(n), np.arange(n, 2 * n)
        # One run at the mean coefficients, one with the friction's means alone (the model error's
        # bias is the difference), one without any (a digital controller's lag), and
        # two per drawn coefficient at its quadrature nodes (the other coefficients at their means):
        # the error taken as a sum of one-coefficient functions, each integrated exactly to degree
        # five, so a joint's stick-or-slide dependence on its level is followed, not linearized.
        model = group == "model"
        split = bool(model.any() and not model.all())
        offset, w_side, w_mean = quadrature(names, var)
        drawn = np.flatnonzero(var > 0)
        runs = [mean] + ([np.where(model, 0.0, mean)] if split else []) + ([np.zeros_like(mean)] if hold else [])
        for i in drawn:
            for sgn in (-1.0, 1.0):
                th = mean.copy()
                th[i] += sgn * offset[i]
                runs.append(th)
        G3 = np.stack([G[:N], G[N + 1:], G[1:N + 1]])
        m_runs, P = propagate_runs(A3, B3, h_sub, S, ref[:N:S], G3, np.array(runs), viscous, coulomb, variance,
                               reference_inverse_inertia(robot), hold)

    q_ref = trajectory(t, 0)
    J = np.asarray(robot.mapped("jacobian", t.size)(q_ref.T)).reshape(m, t.size, n).transpose(1, 0, 2)
    C = J @ P[:, :n, :n] @ np.swapaxes(J, 1, 2)
    p_ref = np.asarray(robot.mapped("position", t.size)(q_ref.T)).T
    s_foot, offset_ref = problem.path.project_extended(p_ref)
    u_foot = problem.path.tangent(np.clip(s_foot, 0.0, problem.path.length))
    time_law = problem.time_law
    u_des = problem.path.tangent(time_law.s(t))
    proj = np.eye(m) - u_foot[:, :, None] * u_foot[:, None, :]
    parts = {}
    if m == 3:
        normal, lateral = problem.path.across_axes(np.clip(s_foot, 0.0, problem.path.length))
        parts = {"normal_var": np.einsum("ti,tij,tj->t", normal, C, normal),
                 "lateral_var": np.einsum("ti,tij,tj->t", lateral, C, lateral)}
    across_var = np.einsum("tij,tji->t", proj, C)
    along_var = np.einsum("ti,tij,tj->t", u_des, C, u_des)
    along_ref = p_ref - time_law.position(t)
    if hold is not None:
        # The hold's lag belongs to the noise-free run: the reference's own error.
        lag = lag_runs[0] if not names else m_runs[len(runs) - 1 - 2 * drawn.size]
        d_lag = np.asarray(robot.mapped("position", t.size)((q_ref + lag[:, :n]).T)).T - p_ref
        offset_ref = offset_ref + np.einsum("tij,tj->ti", proj, d_lag)
        along_ref = along_ref + d_lag
    across_mean = np.linalg.norm(offset_ref, axis=1)
    along_mean = np.einsum("tm,tm->t", along_ref, u_des)
    if names:
        # Each run's mean error through the tool's own kinematics: friction's joint errors
        # (0.01-0.1 rad under weak gains) along directions the Jacobian barely sees move the tool
        # at second order.
        T, p, R = t.size, len(names), m_runs.shape[0]
        configs = (q_ref[None] + m_runs[:, :, :n]).reshape(R * T, n)
        disp = np.asarray(robot.mapped("position", R * T)(configs.T)).T.reshape(R, T, m) - p_ref
        if hold is not None:
            disp = disp - disp[len(runs) - 1 - 2 * drawn.size]  # about the noise-free run's lag
        e0 = disp[0]
        # The biases by group: the model error's is what its mean adds to the friction's (their
        # interaction included); each coefficient's quadrature correction goes to its group.
        e_fric = disp[1] if split else (np.zeros_like(e0) if model.all() else e0)
        bias = {"friction": e_fric.copy(), "model": e0 - e_fric}
        spread, spread_group = [], []
        E = np.zeros((T, m, p))  # tool error per unit coefficient (central difference)
        for r, i in zip(range(R - 2 * drawn.size, R, 2), drawn):
            lo_, hi_ = disp[r], disp[r + 1]
            Ei = w_mean[i] * e0 + w_side[i] * (lo_ + hi_)
            bias[group[i]] += Ei - e0
            spread += [np.sqrt(w_side[i]) * (lo_ - Ei), np.sqrt(w_mean[i]) * (e0 - Ei), np.sqrt(w_side[i]) * (hi_ - Ei)]
            spread_group += [group[i]] * 3
            E[:, :, i] = (hi_ - lo_) / (2.0 * offset[i])
        spread = np.stack(spread, axis=-1) if spread else np.zeros((T, m, 0))
        parts.update(tool_sensitivity=E, coefficients=names,
                     **error_parts(proj, u_des, offset_ref, along_ref, bias["friction"], bias["model"], spread,
                                   np.array(spread_group, dtype=str), across_mean ** 2 + across_var,
                                   along_mean ** 2 + along_var))
    return Prediction(**parts,
        t=t, P=P, tool_cov=C, across_var=across_var, along_var=along_var,
        across_mean=across_mean, along_mean=along_mean,
        tracking=tracking, gains=law.to_dict(), elapsed_s=time.perf_counter() - t0)
