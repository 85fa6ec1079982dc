"""CasADi mirror of the robot's kinematics and dynamics.

The ``pin`` wheel is built for ``double`` only (no ``pinocchio.casadi``), so the symbolic
algorithms are written here from the ``pin.Model`` data: joint placements, joint axes and link
inertias. They follow Pinocchio's conventions exactly (spatial vectors ordered
``[linear; angular]``, joint ``i`` moves its body with ``liMi = jointPlacement_i * M_j(q_i)``,
body quantities in local frames) so each function can be checked against its numeric twin.

Algorithms
----------
* forward kinematics: a chain of SE(3) products;
* inverse dynamics: the recursive Newton-Euler algorithm (RNEA), ``O(n)``;
* mass matrix: the composite-rigid-body algorithm (CRBA), ``O(n^2)``;
* forward dynamics: ``M qdd = tau - rnea(q, v, 0)`` solved with a symbolic Cholesky
  factorization (no symbolic inverse);
* ``gravity_derivative``: the exact Jacobian of the RNEA gravity term (algorithmic
  differentiation of an ``O(n)`` expression).

Every function is built once as an SX expression graph; callers that need it at many knots map it
(``Function.map``) instead of rebuilding it.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np
import pinocchio as pin

from dynshape.errors import ModelError

__all__ = ["SymbolicRobot", "build_symbolic", "cholesky_solve", "joint_kinds"]


# --- small SE(3) / spatial algebra helpers on casadi SX --------------------------------------

def _skew(p):
    return ca.vertcat(
        ca.horzcat(0, -p[2], p[1]),
        ca.horzcat(p[2], 0, -p[0]),
        ca.horzcat(-p[1], p[0], 0),
    )


def _rot_axis(axis: np.ndarray, angle):
    """Rodrigues' formula for a unit ``axis`` (3,) and a symbolic ``angle`` (rad)."""
    k = _skew(ca.DM(axis))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def _sym_inertia(pi):
    """The symmetric 3x3 rotational inertia from dynamic parameters ``pi[4:10]``
    (``I_xx, I_xy, I_yy, I_xz, I_yz, I_zz``)."""
    return ca.vertcat(ca.horzcat(pi[4], pi[5], pi[7]),
                      ca.horzcat(pi[5], pi[6], pi[8]),
                      ca.horzcat(pi[7], pi[8], pi[9]))


class _SE3:
    """Rigid transform ``x_parent = R x_child + p`` with casadi entries."""

    __slots__ = ("R", "p")

    def __init__(self, R, p):
        self.R = R
        self.p = p

    def __mul__(self, other: "_SE3") -> "_SE3":
        return _SE3(self.R @ other.R, self.p + self.R @ other.p)

    def act_inv_motion(self, v, w):
        """Express a parent-frame motion ``[v; w]`` in the child frame."""
        return self.R.T @ (v - ca.cross(self.p, w)), self.R.T @ w

    def act_force(self, f, n):
        """Express a child-frame force ``[f; n]`` in the parent frame."""
        Rf = self.R @ f
        return Rf, self.R @ n + ca.cross(self.p, Rf)


def _se3_from_pin(M: pin.SE3) -> _SE3:
    return _SE3(ca.DM(np.asarray(M.rotation)), ca.DM(np.asarray(M.translation)))


def joint_kinds(model: pin.Model) -> list[tuple[str, np.ndarray]]:
    """Kind (``"R"`` or ``"P"``) and unit axis in the joint frame for each joint of ``model``.

    Raises
    ------
    ModelError
        For any joint that is not a one-degree-of-freedom revolute or prismatic joint.
    """
    kinds = []
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        name = model.names[jid]
        short = jm.shortname()
        if jm.nq != 1 or jm.nv != 1:
            raise ModelError(
                f"joint '{name}' is of type {short} (nq={jm.nq}); dynshape supports serial chains "
                "of revolute and prismatic joints"
            )
        if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            kind, axis = "R", np.eye(3)["XYZ".index(short[-1])]
        elif short in ("JointModelPX", "JointModelPY", "JointModelPZ"):
            kind, axis = "P", np.eye(3)["XYZ".index(short[-1])]
        elif short == "JointModelRevoluteUnaligned":
            kind, axis = "R", np.asarray(jm.extract().axis, dtype=float)
        elif short == "JointModelPrismaticUnaligned":
            kind, axis = "P", np.asarray(jm.extract().axis, dtype=float)
        else:
            raise ModelError(f"joint '{name}' is of unsupported type {short}")
        kinds.append((kind, axis / np.linalg.norm(axis)))
    return kinds


def cholesky_solve(A, B):
    """Solve ``A X = B`` for a symmetric positive-definite symbolic ``A`` (n, n).

    A plain symbolic Cholesky factorization: ``n^3/6`` operations, smooth wherever ``A`` is
    positive definite, and much smaller expression graphs than a symbolic inverse or QR.
    """
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] ** 2
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    cols = []
    for c in range(B.shape[1]):
        y = [None] * n
        for i in range(n):
            s = B[i, c]
            for k in range(i):
                s = s - L[i][k] * y[k]
            y[i] = s / L[i][i]
        x = [None] * n
        for i in reversed(range(n)):
            s = y[i]
            for k in range(i + 1, n):
                s = s - L[k][i] * x[k]
            x[i] = s / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


class SymbolicRobot:
    """CasADi functions mirroring :class:`dynshape.Robot`'s numeric methods.

    Same names and argument order as the numeric methods; all shapes are column vectors. Each
    function is built on first access (a plan needs a few of them; building all would cost
    tens of milliseconds of a cold plan), then kept; read-only.

    Attributes
    ----------
    position : casadi.Function
        ``q (n) -> p (m)``, tool position in metres.
    rotation : casadi.Function
        ``q -> R (3, 3)``, tool orientation in the world (columns: the tool's axes).
    jacobian : casadi.Function
        ``q -> J (m, n)``.
    mass_matrix : casadi.Function
        ``q -> M (n, n)`` in kg m^2 (revolute) / kg (prismatic).
    gravity : casadi.Function
        ``q -> g (n)`` generalized gravity, N m.
    gravity_derivative : casadi.Function
        ``q -> G = dg/dq (n, n)``.
    inverse_dynamics : casadi.Function
        ``(q, v, a) -> tau (n)``.
    forward_dynamics : casadi.Function
        ``(q, v, tau) -> a (n)``.
    parametric_dynamics : casadi.Function
        ``(q, v, pi) -> (M (n, n), bias (n))``: mass matrix and ``rnea(q, v, 0)`` (gravity
        included) of the same chain with the links' dynamic parameters ``pi`` (10 per moving
        link, Pinocchio's order, inertia about the body origin) as inputs: the plant of a
        simulation whose arm differs from the planning model. Not part of :meth:`build_all`.
    joint_placements : casadi.Function
        ``q -> X (3, 4 njoints)``: every joint frame's world placement ``[R_j | p_j]`` side by
        side, joint 0 (the base) first (where the collision capsules ride). Not part of
        :meth:`build_all`.
    """

    FUNCTIONS = ("position", "rotation", "jacobian", "mass_matrix", "gravity", "gravity_derivative",
                 "inverse_dynamics", "forward_dynamics")

    def __init__(self, n: int, m: int, builders: dict):
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "_builders", builders)
        object.__setattr__(self, "_lock", threading.RLock())

    def __getattr__(self, name: str):
        builders = self.__dict__.get("_builders", {})
        if name not in builders:
            raise AttributeError(name)
        with self.__dict__["_lock"]:
            if name not in self.__dict__:
                object.__setattr__(self, name, builders[name]())
        return self.__dict__[name]

    def __setattr__(self, name, value):
        raise AttributeError("SymbolicRobot is read-only")

    def build_all(self) -> "SymbolicRobot":
        """Build every function now (what timing the mirror's build needs: access is lazy)."""
        for name in self.FUNCTIONS:
            getattr(self, name)
        return self


class _Chain:
    """Symbolic recursions over a ``pin.Model`` (tree-structured, 1-DoF joints)."""

    def __init__(self, model: pin.Model):
        self.model = model
        self.kinds = joint_kinds(model)
        self.parents = [int(p) for p in model.parents]
        self.placements = [_se3_from_pin(model.jointPlacements[j]) for j in range(model.njoints)]
        self.inertias = []
        for j in range(model.njoints):
            Y = model.inertias[j]
            self.inertias.append(
                (float(Y.mass), np.asarray(Y.lever, dtype=float), np.asarray(Y.inertia, dtype=float))
            )
        self.gravity = np.asarray(model.gravity.linear, dtype=float)

    def joint_transform(self, j: int, qj) -> _SE3:
        kind, axis = self.kinds[j - 1]
        if kind == "R":
            Xj = _SE3(_rot_axis(axis, qj), ca.DM.zeros(3))
        else:
            Xj = _SE3(ca.DM.eye(3), ca.DM(axis) * qj)
        return self.placements[j] * Xj

    def motion_subspace(self, j: int):
        """``S_j`` as (linear, angular) 3-vectors."""
        kind, axis = self.kinds[j - 1]
        a = ca.DM(axis)
        return (ca.DM.zeros(3), a) if kind == "R" else (a, ca.DM.zeros(3))

    def forward_kinematics(self, q) -> tuple[list[_SE3], list[_SE3]]:
        """Parent-to-child transforms ``liMi`` and world placements ``oMi`` of every joint."""
        li = [None] * self.model.njoints
        o = [None] * self.model.njoints
        o[0] = _SE3(ca.DM.eye(3), ca.DM.zeros(3))
        for j in range(1, self.model.njoints):
            li[j] = self.joint_transform(j, q[self.model.joints[j].idx_q])
            o[j] = o[self.parents[j]] * li[j]
        return li, o

    def _spatial_inertia_apply(self, j: int, v, w):
        """``I_j [v; w]`` for body j (force, torque about the joint frame origin)."""
        mass, c, Ic = self.inertias[j]
        c = ca.DM(c)
        f = mass * (v - ca.cross(c, w))
        n = ca.DM(Ic) @ w + ca.cross(c, f)
        return f, n

    @staticmethod
    def _parametric_inertia_apply(pi, v, w):
        """``I [v; w]`` for a body of dynamic parameters ``pi`` (10,) in Pinocchio's order
        ``[m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` (inertia about the frame origin)."""
        m, h = pi[0], pi[1:4]
        f = m * v - ca.cross(h, w)
        n = _sym_inertia(pi) @ w + ca.cross(h, v)
        return f, n

    def rnea(self, q, v, a, with_gravity: bool = True, params=None):
        """Inverse dynamics; ``params`` (10 (njoints - 1),) replaces the links' inertias by
        symbolic dynamic parameters (the planning model's constants when None)."""
        nj = self.model.njoints
        li, _ = self.forward_kinematics(q)
        vel = [None] * nj
        acc = [None] * nj
        vel[0] = (ca.DM.zeros(3), ca.DM.zeros(3))
        # The base accelerates upward at -g: gravity enters every body through its acceleration.
        acc[0] = (ca.DM(-self.gravity if with_gravity else np.zeros(3)), ca.DM.zeros(3))
        forces = [None] * nj
        for j in range(1, nj):
            idx = self.model.joints[j].idx_v
            Sv, Sw = self.motion_subspace(j)
            pv, pw = li[j].act_inv_motion(*vel[self.parents[j]])
            vj = (pv + Sv * v[idx], pw + Sw * v[idx])
            pa, paw = li[j].act_inv_motion(*acc[self.parents[j]])
            # a_j = X a_parent + S qdd + v_j x (S qd)
            mv, mw = Sv * v[idx], Sw * v[idx]
            cross_v = ca.cross(vj[1], mv) + ca.cross(vj[0], mw)
            cross_w = ca.cross(vj[1], mw)
            aj = (pa + Sv * a[idx] + cross_v, paw + Sw * a[idx] + cross_w)
            vel[j], acc[j] = vj, aj
            if params is None:
                fI, nI = self._spatial_inertia_apply(j, *aj)
                hv, hw = self._spatial_inertia_apply(j, *vj)
            else:
                pj = params[10 * (j - 1):10 * j]
                fI, nI = self._parametric_inertia_apply(pj, *aj)
                hv, hw = self._parametric_inertia_apply(pj, *vj)
            # f_j = I a + v x* (I v)
            forces[j] = [fI + ca.cross(vj[1], hv), nI + ca.cross(vj[1], hw) + ca.cross(vj[0], hv)]
        tau = [None] * self.model.nv
        for j in reversed(range(1, nj)):
            Sv, Sw = self.motion_subspace(j)
            f, n = forces[j]
            tau[self.model.joints[j].idx_v] = ca.dot(Sv, f) + ca.dot(Sw, n)
            p = self.parents[j]
            if p > 0:
                pf, pn = li[j].act_force(f, n)
                forces[p][0] = forces[p][0] + pf
                forces[p][1] = forces[p][1] + pn
        return ca.vertcat(*tau)

    def crba(self, q, params=None):
        """Composite-rigid-body algorithm: joint-space inertia matrix (n, n); ``params`` as
        for :meth:`rnea`."""
        nj = self.model.njoints
        nv = self.model.nv
        li, _ = self.forward_kinematics(q)
        # Composite inertias as 6x6 matrices in each joint frame.
        Ic = [None] * nj
        for j in range(1, nj):
            if params is not None:
                pj = params[10 * (j - 1):10 * j]
                hx = _skew(pj[1:4])
                Ic[j] = ca.vertcat(ca.horzcat(pj[0] * ca.SX.eye(3), -hx), ca.horzcat(hx, _sym_inertia(pj)))
                continue
            mass, c, Iw = self.inertias[j]
            cx = _skew(ca.DM(c))
            Ic[j] = ca.vertcat(
                ca.horzcat(mass * ca.DM.eye(3), -mass * cx),
                ca.horzcat(mass * cx, ca.DM(Iw) - mass * (cx @ cx)),
            )
        X = [None] * nj  # force transform child -> parent, 6x6
        for j in range(1, nj):
            R, p = li[j].R, li[j].p
            X[j] = ca.vertcat(
                ca.horzcat(R, ca.SX.zeros(3, 3)),
                ca.horzcat(_skew(p) @ R, R),
            )
        for j in reversed(range(2, nj)):
            par = self.parents[j]
            if par > 0:
                Ic[par] = Ic[par] + X[j] @ Ic[j] @ X[j].T
        M = ca.SX.zeros(nv, nv)
        for j in range(1, nj):
            Sv, Sw = self.motion_subspace(j)
            S = ca.vertcat(Sv, Sw)
            F = Ic[j] @ S  # force in frame j
            ij = self.model.joints[j].idx_v
            M[ij, ij] = ca.dot(S, F)
            k = j
            while self.parents[k] > 0:
                F = X[k] @ F
                k = self.parents[k]
                Sv, Sw = self.motion_subspace(k)
                ik = self.model.joints[k].idx_v
                val = ca.dot(ca.vertcat(Sv, Sw), F)
                M[ij, ik] = val
                M[ik, ij] = val
        return M


def build_symbolic(model: pin.Model, frame_id: int, rows: list[int]) -> SymbolicRobot:
    """Build the CasADi mirror of ``model`` for the tool frame ``frame_id``.

    Parameters
    ----------
    model : pinocchio.Model
        Serial (or tree) chain of 1-DoF revolute/prismatic joints.
    frame_id : int
        Frame whose origin is the tool point.
    rows : list of int
        World coordinates kept as the task (``[0, 1]`` for ``xy``, ``[0, 1, 2]`` for ``xyz``).
    """
    chain = _Chain(model)
    n = model.nv
    q = ca.SX.sym("q", n)
    v = ca.SX.sym("v", n)
    a = ca.SX.sym("a", n)
    tau = ca.SX.sym("tau", n)
    pi = ca.SX.sym("pi", 10 * (model.njoints - 1))
    memo: dict = {}

    def once(key, build):
        if key not in memo:
            memo[key] = build()
        return memo[key]

    def tool():  # the tool frame's placement and its task coordinates
        def build():
            frame = model.frames[frame_id]
            _, o = chain.forward_kinematics(q)
            oMf = o[frame.parentJoint] * _se3_from_pin(frame.placement)
            return oMf, ca.vertcat(*[oMf.p[r] for r in rows])
        return once("tool", build)

    def mass():
        return once("M", lambda: chain.crba(q))

    def gravity():
        return once("g", lambda: chain.rnea(q, ca.SX.zeros(n), ca.SX.zeros(n), with_gravity=True))

    def forward():
        bias = chain.rnea(q, v, ca.SX.zeros(n), with_gravity=True)
        return cholesky_solve(mass(), tau - bias)

    def placements():
        _, o = chain.forward_kinematics(q)
        return ca.horzcat(*[ca.horzcat(X.R, X.p) for X in o])

    def fn(name, ins, outs, in_names, out_names):
        return lambda: ca.Function(name, ins, outs(), in_names, out_names, {"cse": True})

    return SymbolicRobot(n, len(rows), {
        "position": fn("position", [q], lambda: [tool()[1]], ["q"], ["p"]),
        "rotation": fn("rotation", [q], lambda: [tool()[0].R], ["q"], ["R"]),
        "jacobian": fn("jacobian", [q], lambda: [ca.jacobian(tool()[1], q)], ["q"], ["J"]),
        "mass_matrix": fn("mass_matrix", [q], lambda: [mass()], ["q"], ["M"]),
        "gravity": fn("gravity", [q], lambda: [gravity()], ["q"], ["g"]),
        "gravity_derivative": fn("gravity_derivative", [q], lambda: [ca.jacobian(gravity(), q)], ["q"], ["G"]),
        "inverse_dynamics": fn("inverse_dynamics", [q, v, a],
                               lambda: [chain.rnea(q, v, a, with_gravity=True)], ["q", "v", "a"], ["tau"]),
        "joint_placements": fn("joint_placements", [q], lambda: [placements()], ["q"], ["X"]),
        "forward_dynamics": fn("forward_dynamics", [q, v, tau], lambda: [forward()], ["q", "v", "tau"], ["a"]),
        "parametric_dynamics": fn("parametric_dynamics", [q, v, pi],
                                  lambda: [chain.crba(q, pi), chain.rnea(q, v, ca.SX.zeros(n), True, pi)],
                                  ["q", "v", "pi"], ["M", "bias"]),
    })
