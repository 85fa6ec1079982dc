"""Obstacles and capsules drawn into 3-D and x-y figures, findable by gid."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dynshape.model.geometry import Box, Capsule, CapsuleObstacle, Plane, Sphere
from dynshape.output.plot.cell import draw_capsules, draw_obstacles

OBSTACLES = [Box("workpiece", np.array([0.45, 0, 0.05]), np.array([0.3, 0.5, 0.1]), np.eye(3)),
             Plane("table", np.zeros(3), np.array([0, 0, 1.0])),
             Plane("wall", np.array([0.8, 0, 0]), np.array([-1.0, 0, 0])),
             Sphere("ball", np.array([0.2, 0.2, 0.3]), 0.05),
             CapsuleObstacle("clamp", np.array([0.3, -0.3, 0.1]), np.array([0.6, -0.3, 0.1]), 0.02)]


def _gids(ax):
    return {a.get_gid() for a in list(ax.lines) + list(ax.patches)} - {None}


def test_obstacles_in_3d_every_one_drawn():
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    draw_obstacles(ax, OBSTACLES)
    assert _gids(ax) == {f"obstacle:{o.name}" for o in OBSTACLES}
    box_lines = [ln for ln in ax.lines if ln.get_gid() == "obstacle:workpiece"]
    assert len(box_lines) == 12  # a box's edges
    # The box's wireframe spans its extent.
    xs = np.concatenate([ln.get_data_3d()[0] for ln in box_lines])
    assert np.isclose(xs.min(), 0.30) and np.isclose(xs.max(), 0.60)
    draw_capsules(ax, [("upper_arm_link", Capsule(np.zeros(3), np.array([0, 0, 0.4]), 0.05))])
    assert "capsule:upper_arm_link" in _gids(ax)
    plt.close(fig)


def test_obstacles_in_xy_footprints_and_vertical_planes():
    fig, ax = plt.subplots()
    draw_obstacles(ax, OBSTACLES)
    gids = _gids(ax)
    # A horizontal plane has no x-y footprint; a vertical one is a line.
    assert "obstacle:table" not in gids
    assert {"obstacle:workpiece", "obstacle:wall", "obstacle:ball", "obstacle:clamp"} <= gids
    box = next(p for p in ax.patches if p.get_gid() == "obstacle:workpiece")
    verts = box.get_xy()
    assert np.isclose(verts[:, 0].min(), 0.30) and np.isclose(verts[:, 1].max(), 0.25)
    plt.close(fig)


def test_loci_figures_draw_the_cell():
    from pathlib import Path

    import dynshape as ds
    from dynshape.output.plot.plan import loci
    from dynshape.output.plot.space import loci_3d
    from dynshape.task.cell import read_cell

    root = Path(__file__).resolve().parent.parent / "problems"
    problem = ds.load_problem(root / "ur5_seam.toml")
    cell = read_cell({"obstacle": [{"kind": "box", "center": [0.45, 0, 0.05], "size": [0.3, 0.5, 0.1],
                                    "name": "workpiece"}]}, problem.robot, root / "robots" / "ur5.urdf", "tool0")
    problem = problem.with_changes(cell=cell)
    traj = ds.plan(problem, planner="quintic", check=False).trajectory
    sim = ds.simulate(problem, traj, trials=2, seed=0)
    fig = loci_3d(problem, sim)
    assert "obstacle:workpiece" in _gids(fig.axes[0])
    fig2 = loci(problem, sim)
    assert "obstacle:workpiece" in _gids(fig2.axes[0])
    plt.close(fig), plt.close(fig2)
