"""Benchmark of dynshape.simulate (not collected by pytest; no assertions on time).

Run: ``python tests/bench_simulate.py [problem.toml]``. Prints the wall time of 50 and 1,000
trials of the problem's task (compiled and virtual-machine RK4) and the largest difference of one
noisy trial from an RK4 loop written with Pinocchio's ABA.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pinocchio as pin

import dynshape
from dynshape.evaluate.monte_carlo import simulate
from dynshape.trajectory import Trajectory


def _trajectory(problem: dynshape.Problem) -> Trajectory:
    a = np.deg2rad([127.3, -73.9, -12.6])
    b = np.deg2rad([73.1, 43.9, -93.3])
    if problem.robot.n != 3:
        a = problem.robot.mid_configuration()
        b = a + 0.1
    t = [0.0, 0.5 * problem.duration, problem.duration]
    return Trajectory.cubic_spline(problem.robot, t, [a, 0.5 * (a + b) + 0.1, b])


def _aba_error(problem: dynshape.Problem, traj: Trajectory) -> float:
    res = simulate(problem, traj, trials=1, seed=3, jit=False)
    robot = problem.robot
    model, data, n = robot.model, robot.model.createData(), robot.n

    def f(x, tau):
        return np.concatenate([x[n:], pin.aba(model, data, x[:n], x[n:], tau)])

    x = np.concatenate([traj(0.0, 0), traj(0.0, 1)])
    err = 0.0
    for k in range(res.t.size - 1):
        h = res.t[k + 1] - res.t[k]
        tau = traj.torques(np.array([res.t[k], res.t[k] + h / 2, res.t[k + 1]])) + res.noise[0, k]
        k1 = f(x, tau[0])
        k2 = f(x + h / 2 * k1, tau[1])
        k3 = f(x + h / 2 * k2, tau[1])
        k4 = f(x + h * k3, tau[2])
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        err = max(err, float(np.abs(x[:n] - res.q[0, k + 1]).max()))
    return err


def main(path: str | None = None) -> None:
    problem = dynshape.load_problem(path or dynshape.default_problem_path())
    traj = _trajectory(problem)
    steps = int(round(problem.duration / problem.disturbance.period))
    print(f"{problem.name}: n = {problem.robot.n}, {problem.duration} s, {steps} noise periods")
    for jit in (None, False):
        for trials in (50, 1000):
            start = time.perf_counter()
            res = simulate(problem, traj, trials=trials, seed=0, jit=jit, progress=False)
            wall = time.perf_counter() - start
            print(f"  {trials:5d} trials, backend {res.backend:10s}: {wall:6.2f} s "
                  f"(across rms {res.across_rms_m * 1e3:.2f} mm)")
    print(f"  one noisy trial vs Pinocchio ABA RK4: max |dq| = {_aba_error(problem, traj):.2e} rad")


if __name__ == "__main__":
    main(*sys.argv[1:2])
