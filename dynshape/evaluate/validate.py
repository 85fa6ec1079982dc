"""A plan tracked in MuJoCo: the project's controller on an independent physics engine.

:func:`validate` runs the same experiment as :func:`dynshape.simulate` with MuJoCo as the plant
(:mod:`.mujoco_plant`): the planning URDF compiled by MuJoCo by default, or a user's MJCF/URDF
model whose armature, damping and friction are "the real arm". The controller is the problem's
(:mod:`dynshape.model.control`: feedforward from the PLANNING model, its PD gains, saturation)
run as a sampled controller: at every controller instant it reads the engine's joint state,
computes the torque and holds it until the next instant (``delay`` periods later with
``[tracking] delay``). With ``[tracking] rate_hz`` the controller runs at that rate; a continuous
problem runs it at every plant step, ``disturbance.period / substeps`` (a zero-order hold that
fine approximates the continuous law: its lag error is linear in the step). The white-noise
sample of each disturbance period, the friction and the model error of each trial are the
project's own draws for the seed, so trial ``i`` meets the same disturbance in both engines.
The engine integrates with RK4 at a fixed step, contacts and actuators off, the torque entering
through ``qfrc_applied``; all trials step together (``mujoco.rollout``, one call per held torque).
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path as FsPath

import numpy as np

from dynshape.errors import DynshapeError
from dynshape.evaluate.draws import trial_draws
from dynshape.evaluate.integrate import reference_samples
from dynshape.evaluate.monte_carlo import SimulationResult, check_trajectory
from dynshape.evaluate.mujoco_plant import MujocoPlant, import_mujoco, load_plant
from dynshape.evaluate.noise import check_substeps, check_trials, noise_samples, time_grid, variance_vector
from dynshape.evaluate.stability import stable_substeps
from dynshape.evaluate.tracking_error import tracking_errors
from dynshape.model.control import Tracking, control_torque
from dynshape.model.urdf import resolve_urdf
from dynshape.task.problem import Problem
from dynshape.trajectory import Trajectory

__all__ = ["validate", "planning_urdf", "plant_for"]

# Plant steps per controller period when the problem gives a controller rate.
_PLANT_SUBSTEPS = 10
# Controller (= plant) steps per disturbance period at least, for continuous problems.
_MIN_CONTINUOUS_SUBSTEPS = 10


def planning_urdf(problem: Problem) -> FsPath:
    """The URDF file the problem's robot was read from (its ``[robot] urdf``)."""
    if problem.source is None:
        raise DynshapeError("the problem has no source file to find its URDF in: pass plant=MODEL")
    try:
        with open(problem.source, "rb") as fh:
            spec = tomllib.load(fh)["robot"]["urdf"]
        return resolve_urdf(spec, FsPath(problem.source).parent)
    except (OSError, KeyError, tomllib.TOMLDecodeError) as exc:
        raise DynshapeError(f"cannot find the planning URDF of {problem.source}: {exc}") from None


def plant_for(problem: Problem, plant: str | FsPath | MujocoPlant | None = None) -> MujocoPlant:
    """The MuJoCo plant: ``plant`` (a file or a compiled plant) or the planning URDF."""
    if isinstance(plant, MujocoPlant):
        return plant
    if plant is None:
        return problem.robot.cached(("mujoco_plant",), lambda: load_plant(problem.robot, planning_urdf(problem),
                                                                          planning=True))
    return load_plant(problem.robot, plant)


def _draws(problem: Problem, trials: int, seed):
    """The per-trial friction and model draws of the problem (None when it has neither)."""
    dist = problem.disturbance
    if dist.friction is None and dist.model is None:
        return None
    return trial_draws(problem, trials, seed)


def _steps(duration: float, period: float, tracking: Tracking, substeps: int) -> tuple[float, int, int, str]:
    """Plant step ``h`` (s), plant steps per controller period and per disturbance period, and a note."""
    rate = tracking.rate_hz
    if rate is None:
        h = period / substeps
        return h, 1, substeps, f"continuous law sampled at every plant step, {h * 1e3:g} ms"
    tc = 1.0 / float(rate)
    h = tc / substeps
    per = period / h
    if abs(per - round(per)) > 1e-6 * per or round(per) < 1:
        raise DynshapeError(f"disturbance.period {period:g} s is not a whole number of plant steps "
                            f"({h:g} s: controller period {tc:g} s / {substeps})")
    return h, substeps, int(round(per)), f"controller at {float(rate):g} Hz, torque held per period"


def validate(problem: Problem, trajectory: Trajectory, plant: str | FsPath | MujocoPlant | None = None,
             trials: int | None = None, seed=0, substeps: int | None = None,
             tracking: Tracking | None = None) -> SimulationResult:
    """Track ``trajectory`` in MuJoCo under the problem's disturbances and controller.

    Parameters
    ----------
    problem : Problem
        Robot (the planning model: the controller's feedforward), path, disturbance, controller.
    trajectory : Trajectory
        For ``problem.robot`` and lasting ``problem.duration``.
    plant : path-like or MujocoPlant, optional
        An MJCF (``.xml``) or URDF model of the real arm, its joints named as the planning
        model's; default: the planning URDF compiled by MuJoCo.
    trials : int, optional
        Defaults to ``problem.disturbance.trials``.
    seed : int
        Root of the disturbance draws (the same as :func:`dynshape.simulate`'s for the same seed).
    substeps : int, optional
        Plant steps per controller period with a controller rate (default 10); per disturbance
        period for a continuous controller (default: the simulation's, at least 10).
    tracking : Tracking, optional
        Overrides the problem's controller.

    Returns
    -------
    SimulationResult
        As :func:`dynshape.simulate` returns, ``backend`` naming the engine and the plant.

    Raises
    ------
    DynshapeError
        Missing mujoco (``pip install 'dynshape[mujoco]'``), a plant file MuJoCo cannot compile
        or that lacks a planning joint, bad trials/substeps, or a diverging trial.
    """
    mujoco = import_mujoco()
    from mujoco import rollout

    robot = problem.robot
    n = robot.n
    trials = check_trials(problem.disturbance.trials if trials is None else trials)
    check_trajectory(problem, trajectory)
    tracking = problem.tracking if tracking is None else tracking
    law = tracking.law(robot)
    dist = problem.disturbance
    if substeps is None:
        substeps = (_PLANT_SUBSTEPS if tracking.rate_hz is not None
                    else max(_MIN_CONTINUOUS_SUBSTEPS, stable_substeps(robot, law, trajectory, dist.period)))
    substeps = check_substeps(substeps)
    eng = plant_for(problem, plant)
    t = time_grid(problem.duration, dist.period)
    K = t.size - 1
    h, per_control, per_noise, note = _steps(problem.duration, dist.period, tracking, substeps)
    N = int(round(problem.duration / h))
    if abs(N * h - problem.duration) > 1e-9 * max(1.0, problem.duration) or N != K * per_noise:
        raise DynshapeError(f"the duration {problem.duration:g} s is not a whole number of disturbance periods "
                            f"({dist.period:g} s): validate needs it")
    delay = tracking.delay

    noise = noise_samples(variance_vector(dist.variance, n), K, trials, seed)
    draws = _draws(problem, trials, seed)
    B = trials + 1  # the last run is the noise-free, disturbance-free one
    base = copy.copy(eng.model)  # the cached plant stays as compiled
    base.opt.timestep = h
    models = []
    for i in range(trials):
        if draws is None:
            models.append(base)
        else:
            m = eng.trial_model(draws.viscous[i], draws.coulomb[i], draws.mass_scale[i], float(draws.payload[i]))
            m.opt.timestep = h
            models.append(m)
    models.append(base)
    m0 = base

    # The controller samples at the plant step grid's multiples of per_control.
    tc = np.arange(0, N, per_control) * h
    ref = reference_samples(robot, trajectory(tc, 0), trajectory(tc, 1), trajectory(tc, 2))
    ctrl = control_torque(robot, law.kind).map("validate_control", "serial", B, [2, 3, 4, 5, 6, 7], [])
    lim = robot.torque_limits if law.saturate else np.full(n, np.inf)

    state_size = mujoco.mj_stateSize(m0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    qa, va = 1 + eng.qpos_adr, 1 + m0.nq + eng.dof_adr
    X = np.zeros((B, state_size))
    X[:, 1:1 + m0.nq] = m0.qpos0
    X[:, qa] = trajectory(0.0, 0)
    X[:, va] = trajectory(0.0, 1)
    qs = np.empty((B, K + 1, n))
    qs[:, 0] = X[:, qa]
    data = mujoco.MjData(m0)
    events = sorted(set(range(0, N, per_control)) | set(range(0, N, per_noise))) + [N]
    commands: list[np.ndarray] = []
    saturated = np.zeros((B, n))
    qfrc = np.zeros((B, 1, m0.nv))
    held = np.zeros((B, n))
    d = np.zeros((B, n))
    for a, b in zip(events[:-1], events[1:]):
        if a % per_control == 0:
            c = a // per_control
            u = np.asarray(ctrl(X[:, qa].T, X[:, va].T, *(ref[c, j * n:(j + 1) * n] for j in range(4)),
                                law.kp, law.kd)).T
            saturated += np.abs(u) > lim
            commands.append(np.clip(u, -lim, lim))
            held = commands[max(0, c - delay)]
        if a % per_noise == 0:
            d[:trials] = noise[:, a // per_noise]
        qfrc[:, 0, eng.dof_adr] = held + d
        out, _ = rollout.rollout(models, data, X, qfrc, control_spec=int(mujoco.mjtState.mjSTATE_QFRC_APPLIED),
                                 nstep=b - a)
        X = out[:, -1].copy()
        if not np.all(np.isfinite(X)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(X), axis=1))[0])
            raise DynshapeError(f"numerical failure: the MuJoCo run diverged (non-finite state) in trial {bad} "
                                f"at t = {b * h:.4g} s")
        if b % per_noise == 0:
            qs[:, b // per_noise] = X[:, qa]
    p = _site_positions(mujoco, m0, data, eng, qs, robot.rows)
    err = tracking_errors(problem, t, p)
    torque = reference_samples(robot, trajectory(t, 0), trajectory(t, 1), trajectory(t, 2))[:, 3 * n:]
    return SimulationResult(
        t=t, positions=p[:-1], nominal=p[-1], desired=problem.time_law.position(t),
        across=err.across[:-1], along=err.along[:-1], distance=err.distance[:-1],
        nominal_across=err.across[-1], nominal_along=err.along[-1],
        q=qs[:-1], nominal_q=qs[-1], torque=torque, noise=noise,
        across_normal=None if err.across_normal is None else err.across_normal[:-1],
        across_lateral=None if err.across_lateral is None else err.across_lateral[:-1],
        tracking=tracking, gains=law.to_dict(), saturated_fraction=saturated[:-1].mean(axis=0) / len(commands),
        period=dist.period, substeps=per_noise,
        backend=f"mujoco {mujoco.__version__} RK4 {h * 1e3:g} ms, {note}; plant {eng.source}",
    )


def _site_positions(mujoco, model, data, eng: MujocoPlant, q: np.ndarray, rows) -> np.ndarray:
    """TCP site positions (task rows) of joint positions ``q`` (B, T, n) by the engine's kinematics, m."""
    B, T, _ = q.shape
    out = np.empty((B, T, len(rows)))
    data.qpos[:] = model.qpos0
    site = data.site_xpos[eng.site]
    for b in range(B):
        for k in range(T):
            data.qpos[eng.qpos_adr] = q[b, k]
            mujoco.mj_kinematics(model, data)
            out[b, k] = site[rows]
    return out
