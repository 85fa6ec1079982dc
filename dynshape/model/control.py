"""Tracking controllers: the plan as the reference of a joint-space feedback loop.

The paper means its trajectories as the reference of "a trajectory tracking system". Three
controllers, all with the plan's ``(q_ref, qd_ref, qdd_ref)`` as reference and ``e = q_ref - q``:

* ``"none"``: open loop, the nominal torque ``tau_ff = rnea(q_ref, qd_ref, qdd_ref)`` only
  (the paper's simulations);
* ``"pd"``: ``tau = tau_ff + Kp e + Kd e'`` (joint PD with inverse-dynamics feedforward);
* ``"computed-torque"``: ``tau = M(q) (qdd_ref + Kp e + Kd e') + h(q, qd)`` (``h`` Coriolis,
  centrifugal and gravity); its gains act on accelerations, 1/s^2 and 1/s.

Gains (:class:`Tracking`): ``gains = "inertia"`` gives every joint the same closed-loop bandwidth
``w`` and damping ``zeta``: for ``"pd"`` ``kp_j = Mbar_j w^2``, ``kd_j = 2 zeta w Mbar_j`` with
``Mbar_j`` the largest ``M_jj`` over the joint ranges (:func:`max_inertia_diagonal`: the gains
belong to the arm, not to a plan, so no planner can buy itself stiffer gains); for
``"computed-torque"`` ``kp = w^2``, ``kd = 2 zeta w``. ``gains = "explicit"`` takes ``kp`` and
``kd`` as given (N m/rad and N m s/rad for ``"pd"``). Torques saturate at the torque limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from dynshape.cache import jit_options
from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot
from dynshape.model.casadi_robot import cholesky_solve

__all__ = ["CONTROLLERS", "Tracking", "ControlLaw", "OPEN_LOOP", "max_inertia_diagonal", "control_torque",
           "closed_loop_field", "linearization", "Plant", "saturated_control"]

CONTROLLERS = ("none", "pd", "computed-torque")
GAIN_MODES = ("inertia", "explicit")


@dataclass(frozen=True)
class ControlLaw:
    """A controller with its gains resolved for one robot.

    Attributes
    ----------
    kind : {"none", "pd", "computed-torque"}
    kp, kd : ndarray (n,)
        Position and velocity gains (N m/rad, N m s/rad for ``"pd"``; 1/s^2, 1/s for
        ``"computed-torque"``; zero for ``"none"``).
    saturate : bool
        Clip the commanded torques at the robot's torque limits.
    """

    kind: str
    kp: np.ndarray
    kd: np.ndarray
    saturate: bool = True

    @property
    def closed_loop(self) -> bool:
        return self.kind != "none"

    def to_dict(self) -> dict:
        return {"controller": self.kind, "kp": np.asarray(self.kp).tolist(), "kd": np.asarray(self.kd).tolist(),
                "saturate": self.saturate}


@dataclass(frozen=True)
class Tracking:
    """The tracking controller of a problem (its ``[tracking]`` section).

    Attributes
    ----------
    controller : {"none", "pd", "computed-torque"}
    bandwidth : float
        Closed-loop natural frequency ``w`` of every joint with ``gains = "inertia"``, rad/s.
    damping : float
        Damping ratio ``zeta``.
    gains : {"inertia", "explicit"}
        How the gains are set (module docstring).
    kp, kd : tuple of float, optional
        Explicit gains, one per joint (``gains = "explicit"``).
    saturate : bool
        Clip commanded torques at the torque limits (default True).
    rate_hz : float or None
        Sample rate of a digital controller, Hz: the state is sampled at ``t_k = k / rate_hz``,
        the torque computed there (feedforward at ``t_k`` + feedback) and held for one period
        (zero-order hold). None: the controller acts continuously.
    delay : int
        Whole controller periods between sampling and applying a torque (computation delay;
        needs ``rate_hz``).
    """

    controller: str = "none"
    bandwidth: float = 10.0
    damping: float = 1.0
    gains: str = "inertia"
    kp: tuple | None = None
    kd: tuple | None = None
    saturate: bool = True
    rate_hz: float | None = None
    delay: int = 0

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise DynshapeError(f"tracking.controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if self.gains not in GAIN_MODES:
            raise DynshapeError(f"tracking.gains must be 'inertia' or 'explicit', got {self.gains!r}")
        for name in ("bandwidth", "damping"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise DynshapeError(f"tracking.{name} must be a positive number, got {v!r}")
            # Plain floats: gains go to CasADi through raw float64 buffers.
            object.__setattr__(self, name, float(v))
        explicit = self.kp is not None or self.kd is not None
        if self.gains == "explicit" and self.controller != "none" and (self.kp is None or self.kd is None):
            raise DynshapeError("tracking.gains = 'explicit' needs both tracking.kp and tracking.kd")
        if explicit and self.gains != "explicit":
            raise DynshapeError("tracking.kp / tracking.kd are given: set tracking.gains = 'explicit'")
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if v is not None:
                arr = np.asarray(v, dtype=float)
                if arr.ndim != 1 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
                    raise DynshapeError(f"tracking.{name} must be a list of numbers >= 0, got {v!r}")
                object.__setattr__(self, name, tuple(float(x) for x in arr))
        if self.rate_hz is not None:
            v = self.rate_hz
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise DynshapeError(f"tracking.rate_hz must be a positive number, got {v!r}")
            object.__setattr__(self, "rate_hz", float(v))
        d = self.delay
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise DynshapeError(f"tracking.delay must be a whole number of controller periods >= 0, got {d!r}")
        object.__setattr__(self, "delay", int(d))
        if self.delay and self.rate_hz is None:
            raise DynshapeError("tracking.delay needs tracking.rate_hz (a delay counts controller periods)")

    @property
    def closed_loop(self) -> bool:
        return self.controller != "none"

    @property
    def digital(self) -> bool:
        """Whether the controller samples and holds (``rate_hz`` set)."""
        return self.rate_hz is not None

    @property
    def control_period(self) -> float | None:
        """``1 / rate_hz``, s (None when continuous)."""
        return None if self.rate_hz is None else 1.0 / self.rate_hz

    def law(self, robot: Robot) -> ControlLaw:
        """The controller with its gains for ``robot``."""
        n = robot.n
        if self.controller == "none":
            return ControlLaw("none", np.zeros(n), np.zeros(n), self.saturate)
        if self.gains == "explicit":
            kp, kd = np.array(self.kp), np.array(self.kd)
            for name, v in (("kp", kp), ("kd", kd)):
                if v.shape != (n,):
                    raise DynshapeError(f"tracking.{name} has {v.size} values but robot '{robot.name}' has {n} joints")
            return ControlLaw(self.controller, kp, kd, self.saturate)
        w, z = float(self.bandwidth), float(self.damping)
        scale = max_inertia_diagonal(robot) if self.controller == "pd" else np.ones(n)
        return ControlLaw(self.controller, scale * w ** 2, 2.0 * z * w * scale, self.saturate)

    def to_dict(self) -> dict:
        d = {"controller": self.controller, "saturate": self.saturate}
        if self.controller != "none":
            d["gains"] = self.gains
            if self.gains == "inertia":
                d.update(bandwidth=self.bandwidth, damping=self.damping)
            else:
                d.update(kp=list(self.kp), kd=list(self.kd))
        # Absent = continuous: left out, so continuous problems keep their fingerprints.
        if self.rate_hz is not None:
            d.update(rate_hz=self.rate_hz, delay=self.delay)
        return d


OPEN_LOOP = Tracking()


def _search_box(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Joint ranges for the inertia search; revolute ranges wider than one turn are cut to one.

    ``M(q)`` is 2 pi-periodic in every revolute angle, so one turn covers all values; an unbounded
    prismatic joint has no finite maximum of ``M_jj`` in general and is refused.
    """
    lo, hi = robot.position_limits.T.copy()
    for j, kind in enumerate(robot.kinds):
        if kind == "R" and not (hi[j] - lo[j] <= 2 * np.pi):
            lo[j], hi[j] = -np.pi, np.pi
        elif not (np.isfinite(lo[j]) and np.isfinite(hi[j])):
            raise DynshapeError(f"joint '{robot.joint_names[j]}' has no finite range for inertia gains: "
                                "set tracking.gains = 'explicit'")
    return lo, hi


def max_inertia_diagonal(robot: Robot, samples: int = 4096, starts: int = 8, seed: int = 0) -> np.ndarray:
    """``Mbar_j = max over the joint ranges of M_jj(q)``, kg m^2 (kg), (n,); once per robot.

    Deterministic global search: a scrambled Sobol sequence of ``samples`` postures (seeded) plus
    the range midpoint and the zero posture (often the outstretched, heaviest one), evaluated in
    one mapped call of the CasADi mass matrix; the ``starts`` best samples of every diagonal entry
    are then refined by bounded L-BFGS-B with the exact gradient. ``M_jj`` is smooth and, for a
    serial chain, depends only on the joints after ``j``, so this finds the maximum to the
    optimizer's tolerance.
    """
    def compute() -> np.ndarray:
        n = robot.n
        lo, hi = _search_box(robot)
        from scipy.stats import qmc  # here: scipy.stats takes a third of dynshape's import time

        u = qmc.Sobol(d=n, scramble=True, seed=seed).random(samples)
        Q = np.vstack([lo + u * (hi - lo), 0.5 * (lo + hi), np.clip(np.zeros(n), lo, hi)])
        Ms = np.asarray(robot.mapped("mass_matrix", Q.shape[0])(Q.T)).reshape(n, Q.shape[0], n)
        diag = np.stack([Ms[j, :, j] for j in range(n)], axis=1)  # (S, n)
        qs = ca.SX.sym("q", n)
        M = robot.symbolic.mass_matrix(qs)
        best = diag.max(axis=0)
        for j in range(n):
            fj = ca.Function("mjj", [qs], [-M[j, j], -ca.gradient(M[j, j], qs)])

            def fun(q, fj=fj):
                v, g = fj(q)
                return float(v), np.asarray(g).ravel()

            for i in np.argsort(-diag[:, j])[:starts]:
                r = minimize(fun, Q[i], jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                             options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 200})
                best[j] = max(best[j], -float(r.fun))
        best.flags.writeable = False
        return best

    return robot.cached(("max_inertia_diagonal", samples, starts, seed), compute)


# --- the control laws in CasADi ------------------------------------------------------------------

def control_torque(robot: Robot, kind: str) -> ca.Function:
    """The commanded (unsaturated) torque of controller ``kind``, built once per robot.

    ``(q, qd, q_ref, qd_ref, qdd_ref, tau_ff, kp, kd) -> tau`` (all (n,), N m); ``tau_ff`` is
    ``rnea(q_ref, qd_ref, qdd_ref)``; ``"computed-torque"`` evaluates the RNEA at the measured
    state instead (exact feedback linearization while unsaturated).
    """
    if kind not in CONTROLLERS:
        raise DynshapeError(f"controller must be one of {', '.join(CONTROLLERS)}, got {kind!r}")

    def build() -> ca.Function:
        n = robot.n
        names = ("q", "qd", "q_ref", "qd_ref", "qdd_ref", "tau_ff", "kp", "kd")
        q, qd, qr, qdr, qddr, tff, kp, kd = (ca.SX.sym(s, n) for s in names)
        e, ed = qr - q, qdr - qd
        if kind == "none":
            tau = tff
        elif kind == "pd":
            tau = tff + kp * e + kd * ed
        else:
            tau = robot.symbolic.inverse_dynamics(q, qd, qddr + kp * e + kd * ed)
        return ca.Function("control_" + kind.replace("-", "_"), [q, qd, qr, qdr, qddr, tff, kp, kd], [tau],
                           list(names), ["tau"], {"cse": True})

    return robot.cached(("control_torque", kind), build)


# MuJoCo's default soft-constraint parameters of a joint's friction loss (dof_solref = (0.02, 1),
# dof_solimp = (0.9, 0.95, ...)): impedance d at zero violation, its maximum and the time constant.
FRICTION_IMPEDANCE = 0.9
FRICTION_IMPEDANCE_MAX = 0.95
FRICTION_TIMECONST = 0.02  # s
# Projected Gauss-Seidel sweeps after the exact in-band solve (module docstring of Plant).
FRICTION_SWEEPS = 4


def reference_inverse_inertia(robot: Robot) -> np.ndarray:
    """``diag(M^-1)`` (n,) of the planning model at the zero posture: MuJoCo's ``dof_invweight0``.

    MuJoCo scales a dry-friction constraint's regularization with this constant (computed once,
    at ``qpos0``, and not updated when a trial changes the masses), not with the current posture's
    inertia.
    """
    return robot.cached(("reference_inverse_inertia",),
                        lambda: np.diag(np.linalg.inv(robot.mass_matrix(np.zeros(robot.n)))).copy())


class Plant:
    """The arm a simulation drives: the planning model, or one with friction and other inertias.

    ``friction`` adds per-trial inputs ``b`` (n, N m s/rad) and ``c`` (n, N m): viscous friction
    ``-b qd`` and dry friction with stiction modelled as MuJoCo models ``dof_frictionloss``: a
    soft constraint whose torque ``f`` (one per joint, ``|f_j| <= c_j``) minimizes
    ``1/2 f^T (A + R) f + f^T (a_u + beta qd)`` with ``A = M^-1``, ``a_u`` the acceleration
    without dry friction, ``R = (1 - d)/d diag(A)`` and ``beta = 2 / (d_max T)`` (MuJoCo's
    defaults ``d = 0.9``, ``d_max = 0.95``, ``T = 0.02 s``). Inside the band the joint is held
    (its acceleration cut to ``1 - d`` and its velocity damped at ``beta``); beyond it the joint
    slides against ``c``. Unlike a regularized ``sign(qd)``, this has no stiff slope for the
    integrator to resolve (its fastest mode is ``beta``, 105/s), and it agrees with MuJoCo by
    construction. The box QP is solved by the exact unconstrained solution, clipped, then
    ``FRICTION_SWEEPS`` projected Gauss-Seidel sweeps (exact when no joint or every joint
    slides; a few 1e-3 of ``c`` otherwise). ``diag(A)`` in ``R`` is taken, as MuJoCo takes it, at
    the planning model's zero posture (:func:`reference_inverse_inertia`).

    ``parametric`` adds a per-trial input ``pi`` (10 per moving link): the plant's dynamic
    parameters (:meth:`dynshape.model.casadi_robot.SymbolicRobot.parametric_dynamics`).

    Attributes
    ----------
    inputs : list of casadi.SX
        The per-trial symbols, in order ``b, c`` (friction), ``pi`` (parametric).
    names : list of str
    """

    def __init__(self, robot: Robot, friction: bool = False, parametric: bool = False):
        n = robot.n
        self.robot, self.friction, self.parametric = robot, bool(friction), bool(parametric)
        self.inputs, self.names = [], []
        if self.friction:
            self.b, self.c = ca.SX.sym("b", n), ca.SX.sym("c", n)
            self.inputs += [self.b, self.c]
            self.names += ["b", "c"]
        if self.parametric:
            self.pi = ca.SX.sym("pi", 10 * (robot.model.njoints - 1))
            self.inputs.append(self.pi)
            self.names.append("pi")

    @property
    def key(self) -> tuple:
        return ("plant", self.friction, self.parametric)

    @property
    def nominal(self) -> bool:
        """Whether this is the planning model itself (no per-trial inputs)."""
        return not (self.friction or self.parametric)

    def acceleration(self, q, qd, tau):
        """Joint accelerations of the plant under the applied torque ``tau`` (n,)."""
        sym = self.robot.symbolic
        if self.nominal:
            return sym.forward_dynamics(q, qd, tau)
        if self.parametric:
            M, bias = sym.parametric_dynamics(q, qd, self.pi)
        else:
            M, bias = sym.mass_matrix(q), sym.inverse_dynamics(q, qd, ca.SX.zeros(self.robot.n))
        if not self.friction:
            return cholesky_solve(M, tau - bias)
        n = self.robot.n
        Minv = cholesky_solve(M, ca.SX.eye(n))
        a_u = Minv @ (tau - bias - self.b * qd)
        d = FRICTION_IMPEDANCE
        G = Minv + ca.diag((1.0 - d) / d * ca.DM(reference_inverse_inertia(self.robot)))
        rhs = a_u + 2.0 / (FRICTION_IMPEDANCE_MAX * FRICTION_TIMECONST) * qd
        f = ca.fmin(ca.fmax(cholesky_solve(G, -rhs), -self.c), self.c)
        f = [f[j] for j in range(n)]
        for _ in range(FRICTION_SWEEPS):
            for j in range(n):
                res = rhs[j] + sum(G[j, k] * f[k] for k in range(n))
                f[j] = ca.fmin(ca.fmax(f[j] - res / G[j, j], -self.c[j]), self.c[j])
        return a_u + Minv @ ca.vertcat(*f)


def saturated_control(robot: Robot, kind: str, x, r, kp, kd, lim):
    """The commanded torque at state ``x`` (2n) and reference sample ``r`` (4n), clipped at
    ``lim``: ``(u_sat, saturated)`` (saturated: 1 where the command was clipped)."""
    n = robot.n
    u = control_torque(robot, kind)(x[:n], x[n:], r[:n], r[n:2 * n], r[2 * n:3 * n], r[3 * n:], kp, kd)
    u_sat = ca.fmin(ca.fmax(u, -lim), lim)  # an infinite limit leaves the torque as it is
    return u_sat, ca.fabs(u) > lim


def closed_loop_field(robot: Robot, kind: str, plant: Plant | None = None):
    """Symbols and the closed-loop vector field with saturation, for building step functions.

    Returns ``(x, r, d, kp, kd, lim, field)``: ``x`` (2n) the state ``[q; qd]``, ``r`` (4n) the
    reference sample ``[q_ref, qd_ref, qdd_ref, tau_ff]``, ``d`` (n) the disturbance torque,
    ``kp, kd, lim`` (n) gains and torque limits; ``field(x, r) -> (xdot, tau_applied,
    saturated)`` (saturated: 1 where the command was clipped). ``plant`` (default: the planning
    model) is the arm driven; its per-trial inputs are ``plant.inputs``.
    """
    n = robot.n
    x, r, d = ca.SX.sym("x", 2 * n), ca.SX.sym("r", 4 * n), ca.SX.sym("d", n)
    kp, kd, lim = ca.SX.sym("kp", n), ca.SX.sym("kd", n), ca.SX.sym("lim", n)
    plant = Plant(robot) if plant is None else plant

    def field(xs, rs):
        u_sat, sat = saturated_control(robot, kind, xs, rs, kp, kd, lim)
        return ca.vertcat(xs[n:], plant.acceleration(xs[:n], xs[n:], u_sat + d)), u_sat, sat

    return x, r, d, kp, kd, lim, field


def linearization(robot: Robot, kind: str, jit: bool = False) -> ca.Function:
    """``(x, r, kp, kd, lim) -> (A, B)``: Jacobians of the closed loop at state ``x``, ``d = 0``.

    ``A = df/dx`` (2n, 2n) includes every dependence of ``M``, ``h`` and ``g`` on ``q`` and
    ``qd`` and of the control law on the state; ``B = df/dd = [0; M^-1]`` (2n, n). It uses the
    implicit form ``dqdd/dy = M^-1 (du/dy - d rnea(q, qd, a)/dy)`` at ``a = qdd`` (differentiating
    ``M(q) a + h(q, qd) = u + d``): the O(n) RNEA is differentiated instead of the symbolic
    Cholesky solve, the same matrix from a smaller graph. Outputs are dense (buffer callers read
    nonzeros only). Built once per robot, controller and ``jit``.
    """
    def build() -> ca.Function:
        n = robot.n
        sym = robot.symbolic
        x, r, d, kp, kd, lim, field = closed_loop_field(robot, kind)
        q, qd = x[:n], x[n:]
        fx, u_sat, _ = field(x, r)
        acc = ca.substitute(fx[n:], d, ca.SX.zeros(n))
        u_sat = ca.substitute(u_sat, d, ca.SX.zeros(n))
        a = ca.SX.sym("a", n)  # qdd placeholder, substituted after differentiation
        lower = cholesky_solve(sym.mass_matrix(q), ca.substitute(ca.jacobian(u_sat, x)
                                                                 - ca.jacobian(sym.inverse_dynamics(q, qd, a), x),
                                                                 a, acc))
        A = ca.densify(ca.vertcat(ca.horzcat(ca.SX.zeros(n, n), ca.SX.eye(n)), lower))
        B = ca.densify(ca.vertcat(ca.SX.zeros(n, n), cholesky_solve(sym.mass_matrix(q), ca.SX.eye(n))))
        opts = {"cse": True, **(jit_options() if jit else {})}
        return ca.Function("closed_loop_linearization", [x, r, kp, kd, lim], [A, B],
                           ["x", "r", "kp", "kd", "lim"], ["A", "B"], opts)

    return robot.cached(("linearization", kind, bool(jit)), build)
