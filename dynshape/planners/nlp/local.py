"""Per-knot constraint structure and the exact Lagrangian Hessian it gives.

Most constraint rows of the program are one small function of one grid point's ``(q, qd, qdd)``:
the path residuals and the orientation rows at a knot, the torques at a knot or inside a segment
(where the sample is a fixed linear combination of the segment's two knots). CasADi's automatic
Hessian of the whole graph colours the ``3 n K`` variables and runs every mapped function once
per direction (~``3 n`` directions per knot); here a block that declares its :class:`Local` form
contributes ``sum_j lam_j^T Hess g(z_j)`` instead, from one exact ``3 n x 3 n`` Hessian per grid
point (the function's own SX Hessian, mapped over the points), carried to the decision vector by
the sample's linear map ``z_j = (W_j kron I_n) [x_j; x_{j+1}]`` and summed into the sparse upper
triangle. The Hessian is the exact one: only its evaluation is structured.

The constraint Jacobian likewise (:func:`local_jacobian`): one exact ``r x 3 n`` Jacobian per grid
point (times the same linear map), scattered to the blocks' rows; CasADi's Jacobian of the other
blocks' expressions fills their rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dynshape.planners.nlp.hermite import hermite_rows, sparse_dm

__all__ = ["Local", "segment_weights", "local_hessian", "local_jacobian"]


@dataclass(eq=False)
class Local:
    """The rows of one or more blocks as one function of a grid point's sample.

    Attributes
    ----------
    fn : casadi Function
        ``(q, qd, qdd, *data) -> rows (r, 1)`` at one grid point (SX).
    z : tuple of casadi (n, G)
        ``(Q, V, A)`` at the ``G`` grid points, expressions of ``x``.
    data : tuple of array (., G)
        Constant per-point inputs of ``fn`` after ``(q, qd, qdd)``.
    weights : ndarray (G, 3, 3 w) or None
        ``z_j = (W_j kron I_n) [x_j; ...; x_{j+w-1}]``: a point inside segment ``j`` (``w = 2``);
        None: the point is knot ``j`` itself.
    """

    fn: ca.Function
    z: tuple
    data: tuple = ()
    weights: np.ndarray | None = None

    @property
    def points(self) -> int:
        return int(self.z[0].shape[1])

    @property
    def window(self) -> int:
        return 1 if self.weights is None else int(self.weights.shape[2]) // 3

    def _point(self) -> tuple:
        """``(z, data, rows, W, lift)``: the point's SX symbols, ``fn``'s rows at them, and the
        window's weights with their lift ``W kron I_n`` (None, None at a knot)."""
        fn = self.fn
        n = fn.size1_in(0)
        z = ca.SX.sym("z", 3 * n)
        data = [ca.SX.sym(f"d{i}", fn.sparsity_in(3 + i)) for i in range(fn.n_in() - 3)]
        rows = fn(z[:n], z[n:2 * n], z[2 * n:], *data)
        if self.weights is None:
            return z, data, rows, None, None
        W = ca.SX.sym("W", 3, 3 * self.window)
        return z, data, rows, W, ca.kron(W, ca.SX.eye(n))

    def point_hessian(self) -> tuple[ca.Function, ca.Sparsity] | None:
        """``(z, *data, lam[, W]) -> nonzeros of triu(Hess_y lam^T fn)`` and its pattern, or None (linear rows)."""
        z, data, rows, W, lift = self._point()
        lam = ca.SX.sym("lam", self.fn.size1_out(0))
        H = ca.hessian(ca.dot(lam, rows), z)[0]
        if lift is not None:
            H = ca.mtimes(lift.T, ca.mtimes(H, lift))
        H = ca.triu(H)
        if H.nnz() == 0:
            return None
        args = [z, *data, lam] + ([] if W is None else [W])
        return ca.Function("local_hess", args, [ca.vertcat(*H.nonzeros())]), H.sparsity()

    def point_jacobian(self) -> tuple[ca.Function, ca.Sparsity] | None:
        """``(z, *data[, W]) -> nonzeros of d fn / d y`` (y: the point's window of knots) and its
        pattern (r, 3 n w), or None (rows constant in x)."""
        z, data, rows, W, lift = self._point()
        J = ca.jacobian(rows, z)
        if lift is not None:
            J = ca.mtimes(J, lift)
        if J.nnz() == 0:
            return None
        args = [z, *data] + ([] if W is None else [W])
        return ca.Function("local_jac", args, [ca.vertcat(*J.nonzeros())]), J.sparsity()

    def arguments(self) -> list:
        """The mapped per-point functions' arguments after the point's own: data, then weights."""
        out = [ca.DM(np.asarray(d, float)) for d in self.data]
        if self.weights is not None:
            out.append(ca.DM(np.hstack(list(self.weights))))
        return out


def segment_weights(t: np.ndarray, frac: float) -> np.ndarray:
    """``W_j`` (K - 1, 3, 6) of the sample at ``frac`` of every segment (as :func:`.hermite.interior_maps`)."""
    h = np.diff(np.asarray(t, float))
    rows = hermite_rows(frac)
    scale = np.stack([np.ones_like(h), h, h ** 2, np.ones_like(h), h, h ** 2], axis=1)  # (K-1, 6)
    return np.stack([rows[o][None, :] * scale / h[:, None] ** o for o in range(3)], axis=1)


def _by_form(blocks: list, starts: np.ndarray) -> tuple[dict[int, list], list]:
    """The blocks with a :class:`Local` form grouped by that form, and the others, in row order:
    ``(block, first row)`` each (``starts``: the first row of every block)."""
    groups: dict[int, list] = {}
    others: list = []
    for b, start in zip(blocks, starts):
        if b.local is None:
            others.append((b, int(start)))
        else:
            groups.setdefault(id(b.local), []).append((b, int(start)))
    return groups, others


def local_hessian(blocks: list, starts: np.ndarray, lam_g, n: int, size: int, point_map):
    """``triu(sum lam^T Hess g)`` of the blocks with a :class:`Local` form, (size, size) casadi MX,
    and the rows left to the automatic Hessian: ``(expression, multipliers)`` of the other blocks.

    ``starts``: the first row of every block in the constraint vector; ``lam_g`` its multipliers;
    ``point_map(fn, count)`` maps a per-point function over the grid
    (:meth:`.transcription.Transcription.point_map`).
    """
    groups, others = _by_form(blocks, starts)
    rest = [(b.expr, lam_g[start:start + b.size]) for b, start in others]
    values, rows, cols = [], [], []
    for members in groups.values():
        local = members[0][0].local
        form = local.point_hessian()
        if form is None:
            continue  # rows linear in x: no Hessian
        hfn, sp = form
        G, r = local.points, local.fn.size1_out(0)
        pieces, row = [], 0
        for b, start in sorted(members, key=lambda m: m[0].local_row):
            rb = b.size // G
            if b.local_row > row:
                pieces.append(ca.MX(b.local_row - row, G))
            pieces.append(ca.reshape(lam_g[start:start + b.size], rb, G))
            row = b.local_row + rb
        if row < r:
            pieces.append(ca.MX(r - row, G))
        extra = local.arguments()
        args = [ca.vertcat(*local.z), *extra[:len(local.data)], ca.vertcat(*pieces), *extra[len(local.data):]]
        values.append(ca.vec(point_map(hfn, G)(*args)))
        lr, lc = (np.asarray(v) for v in sp.get_triplet())
        off = 3 * n * np.arange(G)
        rows.append((lr[None, :] + off[:, None]).ravel())
        cols.append((lc[None, :] + off[:, None]).ravel())
    rest = (ca.vertcat(*[e for e, _ in rest]), ca.vertcat(*[m for _, m in rest])) if rest else (ca.MX(0, 1),) * 2
    if not values:
        return None, rest
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    key, inverse = np.unique(cols * size + rows, return_inverse=True)  # column-major, duplicates summed
    ur, uc = (key % size).tolist(), (key // size).tolist()
    pattern = ca.Sparsity.triplet(size, size, ur, uc)
    if pattern.nnz() != key.size or pattern.get_triplet() != (ur, uc):
        raise AssertionError("local Hessian pattern out of column-major order")  # a programming error
    gather = sparse_dm(inverse.tolist(), list(range(inverse.size)), [1.0] * inverse.size, key.size, inverse.size)
    return ca.MX(pattern, ca.mtimes(gather, ca.vertcat(*values))), rest


def local_jacobian(blocks: list, starts: np.ndarray, rest_jacobian, n: int, size: int, point_map):
    """``d g / d x`` (rows of ``g``, size) casadi MX: the blocks with a :class:`Local` form from their
    per-point Jacobians, the others from ``rest_jacobian(expression)`` (their stacked expressions,
    in row order) placed at their rows. None when no block has a local form. ``point_map`` as
    :func:`local_hessian`'s.
    """
    groups, others = _by_form(blocks, starts)
    rest_expr = [b.expr for b, _ in others]
    rest_rows = [row for b, start in others for row in range(start, start + b.size)]
    if not groups:
        return None
    n_g = int(sum(b.size for b in blocks))
    values, rows, cols, index, offset = [], [], [], [], 0
    for members in groups.values():
        local = members[0][0].local
        form = local.point_jacobian()
        if form is None:
            continue  # constant rows: no Jacobian
        jfn, sp = form
        G, r = local.points, local.fn.size1_out(0)
        base, stride = np.full(r, -1), np.zeros(r, int)  # row of output i at point j: base + stride j
        for b, start in members:
            rb = b.size // G
            base[b.local_row:b.local_row + rb] = start + np.arange(rb)
            stride[b.local_row:b.local_row + rb] = rb
        lr, lc = (np.asarray(v) for v in sp.get_triplet())
        keep = base[lr] >= 0  # outputs no block uses are dropped
        j = np.arange(G)[:, None]
        rows.append((base[lr][keep][None, :] + stride[lr][keep][None, :] * j).ravel())
        cols.append((lc[keep][None, :] + 3 * n * j).ravel())
        index.append((offset + np.flatnonzero(keep)[None, :] + sp.nnz() * j).ravel())
        values.append(ca.vec(point_map(jfn, G)(ca.vertcat(*local.z), *local.arguments())))
        offset += sp.nnz() * G
    jac = ca.MX(n_g, size)
    if values:
        rows, cols, index = np.concatenate(rows), np.concatenate(cols), np.concatenate(index)
        order = np.lexsort((rows, cols))  # column-major
        ur, uc = rows[order].tolist(), cols[order].tolist()
        pattern = ca.Sparsity.triplet(n_g, size, ur, uc)
        if pattern.nnz() != len(ur) or pattern.get_triplet() != (ur, uc):
            raise AssertionError("local Jacobian rows overlap")  # a programming error
        gather = sparse_dm(list(range(len(ur))), index[order].tolist(), [1.0] * len(ur), len(ur), offset)
        jac = ca.MX(pattern, ca.mtimes(gather, ca.vertcat(*values)))
    if rest_expr:
        place = sparse_dm(rest_rows, list(range(len(rest_rows))), [1.0] * len(rest_rows), n_g, len(rest_rows))
        jac = jac + ca.mtimes(place, rest_jacobian(ca.vertcat(*rest_expr)))
    return jac
