"""The task in joint space: the tool position, plus a held tool axis, as rows of equations.

IK and resolved rates work on the *task*: the tool position (m rows) and, when the problem holds a
tool axis along a direction (:class:`~dynshape.model.orientation.Orientation`), two more rows
``Nd^T a(q) = 0``. This module gives their error, Jacobian, its time derivative, the drift of the
task acceleration and the minimum-norm joint rates that realize a task velocity and acceleration.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from dynshape.cache import kernel
from dynshape.model.casadi_call import call_dense
from dynshape.model.orientation import Orientation
from dynshape.model.robot import Robot

__all__ = ["task_rows", "task_at", "task_error", "task_jacobian", "task_jacobian_derivative", "task_acceleration_rhs",
           "pseudo_inverse_rates", "task_function", "task_and_jacobian", "batch_task"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def task_rows(robot: Robot, orientation: Orientation | None = None) -> int:
    """Number of task equations: the tool position's m, plus 2 for a held tool axis."""
    return robot.m + (0 if orientation is None else 2)


def task_and_jacobian(robot: Robot, q: np.ndarray, p: np.ndarray, orientation: Orientation | None):
    """``(error, Jacobian)`` of the task at ``q`` (target ``p``): one Pinocchio call for both."""
    J6 = pin.computeFrameJacobian(robot.model, robot.data, q, robot.frame_id, _LWA)
    oMf = robot.data.oMf[robot.frame_id]
    e = p - oMf.translation[robot.rows]
    J = J6[robot.rows]
    if orientation is None:
        return e, J
    R = oMf.rotation
    return (np.concatenate([e, -orientation.residual(R)]),
            np.vstack([J, orientation.jacobian(R, J6[3:])]))


def task_at(robot: Robot, p: np.ndarray, orientation: Orientation | None = None):
    """The task at target ``p`` (m,) as a callable ``q (n,) -> (error (rows,), Jacobian (rows, n))``.

    :func:`task_and_jacobian` with the target bound (what :func:`dynshape.model.newton.newton`
    iterates); without an orientation a leaner closure for the planners' inner loop (the row
    selection a slice where it can be, the same numbers).
    """
    p = np.asarray(p, dtype=float)
    if orientation is not None:
        return lambda q: task_and_jacobian(robot, q, p, orientation)
    model, data, fid = robot.model, robot.data, robot.frame_id
    rows = robot.cached(("task_rows_index",), lambda: _rows_index(robot.rows))

    def position(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J = pin.computeFrameJacobian(model, data, q, fid, _LWA)[rows]
        # updateFramePlacement recomputes the placement computeFrameJacobian stored (the same
        # product, the same bits) and hands it back for less than reading data.oMf[fid].
        return p - pin.updateFramePlacement(model, data, fid).translation[rows], J

    return position


def _rows_index(rows) -> slice | list[int]:
    rows = list(rows)
    return slice(rows[0], rows[-1] + 1) if rows == list(range(rows[0], rows[-1] + 1)) else rows


def task_error(robot: Robot, q: np.ndarray, p: np.ndarray, orientation: Orientation | None = None) -> np.ndarray:
    """What IK drives to zero: ``p - p(q)`` (m), then ``-Nd^T a(q)`` (2) for a held tool axis."""
    return task_and_jacobian(robot, np.asarray(q, dtype=float), np.asarray(p, dtype=float), orientation)[0]


def task_jacobian(robot: Robot, q: np.ndarray, orientation: Orientation | None = None) -> np.ndarray:
    """Derivative of the task (position, then held tool axis) with respect to q, (m [+ 2], n)."""
    q = np.asarray(q, dtype=float)
    return task_and_jacobian(robot, q, np.zeros(robot.m), orientation)[1]


def task_function(robot: Robot, orientation: Orientation | None):
    """CasADi ``q -> (task value, task Jacobian)``: position, then ``Nd^T a(q)`` for a held axis."""
    def build():
        q = ca.SX.sym("q", robot.n)
        value = robot.symbolic.position(q)
        if orientation is not None:
            a = orientation.symbolic_axis(robot.symbolic.rotation(q))
            value = ca.vertcat(value, ca.DM(orientation.normals().T) @ a)
        return ca.Function("task", [q], [value, ca.densify(ca.jacobian(value, q))])

    key = None if orientation is None else (orientation.axis, tuple(orientation.direction))
    return robot.cached(("task_function", key), build)


def batch_task(robot: Robot, Q: np.ndarray, orientation: Orientation | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`task_function` at postures ``Q`` (S, n): task values (S, rows) and Jacobians (S, rows, n).

    One call of the function mapped over a power of two ``>= S`` postures (the batch padded with its
    last posture, so that a few mapped functions serve every batch size), through CasADi's buffer
    interface (raw memory in and out, no casadi matrices), compiled when the cache has it
    (:func:`dynshape.cache.kernel`). Every posture's numbers are those of a call of
    :func:`task_function` alone: a serial map runs the same code column by column.
    """
    S, n = Q.shape
    rows, size = task_rows(robot, orientation), 1 << max(0, int(S - 1).bit_length())
    key = None if orientation is None else (orientation.axis, tuple(orientation.direction))
    fn = robot.cached(("task_map", key, size), lambda: kernel(task_function(robot, orientation)).map(size))
    q = np.empty((size, n))
    q[:S], q[S:] = Q, Q[-1]
    (value, jac), _ = call_dense(fn, q)  # column-major (rows, size) and (rows, n size)
    value, jac = value.reshape(size, rows), jac.reshape(size, n, rows)
    # Row-major matrices: numpy's batched products then take the kernels (and rounding) they took
    # on the casadi matrices this replaces.
    return value[:S], np.ascontiguousarray(jac[:S].transpose(0, 2, 1))


def pseudo_inverse_rates(robot: Robot, q: np.ndarray, v: np.ndarray, a: np.ndarray | None = None,
                         orientation: Orientation | None = None
                         ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, float]:
    """Minimum-norm joint rates making the tool move with velocity ``v`` and acceleration ``a``.

    ``qd = J^+ v`` and ``qdd = J^+ (a - Jdot qd)`` (the minimum-norm acceleration; a redundant
    arm may add any null-space motion to either). With ``orientation`` the task Jacobian also has
    the held tool axis' two rows, whose rate and acceleration are zero: ``J`` is then
    :func:`task_jacobian` and the acceleration rows carry the axis' drift
    ``-Nd^T ((Jdot_w qd) x a + w x (w x a))`` (``w = J_w qd`` the tool's angular velocity).

    Parameters
    ----------
    q : ndarray (n,)
        Posture, rad.
    v : ndarray (m,)
        Tool velocity, m/s.
    a : ndarray (m,), optional
        Tool acceleration, m/s^2.

    Returns
    -------
    qd : ndarray (n,)
    qdd : ndarray (n,) or None
        None without ``a``.
    J_pinv : ndarray (n, m)
        ``J^+`` at ``q``.
    sigma_min : float
        Smallest singular value of ``J`` (m/rad): how close ``q`` is to a singularity.
    """
    if orientation is None:
        J = robot.jacobian(q)
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        Jp = (Vt.T / s) @ U.T
        qd = Jp @ v
        qdd = None if a is None else Jp @ (a - robot.jacobian_derivative(q, qd) @ qd)
        return qd, qdd, Jp, float(s[-1])
    J = task_jacobian(robot, q, orientation)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    Jp = (Vt.T / s) @ U.T
    qd = Jp @ np.concatenate([v, np.zeros(2)])
    qdd = None if a is None else Jp @ task_acceleration_rhs(robot, q, qd, a, orientation)
    return qd, qdd, Jp, float(s[-1])


def task_acceleration_rhs(robot: Robot, q: np.ndarray, qd: np.ndarray, a: np.ndarray,
                          orientation: Orientation | None = None) -> np.ndarray:
    """``b`` of ``J_task qdd = b``: the task acceleration less the drift of the task Jacobian.

    Position rows ``a - Jdot qd``; with a held tool axis two more rows
    ``-Nd^T ((Jdot_w qd) x a_tool + w x (w x a_tool))`` (``w = J_w qd``), which keep the axis'
    acceleration zero.
    """
    if orientation is None:
        return a - robot.jacobian_derivative(q, qd) @ qd
    J6, dJ6 = robot.tool_jacobian(q), robot.jacobian_derivative(q, qd, full=True)
    w = J6[3:] @ qd
    axis = orientation.tool_axis(robot.tool_rotation(q))
    drift = -orientation.normals().T @ (np.cross(dJ6[3:] @ qd, axis) + np.cross(w, np.cross(w, axis)))
    return np.concatenate([a - dJ6[robot.rows] @ qd, drift])


def task_jacobian_derivative(robot: Robot, q: np.ndarray, qd: np.ndarray,
                             orientation: Orientation | None = None) -> np.ndarray:
    """Time derivative of :func:`task_jacobian` at ``(q, qd)``, (m [+ 2], n).

    The axis rows ``-Nd^T [a]_x J_w`` differentiate to ``-Nd^T ([a']_x J_w + [a]_x Jdot_w)`` with
    ``a' = w x a``.
    """
    if orientation is None:
        return robot.jacobian_derivative(q, qd)
    J6, dJ6 = robot.tool_jacobian(q), robot.jacobian_derivative(q, qd, full=True)
    axis = orientation.tool_axis(robot.tool_rotation(q))
    axis_rate = np.cross(J6[3:] @ qd, axis)

    def skew(u):
        return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])

    rows = -orientation.normals().T @ (skew(axis_rate) @ J6[3:] + skew(axis) @ dJ6[3:])
    return np.vstack([dJ6[robot.rows], rows])
