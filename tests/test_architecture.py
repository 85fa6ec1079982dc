"""The package's shape: one-way imports between stages, small modules, thread safety, a clean cwd."""

from __future__ import annotations

import ast
import os
import threading
from pathlib import Path

import numpy as np
import pytest

import dynshape
from dynshape.cache import compiled, compiler

PACKAGE = Path(dynshape.__file__).resolve().parent

# Stages in data-flow order; a module may import from its own stage and the ones before it.
# Infrastructure (errors, cache, tables, the package root) may be imported from anywhere.
STAGES = ["model", "measure", "task", "trajectory", "planners", "evaluate", "studies", "output", "cli"]
BASE = {"errors", "cache", "tables", ""}
# Top-level modules gathering one feature's public API from several stages: the latest stage they use.
FACADES = {"campaign": "output"}


def _stage(module: str) -> int:
    parts = module.split(".")
    head = parts[1] if len(parts) > 1 else ""
    head = FACADES.get(head, head)
    if head in BASE:
        return -1
    return STAGES.index(head)


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(p for p in rel.parts if p != "__init__")
        yield name, path


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] == "dynshape":
                yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "dynshape":
                    yield alias.name, node.lineno
        if isinstance(node, ast.ImportFrom) and node.level:
            yield f"<relative import level {node.level}>", node.lineno


def test_imports_flow_one_way():
    bad = []
    for name, path in _modules():
        if name in ("dynshape", "dynshape.__main__"):
            continue  # the public API and the entry point gather everything
        for target, line in _imports(path):
            if target.startswith("<"):
                bad.append(f"{name}:{line} uses {target}")
            elif _stage(target) > _stage(name):
                bad.append(f"{name}:{line} imports {target} (a later stage)")
    assert not bad, "\n".join(bad)


def test_modules_stay_small():
    big = {name: n for name, path in _modules() if (n := len(path.read_text().splitlines())) > 450}
    assert not big, big


def _paper_plan(planner):
    problem = dynshape.load_problem(Path(__file__).parent.parent / "problems" / "paper_3r.toml")
    return dynshape.plan(problem, planner=planner, seed=3, check_baseline=False)


def test_plans_in_two_threads_equal_plans_in_sequence():
    # Fresh problems (fresh robots) per run: the threads share nothing but the modules' code.
    sequential = {p: _paper_plan(p) for p in ("randomized", "nlp")}
    results, errors = {}, []

    def run(planner):
        try:
            results[planner] = _paper_plan(planner)
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(p,)) for p in ("randomized", "nlp")]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors, errors
    for planner, seq in sequential.items():
        par = results[planner]
        assert par.status is seq.status
        np.testing.assert_array_equal(par.knot_q, seq.knot_q)


def test_one_robot_shared_by_threads(paper_problem):
    """Pinocchio's Data is per thread: concurrent numerics on one robot give the sequential answers."""
    robot = paper_problem.robot
    qs = np.random.default_rng(0).uniform(-2, 2, size=(200, robot.n))
    expected = [(robot.position(q), robot.mass_matrix(q)) for q in qs]
    mismatches = []

    def work():
        for q, (p, M) in zip(qs, expected):
            if not (np.array_equal(robot.position(q), p) and np.array_equal(robot.mass_matrix(q), M)):
                mismatches.append(q)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not mismatches


@pytest.mark.skipif(compiler() is None, reason="no C compiler for CasADi's JIT")
def test_jit_files_go_to_the_cache_not_the_cwd(tmp_path, monkeypatch):
    cwd, cache = tmp_path / "work", tmp_path / "cache"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("DYNSHAPE_CACHE_DIR", str(cache))
    # As a new process: functions an earlier test loaded into this one must not spare the compile.
    monkeypatch.setattr(compiled, "_LOADED", {})
    problem = dynshape.load_problem(Path(__file__).parent.parent / "problems" / "paper_3r_small_noise.toml")
    traj = dynshape.plan(problem, planner="quintic", check=False).trajectory
    sim = dynshape.simulate(problem, traj, trials=2, seed=0, jit=True)  # a fresh robot: compiles now
    assert sim.backend == "casadi-jit"
    assert os.listdir(cwd) == []
    assert any(p.suffix in (".c", ".so") for p in (cache / "jit").iterdir())
