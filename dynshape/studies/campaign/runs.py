"""The runs of a campaign: problems by content, variant overrides, stable content ids.

A run is one problem x variant x planner x seed: plan, predict, Monte Carlo. Its problem travels
by content (:class:`ProblemContent`: the parsed problem file and the bytes of its URDF under a
relative name), never by a path on the submitting machine; a worker writes the files into a
temporary directory under its own cache and loads the problem from there.

The id of a run (:func:`dynshape.cache.content_key`, 24 hex digits of a sha256) digests what the
run computes and how it is labelled: the problem's content after the variant's overrides (its
data and its files' sha256; not its path, comments or key order), the planner and its effective
options, the variant's name, the seed, the trials and dynshape's version. Editing one variant
changes the ids of that variant's runs only; moving the problem files changes none.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import os
import tempfile
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from dynshape.version import __version__
from dynshape.cache import cache_dir, content_key
from dynshape.errors import DynshapeError, ProblemError
from dynshape.model.urdf import EXAMPLE_ROBOT_DATA
from dynshape.studies.campaign.spec import CampaignSpec, SpecError, Variant, load_spec
from dynshape.task.loader import problem_from_dict
from dynshape.task.problem import Problem

__all__ = ["ProblemContent", "Run", "expand", "merge_tracking", "materialized", "BASE_VARIANT"]

#: The variant of a spec without ``[[variant]]`` tables.
BASE_VARIANT = Variant(name="base")

# Files a problem references, as (section, key): carried by content to the workers.
_REFERENCED_FILES = (("robot", "urdf"),)
_GAIN_KEYS = ("gains", "bandwidth", "damping", "kp", "kd")


@dataclass(frozen=True, eq=False)
class ProblemContent:
    """A problem file and the files it references, by content (picklable, path-free).

    Attributes
    ----------
    name : str
        The problem's name (its ``name`` key, else the file's stem).
    file : str
        Where it was read on the submitting machine (display only; never opened by workers).
    data : dict
        The parsed problem file, referenced files renamed to ``files/<section>.<key>/<name>``,
        variant overrides applied.
    files : tuple of (str, bytes)
        Relative name and bytes of every referenced file.
    digest : str
        :func:`~dynshape.cache.content_key` of name, data and the files' sha256.
    """

    name: str
    file: str
    data: dict
    files: tuple[tuple[str, bytes], ...]
    digest: str = ""

    @classmethod
    def from_file(cls, path: str | os.PathLike, display: str | None = None) -> ProblemContent:
        """Read a problem file and the files it references.

        Raises
        ------
        ProblemError
            The file or a referenced file is missing, or the file is not TOML.
        """
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ProblemError(f"problem file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ProblemError(f"cannot read problem file {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ProblemError(f"problem file {path} is not valid TOML: {exc}") from None
        files: dict[str, bytes] = {}
        for section, key in _REFERENCED_FILES:
            table = data.get(section)
            if not isinstance(table, dict) or not isinstance(table.get(key), str):
                continue  # problem_from_dict reports the missing or ill-typed key
            if table[key].startswith(EXAMPLE_ROBOT_DATA):
                continue  # a package's robot: resolved on the worker (the robots extra)
            ref = Path(os.path.expanduser(table[key]))
            ref = ref if ref.is_absolute() else path.parent / ref
            try:
                blob = ref.read_bytes()
            except OSError:
                raise ProblemError(f"{path}: {section}.{key}: file not found: {ref}") from None
            rel = f"files/{section}.{key}/{ref.name}"
            files[rel] = blob
            table[key] = rel
        name = data.get("name") if isinstance(data.get("name"), str) else path.stem
        return cls(name, display or str(path), data, tuple(sorted(files.items())))

    def with_digest(self) -> ProblemContent:
        """This content with its :attr:`digest` (after the data has been checked: JSON-able)."""
        digest = content_key("campaign-problem", self.name, self.data,
                             {k: hashlib.sha256(v).hexdigest() for k, v in self.files})
        return ProblemContent(self.name, self.file, self.data, self.files, digest)

    def with_overrides(self, disturbance: dict | None = None, tracking: dict | None = None) -> ProblemContent:
        """A copy with ``[disturbance]`` keys replaced and ``tracking`` merged into ``[tracking]``."""
        if not disturbance and tracking is None:
            return self
        data = copy.deepcopy(self.data)
        if disturbance:
            data["disturbance"] = {**data.get("disturbance", {}), **disturbance}
        if tracking is not None:
            data["tracking"] = merge_tracking(data.get("tracking", {}), tracking)
        return ProblemContent(self.name, self.file, data, self.files)

    def materialize(self, directory: str | os.PathLike) -> Problem:
        """Write the referenced files into ``directory`` and load the problem from there."""
        directory = Path(directory)
        for rel, blob in self.files:
            target = directory / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(blob)
        return problem_from_dict(self.data, base_dir=directory, name=self.name, source=None)


def merge_tracking(base: dict, override: dict) -> dict:
    """A problem's ``[tracking]`` table with a variant's keys merged in.

    As the command line's controller options do: ``kp`` / ``kd`` without ``gains`` mean explicit
    gains, ``bandwidth`` / ``damping`` without ``gains`` mean inertia gains (the problem's explicit
    ``kp`` / ``kd`` are then dropped), and ``controller = "none"`` drops the problem's gains.
    """
    merged = {**base, **override}
    if "gains" not in override:
        if "kp" in override or "kd" in override:
            merged["gains"] = "explicit"
        elif "bandwidth" in override or "damping" in override:
            merged["gains"] = "inertia"
    stale: tuple[str, ...] = ()
    if override.get("controller") == "none":
        stale = _GAIN_KEYS
    elif merged.get("gains") == "inertia":
        stale = ("kp", "kd")
    for key in stale:
        if key not in override:
            merged.pop(key, None)
    return merged


@contextlib.contextmanager
def materialized(content: ProblemContent) -> Iterator[Problem]:
    """The problem of ``content``, loaded from a temporary directory under the cache.

    The URDF is read into Pinocchio while loading: the directory is removed afterwards.
    """
    try:
        root = cache_dir("campaign", "problems")
    except OSError as exc:
        raise DynshapeError(f"cannot create the cache directory: {exc.strerror} (set DYNSHAPE_CACHE_DIR)") from None
    with tempfile.TemporaryDirectory(prefix=".load-", dir=root) as tmp:
        yield content.materialize(tmp)


@dataclass(frozen=True, eq=False)
class Run:
    """One run: a problem (by content) planned by one planner with one seed, then evaluated.

    Attributes
    ----------
    id : str
        Stable content id (module docstring).
    index : int
        Position in :func:`expand`'s order (the order of ``results.csv``).
    problem : ProblemContent
    planner : str
    options : dict
        Effective planner options (the spec's, then the variant's; over the problem file's).
    variant : str
    overrides : dict
        The variant's overrides (:meth:`Variant.overrides`).
    controller : str
        The effective tracking controller (``"none"``: open loop).
    tracking : dict
        The effective ``[tracking]`` settings (:meth:`dynshape.Tracking.to_dict`).
    seed : int
    trials : int
    """

    id: str
    index: int
    problem: ProblemContent
    planner: str
    options: dict
    variant: str
    overrides: dict
    controller: str
    tracking: dict
    seed: int
    trials: int

    def describe(self) -> dict:
        """The run without the problem's bytes (JSON-ready)."""
        return {"id": self.id, "index": self.index, "problem": self.problem.name,
                "problem_file": self.problem.file, "problem_digest": self.problem.digest,
                "planner": self.planner, "options": self.options, "variant": self.variant,
                "overrides": self.overrides, "controller": self.controller, "tracking": self.tracking,
                "seed": self.seed, "trials": self.trials, "dynshape_version": __version__}


def _display(path: Path, base: Path) -> str:
    try:
        return os.path.relpath(path, base)
    except ValueError:  # another drive (Windows)
        return str(path)


def _checked(content: ProblemContent, variant: str | None) -> tuple[ProblemContent, Problem]:
    """Load ``content`` as a worker would (errors name the file and the variant); with its digest."""
    try:
        with materialized(content) as problem:
            pass
    except ProblemError as exc:
        prefix = content.file + (f" (variant '{variant}')" if variant else "")
        raise SpecError(f"{prefix}: {exc}") from None
    return content.with_digest(), problem


def expand(spec: CampaignSpec | str | os.PathLike) -> list[Run]:
    """The runs of a campaign, in order: problems x variants x planners x seeds.

    Every problem is read (with its URDF) and loaded once per variant on this machine, so that a
    bad problem file or a bad ``[disturbance]`` / ``[tracking]`` override is reported before
    anything is submitted.

    Raises
    ------
    SpecError
        A bad spec, problem file or override (one line naming the file, variant and key).
    """
    if not isinstance(spec, CampaignSpec):
        spec = load_spec(spec)
    runs: list[Run] = []
    seen: dict[str, Run] = {}
    for path in spec.problems:
        try:
            base = ProblemContent.from_file(path, _display(path, spec.base_dir))
        except ProblemError as exc:
            raise SpecError(str(exc)) from None
        base_checked = _checked(base, None)
        for variant in spec.variants or (BASE_VARIANT,):
            content = base.with_overrides(variant.disturbance, variant.tracking)
            content, problem = base_checked if content is base else _checked(content, variant.name)
            trials = variant.trials or spec.trials or problem.disturbance.trials
            tracking = problem.tracking.to_dict()
            for planner in variant.planners or spec.planners:
                options = {**spec.planner.get(planner, {}), **variant.planner.get(planner, {})}
                for seed in spec.seeds:
                    # Only what this run depends on: a variant's options for other planners, or its
                    # planner selection, leave the ids of this planner's runs alone.
                    run_id = content_key("campaign-run", __version__, content.digest, planner, options,
                                         variant.name, seed, trials)
                    if run_id in seen:
                        other = seen[run_id].problem.file
                        raise SpecError(f"{content.file} and {other} have the same content and name "
                                        f"'{content.name}': their runs would have the same ids")
                    run = Run(id=run_id, index=len(runs), problem=content, planner=planner,
                              options=options, variant=variant.name, overrides=variant.overrides(),
                              controller=problem.tracking.controller, tracking=tracking, seed=seed,
                              trials=trials)
                    seen[run_id] = run
                    runs.append(run)
    return runs
