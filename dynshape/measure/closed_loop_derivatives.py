"""Exact gradient and Hessian of the stationary across-path variance at one posture (for optimizers).

The planner's covariance objective sums over the knots ``f(q) = tr(Nb^T J(q) X(q) J(q)^T Nb)``,
``X`` the position block of the stationary covariance of the arm held at ``q`` by its controller
(:mod:`.closed_loop`). Differentiating the generic solve twice through CasADi's AD (what
``ca.hessian`` of :func:`~.closed_loop.stationary_covariance_function` does) is expensive per knot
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

    (``E1 = A1 + A1^T``, ``E2 = A2 - A2^T`` with two products each, :data:`_E1`, :data:`_E2`.)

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
Stacked directions
    Every term of ``Phi`` is a triple product of factors affine in ``(b, z)`` (``M``, ``K``, ``D``,
    ``J``, ``X``, ``Y``), so ``dr/db B`` and the first term of ``H`` are sums over the factors (pairs
    of factors) of products with the ``n`` directional derivatives stacked side by side
    (:func:`_chain_second`): about a hundred MX nodes, where ``jtimes`` of the Lagrangian's gradient
    along ``n`` directions ran ``n`` forward sweeps (7 joints: faster per knot, and for the
    program's Hessian mapped over the knots).
Posture data
    ``b(q) = [vec M; vec G; vec J]`` (computed torque: no ``G``), CasADi SX functions of the
    robot's mirror (:mod:`dynshape.model.casadi_robot`), ``G`` symmetrized from its lower triangle
    (:func:`_symmetric_from_lower`).

The value agrees with the reduced form's to rounding (1e-14 relative), the derivatives with
CasADi's automatic ones to ~1e-13. The linear solves run through a CasADi linear-solver plugin:
``"qr"`` generates C code (compiled programs), ``"lapacklu"`` evaluates faster in the virtual
machine but does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.cache import kernel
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
        """``L(b) z`` as ``[lower(E1); strict lower(E2)]`` (n^2,), by matrix products (:data:`_E1`, :data:`_E2`)."""
        table = {"M": M, "K": K, "D": D, "X": X, "Y": Y}
        A1, A2 = (_signed_sum(terms, table) for terms in (_E1, _E2))
        return ca.vertcat(ca.vec(A1 + A1.T)[self.rows1], ca.vec(A2 - A2.T)[self.rows2])


#: ``E1 = A1 + A1^T`` and ``E2 = A2 - A2^T`` of the module docstring, ``A1`` and ``A2`` as signed
#: triple products ("K'": K transposed). Each of E1's and E2's four terms is the transpose of
#: another, up to sign, for any ``K`` and ``D`` (``M``, ``X`` symmetric, ``Y`` skew), so half of
#: them and one transpose give E1 and E2; the residual and its stacked directional derivatives
#: (:func:`_second_order`) both read them, and ``<L1, E1> = <L1 + L1^T, A1>``, ``<L2, E2> =
#: <L2 - L2^T, A2>`` halve the second-order products too.
_E1 = ((1.0, "D", "X", "K'"), (1.0, "K", "Y", "M"))
_E2 = ((1.0, "K", "X", "M"), (-1.0, "D", "Y", "M"))


def _signed_sum(terms, table: dict):
    """``sum sign F1 F2 F3`` over ``terms`` (:data:`_E1`), the factors from ``table`` by name."""
    out = None
    for sign, *names in terms:
        a, b, c = (table[x[0]].T if x.endswith("'") else table[x] for x in names)
        product = a @ b @ c
        out = product if out is None else (out + product if sign > 0 else out - product)
    return out


def _unpack(b, kp, kd, n: int, m: int, kind: str):
    """``(M, K, D, J)`` of the descriptor form from the posture data ``b`` and the gains."""
    M = ca.reshape(b[:n * n], n, n)
    if kind == "pd":
        G = ca.reshape(b[n * n:2 * n * n], n, n)
        J = ca.reshape(b[2 * n * n:], m, n)
        return M, ca.diag(kp) + G, ca.diag(kd), J
    J = ca.reshape(b[n * n:], m, n)
    return M, M @ ca.diag(kp), M @ ca.diag(kd), J


def _transposed(stack, r: int, c: int, k: int):
    """``horzcat(A_1^T, ..., A_k^T)`` (c, r k) from ``stack = horzcat(A_1, ..., A_k)`` (r, c k)."""
    index = [r * c * b + i + r * j for b in range(k) for i in range(r) for j in range(c)]
    return ca.reshape(ca.vec(stack)[index], c, r * k)


class _Factor:
    """A factor of a matrix product, affine in the unknowns: its value and the stacks of its ``k``
    directional derivatives, ``horzcat(dF_i)`` and ``horzcat(dF_i^T)`` (None: a constant factor)."""

    def __init__(self, value, stack=None, k: int = 0):
        self.value, self.stack = value, stack
        r, c = value.shape
        self.stack_t = None if stack is None else _transposed(stack, r, c, k)

    @property
    def T(self) -> "_Factor":
        out = _Factor.__new__(_Factor)
        out.value, out.stack, out.stack_t = self.value.T, self.stack_t, self.stack
        return out


def _times(*mats):
    """The product of the matrices that are not None (None when all are)."""
    mats = [a for a in mats if a is not None]
    if not mats:
        return None
    out = mats[0]
    for a in mats[1:]:
        out = out @ a
    return out


def _chain_second(lam, factors: list, k: int, keys, acc: dict, sign: float = 1.0) -> None:
    """Add to ``acc`` the pieces of ``S`` (k, k) with ``S + S^T = [d^2 <lam, F1 F2 F3> / dt_i dt_j]``:
    the second derivative of ``sign`` times a triple product along ``k`` directions, each factor
    affine (:class:`_Factor`), ``keys`` the factors' names (one per distinct stack).

    One pair of factors ``(a, b)`` gives ``S_ij = <lam, L dFa_i Mid dFb_j R> = <A dFa_i Mid, dFb_j^T>``,
    ``A = R lam^T L``: all ``i`` by one product with the stack ``horzcat(dFa_i)`` and one with the
    block diagonal of ``Mid``, then all ``(i, j)`` by one ``(r c, k)^T (r c, k)`` product; a handful
    of MX nodes instead of ``k`` forward sweeps through the Lagrangian's gradient. That last product
    is linear in ``A dFa_i Mid``, so the pairs of every term sharing the stack of ``dFb`` share it
    too: ``acc[key of b]`` sums their left factors (:func:`_chain_total`).
    """
    values = [f.value for f in factors]
    for a in range(3):
        for b in range(a + 1, 3):
            if factors[a].stack is None or factors[b].stack is None:
                continue
            A = _times(_times(*values[b + 1:]), lam.T, _times(*values[:a]))
            W = factors[a].stack if A is None else A @ factors[a].stack
            mid = _times(*values[a + 1:b])
            if mid is not None:
                W = W @ ca.diagcat(*([mid] * k))
            W = W if sign == 1.0 else sign * W
            if keys[b] in acc:
                acc[keys[b]][0] = acc[keys[b]][0] + W
            else:
                acc[keys[b]] = [W, factors[b].stack_t]


def _chain_total(acc: dict, k: int):
    """``S`` (k, k) from the sums :func:`_chain_second` collected: one product per stack."""
    S = 0
    for W, stack_t in acc.values():
        size = W.numel() // k
        S = S + ca.reshape(W, size, k).T @ ca.reshape(stack_t, size, k)
    return S


@dataclass(frozen=True)
class _SecondOrder:
    """``residual_dir: (b, z, kp, kd, B) -> (dr/db) B`` (n^2, n) and ``hessian: (b, z, lam, nb, kp,
    kd, B, Z) -> S`` (n, n), ``S + S^T = [B; Z]^T Hess_(b,z) Phi [B; Z]`` (module docstring)."""

    residual_dir: ca.Function
    hessian: ca.Function


def _second_order(co: _Coordinates, n: int, m: int, kind: str, nbd: int) -> _SecondOrder:
    """The first and second directional derivatives of the residual and the Lagrangian along the
    ``n`` posture directions, from stacked matrix products (:func:`_chain_second`)."""
    k = n
    b, z, lam = ca.MX.sym("b", nbd), ca.MX.sym("z", n * n), ca.MX.sym("lam", n * n)
    nb, kp, kd = ca.MX.sym("nb", m, max(m - 1, 1)), ca.MX.sym("kp", n), ca.MX.sym("kd", n)
    B, Z = ca.MX.sym("B", nbd, k), ca.MX.sym("Z", n * n, k)
    M, K, D, J = _unpack(b, kp, kd, n, m, kind)
    X, Y = co.xy(z)
    dM = ca.reshape(B[:n * n, :], n, n * k)
    if kind == "pd":
        dK, dD = ca.reshape(B[n * n:2 * n * n, :], n, n * k), None
    else:  # K = M Kp, D = M Kd
        dK, dD = (dM @ ca.diagcat(*([ca.diag(g)] * k)) for g in (kp, kd))
    dJ = ca.reshape(B[nbd - m * n:, :], m, n * k)
    posture = {"M": _Factor(M, dM, k), "K": _Factor(K, dK, k), "D": _Factor(D, dD, k),
               "X": _Factor(X), "Y": _Factor(Y)}

    def factors(names, table):
        return [table[a[0]].T if a.endswith("'") else table[a] for a in names]

    def first(table, terms, transposed: float):
        """``horzcat`` over the directions of the derivative of ``A + transposed A^T`` (n^2, k),
        ``A = sum sign F1 F2 F3``."""
        out = 0
        for sign, *names in terms:
            F = factors(names, table)
            for a in range(3):
                if F[a].stack is None:
                    continue
                left, right = _times(*[f.value for f in F[:a]]), _times(*[f.value for f in F[a + 1:]])
                W = F[a].stack if left is None else left @ F[a].stack
                out = out + sign * (W if right is None else W @ ca.diagcat(*([right] * k)))
        out = out + _transposed(out, n, n, k) if transposed > 0 else out - _transposed(out, n, n, k)
        return ca.reshape(out, n * n, k)

    dr = ca.vertcat(first(posture, _E1, 1.0)[co.rows1, :], first(posture, _E2, -1.0)[co.rows2, :])
    residual_dir = ca.Function("residual_dir", [b, z, kp, kd, B], [dr])
    # The multipliers as matrices: <lam, r> = <L1, E1> + <L2, E2>.
    n1 = len(co.rows1)
    L1 = ca.reshape(ca.mtimes(_selection(co.rows1, n * n), lam[:n1]), n, n)
    L2 = ca.reshape(ca.mtimes(_selection(co.rows2, n * n), lam[n1:]), n, n)
    full = dict(posture, X=_Factor(X, ca.reshape(ca.mtimes(co.px, Z), n, n * k), k),
                Y=_Factor(Y, ca.reshape(ca.mtimes(co.py, Z), n, n * k), k), J=_Factor(J, dJ, k))
    acc: dict = {}
    _chain_second(nb @ nb.T, factors(("J", "X", "J'"), full), k, ("J", "X", "J'"), acc)
    for L, terms in ((L1 + L1.T, _E1), (L2 - L2.T, _E2)):
        for sign, *names in terms:
            _chain_second(L, factors(names, full), k, names, acc, sign)
    S = _chain_total(acc, k)
    hessian = ca.Function("lagrangian_second", [b, z, lam, nb, kp, kd, B, Z], [S])
    return _SecondOrder(residual_dir, hessian)


def _symmetric_from_lower(A):
    """``A`` (n, n) SX, symmetric in exact arithmetic, with its upper triangle the same nodes as its
    lower one.

    ``G = dg/dq`` is the Hessian of the potential energy, but CasADi's Jacobian of the gravity
    torques computes ``G_ij`` and ``G_ji`` by different graphs; one node per pair halves the
    graph of ``G`` and of its derivatives (7 joints: the weighted Hessian of ``G`` 23,000 ->
    7,600 instructions, its Jacobian 10,400 -> 4,900), the posture data's share of a knot's
    Hessian.
    """
    return ca.densify(ca.tril(A) + ca.tril(A, False).T)


def _selection(rows: list[int], size: int) -> ca.DM:
    """Sparse (size, len(rows)): column ``i`` the unit vector ``rows[i]``."""
    return ca.DM(ca.Sparsity.triplet(size, len(rows), list(rows), list(range(len(rows)))), 1.0)


def across_variance_functions(robot: Robot, kind: str, linsol: str = "qr",
                              compiled: bool = False) -> AcrossVarianceFunctions:
    """The stationary across-path variance's value, gradient and Hessian functions, built once per robot.

    Parameters
    ----------
    kind : {"pd", "computed-torque"}
    linsol : str
        CasADi linear-solver plugin for the ``n^2 x n^2`` solves (module docstring).
    compiled : bool
        The posture data's derivatives (SX, 7 joints: 17,000-31,000 instructions, half a knot's
        Hessian in the virtual machine), the posture data itself and the operator ``L(b)`` (8,100
        instructions: 28 us per knot in the virtual machine, 12 compiled) evaluate as compiled kernels
        (:func:`dynshape.cache.kernel`: when the cache has them). None of the three functions can
        then be generated as C nor differentiated: an optimizer that uses them must take every
        derivative from them (the NLP's large-arm programs do: Ipopt's option ``no_nlp_grad``).
    """
    wrap = kernel if compiled else (lambda fn: fn)
    if kind not in ("pd", "computed-torque"):
        raise DynshapeError("an open-loop arm has no stationary covariance")

    def build() -> AcrossVarianceFunctions:
        n, m, sym = robot.n, robot.m, robot.symbolic
        co = _Coordinates(n)
        # --- posture data b(q) and its derivatives (SX) ---
        q = ca.SX.sym("q", n)
        parts = [ca.vec(sym.mass_matrix(q))]
        if kind == "pd":
            parts.append(ca.vec(_symmetric_from_lower(sym.gravity_derivative(q))))
        parts.append(ca.vec(sym.jacobian(q)))
        b = ca.vertcat(*parts)
        nbd = b.numel()
        w = ca.SX.sym("w", nbd)
        opts = {"cse": True}
        b_fn = wrap(ca.Function("posture_data", [q], [b], opts))
        b_jac = wrap(ca.Function("posture_data_jac", [q], [b, ca.jacobian(b, q)], opts))
        b_vjp = wrap(ca.Function("posture_data_vjp", [q, w], [ca.gradient(ca.dot(w, b), q)], opts))
        b_whess = wrap(ca.Function("posture_data_whess", [q, w], [ca.hessian(ca.dot(w, b), q)[0]], opts))
        # --- the operator L(b) as an explicit matrix, for the factorization (SX, never differentiated) ---
        bs, kps, kds, zs = ca.SX.sym("b", nbd), ca.SX.sym("kp", n), ca.SX.sym("kd", n), ca.SX.sym("z", n * n)
        Ms, Ks, Ds, _ = _unpack(bs, kps, kds, n, m, kind)
        operator = wrap(ca.Function("lyapunov_operator", [bs, kps, kds],
                                    [ca.jacobian(co.residual(Ms, Ks, Ds, *co.xy(zs)), zs)], opts))
        # --- the Lagrangian Phi(b, z) and its derivatives (MX, dense products) ---
        wz = ca.MX.sym("bz", nbd + n * n)
        lam, nbm = ca.MX.sym("lam", n * n), ca.MX.sym("nb", m, max(m - 1, 1))
        kpm, kdm = ca.MX.sym("kp", n), ca.MX.sym("kd", n)
        Mm, Km, Dm, Jm = _unpack(wz[:nbd], kpm, kdm, n, m, kind)
        Xm, Ym = co.xy(wz[nbd:])
        phi = ca.dot(ca.vec(Jm.T @ nbm @ nbm.T @ Jm), ca.vec(Xm)) + ca.dot(lam, co.residual(Mm, Km, Dm, Xm, Ym))
        phi_grad = ca.Function("lagrangian_grad", [wz, lam, nbm, kpm, kdm], [ca.gradient(phi, wz)[:nbd]])
        second = _second_order(co, n, m, kind, nbd)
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
        gb = phi_grad(ca.vertcat(bv, z), lamv, nb, kp, kd)
        dr = second.residual_dir(bv, z, kp, kd, Bq)
        S = second.hessian(bv, z, lamv, nb, kp, kd, Bq, -ca.solve(L, dr, linsol))
        H = S + S.T + b_whess(qm, gb)
        hessian = ca.Function("across_variance_hess", ins, [ca.dot(c, z), ca.mtimes(Bq.T, gb), 0.5 * (H + H.T)],
                              names, ["f", "g", "H"])
        return AcrossVarianceFunctions(value, gradient, hessian)

    return robot.cached(("across_variance_functions", kind, linsol, compiled), build)
