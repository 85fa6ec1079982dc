"""Collision geometry: capsules from URDFs, obstacles, signed distances against brute force."""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from dynshape.errors import ProblemError
from dynshape.model.geometry import (Box, Capsule, CapsuleObstacle, Plane, Sphere, bounding_capsule,
                                     capsule_distance, collision_capsules, link_capsules, obstacle_from_dict,
                                     segment_point_distance, self_collision_pairs, sphere_chain,
                                     world_capsules)
from dynshape.model.robot import Robot

ROBOTS = Path(__file__).resolve().parent.parent / "problems" / "robots"


def _capsule_volume(c: Capsule) -> float:
    return np.pi * c.radius ** 2 * c.length + 4 / 3 * np.pi * c.radius ** 3


def _points_in_capsule(rng, a, b, r, k):
    t = rng.uniform(0, 1, k)
    direction = rng.standard_normal((k, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    return a + t[:, None] * (b - a) + (r * rng.uniform(0, 1, k) ** (1 / 3))[:, None] * direction


def test_bounding_capsule_holds_the_points_and_is_near_the_generating_capsule():
    rng = np.random.default_rng(0)
    a, b, r = np.array([0.1, -0.2, 0.3]), np.array([0.4, 0.1, 0.2]), 0.05
    # Points on the capsule's surface: the least capsule holding them is that capsule.
    pts = _points_in_capsule(rng, a, b, r, 4000)
    far = a + (b - a) * rng.uniform(0, 1, (400, 1))
    normal = np.cross(b - a, [0, 0, 1.0])
    pts = np.vstack([pts, far + r * normal / np.linalg.norm(normal), a - r * (b - a) / np.linalg.norm(b - a),
                     b + r * (b - a) / np.linalg.norm(b - a)])
    cap = bounding_capsule(pts)
    assert cap.contains(pts, tol=1e-12)
    assert _capsule_volume(cap) <= 1.02 * _capsule_volume(Capsule(a, b, r))
    assert cap.radius == pytest.approx(r, rel=0.02)


def test_bounding_capsule_of_one_point_and_of_a_ball():
    single = bounding_capsule(np.array([[1.0, 2.0, 3.0]]))
    assert single.radius == 0.0 and np.array_equal(single.a, [1.0, 2.0, 3.0])
    rng = np.random.default_rng(1)
    ball = rng.standard_normal((500, 3))
    ball /= np.linalg.norm(ball, axis=1, keepdims=True)
    cap = bounding_capsule(ball)
    assert cap.contains(ball, tol=1e-12)
    assert cap.radius <= 1.0 + 1e-9 and cap.length <= 0.1


def _link(xml: str) -> ET.Element:
    return ET.fromstring(xml)


def test_cylinder_with_end_spheres_reads_as_one_capsule(tmp_path):
    link = _link("""<link name="l"><collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry>
        <cylinder radius="0.05" length="0.2"/></geometry></collision>
        <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
        <collision><origin xyz="0 0 0.2"/><geometry><sphere radius="0.05"/></geometry></collision></link>""")
    (cap,) = collision_capsules(link, tmp_path / "x.urdf")
    assert cap.radius == 0.05
    assert sorted([cap.a[2], cap.b[2]]) == pytest.approx([0.0, 0.2])


def test_bare_primitives_are_bounded(tmp_path):
    link = _link("""<link name="l"><collision><origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><geometry>
        <cylinder radius="0.05" length="0.2"/></geometry></collision>
        <collision><origin xyz="1 0 0"/><geometry><sphere radius="0.03"/></geometry></collision>
        <collision><origin xyz="0 0 1"/><geometry><box size="0.1 0.2 0.4"/></geometry></collision></link>""")
    cyl, sph, box = collision_capsules(link, tmp_path / "x.urdf")
    # The cylinder's axis turned onto y: its capsule's segment spans y in [-0.1, 0.1].
    assert sorted([cyl.a[1], cyl.b[1]]) == pytest.approx([-0.1, 0.1])
    assert sph.length == 0.0 and sph.radius == 0.03
    corners = np.array([[sx * 0.05, sy * 0.1, 1 + sz * 0.2] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    assert box.contains(corners, tol=1e-12)


def test_bad_collision_element_is_one_line(tmp_path):
    from dynshape.errors import ModelError

    link = _link('<link name="arm"><collision><geometry></geometry></collision></link>')
    with pytest.raises(ModelError, match="link 'arm'"):
        collision_capsules(link, tmp_path / "x.urdf")
    mesh = _link('<link name="arm"><collision><geometry><mesh filename="nope.stl"/></geometry></collision></link>')
    with pytest.raises(ModelError, match="not found"):
        collision_capsules(mesh, tmp_path / "x.urdf")


@pytest.mark.parametrize("name, frame, count", [("ur5", "tool0", 8), ("panda", "panda_hand_tcp", 11)])
def test_shipped_arms_carry_one_capsule_per_link(name, frame, count):
    robot = Robot.from_urdf(ROBOTS / f"{name}.urdf", frame=frame)
    caps = link_capsules(ROBOTS / f"{name}.urdf", robot.model)
    assert len(caps) == count
    assert len({c.link for c in caps}) == count
    assert all(0.005 < c.capsule.radius < 0.11 for c in caps)
    # Every capsule rides on a joint of the (reduced) chain; the base link on the world.
    assert caps[0].joint == 0 and max(c.joint for c in caps) == robot.n
    pairs = self_collision_pairs(robot, caps, margin=0.01)
    assert pairs == self_collision_pairs(robot, caps, margin=0.01)  # seeded: the same pairs
    assert len(pairs) >= 5
    for i, j in pairs:
        ji, jj = caps[i].joint, caps[j].joint
        assert ji != jj and robot.model.parents[ji] != jj and robot.model.parents[jj] != ji
    # Every pair left out beyond adjacency overlaps in nearly every posture.
    adjacent = {(i, j) for i in range(len(caps)) for j in range(i + 1, len(caps))
                if caps[i].joint == caps[j].joint or robot.model.parents[caps[i].joint] == caps[j].joint
                or robot.model.parents[caps[j].joint] == caps[i].joint}
    always = set(itertools.combinations(range(len(caps)), 2)) - adjacent - set(pairs)
    lo, hi = robot.sampling_range()
    for q in np.random.default_rng(7).uniform(lo, hi, size=(40, robot.n)):  # other postures than the rule's
        placed = world_capsules(robot, caps, q)
        close = [capsule_distance(placed[i], placed[j]) < 0.01 for i, j in sorted(always)]
        assert sum(close) >= len(always) - 1
    # The UR5's upper arm (shoulder to elbow, 0.425 m) is a long capsule.
    if name == "ur5":
        upper = next(c for c in caps if c.link == "upper_arm_link")
        assert 0.35 < upper.capsule.length < 0.45


def test_world_capsules_follow_forward_kinematics():
    robot = Robot.from_urdf(ROBOTS / "ur5.urdf", frame="tool0")
    caps = link_capsules(ROBOTS / "ur5.urdf", robot.model)
    q = np.array([0.3, -1.2, 1.0, -0.5, 0.4, 0.2])
    placed = world_capsules(robot, caps, q)
    # A rigid motion keeps each capsule's length; the base stays where it is.
    assert [c.length for c in placed] == pytest.approx([c.capsule.length for c in caps])
    np.testing.assert_allclose(placed[0].a, caps[0].capsule.a, atol=1e-15)
    moved = world_capsules(robot, caps, q + 0.1)
    assert not np.allclose(moved[-1].a, placed[-1].a)


def _brute_distance(capsule: Capsule, obstacle, k: int = 20001) -> float:
    # The least signed distance of the segment's points, less the radius (exact for convex obstacles).
    t = np.linspace(0, 1, k)[:, None]
    pts = capsule.a + t * (capsule.b - capsule.a)
    return float(np.min(obstacle.signed_distance(pts))) - capsule.radius


@pytest.mark.parametrize("seed", range(6))
def test_capsule_distances_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    cap = Capsule(rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3), 0.03)
    from scipy.spatial.transform import Rotation

    obstacles = [
        Box("box", rng.uniform(-0.2, 0.2, 3), rng.uniform(0.05, 0.3, 3), Rotation.random(random_state=seed).as_matrix()),
        Plane("floor", np.array([0, 0, -0.2]), np.array([0.0, 0.6, 0.8])),
        Sphere("ball", rng.uniform(-0.2, 0.2, 3), 0.07),
        CapsuleObstacle("bar", rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3), 0.02),
    ]
    for obs in obstacles:
        exact = capsule_distance(cap, obs)
        brute = _brute_distance(cap, obs)
        if brute > 0:  # coal's distance is exact when apart; brute force on 20001 points is within ~1e-5 m
            assert exact == pytest.approx(brute, abs=2e-5), obs.name
        else:  # overlapping: both say so (coal's penetration depth is a different measure)
            assert exact < 1e-9, obs.name


def test_distance_between_two_capsules_is_the_segment_distance_less_the_radii():
    c1 = Capsule(np.array([0.0, 0, 0]), np.array([1.0, 0, 0]), 0.1)
    c2 = Capsule(np.array([0.5, 0.5, -1]), np.array([0.5, 0.5, 1]), 0.05)
    assert capsule_distance(c1, c2) == pytest.approx(0.5 - 0.15, abs=1e-9)
    assert segment_point_distance(c1.a, c1.b, np.array([[2.0, 0, 0], [0.5, 0.3, 0]])) == pytest.approx([1.0, 0.3])


def test_obstacles_from_problem_tables():
    box = obstacle_from_dict({"kind": "box", "center": [0.45, 0, 0.05], "size": [0.3, 0.5, 0.1],
                              "rpy_deg": [0, 0, 90], "name": "workpiece"}, 0)
    assert isinstance(box, Box) and box.name == "workpiece"
    np.testing.assert_allclose(box.rotation @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    plane = obstacle_from_dict({"kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 2]}, 1)
    assert isinstance(plane, Plane) and plane.name == "plane 1" and np.array_equal(plane.normal, [0, 0, 1])
    assert obstacle_from_dict({"kind": "sphere", "center": [0, 0, 1], "radius": 0.1}, 2).radius == 0.1
    assert isinstance(obstacle_from_dict({"kind": "capsule", "a": [0, 0, 0], "b": [0, 0, 1], "radius": 0.1}, 3),
                      CapsuleObstacle)


@pytest.mark.parametrize("spec, message", [
    ({"kind": "box", "center": [0, 0, 0], "size": [0.3, -0.5, 0.1]}, r"obstacle\[4\]\.size must be positive"),
    ({"kind": "plane", "point": [0, 0, 0], "normal": [0, 0, 0]}, r"obstacle\[4\]\.normal must not be zero"),
    ({"kind": "sphere", "center": [0, 0, 0]}, r"obstacle\[4\]\.radius is missing"),
    ({"kind": "sphere", "center": [0, 0], "radius": 1}, r"obstacle\[4\]\.center must be a list of 3"),
    ({"kind": "cone", "center": [0, 0, 0]}, r"obstacle\[4\]\.kind must be one of"),
    ({"kind": "sphere", "center": [0, 0, 0], "radius": 1, "colour": "red"}, r"obstacle\[4\]: unknown key 'colour'"),
    ({"kind": "capsule", "a": [0, 0, 0], "b": [0, 0, 1], "radius": 0}, r"obstacle\[4\]\.radius must be a positive"),
])
def test_bad_obstacles_are_one_line_errors(spec, message):
    with pytest.raises(ProblemError, match=message) as err:
        obstacle_from_dict(spec, 4)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("spacing", [None, 0.02, 1.0])
def test_sphere_chain_holds_the_capsule(spacing):
    rng = np.random.default_rng(3)
    cap = Capsule(np.array([0.0, 0.1, 0.0]), np.array([0.3, 0.2, -0.1]), 0.04)
    centres, radius = sphere_chain(cap, spacing)
    pts = _points_in_capsule(rng, cap.a, cap.b, cap.radius, 5000)
    inside_some = np.min(np.linalg.norm(pts[:, None, :] - centres[None], axis=2), axis=1) <= radius + 1e-12
    assert inside_some.all()
    np.testing.assert_allclose(centres[[0, -1]], [cap.a, cap.b])
    if spacing is None:
        assert radius <= 1.031 * cap.radius
    assert len(sphere_chain(Capsule(cap.a, cap.a, 0.1))[0]) == 1


def test_casadi_distances_equal_the_numeric_ones():
    import casadi as ca
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(4)
    obstacles = [Box("box", np.array([0.1, 0, 0.2]), np.array([0.2, 0.3, 0.1]), Rotation.random(random_state=1).as_matrix()),
                 Plane("floor", np.zeros(3), np.array([0.0, 0.0, 1.0])),
                 Sphere("ball", np.array([0.0, 0.2, 0.0]), 0.1),
                 CapsuleObstacle("bar", np.array([0.0, 0, 0]), np.array([0.3, 0.1, 0.2]), 0.05)]
    p = ca.SX.sym("p", 3)
    pts = rng.uniform(-0.5, 0.5, (200, 3))
    for obs in obstacles:
        expr = obs.casadi_distance(p)
        f = ca.Function("d", [p], [expr, ca.gradient(expr, p)])
        values = np.array([float(f(x)[0]) for x in pts])
        np.testing.assert_allclose(values, obs.signed_distance(pts), atol=2e-9, err_msg=obs.name)
        # The gradient outside is the unit direction of steepest ascent of the distance.
        outside = pts[obs.signed_distance(pts) > 1e-3]
        grads = np.array([np.asarray(f(x)[1]).ravel() for x in outside])
        np.testing.assert_allclose(np.linalg.norm(grads, axis=1), 1.0, atol=1e-6, err_msg=obs.name)


def test_segment_segment_distance_matches_dense_sampling():
    from dynshape.model.geometry import segment_segment_distance

    rng = np.random.default_rng(5)
    p1, q1, p2, q2 = (rng.uniform(-1, 1, (80, 3)) for _ in range(4))
    q2[:20] = p2[:20]  # point vs segment
    q1[20:30], q2[20:30] = p1[20:30], p2[20:30]  # point vs point
    q2[30:40] = p2[30:40] + (q1[30:40] - p1[30:40])  # parallel
    d = segment_segment_distance(p1, q1, p2, q2)
    s = np.linspace(0, 1, 201)
    for k in range(len(d)):
        a = p1[k] + s[:, None] * (q1[k] - p1[k])
        b = p2[k] + s[:, None] * (q2[k] - p2[k])
        brute = np.min(np.linalg.norm(a[:, None] - b[None], axis=2))
        assert d[k] <= brute + 1e-12 and d[k] >= brute - 1e-2 * np.linalg.norm(q1[k] - p1[k]) - 1e-12
        # Against coal, exact for capsules of radius 0.
        assert d[k] == pytest.approx(capsule_distance(Capsule(p1[k], q1[k], 0.0), Capsule(p2[k], q2[k], 0.0)), abs=1e-7)


@pytest.mark.parametrize("seed", range(4))
def test_vectorized_segment_distances_match_coal(seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(10 + seed)
    a, b = rng.uniform(-0.4, 0.4, (50, 3)), rng.uniform(-0.4, 0.4, (50, 3))
    obstacles = [Box("box", rng.uniform(-0.1, 0.1, 3), rng.uniform(0.05, 0.2, 3), Rotation.random(random_state=seed).as_matrix()),
                 Plane("floor", np.array([0, 0, -0.1]), np.array([0.6, 0.0, 0.8])),
                 Sphere("ball", rng.uniform(-0.1, 0.1, 3), 0.05),
                 CapsuleObstacle("bar", rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3), 0.02)]
    for obs in obstacles:
        d = obs.segment_distance(a, b)
        for k in range(len(a)):
            exact = capsule_distance(Capsule(a[k], b[k], 0.0), obs)
            if exact > 0:
                assert d[k] == pytest.approx(exact, abs=1e-7), obs.name
            else:
                assert d[k] <= 1e-7, obs.name
