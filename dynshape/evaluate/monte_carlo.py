"""Monte Carlo simulation of a planned trajectory under white-noise joint torques (Sec. IV-A).

The arm is driven by the nominal torque of the trajectory (Pinocchio's RNEA along it) plus
zero-mean white-noise joint torques (:mod:`.noise`) and integrated with its full nonlinear forward
dynamics (:mod:`.integrate`), open loop (no feedback), as in the paper. :func:`simulate` measures
how far the tool strays across and along the desired path.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.integrate import integrate, stage_times
from dynshape.evaluate.noise import check_substeps, check_trials, noise_samples, time_grid, variance_vector
from dynshape.model.robot import Robot
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["SimulationResult", "simulate"]


def _same_robot(a: Robot, b: Robot) -> bool:
    if a is b:
        return True
    if (a.n, a.m, a.frame, a.joint_names) != (b.n, b.m, b.frame, b.joint_names):
        return False
    q = a.mid_configuration()
    return (np.allclose(a.position(q), b.position(q), atol=1e-12)
            and np.allclose(a.mass_matrix(q), b.mass_matrix(q), rtol=1e-9, atol=1e-12)
            and np.allclose(a.gravity(q), b.gravity(q), rtol=1e-9, atol=1e-12))


@dataclass(eq=False)
class SimulationResult:
    """Monte Carlo runs of a trajectory under white-noise joint torques.

    Attributes
    ----------
    t : ndarray (T,)
        Noise-period boundaries, s (T = K + 1 for K periods).
    positions : ndarray (trials, T, m)
        Tool loci (task rows of the tool frame), m.
    nominal : ndarray (T, m)
        Tool locus of the noise-free run (same integrator), m.
    desired : ndarray (T, m)
        ``problem.time_law.position(t)``, m.
    across : ndarray (trials, T)
        Distance of each tool position from the path geometry (``problem.path.project``), m.
    along : ndarray (trials, T)
        Component of ``p - desired(t)`` along the path tangent at ``desired(t)``, m (signed).
    nominal_across, nominal_along : ndarray (T,)
        The same for the noise-free run, m.
    q : ndarray (trials, T, n)
        Joint positions, rad.
    nominal_q : ndarray (T, n)
        Joint positions of the noise-free run, rad.
    torque : ndarray (T, n)
        Nominal torque at ``t`` (Pinocchio RNEA along the trajectory), N m.
    noise : ndarray (trials, K, n)
        Held disturbance samples, N m; sample k acts on ``[t[k], t[k+1])``.
    period : float
        Noise period, s.
    substeps : int
        RK4 steps per noise period.
    backend : str
        ``"casadi"`` (CasADi virtual machine) or ``"casadi-jit"`` (compiled).
    """

    t: np.ndarray
    positions: np.ndarray
    nominal: np.ndarray
    desired: np.ndarray
    across: np.ndarray
    along: np.ndarray
    nominal_across: np.ndarray
    nominal_along: np.ndarray
    q: np.ndarray
    nominal_q: np.ndarray
    torque: np.ndarray
    noise: np.ndarray = field(repr=False)
    period: float = 1e-3
    substeps: int = 1
    backend: str = "casadi"

    @property
    def trials(self) -> int:
        return int(self.positions.shape[0])

    @property
    def across_rms_m(self) -> float:
        """RMS distance from the path over all trials and times, m."""
        return float(np.sqrt(np.mean(self.across ** 2)))

    @property
    def across_max_m(self) -> float:
        """Largest distance from the path over all trials and times, m."""
        return float(np.max(self.across))

    @property
    def along_rms_m(self) -> float:
        """RMS along-path lag/lead over all trials and times, m."""
        return float(np.sqrt(np.mean(self.along ** 2)))

    @property
    def nominal_across_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.nominal_across ** 2)))

    @property
    def nominal_across_max_m(self) -> float:
        return float(np.max(self.nominal_across))

    @property
    def nominal_along_rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.nominal_along ** 2)))

    @property
    def final_errors(self) -> np.ndarray:
        """Final tool error ``p(T) - desired(T)`` of every trial, m (trials, m)."""
        return self.positions[:, -1] - self.desired[-1]

    @property
    def final_error_rms_m(self) -> float:
        """RMS norm of the final tool errors, m."""
        return float(np.sqrt(np.mean(np.sum(self.final_errors ** 2, axis=1))))

    def to_dict(self, arrays: bool = False) -> dict:
        """Statistics (m) and settings; with ``arrays`` also t, desired, nominal and the loci."""
        d = {
            "trials": self.trials,
            "duration_s": float(self.t[-1]),
            "period_s": self.period,
            "steps": int(self.t.size - 1),
            "substeps": self.substeps,
            "integrator": "fixed-step RK4, open loop, noise held per period",
            "backend": self.backend,
            "across_rms_m": self.across_rms_m,
            "across_max_m": self.across_max_m,
            "along_rms_m": self.along_rms_m,
            "nominal_across_rms_m": self.nominal_across_rms_m,
            "nominal_across_max_m": self.nominal_across_max_m,
            "nominal_along_rms_m": self.nominal_along_rms_m,
            "final_error_rms_m": self.final_error_rms_m,
        }
        if arrays:
            d.update(t=self.t.tolist(), desired=self.desired.tolist(),
                     nominal=self.nominal.tolist(), positions=self.positions.tolist())
        return d


def simulate(problem: Problem, trajectory: Trajectory, trials: int | None = None, seed=0,
             progress: bool | None = None, substeps: int = 1,
             jit: bool | None = None) -> SimulationResult:
    """Run ``trajectory`` open loop under the problem's white-noise torque disturbance.

    The input torque is the nominal ``tau(t)`` of the trajectory (Pinocchio RNEA, evaluated at
    the RK4 stage times) plus held Gaussian samples of variance ``problem.disturbance.variance``
    (N^2 m^2), one per period ``problem.disturbance.period``; no feedback. Every trial starts at
    the trajectory's initial state ``(q(0), qd(0))`` and is integrated with fixed-step RK4,
    ``substeps`` steps per noise period (the noise is constant over each step).

    Parameters
    ----------
    problem : Problem
        Gives the robot, the desired path and time law, and the disturbance.
    trajectory : Trajectory
        For ``problem.robot`` and lasting ``problem.duration``.
    trials : int, optional
        Defaults to ``problem.disturbance.trials``.
    seed : int, numpy.random.Generator or numpy.random.SeedSequence
        Root of the per-trial noise streams (see :func:`noise_samples`); a Generator gives one
        draw of root entropy (reproducible when it is seeded).
    progress : bool, optional
        Progress bar on stderr; ``None`` shows it only for long runs on a terminal.
    substeps : int
        RK4 steps per noise period.
    jit : bool, optional
        Compile the RK4 step to C with CasADi's JIT (needs a C compiler); ``None`` does so for
        long runs when a compiler is found. Both evaluate the same expression graph (results
        agree to rounding, ~1e-15).

    Raises
    ------
    DynshapeError
        For ``trials < 1``, a trajectory of another robot or of another duration.
    """
    robot = problem.robot
    trials = problem.disturbance.trials if trials is None else trials
    trials = check_trials(trials)
    substeps = check_substeps(substeps)
    if not isinstance(trajectory, Trajectory):
        raise DynshapeError(f"trajectory must be a dynshape Trajectory, got {type(trajectory).__name__}")
    if not _same_robot(trajectory.robot, robot):
        raise DynshapeError(f"trajectory is for robot '{trajectory.robot.name}' ({trajectory.robot.n} joints) "
                            f"but the problem's robot is '{robot.name}' ({robot.n} joints)")
    if abs(trajectory.duration - problem.duration) > 1e-9 * max(1.0, problem.duration):
        raise DynshapeError(f"trajectory lasts {trajectory.duration:g} s but the problem's duration is "
                            f"{problem.duration:g} s")
    dist = problem.disturbance
    variance = variance_vector(dist.variance, robot.n)
    t = time_grid(problem.duration, dist.period)
    K = t.size - 1

    stages = stage_times(t, substeps)  # (K, S, 3)
    stage_tau = trajectory.torques(stages.reshape(-1)).reshape(K, substeps, 3, robot.n)
    noise = noise_samples(variance, K, trials, seed)
    x0 = np.concatenate([trajectory(0.0, 0), trajectory(0.0, 1)])
    # The noise-free run is one more column of the same batch.
    batch = np.concatenate([noise, np.zeros((1, K, robot.n))], axis=0)
    run = integrate(robot, x0, t, stage_tau, batch, progress, jit)
    q_all, p_all = run.q, run.p  # (B + 1, T, n), (B + 1, T, m)

    law = problem.time_law
    desired = law.position(t)
    tangent = problem.path.tangent(law.s(t))
    _, dist_all = problem.path.project(p_all.reshape(-1, robot.m))
    across_all = dist_all.reshape(p_all.shape[:2])
    along_all = np.einsum("btm,tm->bt", p_all - desired, tangent)
    torque = np.concatenate([stage_tau[:, 0, 0], stage_tau[-1:, -1, 2]], axis=0)
    return SimulationResult(
        t=t, positions=p_all[:-1], nominal=p_all[-1], desired=desired,
        across=across_all[:-1], along=along_all[:-1],
        nominal_across=across_all[-1], nominal_along=along_all[-1],
        q=q_all[:-1], nominal_q=q_all[-1], torque=torque, noise=noise,
        period=dist.period, substeps=substeps, backend=run.backend,
    )


