"""The package's shape: one-way imports between stages, no import cycle, no private name imported
across modules, thread safety, a clean cwd."""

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
# Infrastructure (errors, cache, tables, the version, the package root) may be imported from anywhere.
STAGES = ["model", "measure", "task", "trajectory", "planners", "evaluate", "studies", "output", "cli"]
BASE = {"errors", "cache", "tables", "version", ""}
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


def _module_graph() -> dict[str, dict[str, int]]:
    """Every module of the package -> the package's modules it imports, with the line of the first
    import: all imports, also inside functions and under ``TYPE_CHECKING``. ``from a import b``
    imports module ``a.b`` when there is one, else (a name defined by) ``a``."""
    paths = dict(_modules())
    graph: dict[str, dict[str, int]] = {name: {} for name in paths}
    for name, path in paths.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolved against the importing module's package
                    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
                    base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in paths else base for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for target in targets:
                if target in paths and target != name:
                    graph[name].setdefault(target, node.lineno)
    return graph


def _cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                component = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    component.append(w)
                    if w == v:
                        break
                if len(component) > 1:
                    out.append(sorted(component))
    return out


def test_cycle_finder_finds_a_cycle_through_a_function_level_import():
    graph = {"a": {"b": 1}, "b": {"c": 3}, "c": {"a": 7}, "d": {"a": 2}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": 1}, "b": {}}) == []
    lazy = "def f():\n    from dynshape.planners.nlp.program import NLPPlanner\n"
    nodes = [n for n in ast.walk(ast.parse(lazy)) if isinstance(n, ast.ImportFrom)]
    assert nodes and nodes[0].module == "dynshape.planners.nlp.program"  # ast.walk reaches function bodies


def test_no_import_cycles():
    """No module imports, directly or through others, a module that imports it (function-level and
    ``TYPE_CHECKING`` imports included): each part can be read, and imported, on its own."""
    graph = _module_graph()
    assert len(graph) > 100 and graph["dynshape.planners.nlp.program"]  # the graph is the package's
    report = []
    for component in _cycles(graph):
        edges = [f"    {a}:{graph[a][b]} -> {b}" for a in component for b in sorted(graph[a]) if b in component]
        report.append(f"cycle of {len(component)}: " + ", ".join(component) + "\n" + "\n".join(edges))
    assert not report, "\n".join(report)


def test_no_private_names_imported_across_modules():
    """``from dynshape.x import _name`` reaches into another module's internals (dunders such as
    ``__version__`` are public)."""
    bad = []
    for name, path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "dynshape":
                parts = node.module.split(".")
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                private += [p for p in parts if p.startswith("_") and not p.startswith("__")]
                if private:
                    bad.append(f"{name}:{node.lineno} imports {', '.join(private)} from {node.module}")
    assert not bad, "\n".join(bad)


# ``x._name`` that is no reach into another module's object: the standard library's documented
# ``os._exit``, and the CLI's own argparse namespace attribute.
PRIVATE_ATTRIBUTES_ALLOWED = {("os", "_exit"), ("args", "_run")}


def test_no_private_attributes_of_other_objects():
    """``obj._name`` only on ``self`` or ``cls``: a module uses another's objects through their public
    attributes (:class:`dynshape.planners.nlp.build.ProgramParts` and the like)."""
    bad = []
    for name, path in _modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
                owner = node.value.id if isinstance(node.value, ast.Name) else ast.unparse(node.value)
                if (owner, node.attr) not in PRIVATE_ATTRIBUTES_ALLOWED:
                    bad.append(f"{name}:{node.lineno} {owner}.{node.attr}")
    assert not bad, "\n".join(bad)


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
    assert sim.backend in ("simd", "casadi-jit")
    assert os.listdir(cwd) == []
    assert any(p.suffix in (".c", ".so") for p in (cache / "jit").iterdir())
