"""Trim two real arms from ``example-robot-data`` into small, mesh-free URDFs.

The PyPI package ``example-robot-data`` (6.0.0) ships some forty robots with their meshes,
about 414 MB installed. dynshape needs only the kinematics and inertias of two arms, so this
script copies those into ``problems/robots/``:

* ``ur5.urdf``   from ``ur_description/urdf/ur5_robot.urdf``   (tool frame ``tool0``);
* ``panda.urdf`` from ``panda_description/urdf/panda.urdf``  (tool frame ``panda_hand_tcp``).

What is kept: every ``<link>`` and ``<joint>`` with its inertial, origin, axis, limit (effort,
velocity, position), dynamics, safety_controller, mimic, calibration and parent/child tags,
and so every fixed frame (``tool0``, ``ee_link``, ``base``, ``panda_link8``, ``panda_hand``,
``panda_hand_tcp``...). What is dropped: ``<visual>``, ``<collision>`` (and with them every
mesh), ``<gazebo>``, ``<transmission>``, ``<material>``, and upstream comments that are
commented-out code. Each link's collision geometry comes back as primitives: the least-volume
capsule bounding all vertices of its collision meshes and boxes
(:func:`dynshape.model.geometry.bounding_capsule`), written as a ``<cylinder>`` and the two
``<sphere>`` caps at its ends (URDF has no capsule element; dynshape reads the three back as one
capsule, and ``--verify`` checks that it holds every upstream collision vertex). The Panda's two
prismatic finger joints are kept (nq = 9, as upstream):
dynshape's chain reduction locks them, and keeping them keeps the files a faithful copy of
upstream that Pinocchio loads to the same model.

Numbers are copied as the source spells them (attribute strings, never re-formatted), so
the trimmed model equals the original exactly. The output is deterministic: the header's
date is the constant :data:`TRIM_DATE` (override with ``--date``), not the clock.

Usage::

    python problems/trim_robots.py [--source DIR] [--out problems/robots] [--verify]

``--source`` is the package's ``robots`` folder (``.../cmeel.prefix/share/example-robot-data/
robots``); by default it is found from the installed ``example-robot-data``. ``--verify``
loads original and trimmed files with Pinocchio and compares them (needs the originals, so
the package installed or ``--source``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import re
import sys
import sysconfig
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

# The date the files in problems/robots were trimmed. A constant, not today's date, so that a
# rerun writes the same bytes.
TRIM_DATE = "2026-12-14"

PACKAGE = "example-robot-data"
# The version whose licence facts below were read by hand; another version gets a warning.
CHECKED_VERSION = "6.0.0"
UPSTREAM_REPO = "https://github.com/gepetto/example-robot-data"
# Where the package keeps its data, relative to site-packages (cmeel layout).
SHARE_REL = Path("cmeel.prefix") / "share" / "example-robot-data"

# The package-level licence lives in the wheel's dist-info, which is not under --source, so it
# is quoted here (as read in example_robot_data-6.0.0.dist-info/licenses/LICENSE) and checked
# against the installed file by --verify. (The wheel's METADATA says "License-Expression:
# BSD-3-Clause"; the licence file itself and package.xml say BSD 2-Clause. The header quotes
# the file.)
PACKAGE_LICENSE_FILE = "example_robot_data-6.0.0.dist-info/licenses/LICENSE"
PACKAGE_LICENSE_HEAD = (
    "BSD 2-Clause License",
    "Copyright (C) 2018-2026 LAAS-CNRS, University of Edinburgh, INRIA",
    "Copyright note valid unless otherwise stated in individual files.",
)

DEFAULT_OUT = Path(__file__).resolve().parent / "robots"


@dataclass(frozen=True)
class Arm:
    """One arm to trim.

    Attributes
    ----------
    name : str
        Output file stem (``<name>.urdf``).
    description : str
        Folder of the model under the package's ``robots`` folder.
    urdf : str
        Source URDF, relative to ``description``.
    tip : str
        The tool frame that ``--verify`` compares.
    """

    name: str
    description: str
    urdf: str
    tip: str


ARMS = (
    Arm("ur5", "ur_description", "urdf/ur5_robot.urdf", "tool0"),
    Arm("panda", "panda_description", "urdf/panda.urdf", "panda_hand_tcp"),
)

# Children kept under <robot> and under <link>; under <joint> everything is kept, since every
# joint child (origin, axis, limit, dynamics, mimic, ...) is kinematics or dynamics.
ROBOT_CHILDREN = {"link", "joint"}
# m added to a fitted capsule's radius before it is written with six significant digits.
CAPSULE_ROUNDING = 1e-5
LINK_CHILDREN = {"inertial"}


class SourceError(Exception):
    """The example-robot-data files cannot be found or read."""


# --- locating the package -----------------------------------------------------------------------
def default_source() -> Path:
    """The installed package's ``robots`` folder.

    Returns
    -------
    Path

    Raises
    ------
    SourceError
        When ``example-robot-data`` is not installed (or its data folder is missing).
    """
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        raise SourceError(f"{PACKAGE} is not installed (pip install {PACKAGE}=={CHECKED_VERSION}, "
                          "or pass --source DIR)") from None
    # The package has no Python module; its files sit beside site-packages' other packages.
    candidates = [Path(str(dist.locate_file(SHARE_REL / "robots")))]
    candidates += [Path(sysconfig.get_paths()[k]) / SHARE_REL / "robots" for k in ("purelib", "platlib")]
    for path in candidates:
        if path.is_dir():
            return path
    raise SourceError(f"{PACKAGE} is installed but its robots folder is missing "
                      f"(looked in {', '.join(map(str, candidates))})")


def package_version(source: Path) -> str:
    """The version in the package's ``package.xml`` (beside ``source``), or ``"unknown"``."""
    xml = source.parent / "package.xml"
    if xml.is_file():
        version = ET.parse(xml).getroot().findtext("version")
        if version:
            return version.strip()
    return "unknown"


def description_notes(source: Path, arm: Arm) -> tuple[str, str, str]:
    """Upstream repository, licence and licence-file note of one robot description.

    Read from ``<description>/README.md`` (``upstream:`` and ``license:`` lines) and the
    description's own ``LICENSE`` file, if any.

    Returns
    -------
    upstream, licence, licence_file : str
        ``"not stated"`` where the package says nothing.
    """
    readme = source / arm.description / "README.md"
    text = readme.read_text(encoding="utf-8") if readme.is_file() else ""

    def field(key: str) -> str:
        match = re.search(rf"^{key}:\s*(.+?)\s*$", text, flags=re.MULTILINE | re.IGNORECASE)
        return match.group(1) if match else "not stated"

    lic_file = source / arm.description / "LICENSE"
    if lic_file.is_file():
        # The title and version lines, e.g. "Apache License Version 2.0, January 2004".
        lines = [ln.strip() for ln in lic_file.read_text(encoding="utf-8").splitlines() if ln.strip()]
        note = f"full text in robots/{arm.description}/LICENSE ({' '.join(lines[:2])})"
    else:
        note = f"no LICENSE file in robots/{arm.description}"
    return field("upstream"), field("license"), note


def package_xml_licence(source: Path, arm: Arm) -> str:
    """The ``<license>`` that the package's ``package.xml`` gives the arm's description.

    ``package.xml`` lists the descriptions of each licence in a comment just before that
    ``<license>`` tag; the first ``<license>`` (no such comment) is the package's own.

    Returns
    -------
    str
        The licence, or ``"not listed"``.
    """
    xml = source.parent / "package.xml"
    if not xml.is_file():
        return "not listed"
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(xml.read_text(encoding="utf-8"), parser=parser)
    last_comment = ""
    for child in root:
        if child.tag is ET.Comment:
            last_comment = child.text or ""
        elif child.tag == "license":
            if re.search(rf"\b{re.escape(arm.description)}\b", last_comment):
                return (child.text or "").strip()
            last_comment = ""
    return "not listed"


# --- collision capsules -------------------------------------------------------------------------
def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def link_capsule(link: ET.Element, package_root: Path) -> list:
    """The bounding capsule of an upstream link's collision meshes and boxes (none without any).

    One capsule bounds all of them (:func:`dynshape.model.geometry.collision_capsules`, the
    implementation dynshape itself reads URDFs with); ``package://example-robot-data/`` paths
    resolve under ``package_root``.
    """
    from dynshape.model.geometry import collision_capsules

    if not link.findall("collision"):
        return []
    return collision_capsules(link, package_root / "robots", package_root)


def capsule_collisions(a, b, radius: float) -> list[ET.Element]:
    """The capsule as URDF primitives: a ``<cylinder>`` from ``a`` to ``b`` and a ``<sphere>`` at each end."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    out = []
    if length > 1e-9:
        z = (b - a) / length
        # The rotation taking the cylinder's z axis onto the segment (scipy: least rotation).
        rot, _ = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])
        cyl = ET.Element("collision", name="capsule")
        ET.SubElement(cyl, "origin", xyz=_fmt((a + b) / 2), rpy=_fmt(rot.as_euler("xyz")))
        ET.SubElement(ET.SubElement(cyl, "geometry"), "cylinder", radius=f"{radius:.6g}", length=f"{length:.6g}")
        out.append(cyl)
    for end in ((a, b) if length > 1e-9 else (a,)):
        sph = ET.Element("collision", name="capsule")
        ET.SubElement(sph, "origin", xyz=_fmt(end), rpy="0 0 0")
        ET.SubElement(ET.SubElement(sph, "geometry"), "sphere", radius=f"{radius:.6g}")
        out.append(sph)
    return out


# --- trimming -----------------------------------------------------------------------------------
def _is_code(comment: ET.Element) -> bool:
    # Commented-out XML or xacro properties, not prose.
    return bool(re.search(r"[<>=]", comment.text or ""))


def _prune(parent: ET.Element, keep: set[str] | None, dropped: dict[str, int]) -> None:
    """Drop unwanted children of ``parent`` in place (``keep=None`` keeps all elements).

    A prose comment stays only when it directly annotates a kept element (the next node is
    that element) and does not follow dropped commented-out code: upstream notes about meshes,
    collision boxes or xacro properties would be orphans here.
    """
    children = list(parent)
    out: list[ET.Element] = []
    for i, child in enumerate(children):
        if child.tag is ET.Comment:
            nxt = children[i + 1] if i + 1 < len(children) else None
            prev = children[i - 1] if i > 0 else None
            annotates_kept = (nxt is not None and nxt.tag is not ET.Comment
                              and (keep is None or nxt.tag in keep))
            after_code = prev is not None and prev.tag is ET.Comment and _is_code(prev)
            if annotates_kept and not after_code and not _is_code(child):
                child.text = " " + " ".join((child.text or "").split()) + " "
                out.append(child)
            continue
        if keep is None or child.tag in keep:
            out.append(child)
        else:
            dropped[child.tag] = dropped.get(child.tag, 0) + 1
    for child in children:
        parent.remove(child)
    parent.extend(out)


def trim(tree_root: ET.Element, package_root: Path | None = None) -> dict[str, int]:
    """Strip a URDF's ``<robot>`` element down to kinematics, dynamics and capsules, in place.

    With ``package_root`` (the package's share folder, where ``package://`` mesh paths point) each
    link's collision meshes and boxes are replaced by their bounding capsule
    (:func:`link_capsule`, :func:`capsule_collisions`); without it collisions are dropped.

    Returns
    -------
    dict
        Count of dropped elements by tag (for the log).
    """
    dropped: dict[str, int] = {}
    _prune(tree_root, ROBOT_CHILDREN, dropped)
    for link in tree_root.iter("link"):
        capsules = [] if package_root is None else link_capsule(link, package_root)
        _prune(link, LINK_CHILDREN, dropped)
        for cap in capsules:
            # Rounded up to the 10 um the file's six digits keep: the capsule still holds every vertex.
            link.extend(capsule_collisions(cap.a, cap.b, cap.radius + CAPSULE_ROUNDING))
        for inertial in link:
            if inertial.tag == "inertial":
                _prune(inertial, None, dropped)
    for joint in tree_root.iter("joint"):
        _prune(joint, None, dropped)
    return dropped


def upstream_header(text: str) -> str:
    """The xacro note of the source file's leading comment (``""`` if there is none)."""
    match = re.search(r"autogenerated by xacro from\s+(\S+)", text)
    return f"upstream file autogenerated by xacro from {match.group(1)}" if match else ""


def header(source: Path, arm: Arm, version: str, xacro_note: str, date: str) -> str:
    """The XML comment that opens each output file: provenance, licences, date."""
    upstream, licence, lic_file = description_notes(source, arm)
    lines = [
        f"{arm.name}.urdf: trimmed copy of {arm.description}/{arm.urdf} from the PyPI package",
        f"{PACKAGE} {version} (upstream repository {UPSTREAM_REPO}),",
        f"file cmeel.prefix/share/example-robot-data/robots/{arm.description}/{arm.urdf}.",
    ]
    if xacro_note:
        lines.append(xacro_note + ".")
    lines += [
        f"Model upstream: {upstream}",
        f"Model licence: {licence} (robots/{arm.description}/README.md);",
        f"  {package_xml_licence(source, arm)} (package.xml, the {arm.description} entry);",
        f"  {lic_file}.",
        f"Package licence: {PACKAGE_LICENSE_HEAD[0]} ({PACKAGE_LICENSE_FILE}):",
        f"  {PACKAGE_LICENSE_HEAD[1]};",
        f"  {PACKAGE_LICENSE_HEAD[2]}",
        "Changes: <visual>, <collision> (meshes), <gazebo>, <transmission>, <material> and",
        "commented-out code removed; links, joints, inertials, limits, origins, axes, dynamics",
        "and fixed frames copied unchanged (numbers verbatim). Each link's collision meshes are",
        "replaced by their least-volume bounding capsule, written as a cylinder and two spheres.",
        f"Trimmed on {date}; generated by problems/trim_robots.py; do not edit by hand.",
    ]
    return "<!--\n" + "\n".join("  " + ln for ln in lines) + "\n-->\n"


def trim_file(source: Path, arm: Arm, out_dir: Path, date: str) -> tuple[Path, dict[str, int]]:
    """Write ``out_dir/<arm.name>.urdf`` from the package file.

    Returns
    -------
    path : Path
        The file written.
    dropped : dict
        Count of dropped elements by tag.
    """
    src = source / arm.description / arm.urdf
    if not src.is_file():
        raise SourceError(f"{src} not found")
    text = src.read_text(encoding="utf-8")
    # insert_comments so that the few prose comments naming frames (tool0, hand_tcp) survive.
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    root = ET.fromstring(text, parser=parser)
    dropped = trim(root, source.parent)
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    version = package_version(source)
    out = out_dir / f"{arm.name}.urdf"
    out_dir.mkdir(parents=True, exist_ok=True)
    # newline="\n" so the bytes do not depend on the platform.
    with open(out, "w", encoding="utf-8", newline="\n") as fh:
        fh.write('<?xml version="1.0" encoding="utf-8"?>\n')
        fh.write(header(source, arm, version, upstream_header(text), date))
        fh.write(body + "\n")
    return out, dropped


# --- verification -------------------------------------------------------------------------------
def verify(source: Path, out_dir: Path, n_samples: int = 20, seed: int = 0, tol: float = 1e-12) -> bool:
    """Compare original and trimmed models with Pinocchio.

    Checks nq, nv, joint names, frame names and placements, position/velocity/effort limits,
    friction, damping, total mass, and for ``n_samples`` seeded random configurations within
    the limits the tool-frame placement, ``crba``, ``computeGeneralizedGravity`` and ``rnea``.

    Returns
    -------
    bool
        True when everything agrees to ``tol``.
    """
    import numpy as np  # Only --verify needs numpy and Pinocchio; trimming needs neither.
    import pinocchio as pin

    ok = True
    _check_package_licence()
    rng = np.random.default_rng(seed)
    for arm in ARMS:
        m0 = pin.buildModelFromUrdf(str(source / arm.description / arm.urdf))
        m1 = pin.buildModelFromUrdf(str(out_dir / f"{arm.name}.urdf"))
        d0, d1 = m0.createData(), m1.createData()
        problems: list[str] = []
        if (m0.nq, m0.nv) != (m1.nq, m1.nv):
            problems.append(f"nq/nv {m0.nq}/{m0.nv} vs {m1.nq}/{m1.nv}")
        if list(m0.names) != list(m1.names):
            problems.append("joint names differ")
        if [f.name for f in m0.frames] != [f.name for f in m1.frames]:
            problems.append("frame names differ")
        worst = 0.0
        if not problems:
            for attr in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit",
                         "friction", "damping"):
                a, b = np.asarray(getattr(m0, attr)), np.asarray(getattr(m1, attr))
                if not np.array_equal(a, b):
                    problems.append(f"{attr} differs")
            for f0, f1 in zip(m0.frames, m1.frames):
                worst = max(worst, float(np.max(np.abs(f0.placement.homogeneous - f1.placement.homogeneous))))
            tip0, tip1 = m0.getFrameId(arm.tip), m1.getFrameId(arm.tip)
            lo = np.asarray(m0.lowerPositionLimit)
            hi = np.asarray(m0.upperPositionLimit)
            for _ in range(n_samples):
                q = rng.uniform(lo, hi)
                v = rng.standard_normal(m0.nv)
                a = rng.standard_normal(m0.nv)
                pin.framesForwardKinematics(m0, d0, q)
                pin.framesForwardKinematics(m1, d1, q)
                errs = [
                    d0.oMf[tip0].homogeneous - d1.oMf[tip1].homogeneous,
                    pin.crba(m0, d0, q) - pin.crba(m1, d1, q),
                    pin.computeGeneralizedGravity(m0, d0, q) - pin.computeGeneralizedGravity(m1, d1, q),
                    pin.rnea(m0, d0, q, v, a) - pin.rnea(m1, d1, q, v, a),
                ]
                worst = max(worst, *(float(np.max(np.abs(e))) for e in errs))
            mass0, mass1 = pin.computeTotalMass(m0), pin.computeTotalMass(m1)
            worst = max(worst, abs(mass0 - mass1))
            if worst > tol:
                problems.append(f"max difference {worst:.3g} > {tol:g}")
        outside = _capsule_overshoot(source, arm, out_dir, m1)
        if outside > 0.0:
            problems.append(f"a collision vertex lies {outside:.3g} m outside its link's capsule")
        status = "OK" if not problems else "FAIL: " + "; ".join(problems)
        print(f"{arm.name}: nq={m1.nq} tip={arm.tip} samples={n_samples} "
              f"max|diff|={worst:.3g} mass={pin.computeTotalMass(m1):.6g} kg  {status}")
        ok = ok and not problems
    return ok


def _capsule_overshoot(source: Path, arm: Arm, out_dir: Path, model) -> float:
    """How far the farthest upstream collision vertex lies outside the trimmed file's capsule, m (<= 0: inside)."""
    import numpy as np
    from dynshape.model.geometry import collision_capsules, collision_points, segment_point_distance

    src = source / arm.description / arm.urdf
    trimmed = {lk.get("name"): lk for lk in ET.parse(out_dir / f"{arm.name}.urdf").getroot().iter("link")}
    worst = -np.inf
    for link in ET.parse(src).getroot().iter("link"):
        if not link.findall("collision"):
            continue
        # Every vertex, as the bounding capsule saw them: the upstream link's own collision points.
        points = collision_points(link, src, source.parent)
        (cap,) = collision_capsules(trimmed[link.get("name")], out_dir / f"{arm.name}.urdf")
        worst = max(worst, float(np.max(segment_point_distance(cap.a, cap.b, points) - cap.radius)))
    return worst


def _check_package_licence() -> None:
    # The header quotes the dist-info licence; warn when the installed one says otherwise.
    try:
        dist = importlib.metadata.distribution(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        print(f"note: {PACKAGE} not installed; package licence text not re-checked", file=sys.stderr)
        return
    lic = next((f for f in dist.files or () if str(f).endswith("licenses/LICENSE")), None)
    text = dist.locate_file(lic).read_text(encoding="utf-8") if lic else ""
    if not all(line in text for line in PACKAGE_LICENSE_HEAD):
        print(f"warning: {PACKAGE} {dist.version} licence file differs from the header's quote",
              file=sys.stderr)


# --- command line -------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", type=Path, default=None,
                        help="example-robot-data's robots folder (default: the installed package's)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    parser.add_argument("--date", default=TRIM_DATE, help="trim date for the header (default: %(default)s)")
    parser.add_argument("--verify", action="store_true",
                        help="after writing, compare original and trimmed models with Pinocchio")
    args = parser.parse_args(argv)
    try:
        source = args.source if args.source is not None else default_source()
        if not source.is_dir():
            raise SourceError(f"source folder {source} not found")
        version = package_version(source)
        if version != CHECKED_VERSION:
            print(f"warning: {PACKAGE} {version}: the licence notes were checked for {CHECKED_VERSION}",
                  file=sys.stderr)
        for arm in ARMS:
            path, dropped = trim_file(source, arm, args.out, args.date)
            summary = ", ".join(f"{n} <{t}>" for t, n in sorted(dropped.items()))
            print(f"wrote {path} ({path.stat().st_size} bytes); dropped {summary or 'nothing'}")
    except (SourceError, OSError, ET.ParseError) as exc:
        print(f"trim_robots: {exc}", file=sys.stderr)
        return 2
    if args.verify and not verify(source, args.out):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
