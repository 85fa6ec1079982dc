"""Monte Carlo simulation of a planned trajectory under white-noise joint torques, on the
planning arm or on arms with drawn friction and model errors, with a continuous or digital
controller.

The arm follows the plan with the problem's tracking controller (``[tracking]``;
:mod:`dynshape.model.control`): open loop (the nominal RNEA torque only, the paper's Sec. IV-A),
joint PD with inverse-dynamics feedforward, or computed torque, commanded torques saturated at the
limits. Zero-mean white-noise joint torques (:mod:`.noise`) are added and the full nonlinear
dynamics integrated (:mod:`.integrate`); :func:`simulate` measures the tool's across- and
along-path errors (:mod:`.tracking_error`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import TrialDraws, plant_parameters, trial_draws
from dynshape.evaluate.integrate import Digital, PlantInputs, integrate, reference_samples, stage_times
from dynshape.evaluate.stability import stable_substeps
from dynshape.evaluate.noise import (check_substeps, check_trials, noise_samples, seed_sequence, time_grid,
                                     variance_vector)
from dynshape.evaluate.tracking_error import tracking_errors
from dynshape.model.control import Tracking
from dynshape.model.robot import Robot
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["SimulationResult", "simulate", "check_trajectory", "noise_free_run", "digital_schedule",
           "plant_inputs"]


def _same_robot(a: Robot, b: Robot) -> bool:
    if a is b:
        return True
    if (a.n, a.m, a.frame, a.joint_names) != (b.n, b.m, b.frame, b.joint_names):
        return False
    q = a.mid_configuration()
    return (np.allclose(a.position(q), b.position(q), atol=1e-12)
            and np.allclose(a.mass_matrix(q), b.mass_matrix(q), rtol=1e-9, atol=1e-12)
            and np.allclose(a.gravity(q), b.gravity(q), rtol=1e-9, atol=1e-12))


def check_trajectory(problem: Problem, trajectory: Trajectory) -> None:
    """DynshapeError unless ``trajectory`` is a Trajectory of the problem's robot and duration."""
    robot = problem.robot
    if not isinstance(trajectory, Trajectory):
        raise DynshapeError(f"trajectory must be a dynshape Trajectory, got {type(trajectory).__name__}")
    if not _same_robot(trajectory.robot, robot):
        raise DynshapeError(f"trajectory is for robot '{trajectory.robot.name}' ({trajectory.robot.n} joints) "
                            f"but the problem's robot is '{robot.name}' ({robot.n} joints)")
    if abs(trajectory.duration - problem.duration) > 1e-9 * max(1.0, problem.duration):
        raise DynshapeError(f"trajectory lasts {trajectory.duration:g} s but the problem's duration is "
                            f"{problem.duration:g} s")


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
        Tool locus of the noise-free run (same integrator and controller), m.
    desired : ndarray (T, m)
        ``problem.time_law.position(t)``, m.
    across : ndarray (trials, T)
        Distance from the path extended by its end tangents, m (:mod:`.tracking_error`).
    along : ndarray (trials, T)
        Component of ``p - desired(t)`` along the path tangent at ``desired(t)``, m (signed).
    distance : ndarray (trials, T)
        Distance from the path as drawn (overshooting its ends counts), m.
    across_normal, across_lateral : ndarray (trials, T) or None
        3-D paths: the across error's signed parts along the workpiece normal and beside the
        seam, m (None in 2-D).
    nominal_across, nominal_along : ndarray (T,)
        The same for the noise-free run, m.
    q : ndarray (trials, T, n)
        Joint positions, rad.
    nominal_q : ndarray (T, n)
        Joint positions of the noise-free run, rad.
    torque : ndarray (T, n)
        Nominal (feedforward) torque at ``t``, RNEA along the trajectory, N m.
    noise : ndarray (trials, K, n)
        Held disturbance samples, N m; sample k acts on ``[t[k], t[k+1])``.
    tracking : Tracking
        The controller the plan was run with.
    gains : dict
        Its gains for this robot (``controller``, ``kp``, ``kd``, ``saturate``).
    saturated_fraction : ndarray (n,)
        Fraction of the RK4 stage evaluations (all trials and steps; a digital controller: of
        its samples) at which each joint's command was clipped at its torque limit.
    saturated_trials : ndarray (n,)
        Fraction of the trials in which each joint's command was clipped at least once.
    draws : TrialDraws or None
        Every trial's friction coefficients and model errors (None when the problem has neither).
    period : float
        Noise period, s.
    substeps : int
        RK4 steps per noise period.
    backend : str
        ``"casadi"`` (CasADi virtual machine), ``"simd"`` (the batch in SIMD lanes, compiled:
        :mod:`.vector_kernel`) or ``"casadi-jit"`` (CasADi's compiled step, where no SIMD
        kernel can be built).
    """

    t: np.ndarray
    positions: np.ndarray
    nominal: np.ndarray
    desired: np.ndarray
    across: np.ndarray
    along: np.ndarray
    distance: np.ndarray
    nominal_across: np.ndarray
    nominal_along: np.ndarray
    q: np.ndarray
    nominal_q: np.ndarray
    torque: np.ndarray
    noise: np.ndarray = field(repr=False)
    across_normal: np.ndarray | None = field(default=None, repr=False)
    across_lateral: np.ndarray | None = field(default=None, repr=False)
    tracking: Tracking = field(default_factory=Tracking)
    gains: dict = field(default_factory=dict)
    saturated_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    saturated_trials: np.ndarray = field(default_factory=lambda: np.zeros(0))
    draws: TrialDraws | None = field(default=None, repr=False)
    period: float = 1e-3
    substeps: int = 1
    backend: str = "casadi"

    @property
    def trials(self) -> int:
        return int(self.positions.shape[0])

    @property
    def across_rms_m(self) -> float:
        """RMS across-path error over all trials and times, m."""
        return float(np.sqrt(np.mean(self.across ** 2)))

    @property
    def across_max_m(self) -> float:
        """Largest across-path error over all trials and times, m."""
        return float(np.max(self.across))

    @property
    def along_rms_m(self) -> float:
        """RMS along-path lag/lead over all trials and times, m."""
        return float(np.sqrt(np.mean(self.along ** 2)))

    @property
    def across_normal_rms_m(self) -> float | None:
        """RMS of the across error along the workpiece normal (3-D paths), m."""
        return None if self.across_normal is None else float(np.sqrt(np.mean(self.across_normal ** 2)))

    @property
    def across_lateral_rms_m(self) -> float | None:
        """RMS of the across error beside the seam (3-D paths), m."""
        return None if self.across_lateral is None else float(np.sqrt(np.mean(self.across_lateral ** 2)))

    @property
    def distance_max_m(self) -> float:
        """Largest distance from the path as drawn (overshoot beyond its ends included), m."""
        return float(np.max(self.distance))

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
        loop = "open loop" if self.tracking.controller == "none" else f"{self.tracking.controller} tracking"
        d = {
            "trials": self.trials,
            "duration_s": float(self.t[-1]),
            "period_s": self.period,
            "steps": int(self.t.size - 1),
            "substeps": self.substeps,
            "integrator": (f"fixed-step RK4, {loop}, noise held per period" if self.tracking.rate_hz is None else
                           f"fixed-step RK4, {loop} sampled at {self.tracking.rate_hz:g} Hz and held "
                           f"(delay {self.tracking.delay}), noise held per period"),
            "backend": self.backend,
            "tracking": {**self.tracking.to_dict(), **self.gains},
            "saturated_fraction": self.saturated_fraction.tolist(),
            "saturated_trials": self.saturated_trials.tolist(),
            "across_rms_m": self.across_rms_m,
            "across_max_m": self.across_max_m,
            "along_rms_m": self.along_rms_m,
            "across_normal_rms_m": self.across_normal_rms_m,
            "across_lateral_rms_m": self.across_lateral_rms_m,
            "distance_max_m": self.distance_max_m,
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
             progress: bool | None = None, substeps: int | None = None, jit: bool | None = None,
             tracking: Tracking | None = None, backend: str | None = None) -> SimulationResult:
    """Run ``trajectory`` under the problem's disturbances and controller.

    The arm follows the trajectory with ``tracking`` (default: the problem's ``[tracking]``
    section; open loop when it has none): the nominal torque ``rnea(q_ref, qd_ref, qdd_ref)`` of
    the planning model plus, in closed loop, the controller's feedback, saturated at the torque
    limits; plus held Gaussian samples of variance ``problem.disturbance.variance`` (N^2 m^2),
    one per period ``problem.disturbance.period``. With ``tracking.rate_hz`` the controller
    samples the state every ``1 / rate_hz`` and the plant holds the torque (``delay`` periods
    late); without, the law acts inside every RK4 stage. The plant is the planning model, or,
    with ``[disturbance.friction]`` / ``[disturbance.model]``, every trial's own arm: its
    friction coefficients and link inertias drawn per trial
    (:func:`dynshape.evaluate.draws.trial_draws`, :class:`dynshape.model.control.Plant`).
    Every trial starts at the trajectory's initial state and is integrated with fixed-step
    RK4, ``substeps`` steps per noise period (the noise is constant over each step). The
    noise-free run (``nominal``) is the planning arm under the same controller.

    Parameters
    ----------
    problem : Problem
        Gives the robot, the desired path and time law, the disturbance and the controller.
    trajectory : Trajectory
        For ``problem.robot`` and lasting ``problem.duration``.
    trials : int, optional
        Defaults to ``problem.disturbance.trials``.
    seed : int, numpy.random.Generator or numpy.random.SeedSequence
        Root of the per-trial noise streams (see :func:`noise_samples`) and of the per-trial
        arms (:func:`dynshape.evaluate.draws.trial_draws`): every trajectory and controller
        meets the same draws for the same seed.
    progress : bool, optional
        Progress bar on stderr; ``None`` shows it only for long runs on a terminal.
    substeps : int, optional
        RK4 steps per noise period; default: as many as the controller's fastest mode needs
        (:func:`dynshape.evaluate.stability.stable_substeps`; 1 open loop); with a digital
        controller one per controller period or noise period, whichever is shorter (the plant
        alone is not stiff), raised to a multiple of the samples per period.
    jit : bool, optional
        Compile the RK4 step to C with CasADi's JIT (needs a C compiler); ``None`` does so for
        long runs when a compiler is found. Both evaluate the same expression graph.
    tracking : Tracking, optional
        Overrides the problem's controller.
    backend : {"simd", "casadi-jit", "casadi"}, optional
        Forces an evaluation of the same arithmetic (``jit`` is then ignored): the SIMD run
        kernel, the reference loop over CasADi's compiled step, or CasADi's virtual machine;
        default: the SIMD kernel when compiling, else the virtual machine.

    Raises
    ------
    DynshapeError
        For ``trials < 1``, a trajectory of another robot or of another duration, or a numerical
        failure (a diverging trial).
    """
    robot = problem.robot
    trials = check_trials(problem.disturbance.trials if trials is None else trials)
    check_trajectory(problem, trajectory)
    tracking = problem.tracking if tracking is None else tracking
    law = tracking.law(robot)
    dist = problem.disturbance
    if substeps is None:
        substeps = 1 if tracking.digital else stable_substeps(robot, law, trajectory, dist.period)
    substeps = check_substeps(substeps)
    substeps, digital = digital_schedule(tracking, dist.period, substeps)
    variance = variance_vector(dist.variance, robot.n)
    t = time_grid(problem.duration, dist.period)
    K = t.size - 1

    st = stage_times(t, substeps).reshape(-1)  # (K S 3,)
    ref = reference_samples(robot, trajectory(st, 0), trajectory(st, 1), trajectory(st, 2))
    # One root for the noise and the draws: a Generator seed is drawn from once.
    root = seed_sequence(seed)
    # The noise-free run is one more trial of the same batch, on the planning model's arm. Trial
    # i's samples depend on i alone: drawn for one trial more, that trial's then zeroed (no copy).
    batch = noise_samples(variance, K, trials + 1, root)
    batch[-1] = 0.0
    noise = batch[:-1]
    draws = None if dist.friction is None and dist.model is None else trial_draws(problem, trials, root)
    x0 = np.concatenate([trajectory(0.0, 0), trajectory(0.0, 1)])
    plant = None if draws is None else plant_inputs(problem, draws.stacked(draws.nominal()))
    run = integrate(robot, law, x0, t, ref.reshape(K, substeps, 3, 4 * robot.n), batch, progress, jit,
                    plant=plant, digital=digital, backend=backend)
    err = tracking_errors(problem, t, run.p)
    torque = ref.reshape(K, substeps, 3, 4 * robot.n)[..., 3 * robot.n:]
    torque = np.concatenate([torque[:, 0, 0], torque[-1:, -1, 2]], axis=0)
    return SimulationResult(
        t=t, positions=run.p[:-1], nominal=run.p[-1], desired=problem.time_law.position(t),
        across=err.across[:-1], along=err.along[:-1], distance=err.distance[:-1],
        nominal_across=err.across[-1], nominal_along=err.along[-1],
        q=run.q[:-1], nominal_q=run.q[-1], torque=torque, noise=noise,
        across_normal=None if err.across_normal is None else err.across_normal[:-1],
        across_lateral=None if err.across_lateral is None else err.across_lateral[:-1],
        tracking=tracking, gains=law.to_dict(), saturated_fraction=run.saturated[:-1].mean(axis=0),
        saturated_trials=(run.saturated[:-1] > 0).mean(axis=0), draws=draws,
        period=dist.period, substeps=substeps, backend=run.backend,
    )


def plant_inputs(problem: Problem, draws: TrialDraws) -> PlantInputs:
    """The plant of every drawn trial: friction when the problem has ``[disturbance.friction]``,
    dynamic parameters when it has ``[disturbance.model]``."""
    dist = problem.disturbance
    return PlantInputs(viscous=None if dist.friction is None else draws.viscous,
                       coulomb=None if dist.friction is None else draws.coulomb,
                       params=None if dist.model is None else plant_parameters(problem.robot, draws))


def digital_schedule(tracking: Tracking, period: float, substeps: int) -> tuple[int, Digital | None]:
    """RK4 substeps per period ``period`` and the controller's place on that grid.

    Continuous: ``(substeps, None)``. With ``tracking.rate_hz`` the controller period must be a
    whole multiple or a whole fraction of ``period`` (within 1e-9); the substeps are raised to a
    multiple of the samples per period, so every sample falls on a substep boundary.

    Raises
    ------
    DynshapeError
        A rate whose period neither divides nor is a multiple of ``period``.
    """
    if not tracking.digital:
        return substeps, None
    ratio = period * tracking.rate_hz  # controller samples per period
    per = round(ratio)
    if per >= 1 and abs(ratio - per) <= 1e-9 * ratio:
        substeps = -(-substeps // per) * per
        return substeps, Digital(every=substeps // per, delay=tracking.delay)
    periods = round(1.0 / ratio)
    if periods >= 1 and abs(1.0 / ratio - periods) <= 1e-9 / ratio:
        return substeps, Digital(every=substeps * periods, delay=tracking.delay)
    raise DynshapeError(f"tracking.rate_hz = {tracking.rate_hz:g}: the controller period {1e3 / tracking.rate_hz:g} ms "
                        f"must be a whole multiple or fraction of the simulation period {period * 1e3:g} ms")


def noise_free_run(problem: Problem, trajectory: Trajectory, step: float = 5e-3,
                   tracking: Tracking | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The plan executed without noise under the problem's controller: ``(t (T,), tool (T, m))``.

    What the arm does with the planned torques (and feedback) alone: the post-check's test that a
    plan is trackable at all (open loop with gravity, posture errors of rounding grow
    exponentially). Fixed-step RK4 of ``step`` seconds (the motion is smooth: no noise to hold).

    Raises
    ------
    DynshapeError
        A numerical failure (the run diverges to non-finite states).
    """
    check_trajectory(problem, trajectory)
    robot = problem.robot
    tracking = problem.tracking if tracking is None else tracking
    law = tracking.law(robot)
    if tracking.digital:
        # A step of whole controller periods, so every sample falls on a step boundary.
        step = tracking.control_period * max(1, math.floor(step * tracking.rate_hz + 1e-9))
        S, digital = digital_schedule(tracking, step, 1)
    else:
        S, digital = stable_substeps(robot, law, trajectory, step), None
    t = time_grid(problem.duration, step)
    K = t.size - 1
    st = stage_times(t, S).reshape(-1)
    ref = reference_samples(robot, trajectory(st, 0), trajectory(st, 1), trajectory(st, 2))
    x0 = np.concatenate([trajectory(0.0, 0), trajectory(0.0, 1)])
    run = integrate(robot, law, x0, t, ref.reshape(K, S, 3, 4 * robot.n), np.zeros((1, K, robot.n)),
                    progress=False, jit=False, desc="noise-free run", digital=digital)
    return t, run.p[0]
