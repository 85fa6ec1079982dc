"""The arm disturbed at rest (paper Sec. II-C, Figs. 3-4): the cloud of tool displacements."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.integrate import integrate
from dynshape.evaluate.noise import check_substeps, check_trials, noise_samples, time_grid, variance_vector
from dynshape.model.control import OPEN_LOOP
from dynshape.measure.gramian import predicted_covariance, principal_axes
from dynshape.model.robot import Robot

__all__ = ["AtRestResult", "simulate_at_rest"]


@dataclass(eq=False)
class AtRestResult:
    """Tool displacements of the arm disturbed at rest (paper Sec. II-C, Figs. 3-4).

    What to compare with the sensitivity measure: the cloud's covariance is predicted by the
    linearized model as ``s^2 h C W(T) C^T`` (:attr:`predicted`). When gravity does no work
    (``G = 0``, a horizontal arm) ``C W(T) C^T = (T^3 / 3) J M^-1 M^-T J^T``: its principal axis
    is ``u_max`` of ``N = [0, J M^-1, 0, ...]`` and the ratio of its principal standard deviations
    is the condition number of ``J M^-1``, i.e. of ``N``. The Monte Carlo cloud matches that up to
    sampling error and the nonlinearity of the kinematics. The latter is not small at the paper's
    settings: 4 N^2 m^2 held for 1 ms moves a light arm's tool by centimetres in 0.2 s, and the
    curvature of the tool's arcs bends the cloud and widens its minor axis (the ratio of standard
    deviations falls below the condition number, while the principal axis stays near ``u_max``);
    with a standard deviation of a few hundredths of N m the match is within sampling error. With
    gravity the Gramian weights the blocks ``J K^j M^-1`` of ``N`` by powers of ``T``, so its
    axes differ from ``N``'s.

    Attributes
    ----------
    q : ndarray (n,)
        Posture, rad.
    position : ndarray (m,)
        Tool position at rest, m.
    errors : ndarray (trials, m)
        Final tool displacement of every trial, m.
    predicted : ndarray (m, m)
        Linearized covariance (:func:`predicted_covariance`), m^2.
    duration : float
        s.
    variance : ndarray (n,)
        N^2 m^2.
    period : float
        s.
    """

    q: np.ndarray
    position: np.ndarray
    errors: np.ndarray
    predicted: np.ndarray
    duration: float
    variance: np.ndarray
    period: float

    @property
    def trials(self) -> int:
        return int(self.errors.shape[0])

    def covariance(self) -> np.ndarray:
        """Sample covariance of the displacements (about their mean), m^2 (m, m)."""
        return np.atleast_2d(np.cov(self.errors.T, ddof=1))

    def principal_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Directions (m, m) as columns and standard deviations (m,) in m, descending."""
        return principal_axes(self.covariance())

    def to_dict(self) -> dict:
        dirs, std = self.principal_axes()
        pdirs, pstd = principal_axes(self.predicted)
        return {
            "q_rad": self.q.tolist(), "position_m": self.position.tolist(),
            "trials": self.trials, "duration_s": self.duration,
            "variance": self.variance.tolist(), "period_s": self.period,
            "std_m": std.tolist(), "axes": dirs.T.tolist(),
            "predicted_std_m": pstd.tolist(), "predicted_axes": pdirs.T.tolist(),
            "errors_m": self.errors.tolist(),
        }


def simulate_at_rest(robot: Robot, q, duration: float = 0.2, trials: int = 50, variance=4.0,
                     period: float = 0.001, seed=0, progress: bool | None = None,
                     substeps: int = 1, jit: bool | None = None) -> AtRestResult:
    """Disturb the arm at rest at ``q`` for ``duration`` s and record the tool displacements.

    The arm starts at rest at ``q`` (n,, rad) and is driven by its static torque ``g(q)``
    (zero for a horizontal arm) plus held white noise of ``variance`` (scalar or (n,), N^2 m^2)
    and ``period`` (s), open loop, with the same RK4 integrator as :func:`simulate`.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (robot.n,):
        raise DynshapeError(f"q must have {robot.n} joint values, got {q.size}")
    trials = check_trials(trials)
    substeps = check_substeps(substeps)
    var = variance_vector(variance, robot.n)
    t = time_grid(duration, period)
    K = t.size - 1
    # Held at q by its static torque g(q), open loop: the reference is the posture itself.
    z = np.zeros(robot.n)
    ref = np.broadcast_to(np.concatenate([q, z, z, robot.gravity(q)]), (K, substeps, 3, 4 * robot.n))
    noise = noise_samples(var, K, trials, seed)
    x0 = np.concatenate([q, np.zeros(robot.n)])
    run = integrate(robot, OPEN_LOOP.law(robot), x0, t, ref, noise, progress, jit, desc="at rest")
    p0 = run.p[0, 0]
    errors = run.p[:, -1] - p0
    return AtRestResult(q=q, position=p0, errors=errors,
                        predicted=predicted_covariance(robot, q, t[-1], var, period),
                        duration=float(t[-1]), variance=var, period=float(period))
