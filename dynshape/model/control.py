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
           "closed_loop_field", "linearization"]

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
    """

    controller: str = "none"
    bandwidth: float = 10.0
    damping: float = 1.0
    gains: str = "inertia"
    kp: tuple | None = None
    kd: tuple | None = None
    saturate: bool = True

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

    @property
    def closed_loop(self) -> bool:
        return self.controller != "none"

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


def closed_loop_field(robot: Robot, kind: str):
    """Symbols and the closed-loop vector field with saturation, for building step functions.

    Returns ``(x, r, d, kp, kd, lim, field)``: ``x`` (2n) the state ``[q; qd]``, ``r`` (4n) the
    reference sample ``[q_ref, qd_ref, qdd_ref, tau_ff]``, ``d`` (n) the disturbance torque,
    ``kp, kd, lim`` (n) gains and torque limits; ``field(x, r) -> (xdot, tau_applied,
    saturated)`` (saturated: 1 where the command was clipped).
    """
    n = robot.n
    x, r, d = ca.SX.sym("x", 2 * n), ca.SX.sym("r", 4 * n), ca.SX.sym("d", n)
    kp, kd, lim = ca.SX.sym("kp", n), ca.SX.sym("kd", n), ca.SX.sym("lim", n)
    law = control_torque(robot, kind)

    def field(xs, rs):
        q, qd = xs[:n], xs[n:]
        u = law(q, qd, rs[:n], rs[n:2 * n], rs[2 * n:3 * n], rs[3 * n:], kp, kd)
        u_sat = ca.fmin(ca.fmax(u, -lim), lim)  # an infinite limit leaves the torque as it is
        return ca.vertcat(qd, robot.symbolic.forward_dynamics(q, qd, u_sat + d)), u_sat, ca.fabs(u) > lim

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
