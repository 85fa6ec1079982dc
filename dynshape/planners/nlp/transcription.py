"""The transcription shared by every NLP term: symbols, knots and sampling grids.

Decision variables are joint positions, velocities and accelerations ``(q_k, qd_k, qdd_k)`` at
``K`` knots ``t_0 = 0 < ... < t_{K-1} = t_f``; the problem's path points are among the knots.
Between knots the motion is the quintic Hermite piece (:mod:`.hermite`). Terms sample the motion
on their own grid (rockit's ``subject_to(..., grid=)``): the knots, the path points, or a fixed
fraction of every segment (:meth:`Transcription.interior`, a constant sparse map of ``x``).

Per-knot functions (kinematics residuals, RNEA, the measure) are built and differentiated once as
SX functions and mapped over the grid; ``graph="sx"`` inlines the maps into one expression graph
(slower to build, fastest to evaluate), ``graph="mx"`` keeps them as mapped calls (builds in a
fraction of the time, evaluates its Hessian slower).

On a 6-7 joint arm (:attr:`Transcription.kernels`) the per-point functions of an ``"mx"`` graph are
large (10,000-60,000 instructions): :meth:`Transcription.point_map` evaluates them compiled one by
one (:func:`dynshape.cache.kernel`); such a program is never compiled as a whole (minutes of gcc
for no more speed).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynshape.cache import kernel
from dynshape.measure.numeric import normal_basis
from dynshape.model.casadi_call import single_threaded_casadi_blas
from dynshape.planners.nlp.hermite import Layout, interior_maps, knot_times
from dynshape.task.options import NLP_WEIGHTS
from dynshape.task.problem import Problem

__all__ = ["Transcription", "KERNEL_WORK", "large_arm"]

#: An arm whose inverse dynamics has at least this many SX instructions (6-7 joint arms: 636-1,349;
#: planar arms: 122-188) gets kernels (:attr:`Transcription.kernels`): its per-point Hessians have
#: 10,000-60,000 instructions, the planar arms' fewer than 4,000.
KERNEL_WORK = 400


def large_arm(robot) -> bool:
    """Whether ``robot``'s per-point functions are large (:data:`KERNEL_WORK`): its ``"mx"``
    programs have kernels and are never compiled whole."""
    return robot.symbolic.inverse_dynamics.n_instructions() >= KERNEL_WORK


class Transcription:
    """Symbols and grids of one program.

    Parameters
    ----------
    problem : Problem
    knots : int or None
        Number of knots K (default ``4 (P - 1) + 1``).
    graph : {"sx", "mx"}

    Attributes
    ----------
    x : casadi SX/MX (3 n K,)
        Decision vector (:class:`~.hermite.Layout`).
    Q, V, A : casadi (n, K)
        Joint positions, velocities, accelerations at the knots.
    weights : dict of casadi scalars
        The weight parameters (:data:`~dynshape.task.options.NLP_WEIGHTS`).
    scales : dict of casadi scalars
        Normalization parameters of cost terms (e.g. ``"across"``): the term's value at a
        reference motion, so that its weight is dimensionless.
    t : ndarray (K,)
        Knot times, s.
    point_index : ndarray (P,)
        Knot index of every path point.
    p_des, v_des, a_des : ndarray (K, m)
        Prescribed tool position, velocity and acceleration at the knots.
    point_tangents : ndarray (P, m)
        Unit path tangents at the path points.
    knot_tangents : ndarray (K, m)
        Unit path tangents at the prescribed positions of the knots.
    kernels : bool
        Per-point functions are compiled one by one (:meth:`point_map`): an ``"mx"`` graph of an
        arm with large per-point functions (:data:`KERNEL_WORK`).
    substeps : int
        Propagation steps per knot segment of the robust objective (:class:`.costs.RobustCost`).
    """

    def __init__(self, problem: Problem, knots: int | None = None, graph: str = "sx", substeps: int = 1):
        self.problem = problem
        self.substeps = int(substeps)
        self.robot = problem.robot
        self.n, self.m = self.robot.n, self.robot.m
        self.graph = graph
        self.kind = ca.SX if graph == "sx" else ca.MX
        self.point_times = problem.point_times()
        self.t, self.point_index = knot_times(self.point_times, knots)
        self.K = len(self.t)
        self.layout = Layout(self.n, self.K)
        law = problem.time_law
        self.p_des = law.position(self.t)
        self.v_des = law.velocity(self.t)
        self.a_des = law.acceleration(self.t)
        self.point_tangents = problem.path.tangent(problem.path.point_s())
        self.knot_tangents = problem.path.tangent(law.s(self.t))
        self.x = self.kind.sym("x", self.layout.size)
        self.weights = {name: self.kind.sym(name) for name in NLP_WEIGHTS}
        self.scales: dict = {}
        X = ca.reshape(self.x, 3 * self.n, self.K)
        n = self.n
        self.Q, self.V, self.A = X[:n, :], X[n:2 * n, :], X[2 * n:, :]
        self._interior: dict[float, tuple] = {}
        self._memo: dict = {}
        self.kernels = graph == "mx" and large_arm(self.robot)
        single_threaded_casadi_blas()  # a program's matrices are small (its docstring)

    def point_map(self, fn: ca.Function, count: int) -> ca.Function:
        """``fn`` (one grid point's SX function) mapped over ``count`` points, compiled
        (:func:`dynshape.cache.kernel`) when the program has :attr:`kernels`."""
        return (kernel(fn) if self.kernels else fn).map(count)

    def memo(self, key, build):
        """``build()`` once per ``key`` for this program (terms share per-grid functions)."""
        if key not in self._memo:
            self._memo[key] = build()
        return self._memo[key]

    @property
    def P(self) -> int:
        """Number of path points."""
        return len(self.point_index)

    @property
    def Qp(self):
        """Joint positions at the path points, casadi (n, P)."""
        return self.Q[:, self.point_index.tolist()]

    def scale(self, name: str):
        """The normalization parameter ``name`` (created on first use)."""
        if name not in self.scales:
            self.scales[name] = self.kind.sym(f"scale_{name}")
        return self.scales[name]

    def interior(self, frac: float):
        """``(q, qd, qdd)`` at fraction ``frac`` of every segment, casadi (n, K - 1) each."""
        if frac not in self._interior:
            n, K = self.n, self.K
            self._interior[frac] = tuple(ca.reshape(ca.mtimes(M, self.x), n, K - 1)
                                         for M in interior_maps(self.t, n, frac))
        return self._interior[frac]

    @staticmethod
    def normals(tangents: np.ndarray) -> np.ndarray:
        """Path-normal bases side by side, (m, (m - 1) G) for ``tangents`` (G, m)."""
        return np.hstack([normal_basis(tk) for tk in tangents])

    def parameters(self):
        """All parameters as one vector: the weights in registry order, then the scales."""
        return ca.vertcat(*[self.weights[k] for k in NLP_WEIGHTS], *self.scales.values())

    def parameter_values(self, weights: dict, scales: dict) -> np.ndarray:
        """Numeric parameter vector matching :meth:`parameters`."""
        return np.array([float(weights[k]) for k in NLP_WEIGHTS] + [float(scales[k]) for k in self.scales])
