"""Problem files: a robot, a tool path, its timing and the disturbance, read from TOML.

Example (``problems/paper_3r.toml``)::

    name = "paper_3r"
    [robot]
    urdf = "robots/paper_3r.urdf"   # relative to the problem file, absolute, or "example-robot-data:<path>"
    frame = "tool"
    task = "xy"
    [path]
    kind = "line"                   # or "polyline" (vertices = [[x, y], ...]) or "arc"
    start = [0.15, 0.45]
    end = [-0.15, 0.45]
    points = 10
    [timing]
    duration = 1.2
    [disturbance]
    variance = 4.0
    period = 0.001
    trials = 50
    [planner.randomized]            # options of dynshape.plan(..., planner="randomized")
    [planner.nlp]                   # options of dynshape.plan(..., planner="nlp")

Every error names the offending key (``path.start``) or file. Planner sections are checked
against the registry :mod:`dynshape.task.options`.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from dynshape.errors import DynshapeError, ProblemError
from dynshape.model.control import Tracking
from dynshape.model.robot import Robot
from dynshape.model.urdf import resolve_urdf
from dynshape.task.options import PLANNER_NAMES, check_options
from dynshape.model.orientation import Orientation
from dynshape.task.cell import CELL_KEYS, TOOL_GEOMETRY_KEYS, check_path_clear, check_torch_clear, read_cell
from dynshape.task.path import Path
from dynshape.task.problem import Disturbance, Friction, ModelUncertainty, Problem
from dynshape.task.timelaw import ConstantSpeed, TimeLaw

__all__ = ["load_problem", "problem_from_dict", "default_problem_path", "read_toml"]

_SCHEMA: dict[str, dict[str, tuple]] = {
    "robot": {"urdf": (str,), "frame": (str,), "task": (str,), "torque_limits": (list,)},
    "path": {"kind": (str,), "start": (list,), "end": (list,), "vertices": (list,),
             "center": (list,), "sweep_deg": (int, float), "normal": (list,), "points": (int,),
             "file": (str,), "units": (str,), "blend_radius": (int, float), "corners": (str,)},
    "timing": {"duration": (int, float), "speed": (int, float, str), "lead_in": (int, float),
               "lead_out": (int, float), "accel_time": (int, float)},
    "disturbance": {"variance": (int, float, list), "period": (int, float), "trials": (int,),
                    "friction": (dict,), "model": (dict,)},
    "tool": {"frame": (str,), "offset": (list,), "rpy_deg": (list,), **TOOL_GEOMETRY_KEYS},
    "cell": CELL_KEYS,
    "orientation": {"axis": (str,), "direction": (list, str), "tolerance_deg": (int, float)},
    "tracking": {"controller": (str,), "bandwidth": (int, float), "damping": (int, float), "gains": (str,),
                 "kp": (list,), "kd": (list,), "saturate": (bool,), "rate_hz": (int, float),
                 "delay": (int, float)},
}
_TOP = {"name": (str,), "description": (str,), "robot": (dict,), "tool": (dict,), "path": (dict,),
        "orientation": (dict,), "timing": (dict,), "disturbance": (dict,), "tracking": (dict,), "planner": (dict,),
        "obstacle": (list,), "cell": (dict,)}
_PATH_KEYS = {"line": {"start", "end"}, "polyline": {"vertices"}, "arc": {"center", "start", "sweep_deg"},
              "points": {"file"}}
_PATH_OPTIONAL = {"line": {"normal"}, "polyline": {"normal", "blend_radius", "corners"}, "arc": {"normal"},
                  "points": {"units"}}
_UNITS = {"m": 1.0, "mm": 1e-3}
DEFAULT_ACCEL_TIME = 0.2  # s: the speed ramp on the leads when timing.accel_time is not given
MAX_SPEED_GUESS = 0.05  # m/s: where the search of timing.speed = "max" starts


def default_problem_path() -> FsPath:
    """The built-in default problem: the paper's tracking task with joint PD tracking, ``problems/paper_3r_pd.toml``."""
    return FsPath(__file__).resolve().parents[2] / "problems" / "paper_3r_pd.toml"



def _check_type(key: str, value: Any, types: tuple) -> None:
    if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
        names = " or ".join("number" if t in (int, float) else {str: "string", list: "array", dict: "table",
                                                                 bool: "true or false"}.get(t, t.__name__)
                            for t in types)
        raise ProblemError(f"{key} must be a {names}, got {type(value).__name__} {value!r}")


def _vector(key: str, value: Any, m: int | None = None) -> np.ndarray:
    _check_type(key, value, (list,))
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise ProblemError(f"{key} must be an array of numbers, got {value!r}")
    v = np.asarray(value, dtype=float)
    if m is not None and v.size != m:
        raise ProblemError(f"{key} has {v.size} coordinates but the robot's task has {m}")
    if not np.all(np.isfinite(v)):
        raise ProblemError(f"{key} must be finite numbers, got {value!r}")
    return v


def load_problem(path: str | os.PathLike) -> Problem:
    """Read a problem file (TOML).

    Raises
    ------
    ProblemError
        Naming the key or file when the file is missing, malformed or inconsistent.
    """
    path = FsPath(path)
    data = read_toml(path, "problem file", ProblemError)
    return problem_from_dict(data, base_dir=path.parent, name=path.stem, source=path.resolve())


def read_toml(path: FsPath, what: str, error: type[DynshapeError]) -> dict:
    """The parsed TOML file ``path``, or ``error`` in one line naming ``what`` and the file
    (missing, not text, not valid TOML)."""
    if not path.is_file():
        raise error(f"{what} not found: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} {path} is not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise error(f"{what} {path} is not a text file") from None


def problem_from_dict(data: dict, base_dir: str | os.PathLike = ".", name: str = "problem",
                      source: FsPath | None = None) -> Problem:
    """Build a :class:`Problem` from parsed TOML data (see :func:`load_problem`)."""
    base_dir = FsPath(base_dir)
    for key, value in data.items():
        if key not in _TOP:
            raise ProblemError(f"unknown key '{key}' (allowed: {', '.join(_TOP)})")
        _check_type(key, value, _TOP[key])
    for section in ("robot", "path", "timing"):
        if section not in data:
            raise ProblemError(f"missing section [{section}]")
    for section, schema in _SCHEMA.items():
        for key, value in data.get(section, {}).items():
            if key not in schema:
                raise ProblemError(f"unknown key '{section}.{key}' (allowed: {', '.join(schema)})")
            _check_type(f"{section}.{key}", value, schema[key])

    rob = data["robot"]
    if "urdf" not in rob:
        raise ProblemError("missing key 'robot.urdf'")
    try:
        urdf = resolve_urdf(rob["urdf"], base_dir)
    except DynshapeError as exc:
        raise ProblemError(f"robot.urdf: {exc}") from None
    task = rob.get("task")
    if task is not None and task not in ("xy", "xyz"):
        raise ProblemError(f"robot.task must be 'xy' or 'xyz', got {task!r}")
    tool = data.get("tool", {})
    try:
        robot = Robot.from_urdf(urdf, frame=tool.get("frame", rob.get("frame")), task=task)
    except DynshapeError as exc:
        raise ProblemError(f"robot: {exc}") from None
    if "torque_limits" in rob:
        limits = _vector("robot.torque_limits", rob["torque_limits"], robot.n)
        if np.any(limits <= 0):
            raise ProblemError("robot.torque_limits must be positive")
        robot = robot.with_limits(torque=limits)
    mount = robot.frame
    if "offset" in tool or "rpy_deg" in tool:
        robot = robot.with_tool(offset=_vector("tool.offset", tool.get("offset", [0.0, 0.0, 0.0]), 3),
                                rpy_deg=_vector("tool.rpy_deg", tool.get("rpy_deg", [0.0, 0.0, 0.0]), 3))

    geo = _path(data["path"], robot.m, base_dir)
    geo, duration, constant_speed = _timing(data["timing"], geo)

    dist = data.get("disturbance", {})
    var = dist.get("variance", 4.0)
    variance = (_vector("disturbance.variance", var, robot.n) if isinstance(var, list)
                else np.full(robot.n, float(var)))
    if np.any(variance < 0):
        raise ProblemError("disturbance.variance must be >= 0")
    period = float(dist.get("period", 1e-3))
    if not period > 0:
        raise ProblemError(f"disturbance.period must be positive, got {period}")
    trials = dist.get("trials", 50)
    if trials < 1:
        raise ProblemError(f"disturbance.trials must be >= 1, got {trials}")

    tracking = _tracking(data.get("tracking", {}), robot.n)
    orientation = _orientation(data.get("orientation"), robot, geo)
    cell = read_cell(data, robot, urdf, mount)
    if cell is not None:
        check_path_clear(cell, geo.points)
        if orientation is not None and "radius" in tool:
            points = geo.points
            directions = (orientation.follow * geo.normal_at(geo.point_s()) if orientation.follow
                          else np.tile(orientation.direction, (len(points), 1)))
            check_torch_clear(cell, robot, points, directions, orientation.sign * np.eye(3)[orientation.index],
                              orientation.tolerance_deg, float(tool.get("contact", 0.0)))

    planner = data.get("planner", {})
    for key, value in planner.items():
        if key not in PLANNER_NAMES:
            raise ProblemError(f"unknown planner section [planner.{key}] (allowed: {', '.join(PLANNER_NAMES)})")
        _check_type(f"planner.{key}", value, (dict,))
        check_options(key, value, from_file=True)

    return Problem(
        name=data.get("name", name),
        robot=robot,
        path=geo,
        duration=duration,
        disturbance=Disturbance(variance=variance, period=period, trials=int(trials),
                                friction=_friction(dist.get("friction"), robot.n),
                                model=_model_error(dist.get("model"))),
        tracking=tracking,
        orientation=orientation,
        cell=cell,
        planner={k: dict(v) for k, v in planner.items()},
        source=source,
        constant_speed=constant_speed,
    )


def _path(p: dict, m: int, base_dir: FsPath) -> Path:
    """The ``[path]`` section as a :class:`Path` (task dimension ``m``)."""
    kind = p.get("kind")
    if kind is None:
        raise ProblemError("missing key 'path.kind'")
    if kind not in _PATH_KEYS:
        raise ProblemError(f"path.kind must be one of {', '.join(_PATH_KEYS)}, got {kind!r}")
    extra = set(p) - _PATH_KEYS[kind] - _PATH_OPTIONAL[kind] - {"kind", "points"}
    if extra:
        raise ProblemError(f"key 'path.{sorted(extra)[0]}' does not apply to path.kind = {kind!r}")
    for key in sorted(_PATH_KEYS[kind]):
        if key not in p:
            raise ProblemError(f"missing key 'path.{key}' for path.kind = {kind!r}")
    n_points = p.get("points", 10)
    if n_points < 2:
        raise ProblemError(f"path.points must be >= 2, got {n_points}")
    normal = _vector("path.normal", p["normal"], 3) if "normal" in p else None
    if normal is not None and m != 3:
        raise ProblemError("path.normal applies to 3-D (task 'xyz') paths only")
    if kind == "line":
        start, end = _vector("path.start", p["start"], m), _vector("path.end", p["end"], m)
        if np.linalg.norm(end - start) < 1e-9:
            raise ProblemError("path.start and path.end coincide")
        geo = Path.line(start, end, n_points, normal)
    elif kind == "polyline":
        verts = p["vertices"]
        if len(verts) < 2:
            raise ProblemError("path.vertices needs at least 2 points")
        verts = [_vector(f"path.vertices[{i}]", v, m) for i, v in enumerate(verts)]
        corners = p.get("corners", "blend" if "blend_radius" in p else "stop")
        if corners not in ("stop", "blend"):
            raise ProblemError(f"path.corners must be \"stop\" or \"blend\", got {corners!r}")
        if corners == "stop":
            if "blend_radius" in p:
                raise ProblemError("path.blend_radius does not apply to path.corners = \"stop\"")
            geo = Path.polyline(verts, n_points, normal=normal)
        elif "blend_radius" not in p:
            raise ProblemError("missing key 'path.blend_radius' for path.corners = \"blend\"")
        else:
            geo = Path.blended(verts, p["blend_radius"], n_points, normal)
    elif kind == "arc":
        geo = Path.arc(_vector("path.center", p["center"], m), _vector("path.start", p["start"], m),
                       p["sweep_deg"], n_points, normal)
    else:
        geo = _seam_file(p, m, n_points, base_dir)
    return geo


def _seam_file(p: dict, m: int, n_points: int, base_dir: FsPath) -> Path:
    """A ``kind = "points"`` path: the samples of ``path.file`` (CSV: a header line naming the
    columns ``x, y, z`` and optionally ``nx, ny, nz``, then one row per sample)."""
    units = p.get("units", "m")
    if units not in _UNITS:
        raise ProblemError(f"path.units must be \"m\" or \"mm\", got {units!r}")
    file = FsPath(p["file"])
    file = file if file.is_absolute() else base_dir / file
    if not file.is_file():
        raise ProblemError(f"path.file: seam file not found: {file}")
    try:
        lines = file.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError:
        raise ProblemError(f"path.file: {file.name} is not a text file") from None
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ProblemError(f"path.file: {file.name} is empty")
    header_line, header = numbered[0]
    cols = [c.strip().lower() for c in header.replace(";", ",").split(",")]
    need = ["x", "y", "z"][:m] if m == 2 else ["x", "y", "z"]
    for c in need:
        if c not in cols:
            raise ProblemError(f"path.file: {file.name} line {header_line}: missing column '{c}' in the header "
                               f"(columns: {', '.join(cols)})")
    has_n = [c in cols for c in ("nx", "ny", "nz")]
    if any(has_n) and not all(has_n):
        missing = [c for c, h in zip(("nx", "ny", "nz"), has_n) if not h][0]
        raise ProblemError(f"path.file: {file.name} line {header_line}: missing column '{missing}' "
                           f"(normals need nx, ny and nz)")
    if all(has_n) and m != 3:
        raise ProblemError(f"path.file: {file.name}: normals nx, ny, nz apply to 3-D (task 'xyz') paths only")
    if m == 2 and "z" in cols:
        need = ["x", "y"]
    names = need + (["nx", "ny", "nz"] if all(has_n) else [])
    idx = [cols.index(c) for c in names]
    rows, labels = [], []
    for line_no, text in numbered[1:]:
        fields = [f.strip() for f in text.replace(";", ",").split(",")]
        label = f"{file.name} line {line_no}"
        if len(fields) != len(cols):
            raise ProblemError(f"path.file: {label}: {len(fields)} values for {len(cols)} columns")
        row = []
        for j, c in zip(idx, names):
            try:
                val = float(fields[j])
            except ValueError:
                raise ProblemError(f"path.file: {label}: column '{c}' is not a number: {fields[j]!r}") from None
            if not np.isfinite(val):
                raise ProblemError(f"path.file: {label}: column '{c}' is not a finite number ({fields[j]})")
            row.append(val)
        rows.append(row)
        labels.append(label)
    data = np.asarray(rows, dtype=float).reshape(len(rows), len(names))
    X = data[:, :len(need)] * _UNITS[units]
    N = data[:, len(need):] if all(has_n) else None
    try:
        return Path.from_samples(X, N, n_points, labels=labels,
                                 source={"file": str(file), "units": units})
    except ProblemError as exc:
        raise ProblemError(f"path.file: {exc}") from None


def _timing(timing: dict, path: Path) -> tuple[Path, float, ConstantSpeed | None]:
    """The ``[timing]`` section: the path with its leads, the duration and the constant speed."""
    if "speed" in timing:
        if "duration" in timing:
            raise ProblemError("timing.speed and timing.duration exclude each other (the speed sets the duration)")
        speed = timing["speed"]
        maximize = isinstance(speed, str)
        if maximize and speed != "max":
            raise ProblemError(f"timing.speed must be a number of m/s or \"max\", got {speed!r}")
        speed = MAX_SPEED_GUESS if maximize else float(speed)
        if not (np.isfinite(speed) and speed > 0):
            raise ProblemError(f"timing.speed must be positive, got {speed}")
        if "accel_time" in timing:
            accel = float(timing["accel_time"])
        elif "lead_in" in timing or "lead_out" in timing:
            accel = 2 * min(float(timing.get("lead_in", np.inf)), float(timing.get("lead_out", np.inf))) / speed
        else:
            accel = DEFAULT_ACCEL_TIME
        if not (np.isfinite(accel) and accel > 0):
            raise ProblemError(f"timing.accel_time must be positive, got {accel}")
        cs = ConstantSpeed(speed, accel, maximize)
        lead_in = float(timing.get("lead_in", cs.ramp_length))
        lead_out = float(timing.get("lead_out", cs.ramp_length))
        path = path.with_leads(lead_in, lead_out)
        duration = cs.duration(path.length)
        TimeLaw(path, duration, cs)  # checks the leads against the ramp
        return path, duration, cs
    for key in ("lead_in", "lead_out", "accel_time"):
        if key in timing:
            raise ProblemError(f"timing.{key} applies to a constant speed (timing.speed) only")
    if "duration" not in timing:
        raise ProblemError("missing key 'timing.duration' (or 'timing.speed')")
    duration = float(timing["duration"])
    if not (np.isfinite(duration) and duration > 0):
        raise ProblemError(f"timing.duration must be positive, got {duration}")
    return path, duration, None


_FRICTION_KEYS = ("viscous", "coulomb")
_MODEL_KEYS = ("mass", "payload")


def _range_pairs(key: str, value: Any, n: int) -> np.ndarray:
    """``[lo, hi]`` for all joints or ``[[lo, hi], ...]`` one per joint, as (n, 2), >= 0, lo <= hi."""
    _check_type(key, value, (list,))
    per_joint = len(value) > 0 and all(isinstance(v, list) for v in value)
    pairs = value if per_joint else [value]
    if per_joint and len(pairs) != n:
        raise ProblemError(f"{key} has {len(pairs)} [lo, hi] pairs but the robot has {n} joints")
    rows = []
    for i, pair in enumerate(pairs):
        name = f"{key}[{i}]" if per_joint else key
        v = _vector(name, pair)
        if v.size != 2:
            raise ProblemError(f"{name} must be a pair [lo, hi] (or one pair per joint), got {pair!r}")
        if np.any(v < 0):
            raise ProblemError(f"{name} must be >= 0, got {pair!r}")
        if v[0] > v[1]:
            raise ProblemError(f"{name} has lo > hi: {pair!r}")
        rows.append(v)
    return np.vstack(rows) if per_joint else np.tile(rows[0], (n, 1))


def _friction(section: dict | None, n: int) -> Friction | None:
    """``[disturbance.friction]`` (None when absent); a missing key is no friction of that kind."""
    if section is None:
        return None
    for key in section:
        if key not in _FRICTION_KEYS:
            raise ProblemError(f"unknown key 'disturbance.friction.{key}' (allowed: {', '.join(_FRICTION_KEYS)})")
    return Friction(**{key: _range_pairs(f"disturbance.friction.{key}", section[key], n) if key in section
                       else np.zeros((n, 2)) for key in _FRICTION_KEYS})


def _model_error(section: dict | None) -> ModelUncertainty | None:
    """``[disturbance.model]`` (None when absent)."""
    if section is None:
        return None
    values = {}
    for key, value in section.items():
        if key not in _MODEL_KEYS:
            raise ProblemError(f"unknown key 'disturbance.model.{key}' (allowed: {', '.join(_MODEL_KEYS)})")
        _check_type(f"disturbance.model.{key}", value, (int, float))
        if not (np.isfinite(value) and value >= 0):
            raise ProblemError(f"disturbance.model.{key} must be a finite number >= 0, got {value!r}")
        values[key] = float(value)
    return ModelUncertainty(**values)


def _tracking(section: dict, n: int) -> Tracking:
    """The ``[tracking]`` section as a :class:`Tracking` (open loop when the section is absent)."""
    opts = dict(section)
    if opts and "controller" not in opts:
        raise ProblemError("missing key 'tracking.controller' (\"none\", \"pd\" or \"computed-torque\")")
    for key in ("kp", "kd"):
        if key in opts:
            opts[key] = tuple(_vector(f"tracking.{key}", opts[key], n))
    if ("kp" in opts or "kd" in opts) and "gains" not in opts:
        opts["gains"] = "explicit"  # explicit gains need no second word
    try:
        return Tracking(**opts)
    except DynshapeError as exc:
        raise ProblemError(str(exc)) from None


def _orientation(section: dict | None, robot: Robot, path: Path) -> Orientation | None:
    """The ``[orientation]`` section (None when absent)."""
    if section is None:
        return None
    if robot.task != "xyz":
        raise ProblemError("[orientation] needs a 3-D task (robot.task = 'xyz')")
    if "direction" not in section:
        raise ProblemError("missing key 'orientation.direction' (a world vector or \"path-normal\")")
    direction = section["direction"]
    if isinstance(direction, str):
        if direction.lstrip("-") != "path-normal" or direction.count("-") > 2:
            raise ProblemError(f"orientation.direction must be a 3-vector, \"path-normal\" or \"-path-normal\", "
                               f"got {direction!r}")
        sign = -1.0 if direction.startswith("-") else 1.0
        direction, follow = sign * path.normal, sign * _turning_normals(path)
        if follow and section.get("tolerance_deg", 0.0):
            raise ProblemError("orientation.tolerance_deg: the seam's normals turn, and an axis following them is "
                               "held exactly (tolerance_deg = 0); for a cone give a world direction")
    else:
        direction, follow = _vector("orientation.direction", direction, 3), 0.0
    return Orientation(axis=section.get("axis", "z"), direction=direction, follow=follow,
                       tolerance_deg=section.get("tolerance_deg", 0.0))


def _turning_normals(path: Path) -> float:
    """1.0 when ``path`` is a sampled seam whose normals turn (by more than 0.01 deg from their
    mean), so that a held axis must follow them point by point; 0.0 otherwise."""
    if path.kind != "points":
        return 0.0
    lo, hi = path.seam_range
    normals = path.normal_at(np.linspace(lo, hi, 400))
    return float(np.degrees(np.arccos(np.clip(normals @ path.normal, -1.0, 1.0))).max() > 0.01)
