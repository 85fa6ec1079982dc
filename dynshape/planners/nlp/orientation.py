"""The tool-orientation constraint of the NLP: a tool axis held along a world direction.

Equality (``tolerance_deg = 0``): at every knot the axis ``a(q)`` satisfies ``Nd^T a = 0``
(``Nd`` a basis of the plane orthogonal to the direction) to second order, as the path does:
value, rate ``Nd^T (J_a qd)`` and acceleration, so that the axis stays on the direction between
knots to ``O(h^6)``; one more row ``d^T a >= 0`` picks the axis along, not against, the direction.
Cone (``tolerance_deg > 0``): ``d^T a >= cos(tolerance)`` at the knots and inside every segment.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynshape.planners.nlp.constraints import ConstraintTerm, _block
from dynshape.planners.nlp.local import Local, segment_weights
from dynshape.planners.nlp.transcription import Transcription

__all__ = ["OrientationConstraint", "CONE_FRACTIONS"]

CONE_FRACTIONS = (0.25, 0.5, 0.75)


class OrientationConstraint(ConstraintTerm):
    """The problem's ``[orientation]`` at every knot (module docstring)."""

    name = "orientation"

    def blocks(self, tr: Transcription):
        orient = tr.problem.orientation
        if orient is None:
            return []
        n, K = tr.n, tr.K
        q, v, a = ca.SX.sym("q", n), ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
        axis = orient.symbolic_axis(tr.robot.symbolic.rotation(q))
        d = ca.DM(orient.direction)
        if orient.follow and orient.equality:
            return self._following(tr, q, v, a, axis)
        if orient.equality:
            Nd = ca.DM(orient.normals())
            value = Nd.T @ axis
            rate = ca.jtimes(value, q, v)
            acc = ca.jtimes(value, q, a) + ca.jtimes(rate, q, v)
            fn = ca.Function("orientation", [q, v, a], [ca.vertcat(value, rate, acc), ca.dot(d, axis)])
            res, sign = fn.map(K)(tr.Q, tr.V, tr.A)
            local = Local(ca.Function("orientation_rows", [q, v, a], [ca.vertcat(*fn(q, v, a))]), (tr.Q, tr.V, tr.A))
            out = [_block(self, label, res[2 * i:2 * i + 2, :], 0.0, 0.0, 2, K, joint_rows=False,
                          local=local, local_row=2 * i)
                   for i, label in enumerate(("orientation", "orientation rate", "orientation acceleration"))]
            out.append(_block(self, "orientation sign", sign, 0.0, np.inf, 1, K, joint_rows=False,
                              local=local, local_row=6))
            return out
        cos_tol = float(np.cos(np.radians(orient.tolerance_deg)))
        fn = ca.Function("orientation_cone", [q], [ca.dot(d, axis)])
        row = ca.Function("orientation_cone_row", [q, v, a], [ca.dot(d, axis)])
        out = [_block(self, "orientation cone", fn.map(K)(tr.Q), cos_tol, np.inf, 1, K, joint_rows=False,
                      local=Local(row, (tr.Q, tr.V, tr.A)))]
        for frac in CONE_FRACTIONS:
            z = tr.interior(frac)
            out.append(_block(self, "orientation cone", fn.map(K - 1)(z[0]), cos_tol, np.inf,
                              1, K - 1, joint_rows=False, interior=True, frac=frac,
                              local=Local(row, z, weights=segment_weights(tr.t, frac))))
        return out

    def _following(self, tr: Transcription, q, v, a, axis):
        """The axis along the path's normals: ``N(t)^T a = 0`` with ``N`` the basis orthogonal to
        the direction at each knot (:meth:`~dynshape.task.timelaw.TimeLaw.held_frames`), its rate
        ``N'^T a + N^T a'`` and acceleration ``N''^T a + 2 N'^T a' + N^T a''``, and ``d^T a >= 0``."""
        K = tr.K
        d, N, N1, N2 = tr.problem.time_law.held_frames(tr.t, tr.problem.orientation.follow)
        dk, Nk, N1k, N2k = (ca.SX.sym(name, 3, c) for name, c in (("d", 1), ("N", 2), ("N1", 2), ("N2", 2)))
        rate_axis = ca.jtimes(axis, q, v)
        acc_axis = ca.jtimes(axis, q, a) + ca.jtimes(rate_axis, q, v)
        rows = ca.vertcat(Nk.T @ axis, N1k.T @ axis + Nk.T @ rate_axis,
                          N2k.T @ axis + 2 * N1k.T @ rate_axis + Nk.T @ acc_axis, ca.dot(dk, axis))
        fn = ca.Function("orientation_following", [q, v, a, dk, Nk, N1k, N2k], [rows])
        # A (3, 2) input mapped over K knots is their (3, 2 K) side by side.
        data = (d.T, *(np.transpose(M, (1, 0, 2)).reshape(3, 2 * K) for M in (N, N1, N2)))
        res = fn.map(K)(tr.Q, tr.V, tr.A, *data)
        local = Local(fn, (tr.Q, tr.V, tr.A), data)
        out = [_block(self, label, res[2 * i:2 * i + 2, :], 0.0, 0.0, 2, K, joint_rows=False,
                      local=local, local_row=2 * i)
               for i, label in enumerate(("orientation", "orientation rate", "orientation acceleration"))]
        out.append(_block(self, "orientation sign", res[6, :], 0.0, np.inf, 1, K, joint_rows=False,
                          local=local, local_row=6))
        return out

    def explain(self, block, value, excess, bound):
        if block.label == "orientation cone":
            return (f": the tool axis is {np.degrees(np.arccos(np.clip(value, -1, 1))):.3g} deg from its direction "
                    f"(cone {np.degrees(np.arccos(np.clip(bound, -1, 1))):.3g} deg)")
        return f": residual {excess:.3g}"
