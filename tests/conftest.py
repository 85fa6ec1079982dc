"""Shared fixtures: the project's robots and problems."""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# The suite neither reads nor fills the user's cache, and never starts background compiles: a
# test run leaves no processes behind and gives the same result on a warm and a cold machine.
# The cache is the suite's own, set before dynshape is imported so that nothing (collection
# included) reaches the user's cache, whether or not they set DYNSHAPE_CACHE_DIR.
os.environ.setdefault("DYNSHAPE_COMPILE", "never")
_USER_CACHE = os.environ.get("DYNSHAPE_CACHE_DIR")
_SUITE_CACHE = tempfile.mkdtemp(prefix="dynshape-test-cache-")
os.environ["DYNSHAPE_CACHE_DIR"] = _SUITE_CACHE

import dynshape  # noqa: E402 - after the cache is redirected


@pytest.fixture(scope="session", autouse=True)
def _private_cache():
    """The suite's own cache for the whole session (subprocesses inherit it), removed at the end."""
    os.environ["DYNSHAPE_CACHE_DIR"] = _SUITE_CACHE
    yield Path(_SUITE_CACHE)
    if _USER_CACHE is None:
        os.environ.pop("DYNSHAPE_CACHE_DIR", None)
    else:
        os.environ["DYNSHAPE_CACHE_DIR"] = _USER_CACHE
    shutil.rmtree(_SUITE_CACHE, ignore_errors=True)


@pytest.fixture()
def tmp_cache(tmp_path, monkeypatch):
    """A private cache and a clean working directory; nothing compiles unless a test asks, and what
    is compiled is compiled without optimization (small functions and programs, quick compiles)."""
    import dynshape.cache as cache

    root, work = tmp_path / "cache", tmp_path / "work"
    work.mkdir()
    monkeypatch.setenv("DYNSHAPE_CACHE_DIR", str(root))
    monkeypatch.setenv("DYNSHAPE_COMPILE", "never")
    monkeypatch.chdir(work)
    monkeypatch.setattr(cache.compiled, "COMPILE_FLAGS", ("-O0",))
    monkeypatch.setattr(cache.compiled, "_LOADED", {})  # functions loaded from other tests' caches
    return root


ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"
ROBOTS = PROBLEMS / "robots"
DATA = Path(__file__).resolve().parent / "data"

PAPER_POSTURE_A = np.deg2rad([127.3, -73.9, -12.6])  # Fig. 3, c = 5.76
PAPER_POSTURE_B = np.deg2rad([73.1, 43.9, -93.3])  # Fig. 4, c = 3.30


@pytest.fixture(scope="session")
def paper_robot() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf")


@pytest.fixture(scope="session")
def arm7() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "arm7.urdf")


@pytest.fixture(scope="session")
def planar4() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "planar_4r.urdf")


@pytest.fixture(scope="session")
def sample_manipulator() -> dynshape.Robot:
    return dynshape.Robot.from_model(pin.buildSampleModelManipulator())


@pytest.fixture(scope="session")
def mixed_robot() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(DATA / "mixed_joints.urdf")


@pytest.fixture(scope="session")
def paper_problem() -> dynshape.Problem:
    return dynshape.load_problem(PROBLEMS / "paper_3r.toml")


def random_states(robot: dynshape.Robot, count: int, seed: int = 0):
    """Random (q, v, a, tau) inside the joint limits (finite ranges), seeded."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.position_limits.T
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    for _ in range(count):
        yield (rng.uniform(lo, hi), rng.normal(size=robot.n), rng.normal(size=robot.n),
               rng.normal(size=robot.n) * 5)


def one_error_line(err: str) -> str:
    """The CLI's error output: one line, ``dynshape: error: ...``, no traceback; returns it."""
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith("dynshape: error: ")
    return lines[0]


def inner_postures(robot, count, seed):
    """Random postures strictly inside the joint limits (at most [-pi, pi] per revolute joint)."""
    lo, hi = robot.position_limits.T
    lo = np.maximum(np.where(np.isfinite(lo), lo, -np.pi), -np.pi) + 0.05
    hi = np.minimum(np.where(np.isfinite(hi), hi, np.pi), np.pi) - 0.05
    return np.random.default_rng(seed).uniform(lo, hi, size=(count, robot.n))


def well_posed_free(robot) -> list[int]:
    """Free joints whose complement (the solved joints) has the best-conditioned square Jacobian.

    For the planar arms that is the default (first n - m); a wrist's last joint may not move the
    tool point at all, so the arm7 may need other solved joints.
    """
    postures = inner_postures(robot, 5, seed=12)
    best = max(itertools.combinations(range(robot.n), robot.m),
               key=lambda s: min(np.linalg.svd(robot.jacobian(q)[:, list(s)], compute_uv=False)[-1]
                                 for q in postures))
    return [j for j in range(robot.n) if j not in best]
