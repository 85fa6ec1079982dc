"""The campaign spec (TOML): problem files, planners and their options, variants, seeds, trials.

Schema (paths and globs relative to the spec file)::

    name = "seams"                       # default: the spec file's stem
    description = "..."                  # optional
    problems = ["../*.toml"]             # required: paths or globs (``**`` allowed)
    planners = ["nlp", "randomized", "quintic"]   # required
    seeds = [0, 1, 2]                    # default [0]; seeds the planner and the disturbance draws
    trials = 50                          # default: each problem's disturbance.trials
    [planner.nlp]                        # options of every run of a planner (over the problem
    alignment = "constraint"             #   files' own [planner.nlp])
    [[variant]]                          # optional; every variant multiplies the runs
    name = "pd"                          # required, unique
    description = "..."                  # optional
    planners = ["nlp"]                   # optional: only these planners (default: all)
    trials = 200                         # optional
    planner.nlp = { objective = "across" }
    disturbance = { variance = 1e-3 }    # keys of the problems' [disturbance] replaced
    tracking = { controller = "pd", bandwidth = 20.0 }   # merged into the problems' [tracking]

Every error is a one-line :class:`SpecError` naming the file and the key. Planner options are
checked against the registry (:func:`dynshape.task.options.check_options`) here; the
``[disturbance]`` and ``[tracking]`` overrides when :func:`~dynshape.studies.campaign.runs.expand`
loads every problem with them.
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynshape.errors import DynshapeError, ProblemError
from dynshape.task.loader import read_toml
from dynshape.task.options import PLANNER_NAMES, check_options

__all__ = ["SpecError", "Variant", "CampaignSpec", "load_spec", "spec_from_dict", "PLANNERS"]

PLANNERS: tuple[str, ...] = PLANNER_NAMES

_TOP_KEYS = ("name", "description", "problems", "planners", "seeds", "trials", "planner", "variant")
_VARIANT_KEYS = ("name", "description", "planners", "trials", "planner", "disturbance", "tracking")
_TYPE_NAMES = {str: "string", int: "integer", list: "array", dict: "table", float: "number"}


class SpecError(DynshapeError):
    """A campaign spec is malformed (unknown key, wrong type, no matching problem file...)."""


@dataclass(frozen=True)
class Variant:
    """A ``[[variant]]`` table: a name plus the overrides of the runs it multiplies.

    Attributes
    ----------
    name : str
    description : str
    planners : tuple of str, optional
        Only these planners (default: the campaign's).
    trials : int, optional
        Monte Carlo trials of its runs (default: the campaign's).
    planner : dict
        Planner name -> options (over the campaign's ``[planner.NAME]``).
    disturbance : dict
        Keys of the problems' ``[disturbance]`` section replaced.
    tracking : dict, optional
        Keys merged into the problems' ``[tracking]`` section (see
        :func:`~dynshape.studies.campaign.runs.merge_tracking`).
    """

    name: str
    description: str = ""
    planners: tuple[str, ...] | None = None
    trials: int | None = None
    planner: dict = field(default_factory=dict)
    disturbance: dict = field(default_factory=dict)
    tracking: dict | None = None

    def overrides(self) -> dict:
        """The overrides as JSON-ready data (recorded with every run)."""
        d: dict[str, Any] = {}
        if self.planners is not None:
            d["planners"] = list(self.planners)
        if self.trials is not None:
            d["trials"] = self.trials
        if self.planner:
            d["planner"] = self.planner
        if self.disturbance:
            d["disturbance"] = self.disturbance
        if self.tracking is not None:
            d["tracking"] = self.tracking
        return d


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed, checked campaign spec (see the module docstring).

    Attributes
    ----------
    name : str
    problems : tuple of Path
        The problem files, globs expanded (sorted), each once.
    planners : tuple of str
    seeds : tuple of int
    trials : int, optional
        None: each problem's ``disturbance.trials``.
    planner : dict
        Planner name -> options of all its runs.
    variants : tuple of Variant
        Empty: one implicit variant ``"base"`` without overrides.
    description : str
    base_dir : Path
        Directory the problem paths are relative to (the spec file's).
    source : Path, optional
        The spec file.
    """

    name: str
    problems: tuple[Path, ...]
    planners: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    trials: int | None = None
    planner: dict = field(default_factory=dict)
    variants: tuple[Variant, ...] = ()
    description: str = ""
    base_dir: Path = Path(".")
    source: Path | None = None

    def to_dict(self) -> dict:
        """The spec as JSON-ready data (``campaign.json``)."""
        return {"name": self.name, "description": self.description,
                "source": None if self.source is None else str(self.source),
                "problems": [str(p) for p in self.problems], "planners": list(self.planners),
                "seeds": list(self.seeds), "trials": self.trials, "planner": self.planner,
                "variants": [{"name": v.name, "description": v.description, **v.overrides()}
                             for v in self.variants]}


def _expect(key: str, value: Any, types: tuple, where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, types):
        names = " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)
        article = "an" if names[0] in "aeiou" else "a"
        raise SpecError(f"{where}: {key} must be {article} {names}, got {type(value).__name__} {value!r}")
    return value


def _check_keys(table: dict, allowed: tuple, prefix: str, where: str) -> None:
    for key in table:
        if key not in allowed:
            raise SpecError(f"{where}: unknown key '{prefix}{key}' (allowed: {', '.join(allowed)})")


def _planner_list(value: Any, key: str, where: str) -> tuple[str, ...]:
    _expect(key, value, (list,), where)
    if not value:
        raise SpecError(f"{where}: {key} is empty (choose from {', '.join(PLANNERS)})")
    for i, name in enumerate(value):
        _expect(f"{key}[{i}]", name, (str,), where)
        if name not in PLANNERS:
            raise SpecError(f"{where}: {key}[{i}]: unknown planner {name!r} (available: {', '.join(PLANNERS)})")
    if len(set(value)) != len(value):
        raise SpecError(f"{where}: {key} lists a planner twice: {value!r}")
    return tuple(value)


def _planner_options(value: Any, key: str, where: str, planners: Iterable[str]) -> dict:
    """``[key.NAME]`` tables, each checked against the option registry (normalized numbers)."""
    _expect(key, value, (dict,), where)
    planners = tuple(planners)
    out = {}
    for name, opts in value.items():
        if name not in PLANNERS:
            raise SpecError(f"{where}: unknown planner section [{key}.{name}] (available: {', '.join(PLANNERS)})")
        if name not in planners:
            raise SpecError(f"{where}: [{key}.{name}] is given but {name} is not among the planners run "
                            f"({', '.join(planners)})")
        _expect(f"{key}.{name}", opts, (dict,), where)
        try:
            out[name] = check_options(name, opts, from_file=True)
        except ProblemError as exc:
            raise SpecError(f"{where}: [{key}.{name}]: {exc}") from None
    return out


def _trials(value: Any, key: str, where: str) -> int:
    _expect(key, value, (int,), where)
    if value < 1:
        raise SpecError(f"{where}: {key} must be >= 1, got {value}")
    return int(value)


def _problem_files(patterns: Any, base_dir: Path, where: str) -> tuple[Path, ...]:
    _expect("problems", patterns, (list,), where)
    if not patterns:
        raise SpecError(f"{where}: problems is empty")
    files: list[Path] = []
    seen: set[Path] = set()
    for i, pattern in enumerate(patterns):
        _expect(f"problems[{i}]", pattern, (str,), where)
        full = Path(os.path.expanduser(pattern))
        full = full if full.is_absolute() else base_dir / full
        if glob.has_magic(str(full)):
            matches = sorted(Path(m) for m in glob.glob(str(full), recursive=True) if Path(m).is_file())
            if not matches:
                raise SpecError(f"{where}: problems[{i}]: no file matches {pattern!r} (relative to {base_dir})")
        elif full.is_file():
            matches = [full]
        else:
            raise SpecError(f"{where}: problems[{i}]: problem file not found: {full}")
        for m in matches:
            if m.resolve() not in seen:  # a file matched by two patterns runs once
                seen.add(m.resolve())
                files.append(m)
    return tuple(files)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    _expect("seeds", value, (list,), where)
    if not value:
        raise SpecError(f"{where}: seeds is empty")
    for i, s in enumerate(value):
        _expect(f"seeds[{i}]", s, (int,), where)
        if s < 0:
            raise SpecError(f"{where}: seeds[{i}] must be >= 0, got {s}")
    if len(set(value)) != len(value):
        raise SpecError(f"{where}: seeds lists a seed twice: {value!r}")
    return tuple(value)


def _variant(v: Any, i: int, where: str, planners: tuple[str, ...], taken: list[Variant]) -> Variant:
    key = f"variant[{i}]"
    _expect(key, v, (dict,), where)
    _check_keys(v, _VARIANT_KEYS, f"{key}.", where)
    if "name" not in v:
        raise SpecError(f"{where}: missing key '{key}.name'")
    name = _expect(f"{key}.name", v["name"], (str,), where)
    if not name.strip() or any(c in name for c in "/\\,\n"):
        raise SpecError(f"{where}: {key}.name must be a non-empty name without '/', '\\' or ',', got {name!r}")
    if any(name == o.name for o in taken):
        raise SpecError(f"{where}: {key}.name: variant {name!r} is defined twice")
    own = _planner_list(v["planners"], f"{key}.planners", where) if "planners" in v else None
    if own is not None and not set(own) <= set(planners):
        extra = sorted(set(own) - set(planners))
        raise SpecError(f"{where}: {key}.planners: {', '.join(extra)} not among the campaign's planners")
    dist = _expect(f"{key}.disturbance", v.get("disturbance", {}), (dict,), where)
    if "trials" in dist:
        raise SpecError(f"{where}: {key}.disturbance.trials: set the trials with '{key}.trials'")
    tracking = _expect(f"{key}.tracking", v["tracking"], (dict,), where) if "tracking" in v else None
    return Variant(
        name=name,
        description=_expect(f"{key}.description", v.get("description", ""), (str,), where),
        planners=own,
        trials=_trials(v["trials"], f"{key}.trials", where) if "trials" in v else None,
        planner=_planner_options(v.get("planner", {}), f"{key}.planner", where, own or planners),
        disturbance=dict(dist),
        tracking=None if tracking is None else dict(tracking),
    )


def load_spec(path: str | os.PathLike) -> CampaignSpec:
    """Read and check a campaign spec (TOML).

    Raises
    ------
    SpecError
        One line naming the file and the offending key.
    """
    path = Path(path)
    data = read_toml(path, "campaign spec", SpecError)
    return spec_from_dict(data, base_dir=path.parent, name=path.stem, source=path.resolve())


def spec_from_dict(data: dict, base_dir: str | os.PathLike = ".", name: str = "campaign",
                   source: Path | None = None) -> CampaignSpec:
    """Build a :class:`CampaignSpec` from parsed TOML (problem paths relative to ``base_dir``)."""
    where = str(source) if source is not None else "campaign spec"
    base_dir = Path(base_dir)
    _expect("spec", data, (dict,), where)
    _check_keys(data, _TOP_KEYS, "", where)
    for key in ("problems", "planners"):
        if key not in data:
            raise SpecError(f"{where}: missing key '{key}'")
    planners = _planner_list(data["planners"], "planners", where)
    variants: list[Variant] = []
    for i, v in enumerate(_expect("variant", data.get("variant", []), (list,), where)):
        variants.append(_variant(v, i, where, planners, variants))
    name = _expect("name", data.get("name", name), (str,), where)
    if not name.strip() or any(c in name for c in "/\\\n"):  # it names the figure file
        raise SpecError(f"{where}: name must be a non-empty name without '/' or '\\', got {name!r}")
    return CampaignSpec(
        name=name,
        problems=_problem_files(data["problems"], base_dir, where),
        planners=planners,
        seeds=_seeds(data.get("seeds", [0]), where),
        trials=_trials(data["trials"], "trials", where) if "trials" in data else None,
        planner=_planner_options(data.get("planner", {}), "planner", where, planners),
        variants=tuple(variants),
        description=_expect("description", data.get("description", ""), (str,), where),
        base_dir=base_dir, source=source)
