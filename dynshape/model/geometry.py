"""Collision geometry of a robot: its links and tool as capsules.

A link's collision shape is a **capsule** (a segment swept by a sphere): its distance to a point,
a plane, a sphere or another capsule is a closed form that stays smooth wherever the segments are
not parallel, and its bounding error around a real link is small (a link is a tube with two
joint housings). URDF has no capsule element, so a capsule is written as a ``<cylinder>`` with a
``<sphere>`` of the same radius at each end; :func:`link_capsules` reads such triples back as one
capsule and bounds every other primitive or mesh by a capsule (conservative: never smaller).

The obstacles a capsule must clear are in :mod:`dynshape.model.obstacles`. Signed distances
(negative inside) between capsules and obstacles are computed exactly by coal (the collision
library Pinocchio ships with: :func:`capsule_distance`), the reference the closed forms are
checked against. For an optimizer a capsule is covered by a chain of balls (:func:`sphere_chain`:
the union holds the capsule, the balls a few percent larger), so "capsule clear of obstacle"
becomes smooth rows on the balls' centres.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import coal
import numpy as np
import pinocchio as pin
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from dynshape.errors import ModelError

__all__ = ["Capsule", "LinkCapsule", "bounding_capsule", "collision_points", "collision_capsules", "link_capsules",
           "capsule_distance", "casadi_segment_distance", "coal_capsule", "coal_transform", "segment_point_distance", "segment_segment_distance",
           "placed_segments", "self_collision_pairs", "sphere_chain", "tool_capsule", "world_capsules"]

# m: ends of a cylinder and its cap spheres closer than this are one capsule (files keep 6 digits).
_END_TOLERANCE = 1e-5


@dataclass(frozen=True)
class Capsule:
    """A segment ``a``-``b`` swept by a sphere of ``radius``.

    Attributes
    ----------
    a, b : ndarray (3,)
        The segment's ends, m (in whatever frame the capsule is given).
    radius : float
        m, >= 0.
    """

    a: np.ndarray
    b: np.ndarray
    radius: float

    @property
    def length(self) -> float:
        """Length of the segment, m."""
        return float(np.linalg.norm(self.b - self.a))

    def moved(self, rotation: np.ndarray, translation: np.ndarray) -> "Capsule":
        """The capsule after the rigid motion ``x -> rotation x + translation``."""
        return Capsule(rotation @ self.a + translation, rotation @ self.b + translation, self.radius)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> bool:
        """Whether every point of ``points`` (k, 3) lies within ``radius + tol`` of the segment."""
        return bool(np.all(segment_point_distance(self.a, self.b, points) <= self.radius + tol))


@dataclass(frozen=True)
class LinkCapsule:
    """A capsule riding on a robot link.

    Attributes
    ----------
    link : str
        The URDF link (a frame of the Pinocchio model).
    joint : int
        The Pinocchio joint that moves it (0: the base, fixed in the world).
    capsule : Capsule
        In the joint's frame, m.
    """

    link: str
    joint: int
    capsule: Capsule


def segment_point_distance(a: np.ndarray, b: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance from each point of ``points`` (k, 3) to the segment ``a``-``b``, m (k,)."""
    points = np.atleast_2d(points)
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd == 0.0 else np.clip((points - a) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def segment_segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance between segments ``p1``-``q1`` and ``p2``-``q2``, m; arrays (..., 3) give (...).

    The clamped closest-points construction (Ericson, *Real-Time Collision Detection*, 5.1.9),
    vectorized over the leading axes.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1)
    b, c, f = np.sum(d1 * d2, -1), np.sum(d1 * r, -1), np.sum(d2 * r, -1)
    tiny = 1e-18
    safe_a, safe_e = np.where(a > tiny, a, 1.0), np.where(e > tiny, e, 1.0)
    denom = a * e - b * b
    s = np.where(denom > tiny, np.clip((b * f - c * e) / np.where(denom > tiny, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments (points): the other's parameter alone decides.
    s = np.where(a <= tiny, 0.0, np.where(e <= tiny, np.clip(-c / safe_a, 0.0, 1.0), s))
    t = np.where(e <= tiny, 0.0, np.where(a <= tiny, np.clip(f / safe_e, 0.0, 1.0), t))
    return np.linalg.norm((p1 + s[..., None] * d1) - (p2 + t[..., None] * d2), axis=-1)


def casadi_segment_distance(p1, q1, p2, q2, length1: float, length2: float, eps: float = 1e-9):
    """:func:`segment_segment_distance` of CasADi points (3,): segments ``p1``-``q1``, ``p2``-``q2``, m.

    The same clamped closest-points construction, for segments whose lengths ``length1``,
    ``length2`` (m) are constants (rigid capsules: ``|q - p|`` does not depend on the posture), so
    a degenerate segment (a point, length below 1e-9 m) is known when the expression is built.
    The norm is smoothed by ``eps`` m (differentiable at zero distance). Differentiable wherever
    the closest points are unique (the segments not parallel, or apart along their common line).
    """
    tiny = 1e-9
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = length1 ** 2, length2 ** 2
    if length1 < tiny and length2 < tiny:
        s, t = 0.0, 0.0
    elif length1 < tiny:
        s, t = 0.0, ca.fmin(ca.fmax(ca.dot(d2, r) / e, 0.0), 1.0)
    elif length2 < tiny:
        s, t = ca.fmin(ca.fmax(-ca.dot(d1, r) / a, 0.0), 1.0), 0.0
    else:
        b, c, f = ca.dot(d1, d2), ca.dot(d1, r), ca.dot(d2, r)
        denom = a * e - b * b
        # Parallel segments: any s gives the least distance along the common line; take 0.
        parallel = denom <= 1e-12 * a * e
        s = ca.if_else(parallel, 0.0, ca.fmin(ca.fmax((b * f - c * e) / ca.if_else(parallel, 1.0, denom), 0.0), 1.0))
        t = (b * s + f) / e
        s = ca.if_else(t < 0.0, ca.fmin(ca.fmax(-c / a, 0.0), 1.0),
                       ca.if_else(t > 1.0, ca.fmin(ca.fmax((b - c) / a, 0.0), 1.0), s))
        t = ca.fmin(ca.fmax(t, 0.0), 1.0)
    gap = (p1 + s * d1) - (p2 + t * d2)
    return ca.sqrt(ca.sumsqr(gap) + eps * eps) - eps


def _capsule_on_line(points: np.ndarray, centre: np.ndarray, axis: np.ndarray) -> Capsule:
    """The least capsule about the line ``centre + t axis`` holding ``points``."""
    rel = points - centre
    t = rel @ axis
    d2 = np.maximum(np.sum(rel * rel, axis=1) - t * t, 0.0)
    r = float(np.sqrt(d2.max()))
    reach = np.sqrt(np.maximum(r * r - d2, 0.0))
    # A point lies in the capsule when its projection is within its cap reach of [ta, tb].
    ta, tb = float(np.min(t + reach)), float(np.max(t - reach))
    if ta > tb:  # one sphere on this line holds them all
        ta = tb = 0.5 * (ta + tb)
        r = float(np.sqrt(np.max(d2 + (t - ta) ** 2)))
    return Capsule(centre + ta * axis, centre + tb * axis, r)


def _volume(c: Capsule) -> float:
    return np.pi * c.radius ** 2 * c.length + 4.0 / 3.0 * np.pi * c.radius ** 3


def bounding_capsule(points: np.ndarray) -> Capsule:
    """The least-volume capsule holding every point of ``points``, found locally.

    The axis starts along the points' principal direction and Nelder-Mead moves it (its
    direction and an offset across it: four numbers); for each candidate line the segment and
    radius are the tightest that hold every point. Deterministic. The result always holds the
    points; it is the least-volume capsule among lines near the principal one.

    Parameters
    ----------
    points : ndarray (k, 3)
        m, k >= 1.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    mean = points.mean(axis=0)
    if len(points) == 1:
        return Capsule(mean, mean.copy(), 0.0)
    _, _, (e1, e2, e3) = np.linalg.svd(points - mean, full_matrices=True)

    def line(x):
        axis = e1 + x[0] * e2 + x[1] * e3
        return mean + x[2] * e2 + x[3] * e3, axis / np.linalg.norm(axis)

    start = np.zeros(4)
    best = minimize(lambda x: _volume(_capsule_on_line(points, *line(x))), start, method="Nelder-Mead",
                    options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 4000})
    x = best.x if best.fun < _volume(_capsule_on_line(points, *line(start))) else start
    return _capsule_on_line(points, *line(x))


# --- robot links ------------------------------------------------------------------------------------
def _origin(elem: ET.Element | None) -> pin.SE3:
    if elem is None:
        return pin.SE3.Identity()
    xyz = np.array([float(v) for v in elem.get("xyz", "0 0 0").split()])
    rpy = [float(v) for v in elem.get("rpy", "0 0 0").split()]
    # URDF's rpy: fixed axes x, then y, then z (scipy's lower-case extrinsic order).
    return pin.SE3(Rotation.from_euler("xyz", rpy).as_matrix(), xyz)


def _box_corners(size: np.ndarray) -> np.ndarray:
    half = size / 2.0
    return half * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])


def _mesh_vertices(elem: ET.Element, urdf: Path, mesh_root: Path | None) -> np.ndarray:
    name = elem.get("filename", "")
    if name.startswith("package://"):
        if mesh_root is None:
            raise ModelError(f"{urdf.name}: collision mesh {name!r} needs a mesh root (package:// path)")
        path = mesh_root / name[len("package://"):].split("/", 1)[1]
    else:
        path = (urdf.parent / name.removeprefix("file://")).resolve()
    if not path.is_file():
        raise ModelError(f"{urdf.name}: collision mesh {str(path)!r} not found")
    scale = np.array([float(v) for v in elem.get("scale", "1 1 1").split()])
    model = coal.MeshLoader().load(str(path), scale)
    return np.array([model.vertex(i) for i in range(model.num_vertices)])


def _shape_of(link: ET.Element, col: ET.Element, urdf: Path) -> ET.Element:
    geom = col.find("geometry")
    if geom is None or not len(geom) or geom[0].tag not in ("box", "cylinder", "sphere", "mesh"):
        raise ModelError(f"{urdf.name}: link {link.get('name')!r} has a collision element without "
                         "a box, cylinder, sphere or mesh")
    return geom[0]


def collision_points(link: ET.Element, urdf: Path, mesh_root: Path | None = None) -> np.ndarray:
    """Every vertex of a URDF ``<link>`` element's collision boxes and meshes, link frame, (k, 3) m.

    Mesh paths are relative to ``urdf`` or, ``package://<pkg>/rest``, to ``mesh_root/rest``.
    """
    points = [np.zeros((0, 3))]
    for col in link.findall("collision"):
        shape = _shape_of(link, col, urdf)
        M = _origin(col.find("origin"))
        if shape.tag == "box":
            local = _box_corners(np.array([float(v) for v in shape.get("size").split()]))
        elif shape.tag == "mesh":
            local = _mesh_vertices(shape, urdf, mesh_root)
        else:
            continue
        points.append(local @ M.rotation.T + M.translation)
    return np.concatenate(points)


def collision_capsules(link: ET.Element, urdf: Path, mesh_root: Path | None = None) -> list[Capsule]:
    """The capsules of one URDF ``<link>`` element's collision geometry, in the link frame, m.

    A ``<cylinder>`` with a ``<sphere>`` of its radius on each end is one capsule; another
    cylinder or sphere is bounded by the capsule on its axis or centre; all boxes and meshes of
    the link together are bounded by one capsule (:func:`bounding_capsule` of
    :func:`collision_points`).
    """
    cylinders, spheres = [], []
    for col in link.findall("collision"):
        shape = _shape_of(link, col, urdf)
        M = _origin(col.find("origin"))
        if shape.tag == "cylinder":
            r, half = float(shape.get("radius")), float(shape.get("length")) / 2.0
            cylinders.append(Capsule(M.act(np.array([0, 0, -half])), M.act(np.array([0, 0, half])), r))
        elif shape.tag == "sphere":
            spheres.append(Capsule(M.translation.copy(), M.translation.copy(), float(shape.get("radius"))))
    capsules = []
    for cyl in cylinders:
        # A cylinder with a sphere of its radius on each end is a capsule written as primitives.
        caps = [s for s in spheres if abs(s.radius - cyl.radius) <= _END_TOLERANCE
                and min(np.linalg.norm(s.a - cyl.a), np.linalg.norm(s.a - cyl.b)) <= _END_TOLERANCE]
        ends = {int(np.linalg.norm(s.a - cyl.a) > np.linalg.norm(s.a - cyl.b)) for s in caps}
        if ends == {0, 1}:
            spheres = [s for s in spheres if not any(s is c for c in caps)]
        # With its caps this is the capsule; a bare cylinder lies inside the capsule on its axis.
        capsules.append(cyl)
    capsules += spheres
    points = collision_points(link, urdf, mesh_root)
    if len(points):
        capsules.append(bounding_capsule(points))
    return capsules


def link_capsules(urdf: str | Path, model: pin.Model, mesh_root: str | Path | None = None) -> tuple[LinkCapsule, ...]:
    """The collision capsules of every link of ``model`` that the URDF gives collision geometry.

    Parameters
    ----------
    urdf : path
        The URDF the model was built from (its ``<collision>`` elements are read here).
    model : pin.Model
        The model in use (possibly reduced to a chain): a link welded by the reduction rides on
        the joint that now carries its frame.
    mesh_root : path, optional
        Where ``package://<pkg>/...`` mesh paths resolve (``<mesh_root>/...``).

    Returns
    -------
    tuple of LinkCapsule
        In URDF link order; links without collision geometry have none.
    """
    urdf = Path(urdf)
    root = ET.parse(urdf).getroot()
    out = []
    for link in root.iter("link"):
        name = link.get("name")
        if not link.findall("collision") or not model.existFrame(name):
            continue
        frame = model.frames[model.getFrameId(name)]
        placement = frame.placement  # the link frame in its parent joint's frame
        for cap in collision_capsules(link, urdf, None if mesh_root is None else Path(mesh_root)):
            out.append(LinkCapsule(name, int(frame.parentJoint),
                                   cap.moved(placement.rotation, placement.translation)))
    return tuple(out)


def self_collision_pairs(robot, capsules: tuple[LinkCapsule, ...], margin: float = 0.0,
                         samples: int = 300, always: float = 0.95, seed: int = 0) -> tuple[tuple[int, int], ...]:
    """Index pairs of capsules on links that can collide, as a motion planner's setup finds them.

    Exempt, as MoveIt's setup assistant does: capsules on one joint (rigidly joined) or on a
    joint and its parent (adjacent links touch at their joint), and pairs closer than ``margin``
    in at least the fraction ``always`` of ``samples`` postures drawn uniformly in the robot's
    sampling range (seeded: the same pairs every time). Such a pair's bounding capsules overlap
    whatever the joints do (two fat capsules at one housing), so they say nothing about a motion.

    Parameters
    ----------
    robot : Robot
        For forward kinematics and its sampling range.
    capsules : tuple of LinkCapsule
    margin : float
        m.
    """
    model = robot.model
    candidates = []
    for i, ci in enumerate(capsules):
        for j in range(i + 1, len(capsules)):
            ji, jj = ci.joint, capsules[j].joint
            if ji == jj or int(model.parents[ji]) == jj or int(model.parents[jj]) == ji:
                continue
            candidates.append((i, j))
    if not candidates:
        return ()
    lo, hi = robot.sampling_range()
    qs = np.random.default_rng(seed).uniform(lo, hi, size=(samples, robot.n))
    a, b = placed_segments(robot, capsules, qs)
    radii = np.array([c.capsule.radius for c in capsules])
    i, j = np.array(candidates).T
    gap = segment_segment_distance(a[:, i], b[:, i], a[:, j], b[:, j]) - radii[i] - radii[j]
    close = np.sum(gap < margin, axis=0)
    return tuple(p for p, c in zip(candidates, close) if c < always * samples)


def sphere_chain(capsule: Capsule, spacing: float | None = None) -> tuple[np.ndarray, float]:
    """Balls whose union holds ``capsule``: centres along its segment and one common radius.

    Centres are equally spaced at most ``spacing`` apart (default half the capsule's radius); a
    point of the capsule is within ``radius`` of its segment and within half a spacing of a
    centre along it, so ``sqrt(radius^2 + (spacing/2)^2)`` holds it (3 % over the capsule's
    radius at the default spacing).

    Returns
    -------
    centres : ndarray (k, 3)
        m, in the capsule's frame; ``k >= 1`` (one ball for a zero-length capsule).
    radius : float
        m.
    """
    length = capsule.length
    spacing = 0.5 * capsule.radius if spacing is None else float(spacing)
    if length <= 0.0:
        return capsule.a[None, :].copy(), capsule.radius
    if spacing <= 0.0:
        raise ValueError(f"sphere_chain: spacing must be positive for a capsule of length {length:g} m")
    k = int(np.ceil(length / spacing - 1e-12)) + 1
    t = np.linspace(0.0, 1.0, k)[:, None]
    step = length / (k - 1)
    return capsule.a + t * (capsule.b - capsule.a), float(np.hypot(capsule.radius, step / 2))


def placed_segments(robot, capsules: tuple[LinkCapsule, ...], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The capsules' segment ends at every posture of ``q`` (T, n) rad: ``a, b`` (T, C, 3), world, m."""
    model, data = robot.model, robot.data
    joints = np.array([c.joint for c in capsules], dtype=int)
    la = np.array([c.capsule.a for c in capsules]).reshape(-1, 3)
    lb = np.array([c.capsule.b for c in capsules]).reshape(-1, 3)
    q = np.atleast_2d(np.asarray(q, dtype=float))
    rot = np.empty((len(q), model.njoints, 3, 3))
    pos = np.empty((len(q), model.njoints, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        for j in range(model.njoints):
            rot[k, j], pos[k, j] = data.oMi[j].rotation, data.oMi[j].translation
    R, p = rot[:, joints], pos[:, joints]
    return np.einsum("tcij,cj->tci", R, la) + p, np.einsum("tcij,cj->tci", R, lb) + p


def world_capsules(robot, capsules: tuple[LinkCapsule, ...], q: np.ndarray) -> list[Capsule]:
    """The link capsules placed at posture ``q`` (rad, (n,)) of ``robot``, world frame."""
    model, data = robot.model, robot.data
    pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
    out = []
    for lc in capsules:
        M = data.oMi[lc.joint]
        out.append(lc.capsule.moved(M.rotation, M.translation))
    return out


def tool_capsule(model: pin.Model, mount: str, tcp: str, radius: float, contact: float = 0.0) -> LinkCapsule:
    """The torch as a capsule from its mount frame's origin (the flange) towards the TCP.

    The capsule (segment and cap) stops ``contact`` m short of the TCP: that last stretch of the
    tool may touch the workpiece (a torch's tip, a nozzle). A tool shorter than that has no
    capsule: :class:`ValueError`.

    Parameters
    ----------
    model : pin.Model
        Holds both frames, on one joint.
    mount, tcp : str
        Frame names: where the tool is mounted, and its centre point.
    radius, contact : float
        m.
    """
    fm, ft = model.frames[model.getFrameId(mount)], model.frames[model.getFrameId(tcp)]
    if int(fm.parentJoint) != int(ft.parentJoint):
        raise ValueError(f"tool frames {mount!r} and {tcp!r} ride on different joints")
    a, tip = fm.placement.translation.copy(), ft.placement.translation.copy()
    length = float(np.linalg.norm(tip - a))
    keep = length - contact - radius
    if keep < 0.0:
        raise ValueError(f"the tool is {length:.3g} m long: too short for radius {radius:g} m and contact {contact:g} m")
    b = a + (tip - a) * (keep / length) if length > 0 else a.copy()
    return LinkCapsule("tool", int(fm.parentJoint), Capsule(a, b, float(radius)))


# --- coal -------------------------------------------------------------------------------------------
def coal_transform(rotation: np.ndarray, translation: np.ndarray) -> coal.Transform3s:
    T = coal.Transform3s()
    T.setRotation(np.asarray(rotation, dtype=float))
    T.setTranslation(np.asarray(translation, dtype=float))
    return T


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z`` (the capsule is symmetric about it)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def coal_capsule(c: Capsule) -> tuple[coal.CollisionGeometry, coal.Transform3s]:
    """coal's capsule (along its z axis, centred) and its placement for the capsule ``c``."""
    d = c.b - c.a
    length = float(np.linalg.norm(d))
    if length <= 0.0:
        return coal.Sphere(max(c.radius, 1e-12)), coal_transform(np.eye(3), (c.a + c.b) / 2)
    return coal.Capsule(max(c.radius, 1e-12), length), coal_transform(_frame_with_z(d / length), (c.a + c.b) / 2)


def capsule_distance(capsule: Capsule, other) -> float:
    """Signed distance between a world-frame capsule and an obstacle or another capsule, m.

    ``other``: a :class:`Capsule` or an obstacle of :mod:`dynshape.model.obstacles`.

    Negative when they overlap (coal's penetration depth). Exact for these primitives.
    """
    s1, T1 = coal_capsule(capsule)
    # An obstacle (dynshape.model.obstacles) gives its own coal shape and placement.
    s2, T2 = coal_capsule(other) if isinstance(other, Capsule) else other.shape()
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    request.enable_signed_distance = True
    return float(coal.distance(s1, T1, s2, T2, request, result))
