"""Exact gradient and Hessian of the stationary across-path variance at one posture (for optimizers).

The planner's covariance objective sums over the knots ``f(q) = tr(Nb^T J(q) X(q) J(q)^T Nb)``,
``X`` the position block of the stationary covariance of the arm held at ``q`` by its controller
(:mod:`.closed_loop`). Differentiating the generic solve twice through CasADi's AD (what
``ca.hessian`` of :func:`~.closed_loop.stationary_covariance_function` does) costs ~10 ms per knot
for 7 joints; the functions here compute the same ``f``, gradient and Hessian in a fraction of it
from three ingredients:

Descriptor form
    Multiplying the error dynamics by ``M`` removes every inverse: with ``E = diag(I, M)``,
    ``A' = [[0, I], [-K, -D]]``, ``B' = [0; I]`` the covariance ``P = [[X, Y], [Y^T, Z]]`` solves
    ``A' P E^T + E P A'^T + B' S B'^T = 0``. PD: ``K = Kp + G(q)``, ``D = Kd``; computed torque:
    ``K = M Kp``, ``D = M Kd``. As in :func:`~.closed_loop.stationary_covariance_function`, ``Y`` is
    skew and ``Z`` eliminates (``Z M = X K^T + Y D^T``), leaving ``n^2`` equations in ``z`` (the lower
    triangle of ``X`` and the strict lower triangle of ``Y``)::

        E1 = D X K^T + K X D^T + K Y M - M Y K^T = S          (symmetric part)
        E2 = K X M - D Y M - M X K^T - M Y D^T = 0           (skew part)

    ``r(b, z) = L(b) z + r0 = 0``, polynomial in the posture data ``b = (M, G, J)`` (a handful of
    dense ``n x n`` products, no inverse). It has the same solution ``X`` as the reduced form.
Adjoint
    ``f = c(J)^T z``; with ``L^T lam = -c`` and the Lagrangian ``Phi(b, z) = c^T z + lam^T L(b) z``,
    ``grad_b f = d Phi / d b`` and, with the posture Jacobian ``B = db/dq`` and ``Z = dz/dq =
    -L^-1 (dr/db) B``::

        H = [B; Z]^T Hess_(b,z) Phi [B; Z] + Hess_q <grad_b Phi, b(q)>

    (``Phi`` is affine in ``z``, so there is no ``z z`` block). Three numeric solves with ``L``
    (``n^2 x n^2``: ``z``, ``lam`` and the ``n`` columns of ``Z``), dense matrix products, and two
    small symbolic functions of ``q``: ``B`` and the weighted Hessian of ``b``.
Posture data
    ``b(q) = [vec M; vec G; vec J]`` (computed torque: no ``G``), CasADi SX functions of the
    robot's mirror (:mod:`dynshape.model.symbolic`).

The value agrees with the reduced form's to rounding (1e-14 relative), the derivatives with
CasADi's automatic ones to ~1e-13. The linear solves run through a CasADi linear-solver plugin:
``"qr"`` generates C code (compiled programs), ``"lapacklu"`` evaluates faster in the virtual
machine but does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.errors import DynshapeError
from dynshape.model.robot import Robot

__all__ = ["AcrossVarianceFunctions", "across_variance_functions"]


@dataclass(frozen=True)
class AcrossVarianceFunctions:
    """The stationary across-path variance at one posture and its derivatives (CasADi MX functions).

    Every function takes ``(q (n,), nb (m, r), kp (n,), kd (n,), s (n,))``: the posture, rad; an
    orthonormal basis of the directions counted (the path normals, m x r); the controller's gains;
    the noise intensity, N^2 m^2 s.

    Attributes
    ----------
    value : casadi.Function
        ``-> f``, m^2.
    gradient : casadi.Function
        ``-> (f, g)``, ``g = df/dq`` (n,), m^2/rad.
    hessian : casadi.Function
        ``-> (f, g, H)``, ``H`` (n, n) symmetric, m^2/rad^2.
    """

    value: ca.Function
    gradient: ca.Function
    hessian: ca.Function


class _Coordinates:
    """Constant maps between the unknowns ``z`` (n^2,) and ``(X, Y)``, and the residual's rows."""

    def __init__(self, n: int):
        lower = [(i, j) for j in range(n) for i in range(j, n)]  # X: diagonal and below
        strict = [(i, j) for j in range(n) for i in range(j + 1, n)]  # Y: strictly below
        px, py = np.zeros((n * n, n * n)), np.zeros((n * n, n * n))
        for k, (i, j) in enumerate(lower):
            px[i + n * j, k] = px[j + n * i, k] = 1.0
        for k, (i, j) in enumerate(strict):
            py[i + n * j, len(lower) + k], py[j + n * i, len(lower) + k] = 1.0, -1.0
        sel = np.zeros((n * n, n))  # r0 = -sel @ s: the intensity sits on the diagonal rows of E1
        for k, (i, j) in enumerate(lower):
            if i == j:
                sel[k, i] = 1.0
        self.n = n
        self.px, self.py = ca.sparsify(ca.DM(px)), ca.sparsify(ca.DM(py))
        self.sel = ca.sparsify(ca.DM(sel))
        self.rows1 = [i + n * j for (i, j) in lower]
        self.rows2 = [i + n * j for (i, j) in strict]

    def xy(self, z):
        """``(X, Y)`` (n, n) each from ``z``."""
        n = self.n
        return ca.reshape(ca.mtimes(self.px, z), n, n), ca.reshape(ca.mtimes(self.py, z), n, n)

    def residual(self, M, K, D, X, Y):
        """``L(b) z`` as ``[lower(E1); strict lower(E2)]`` (n^2,), by matrix products."""
        E1 = D @ X @ K.T + K @ X @ D.T + K @ Y @ M - M @ Y @ K.T
        E2 = K @ X @ M - D @ Y @ M - M @ X @ K.T - M @ Y @ D.T
        return ca.vertcat(ca.vec(E1)[self.rows1], ca.vec(E2)[self.rows2])


def _unpack(b, kp, kd, n: int, m: int, kind: str):
    """``(M, K, D, J)`` of the descriptor form from the posture data ``b`` and the gains."""
    M = ca.reshape(b[:n * n], n, n)
    if kind == "pd":
        G = ca.reshape(b[n * n:2 * n * n], n, n)
        J = ca.reshape(b[2 * n * n:], m, n)
        return M, ca.diag(kp) + G, ca.diag(kd), J
    J = ca.reshape(b[n * n:], m, n)
    return M, M @ ca.diag(kp), M @ ca.diag(kd), J


def across_variance_functions(robot: Robot, kind: str, linsol: str = "qr") -> AcrossVarianceFunctions:
    """The stationary across-path variance's value, gradient and Hessian functions, built once per robot.

    Parameters
    ----------
    kind : {"pd", "computed-torque"}
    linsol : str
        CasADi linear-solver plugin for the ``n^2 x n^2`` solves (module docstring).
    """
    if kind not in ("pd", "computed-torque"):
        raise DynshapeError("an open-loop arm has no stationary covariance")

    def build() -> AcrossVarianceFunctions:
        n, m, sym = robot.n, robot.m, robot.symbolic
        co = _Coordinates(n)
        # --- posture data b(q) and its derivatives (SX) ---
        q = ca.SX.sym("q", n)
        parts = [ca.vec(sym.mass_matrix(q))]
        if kind == "pd":
            parts.append(ca.vec(sym.gravity_derivative(q)))
        parts.append(ca.vec(sym.jacobian(q)))
        b = ca.vertcat(*parts)
        nbd = b.numel()
        w = ca.SX.sym("w", nbd)
        opts = {"cse": True}
        b_fn = ca.Function("posture_data", [q], [b], opts)
        b_jac = ca.Function("posture_data_jac", [q], [b, ca.jacobian(b, q)], opts)
        b_vjp = ca.Function("posture_data_vjp", [q, w], [ca.gradient(ca.dot(w, b), q)], opts)
        b_whess = ca.Function("posture_data_whess", [q, w], [ca.hessian(ca.dot(w, b), q)[0]], opts)
        # --- the operator L(b) as an explicit matrix, for the factorization (SX, never differentiated) ---
        bs, kps, kds, zs = ca.SX.sym("b", nbd), ca.SX.sym("kp", n), ca.SX.sym("kd", n), ca.SX.sym("z", n * n)
        Ms, Ks, Ds, _ = _unpack(bs, kps, kds, n, m, kind)
        operator = ca.Function("lyapunov_operator", [bs, kps, kds],
                               [ca.jacobian(co.residual(Ms, Ks, Ds, *co.xy(zs)), zs)], opts)
        # --- the Lagrangian Phi(b, z) and its derivatives (MX, dense products) ---
        wz = ca.MX.sym("bz", nbd + n * n)
        lam, nbm = ca.MX.sym("lam", n * n), ca.MX.sym("nb", m, max(m - 1, 1))
        kpm, kdm = ca.MX.sym("kp", n), ca.MX.sym("kd", n)
        Mm, Km, Dm, Jm = _unpack(wz[:nbd], kpm, kdm, n, m, kind)
        Xm, Ym = co.xy(wz[nbd:])
        phi = ca.dot(ca.vec(Jm.T @ nbm @ nbm.T @ Jm), ca.vec(Xm)) + ca.dot(lam, co.residual(Mm, Km, Dm, Xm, Ym))
        grad_phi = ca.gradient(phi, wz)
        dirs = ca.MX.sym("V", nbd + n * n, n)
        phi_grad = ca.Function("lagrangian_grad", [wz, lam, nbm, kpm, kdm], [grad_phi[:nbd]])
        phi_hv = ca.Function("lagrangian_hv", [wz, lam, nbm, kpm, kdm, dirs],
                             [grad_phi[:nbd], ca.jtimes(grad_phi, wz, dirs)])
        bm, zm, Bm = ca.MX.sym("b", nbd), ca.MX.sym("z", n * n), ca.MX.sym("B", nbd, n)
        M2, K2, D2, _ = _unpack(bm, kpm, kdm, n, m, kind)
        r_dir = ca.Function("residual_dir", [bm, zm, kpm, kdm, Bm],
                            [ca.jtimes(co.residual(M2, K2, D2, *co.xy(zm)), bm, Bm)])

        # --- the per-posture functions ---
        qm, nb = ca.MX.sym("q", n), ca.MX.sym("nb", nbm.shape[0], nbm.shape[1])
        kp, kd, s = ca.MX.sym("kp", n), ca.MX.sym("kd", n), ca.MX.sym("s", n)
        ins, names = [qm, nb, kp, kd, s], ["q", "nb", "kp", "kd", "s"]

        def solved(bv):
            """The factorized operator's solution z and the objective's coefficients c."""
            L = operator(bv, kp, kd)
            z = ca.solve(L, ca.mtimes(co.sel, s), linsol)  # one pivoted solve: no refinement needed
            J = _unpack(bv, kp, kd, n, m, kind)[3]
            c = ca.mtimes(co.px.T, ca.vec(J.T @ nb @ nb.T @ J))
            return L, z, c

        bv = b_fn(qm)
        L, z, c = solved(bv)
        f = ca.dot(c, z)
        value = ca.Function("across_variance", ins, [f], names, ["f"])
        lamv = ca.solve(L.T, -c, linsol)
        g = b_vjp(qm, phi_grad(ca.vertcat(bv, z), lamv, nb, kp, kd))
        gradient = ca.Function("across_variance_grad", ins, [f, g], names, ["f", "g"])
        bv, Bq = b_jac(qm)
        L, z, c = solved(bv)
        lamv = ca.solve(L.T, -c, linsol)
        Zq = -ca.solve(L, r_dir(bv, z, kp, kd, Bq), linsol)
        V = ca.vertcat(Bq, Zq)
        gb, HV = phi_hv(ca.vertcat(bv, z), lamv, nb, kp, kd, V)
        H = ca.mtimes(V.T, HV) + b_whess(qm, gb)
        hessian = ca.Function("across_variance_hess", ins, [ca.dot(c, z), ca.mtimes(Bq.T, gb), 0.5 * (H + H.T)],
                              names, ["f", "g", "H"])
        return AcrossVarianceFunctions(value, gradient, hessian)

    return robot.cached(("across_variance_functions", kind, linsol), build)
