"""A plan tracked in MuJoCo: the project's controller on an independent physics engine.

:func:`validate` runs the same experiment as :func:`dynshape.simulate` with MuJoCo as the plant
(:mod:`.mujoco_plant`): the planning URDF compiled by MuJoCo by default, or a user's MJCF/URDF
model whose armature, damping and friction are "the real arm". The controller is the problem's
(:mod:`dynshape.model.control`: feedforward from the PLANNING model, its gains, saturation):

* continuous PD (or open loop): inside the engine, an actuator per joint giving
  ``clip(ctrl - kp q - kd qd)`` at every RK4 stage, ``ctrl = tau_ff + kp q_ref + kd qd_ref`` at
  each step's midpoint; the plant step is the simulation's (``disturbance.period / substeps``);
* ``[tracking] rate_hz`` (and the continuous computed-torque law, at every plant step, at least
  10 per disturbance period): a sampled controller reading the engine's joint state at each
  instant, its torque held until the next (applied ``delay`` periods late; the first torque until
  then), 10 plant steps per controller period.

The white-noise sample of each disturbance period (``qfrc_applied``), the friction and the
model error of each trial are the project's own draws for the seed, so trial ``i`` meets the same
disturbance in both engines. RK4 at a fixed step, contacts off; all trials step together
(``mujoco.rollout``). The last run of the batch is noise-free on the base plant (for the
planning URDF: the planning arm), as in :func:`dynshape.simulate`.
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
from dynshape.evaluate.noise import (check_substeps, check_trials, noise_samples, seed_sequence, time_grid,
                                     variance_vector)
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
        period for a continuous controller (default: the simulation's; computed torque at least 10).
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

    robot = problem.robot
    n = robot.n
    trials = check_trials(problem.disturbance.trials if trials is None else trials)
    check_trajectory(problem, trajectory)
    tracking = problem.tracking if tracking is None else tracking
    law = tracking.law(robot)
    dist = problem.disturbance
    in_engine = tracking.rate_hz is None and law.kind in ("none", "pd")
    if substeps is None:
        substeps = (_PLANT_SUBSTEPS if tracking.rate_hz is not None
                    else stable_substeps(robot, law, trajectory, dist.period) if in_engine
                    else max(_MIN_CONTINUOUS_SUBSTEPS, stable_substeps(robot, law, trajectory, dist.period)))
    substeps = check_substeps(substeps)
    eng = plant_for(problem, plant)
    t = time_grid(problem.duration, dist.period)
    K = t.size - 1
    h, per_control, per_noise, note = _steps(problem.duration, dist.period, tracking, substeps)
    if in_engine:
        note = f"continuous {law.kind} law inside the engine's RK4 stages"
    N = int(round(problem.duration / h))
    if abs(N * h - problem.duration) > 1e-9 * max(1.0, problem.duration) or N != K * per_noise:
        raise DynshapeError(f"the duration {problem.duration:g} s is not a whole number of disturbance periods "
                            f"({dist.period:g} s): validate needs it")

    root = seed_sequence(seed)  # one root for the noise and the draws, as the simulation has it
    noise = noise_samples(variance_vector(dist.variance, n), K, trials, root)
    draws = _draws(problem, trials, root)
    B = trials + 1  # the last run is the noise-free, disturbance-free one
    lim = robot.torque_limits if law.saturate else np.full(n, np.inf)
    base = copy.copy(eng.model)  # the cached plant stays as compiled
    models = [base if draws is None else
              eng.trial_model(draws.viscous[i], draws.coulomb[i], draws.mass_scale[i], float(draws.payload[i]))
              for i in range(trials)] + [base]
    kp, kd = (law.kp, law.kd) if in_engine else (np.zeros(n), np.zeros(n))
    for m in {id(m): m for m in models}.values():
        m.opt.timestep = h
        MujocoPlant.set_law(m, eng.actuators, kp, kd, lim)

    state_size = mujoco.mj_stateSize(base, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    qa, va = 1 + eng.qpos_adr, 1 + base.nq + eng.dof_adr
    X = np.zeros((B, state_size))
    X[:, 1:1 + base.nq] = base.qpos0
    X[:, qa] = trajectory(0.0, 0)
    X[:, va] = trajectory(0.0, 1)
    runner = _run_in_engine if in_engine else _run_sampled
    qs, vs, saturated = runner(mujoco, models, eng, robot, law, trajectory, X, noise, h, N, per_control, per_noise,
                               tracking.delay, lim, qa, va)
    data = mujoco.MjData(base)
    p = _site_positions(mujoco, base, data, eng, qs, robot.rows)
    err = tracking_errors(problem, t, p)
    torque = reference_samples(robot, trajectory(t, 0), trajectory(t, 1), trajectory(t, 2))[:, 3 * n:]
    return SimulationResult(
        t=t, positions=p[:-1], nominal=p[-1], desired=problem.time_law.position(t),
        across=err.across[:-1], along=err.along[:-1], distance=err.distance[:-1],
        nominal_across=err.across[-1], nominal_along=err.along[-1],
        q=qs[:-1], nominal_q=qs[-1], torque=torque, noise=noise,
        across_normal=None if err.across_normal is None else err.across_normal[:-1],
        across_lateral=None if err.across_lateral is None else err.across_lateral[:-1],
        tracking=tracking, gains=law.to_dict(), saturated_fraction=saturated,
        period=dist.period, substeps=per_noise,
        backend=f"mujoco {mujoco.__version__} RK4 {h * 1e3:g} ms, {note}; plant {eng.source}",
    )


# Trial-steps per rollout call of the in-engine run (bounds the control array's memory).
_CHUNK_WORK = 400_000


def _rollout(mujoco, models, data, X, control, nstep: int) -> np.ndarray:
    """All trials ``nstep`` plant steps on from states ``X`` (B, nstate) under ``control``
    (B, nstep or 1, n + nv: actuator controls, then qfrc_applied): the states after each step."""
    from mujoco import rollout

    spec = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_QFRC_APPLIED)
    out, _ = rollout.rollout(models, data, X, control, control_spec=spec, nstep=nstep)
    if not np.all(np.isfinite(out[:, -1])):
        bad = int(np.flatnonzero(~np.all(np.isfinite(out[:, -1]), axis=1))[0])
        raise DynshapeError(f"numerical failure: the MuJoCo run diverged (non-finite state) in trial {bad} "
                            f"at t = {out[bad, -1, 0]:.4g} s")
    return out


def _run_in_engine(mujoco, models, eng, robot, law, trajectory, X, noise, h, N, per_control, per_noise, delay,
                   lim, qa, va):
    """The continuous PD (or open loop) inside the engine: ``ctrl = tau_ff + kp q_ref + kd qd_ref``
    at each step's midpoint, the actuator subtracting ``kp q + kd qd`` at every RK4 stage."""
    n = robot.n
    B, trials = X.shape[0], noise.shape[0]
    K = noise.shape[1]
    nv = models[0].nv
    data = mujoco.MjData(models[0])
    tm = (np.arange(N) + 0.5) * h
    ref = reference_samples(robot, trajectory(tm, 0), trajectory(tm, 1), trajectory(tm, 2))
    ctrl = ref[:, 3 * n:] + law.kp * ref[:, :n] + law.kd * ref[:, n:2 * n]
    qs, vs = np.empty((B, K + 1, n)), np.empty((B, K + 1, n))
    qs[:, 0], vs[:, 0] = X[:, qa], X[:, va]
    chunk = max(1, _CHUNK_WORK // (B * per_noise))
    for k0 in range(0, K, chunk):
        k1 = min(K, k0 + chunk)
        steps = (k1 - k0) * per_noise
        control = np.zeros((B, steps, n + nv))
        control[:, :, :n] = ctrl[k0 * per_noise:k1 * per_noise]
        control[:trials, :, n + eng.dof_adr] = np.repeat(noise[:, k0:k1], per_noise, axis=1)
        out = _rollout(mujoco, models, data, X, control, steps)
        X = out[:, -1].copy()
        qs[:, k0 + 1:k1 + 1] = out[:, per_noise - 1::per_noise][:, :, qa]
        vs[:, k0 + 1:k1 + 1] = out[:, per_noise - 1::per_noise][:, :, va]
    # Saturation seen at the period boundaries (the stages' commands are the engine's).
    t = np.arange(K + 1) * per_noise * h
    rb = reference_samples(robot, trajectory(np.minimum(t, trajectory.duration), 0),
                           trajectory(np.minimum(t, trajectory.duration), 1),
                           trajectory(np.minimum(t, trajectory.duration), 2))
    u = rb[:, 3 * n:] + law.kp * (rb[:, :n] - qs) + law.kd * (rb[:, n:2 * n] - vs)
    return qs, vs, (np.abs(u[:-1]) > lim).mean(axis=(0, 1))


def _run_sampled(mujoco, models, eng, robot, law, trajectory, X, noise, h, N, per_control, per_noise, delay,
                 lim, qa, va):
    """The controller sampling the engine's state every ``per_control`` steps, its torque held
    (applied ``delay`` controller periods later; the first torque until then)."""
    n = robot.n
    B, trials = X.shape[0], noise.shape[0]
    K = noise.shape[1]
    nv = models[0].nv
    data = mujoco.MjData(models[0])
    tc = np.arange(0, N, per_control) * h
    ref = reference_samples(robot, trajectory(tc, 0), trajectory(tc, 1), trajectory(tc, 2))
    law_fn = control_torque(robot, law.kind).map("validate_control", "serial", B, [2, 3, 4, 5, 6, 7], [])
    qs, vs = np.empty((B, K + 1, n)), np.empty((B, K + 1, n))
    qs[:, 0], vs[:, 0] = X[:, qa], X[:, va]
    events = sorted(set(range(0, N, per_control)) | set(range(0, N, per_noise))) + [N]
    commands: list[np.ndarray] = []
    saturated = np.zeros((B, n))
    control = np.zeros((B, 1, n + nv))
    for a, b in zip(events[:-1], events[1:]):
        if a % per_control == 0:
            c = a // per_control
            u = np.asarray(law_fn(X[:, qa].T, X[:, va].T, *(ref[c, j * n:(j + 1) * n] for j in range(4)),
                                  law.kp, law.kd)).T
            saturated += np.abs(u) > lim
            commands.append(np.clip(u, -lim, lim))
            control[:, 0, :n] = commands[max(0, c - delay)]
        if a % per_noise == 0:
            control[:trials, 0, n + eng.dof_adr] = noise[:, a // per_noise]
        X = _rollout(mujoco, models, data, X, control, b - a)[:, -1].copy()
        if b % per_noise == 0:
            qs[:, b // per_noise], vs[:, b // per_noise] = X[:, qa], X[:, va]
    return qs, vs, saturated[:-1].mean(axis=0) / len(commands)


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
