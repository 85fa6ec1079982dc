"""Every exactly aligned posture at each path point, for one or two redundant joints (m = 2).

The self-motion is parametrized by the ``r = n - m`` free joints (:func:`scan_free_joints`), every
IK branch of the solved joints is carried along a grid of the scanned free joint (:mod:`.scan`),
and the signed alignment residual ``rho = n^T W t / tr W`` is bracketed between neighbouring
samples and refined to machine precision (:mod:`.roots`). ``rho`` vanishes exactly where ``t`` is
an eigenvector of ``W``: at ``u_max`` along ``t`` and at ``u_min`` along ``t``; only the first kind
is kept (the measured deviation of ``u_max`` below :data:`.common.ALIGNED_DEG`).

* r = 1: the self-motion at a point is a set of closed curves; the grid samples it on each
  branch sheet, and fold bridges join the sheets where the parametrization folds.
* r = 2: the aligned postures form curves on the 2-D self-motion. For each value of the first
  free joint on ``outer_grid`` values (held), the r = 1 scan runs along the second: every held
  value contributes the points where the aligned curves cross it, a discrete sample of the
  curves (the NLP then slides the chain along them).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.measure.numeric import gravity_acts
from dynshape.model.ik import solve_ik_batch
from dynshape.model.redundancy import one_turn_range
from dynshape.model.robot import Robot
from dynshape.planners.nlp.aligned.common import AlignedSet, alignment_terms, gram, kinematics, measured_set, revolute
from dynshape.planners.nlp.aligned.multistart import project_aligned
from dynshape.planners.nlp.aligned.roots import least_deviation, refine_roots
from dynshape.planners.nlp.aligned.scan import Slices, edges, grid, solve_slices

__all__ = ["enumerate_aligned", "scan_free_joints", "can_enumerate"]


def can_enumerate(robot: Robot) -> bool:
    """Whether :func:`enumerate_aligned` applies: a 2-D task and one or two redundant joints."""
    return robot.m == 2 and robot.n - robot.m in (1, 2)


def _null_direction(A: np.ndarray) -> np.ndarray:
    """Unit null vector (S, n) of ``A`` (S, n - 1, n) (the last right singular vector)."""
    return np.linalg.svd(A)[2][:, -1, :]


def scan_free_joints(robot: Robot, points: np.ndarray, tangents: np.ndarray, samples: int = 32,
                     seed: int = 0) -> tuple[int, ...]:
    """The free joints of the scan, in scan order: (scanned,) for r = 1, (held, scanned) for r = 2.

    Each is the joint that moves fastest along the curve its grid samples, so that a grid step
    is a short step along that curve (median over ``samples`` seeded random postures per path
    point, landed on the curves):

    * r = 1, the scanned joint: the largest ``|v_j|`` of the self-motion's unit tangent ``v``
      (null space of J; postures at the first, middle and last point, landed by
      :func:`~dynshape.model.ik.solve_ik_batch`). ``|v_j|`` vanishes at a fold of that joint's parametrization, where the
      grid samples the self-motion coarsely (the fold bridges still join the sheets there).
    * r = 2, the held joint: the largest component of the unit tangent of the aligned curves
      (null space of ``d/dq [p(q); rho(q)]`` at aligned postures at every path point: random
      postures projected onto the aligned set, :func:`~.multistart.project_aligned`). Its grid values
      then cross the aligned curves most densely: on the planar 4R the best chain found differs
      by up to 4 in sum log cond between held joints, and this picks the best one. The scanned
      joint: the fastest along the slices (null space of ``[J; e_held]``).

    :func:`dynshape.model.free_joints.choose_free_joints` chooses for a search instead (it keeps
    the paper's first n - m joints whenever their solved Jacobian is not near singular), which
    for r = 2 is the worst held joint on the planar 4R cases.
    """
    n, m = robot.n, robot.m
    r = n - m
    if r not in (1, 2):
        return tuple(range(r))
    points = np.atleast_2d(points)
    units = np.atleast_2d(tangents) / np.linalg.norm(np.atleast_2d(tangents), axis=1, keepdims=True)
    rng = np.random.default_rng([seed, 0xA11])
    box = one_turn_range(robot, range(n))
    if r == 1:
        landed = []
        for j in sorted({0, len(points) // 2, len(points) - 1}):
            Q, ok = solve_ik_batch(robot, points[j], rng.uniform(box[:, 0], box[:, 1], size=(samples, n)))
            landed.append(Q[ok])
        Q = np.concatenate(landed)
        if len(Q) == 0:
            return (0,)
        return (int(np.argmax(np.median(np.abs(_null_direction(kinematics(robot, Q)[1])), axis=0))),)
    # r = 2: every path point (the medians of the first, middle and last alone swap close joints)
    P = len(points)
    start = rng.uniform(box[:, 0], box[:, 1], size=(P * samples, n))
    Q, res, JF, _, _, margin = project_aligned(robot, start, np.repeat(points, samples, axis=0),
                                               np.repeat(units, samples, axis=0), with_condition=False)
    ok = (res < 1e-10) & (margin >= 0)
    if not ok.any():
        return 0, 1
    Q = Q[ok]
    held = int(np.argmax(np.median(np.abs(_null_direction(JF[ok])), axis=0)))
    J = kinematics(robot, Q)[1]  # (S, m, n)
    E = np.broadcast_to(np.eye(n)[held], (len(Q), 1, n))
    speed = np.median(np.abs(_null_direction(np.concatenate([J, E], axis=1))), axis=0)
    speed[held] = -1.0
    return held, int(np.argmax(speed))


def enumerate_aligned(robot: Robot, points: np.ndarray, tangents: np.ndarray,
                      free: Sequence[int] | None = None, grid_size: int | None = None, outer_grid: int = 36,
                      coarse_every: int = 10, seeds_per_joint: int = 2, match_tol: float = 1.0,
                      fold_tol: float = 1.5, refine: str = "batched", fallback: bool = True) -> list[AlignedSet]:
    """Every exactly aligned posture (``u_max`` along the tangent) at each path point.

    Parameters
    ----------
    robot : Robot
        Task ``"xy"`` (m = 2) and n = 3 or 4 joints (:func:`can_enumerate`).
    points : ndarray (P, 2)
        Path points, m.
    tangents : ndarray (P, 2)
        Path tangents at the points (need not be unit).
    free : sequence of int, optional
        The r free joints in scan order (default :func:`scan_free_joints`): for r = 2 the first
        is held on ``outer_grid`` values and the second is scanned.
    grid_size : int, optional
        Samples of the scanned free joint over its range (a full turn, or its limits); default
        180 for r = 1 (2 deg over a turn), 90 for r = 2.
    outer_grid : int
        r = 2: values of the held free joint, i.e. how densely the aligned curves are sampled
        (10 deg over a turn by default).
    coarse_every : int
        Every ``coarse_every``-th grid value gets the full IK branch search (a seed grid of
        ``seeds_per_joint ** m`` Newton starts); the others are seeded from those.
    match_tol, fold_tol : float
        rad (max-abs joint distance): neighbouring samples on one branch sheet, and the two
        samples a fold bridge joins.
    refine : {"batched", "brentq"}
        Root refinement: all brackets at once (Illinois) or :func:`scipy.optimize.brentq` per
        bracket (the reference); both to machine precision.
    fallback : bool
        At a point without aligned postures, return its least-deviation postures
        (``AlignedSet.exact = False``) instead of an empty set.

    Returns
    -------
    list of AlignedSet
        One per path point.

    Raises
    ------
    DynshapeError
        Not a 2-D task with one or two redundant joints, or the wrong number of free joints.
    """
    points = np.atleast_2d(np.asarray(points, float))
    tangents = np.atleast_2d(np.asarray(tangents, float))
    n, m = robot.n, robot.m
    r = n - m
    if not can_enumerate(robot):
        raise DynshapeError(f"enumerate_aligned needs a 2-D task and 1 or 2 redundant joints; robot "
                            f"'{robot.name}' has n = {n}, m = {m} (use aligned_multistart)")
    free = scan_free_joints(robot, points, tangents) if free is None else tuple(int(j) for j in free)
    if len(set(free)) != r or len(free) != r or not all(0 <= j < n for j in free):
        raise DynshapeError(f"free joints {list(free)}: robot '{robot.name}' needs {r} distinct joint indices "
                            f"(0..{n - 1}), one per redundant joint")
    grid_size = (180 if r == 1 else 90) if grid_size is None else int(grid_size)
    scanned = free[-1]
    solved = [j for j in range(n) if j not in free]
    P = len(points)
    base0 = robot.mid_configuration()
    if r == 1:
        point_of = np.arange(P)
        base = np.repeat(base0[None], P, axis=0)
    else:
        held, _ = grid(robot, free[0], outer_grid)
        point_of = np.repeat(np.arange(P), len(held))
        base = np.repeat(base0[None], P * len(held), axis=0)
        base[:, free[0]] = np.tile(held, P)
    g, periodic = grid(robot, scanned, grid_size)
    units = tangents / np.linalg.norm(tangents, axis=1, keepdims=True)
    sl = Slices(targets=points[point_of], tangents=units[point_of], base=base, free=scanned,
                solved=solved, grid=g, periodic=periodic)
    solve_slices(robot, sl, coarse_every, seeds_per_joint, match_tol)

    rev = revolute(robot)
    gravity = gravity_acts(robot)
    L, G, K, _ = sl.Q.shape
    flat_valid = sl.valid.reshape(-1)
    rho, margin, dev = (np.full(L * G * K, np.nan) for _ in range(3))
    t_rows = np.repeat(sl.tangents, G * K, axis=0)[flat_valid]
    n_rows = np.column_stack([-t_rows[:, 1], t_rows[:, 0]])
    rho[flat_valid], margin[flat_valid], dev[flat_valid] = alignment_terms(
        gram(robot, sl.Q.reshape(-1, n)[flat_valid]), t_rows, n_rows)
    ea, eb = edges(sl, rev, match_tol, fold_tol)
    roots, rstats = refine_roots(robot, sl, ea, eb, rho, margin, gravity, method=refine)

    out = []
    for j in range(P):
        slices = np.flatnonzero(point_of == j)
        postures = [q for l in slices for q in roots[l]]
        stats = {"samples": int(sl.valid[slices].sum()), "edges": int(np.isin(ea // (G * K), slices).sum()),
                 "brackets": int(rstats["brackets"][slices].sum()),
                 "refine_failures": int(rstats["refine_failures"][slices].sum()),
                 "roots": len(postures), "free": free, "grid": grid_size,
                 **({"outer_grid": outer_grid} if r == 2 else {})}
        aset = measured_set(robot, points[j], units[j], postures, True, stats)
        if len(aset) == 0 and fallback:
            fb = least_deviation(robot, sl, ea, eb, dev, slices, gravity)
            aset = measured_set(robot, points[j], units[j], fb, False, stats)
        out.append(aset)
    return out
