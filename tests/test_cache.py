"""The disk cache: compiled programs and functions, the baseline, warm re-solves (behaviour, not times).

Compiling the paper's full program takes tens of seconds; the mechanism is tested on a small
program (the across-path objective, no interior samples, one knot per path point) compiled
without optimization.
"""

from __future__ import annotations

import dataclasses
import json
import os
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import platformdirs
import pytest

import dynshape
import dynshape.cache as cache
import dynshape.cache.store as store
from dynshape.cache import Claim, Worker, can_fork, compiled_function, compiler
from dynshape.evaluate.baseline import baseline_figures, baseline_key, cached_baseline
from dynshape.planners.nlp import NLPPlanner, get_planner
from dynshape.planners.nlp.program_cache import program_key

from conftest import PROBLEMS

SMALL = {"objective": "across", "midpoints": False, "knots": 10}
needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")


def _replace(path: Path, data: bytes) -> None:
    """Overwrite ``path`` by renaming a new file onto it (a library loaded in this process keeps its
    old file: writing into a mapped library would crash the process, which the cache never does)."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _solve_in_fresh_process(problem_file: Path, cache_root: Path, cwd: Path) -> dict:
    code = (
        "import json, sys, dynshape\n"
        "from dynshape.planners.nlp import get_planner\n"
        "p = dynshape.load_problem(sys.argv[1])\n"
        f"nlp = get_planner(p, **{SMALL!r})\n"
        "r = nlp.solve()\n"
        "print(json.dumps({'source': nlp.source, 'result_source': r.program_source, 'objective': r.objective,"
        " 'key': nlp.key,"
        " 'code': r.status.value, 'q': r.knot_q.tolist()}))\n"
    )
    env = {**os.environ, "DYNSHAPE_CACHE_DIR": str(cache_root), "DYNSHAPE_COMPILE": "never", "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, "-c", code, str(problem_file)], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@needs_cc
def test_a_second_process_loads_the_compiled_program(tmp_cache, paper_problem):
    built = NLPPlanner(paper_problem, **SMALL)
    assert built.source == "built" and not built.entry.exists()
    reference = built.solve()
    entry = built.compile()
    assert {p.name for p in entry.iterdir()} == {"manifest.json", "program.so", "arrays.npz"}
    fresh = _solve_in_fresh_process(PROBLEMS / "paper_3r.toml", tmp_cache, Path.cwd())
    if fresh["key"] != built.key:
        pytest.skip("dynshape's sources changed while the test ran (another program key)")
    assert fresh["source"] == fresh["result_source"] == "cache"
    # The compiled program is the same graph: the same plan, to rounding.
    assert fresh["code"] == reference.status.value == "solved"
    assert fresh["objective"] == pytest.approx(reference.objective, rel=1e-9)
    np.testing.assert_allclose(fresh["q"], reference.knot_q, atol=1e-9)
    # In this process too; the loaded program keeps what diagnose and the checks need.
    loaded = NLPPlanner(paper_problem, **SMALL)
    assert loaded.source == "cache"
    np.testing.assert_array_equal(loaded.rows.lbg, built.rows.lbg)
    np.testing.assert_array_equal(loaded.parts.ubx, built.parts.ubx)
    assert [b.label for b in loaded.rows.blocks] == [b.label for b in built.rows.blocks]
    x = reference.warm_start.x
    assert loaded.diagnose(x, "Maximum_Iterations_Exceeded") == built.diagnose(x, "Maximum_Iterations_Exceeded")
    assert loaded.term_values(x) == pytest.approx(built.term_values(x), rel=1e-12)
    assert os.listdir(Path.cwd()) == []  # nothing in the working directory, ever


@needs_cc
def test_a_corrupt_or_partial_entry_is_rebuilt(tmp_cache, paper_problem):
    entry = NLPPlanner(paper_problem, **SMALL).compile()
    library = entry / "program.so"
    _replace(library, library.read_bytes()[: library.stat().st_size // 2])  # a truncated library
    again = NLPPlanner(paper_problem, **SMALL)
    assert again.source == "built" and not entry.exists()
    assert again.solve().success
    entry.mkdir()
    (entry / "manifest.json").write_text("{not json")  # a half-written entry
    assert NLPPlanner(paper_problem, **SMALL).source == "built"
    assert not entry.exists()


def test_a_changed_limit_or_structure_is_another_program(tmp_cache, paper_problem):
    key = program_key(paper_problem, "across", "penalty", False, 0.0, 10)
    assert key == NLPPlanner(paper_problem, **SMALL).key
    robot = paper_problem.robot
    slower = paper_problem.with_changes(robot=robot.with_limits(velocity=robot.velocity_limits * 0.9))
    assert program_key(slower, "across", "penalty", False, 0.0, 10) != key
    assert program_key(paper_problem, "across", "penalty", False, 0.0, 11) != key
    assert program_key(paper_problem, "across", "penalty", True, 0.0, 10) != key
    assert program_key(paper_problem, "across", "penalty", False, 0.1, 10) != key


@needs_cc
def test_background_compile_on_the_second_sighting(tmp_cache, paper_problem, monkeypatch):
    if not can_fork():
        pytest.skip("no detached child process here (threads alive or no fork)")
    monkeypatch.setenv("DYNSHAPE_COMPILE", "auto")
    first = NLPPlanner(paper_problem, **SMALL)
    assert first.compile_scheduled == ""  # a program built once is not worth a compile
    # Another process built it before (its sighting is on disk): this one compiles it, detached.
    (tmp_cache / "nlp-seen" / first.key).write_text(json.dumps({"pid": -1, "time": 0}))
    second = NLPPlanner(paper_problem, **SMALL)
    assert second.compile_scheduled == "background"
    deadline = time.monotonic() + 240
    while not (second.entry / "manifest.json").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert NLPPlanner(paper_problem, **SMALL).source == "cache"
    assert not any(p.name.startswith(".staging") for p in (tmp_cache / "nlp").iterdir())
    assert os.listdir(Path.cwd()) == []


@needs_cc
def test_compiled_function_is_built_once_then_loaded(tmp_cache):
    calls = []

    def build():
        calls.append(1)
        x = ca.SX.sym("x", 2)
        return ca.Function("twice", [x], [2 * x])

    key = "test-twice-" + cache.content_key(time.time_ns())
    f = compiled_function("twice", "jit", key, build)
    np.testing.assert_allclose(np.asarray(f([1.0, 2.0])).ravel(), [2.0, 4.0])
    cache.compiled._LOADED.clear()  # as a new process would: load from disk, do not build
    compiled_function("twice", "jit", key, build)
    assert len(calls) == 1
    _replace(tmp_cache / "jit" / f"{key}.so", b"not a library")
    cache.compiled._LOADED.clear()
    g = compiled_function("twice", "jit", key, build)  # corrupt: rebuilt, no crash
    assert len(calls) == 2 and float(g(3.0)[0]) == 6.0


def test_the_suite_runs_against_its_own_cache():
    from conftest import _SUITE_CACHE, _USER_CACHE

    assert cache.cache_dir() == Path(_SUITE_CACHE) != Path(_USER_CACHE or platformdirs.user_cache_dir("dynshape"))


def test_cache_directories_are_created_private(tmp_cache):
    assert not tmp_cache.exists()
    leaf = cache.cache_dir("kernel", "deeper")
    for d in (tmp_cache, tmp_cache / "kernel", leaf):
        assert stat.S_IMODE(d.stat().st_mode) == 0o700, d
    assert stat.S_IMODE(cache.staging_dir("kernel").stat().st_mode) == 0o700


def _twice():
    x = ca.SX.sym("x", 2)
    return ca.Function("twice", [x], [2 * x])


def _untrusted_warnings(call):
    """What ``call()`` returns and the UntrustedCacheWarning messages it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = call()
    return out, [str(w.message) for w in caught if issubclass(w.category, cache.UntrustedCacheWarning)]


@needs_cc
@pytest.mark.parametrize("how", ["mode 0777", "another owner"])
def test_compiled_code_is_not_loaded_from_a_directory_others_control(tmp_cache, monkeypatch, how):
    monkeypatch.setattr(store, "_WARNED", set())
    key = "test-untrusted-" + cache.content_key(time.time_ns())
    assert compiled_function("twice", "jit", key, _twice).class_name() == "External"  # private: compiled
    assert cache.is_compiled("jit", key)
    if how == "mode 0777":
        os.chmod(tmp_cache, 0o777)
        expected = f"{tmp_cache} is writable by others (mode 0777)"
    else:
        monkeypatch.setattr(os, "getuid", lambda: os.stat(tmp_cache).st_uid + 1)
        expected = f"{tmp_cache} is owned by another user (uid {os.stat(tmp_cache).st_uid})"
    cache.compiled._LOADED.clear()  # as a new process would
    f, messages = _untrusted_warnings(lambda: compiled_function("twice", "jit", key, _twice))
    assert f.class_name() == "SXFunction" and float(f(3.0)[0]) == 6.0  # the interpreted function
    assert len(messages) == 1 and "\n" not in messages[0] and expected in messages[0], messages
    assert "using the interpreted functions" in messages[0]
    # Once per directory; nothing loaded or compiled there, the entry left as it was.
    (g, more) = _untrusted_warnings(lambda: cache.kernel(_twice(), policy="sync"))
    assert g.class_name() == "SXFunction" and more == []
    assert not cache.is_compiled("jit", key) and (tmp_cache / "jit" / f"{key}.so").is_file()
    assert cache.jit_options() == {}


@needs_cc
def test_simd_kernels_are_neither_loaded_nor_compiled_where_others_can_write(tmp_cache, monkeypatch):
    from dynshape.evaluate.vector_kernel import is_kernel_compiled, vector_kernel

    monkeypatch.setattr(store, "_WARNED", set())
    x = ca.SX.sym("x", 2)
    fn = ca.Function("double", [x], [2 * x])
    key = "test-simd-" + cache.content_key(time.time_ns())
    assert vector_kernel(lambda: fn, [True], key) is not None and is_kernel_compiled(key)  # private: compiled
    os.chmod(tmp_cache, 0o777)
    other = "test-simd-other-" + cache.content_key(time.time_ns())
    for k in (key, other):  # the compiled one is not loaded, the new one is not compiled
        got, messages = _untrusted_warnings(lambda: vector_kernel(lambda: fn, [True], k))
        assert got is None and not is_kernel_compiled(k)
    assert not any(other in p.name for p in (tmp_cache / "jit").iterdir())


def test_the_nlp_program_is_not_loaded_from_a_directory_others_can_write(tmp_cache, monkeypatch):
    """The guard comes before the entry is read: an entry of another format is removed from a
    private cache (a rebuild follows), and left unread where others can write."""
    from dynshape.planners.nlp.program_cache import load_program, program_entry

    monkeypatch.setattr(store, "_WARNED", set())
    for private in (True, False):
        entry = program_entry("somekey")
        entry.mkdir(parents=True, exist_ok=True)
        (entry / "manifest.json").write_text(json.dumps({"format": -1}))
        if not private:
            os.chmod(entry.parent, 0o777)
        loaded, messages = _untrusted_warnings(lambda: load_program(None, [], "somekey", {}))
        assert loaded is None and (entry / "manifest.json").is_file() is not private
        assert len(messages) == (0 if private else 1), messages
    assert f"{entry.parent} is writable by others (mode 0777)" in messages[0]


def test_claims_are_exclusive_and_stale_ones_break(tmp_path):
    a, b = Claim(tmp_path / "c.lock"), Claim(tmp_path / "c.lock")
    assert a.acquire() and not b.acquire()
    a.release()
    assert b.acquire()
    b.release()
    (tmp_path / "c.lock").write_text("999999999\n")  # a dead owner
    assert a.acquire()


@pytest.mark.skipif(not can_fork(), reason="no detached child process here")
def test_worker_result_with_a_timeout():
    slow = Worker(lambda: (time.sleep(0.5), b"done")[1])
    assert slow.result(0.0) is None  # not yet: the caller does not wait
    assert slow.result(30.0) == b"done"
    assert Worker(lambda: b"x" * 200_000).result(30.0) == b"x" * 200_000  # more than a pipe buffer


def test_the_baseline_is_cached_and_reused(tmp_cache, paper_problem):
    first = dynshape.plan(paper_problem, planner="nlp", seed=5, baseline_budget_s=120.0)
    assert first.success and first.check.passed
    assert first.check.baseline["source"] == "computed"
    stored, computed = cached_baseline(paper_problem, 5), first.check.baseline
    assert stored is not None and stored["source"] == "cache"
    assert all(stored[k] == computed[k] for k in ("success", "code", "status", "max_deviation_deg")), (stored, computed)
    second = dynshape.plan(paper_problem, planner="nlp", seed=5)
    base = second.check.baseline
    assert base["source"] == "cache"
    assert {k: v for k, v in base.items() if k != "source"} == {k: v for k, v in first.check.baseline.items()
                                                               if k != "source"}
    # A randomized plan is a baseline too (compare's row, solve --planner randomized): stored for later.
    rnd = dynshape.plan(paper_problem, planner="randomized", seed=6)
    stored = cached_baseline(paper_problem, 6)
    assert stored["success"] == rnd.success and stored["max_deviation_deg"] == rnd.check.figures["max_deviation_deg"]
    assert baseline_key(paper_problem, 6) != baseline_key(paper_problem, 7)


def test_the_baseline_budget(tmp_cache, paper_problem, monkeypatch):
    monkeypatch.setenv("DYNSHAPE_BACKGROUND", "0")  # the search runs here, under its deadline
    cut = baseline_figures(paper_problem, seed=8, budget_s=0.0)
    assert cut["source"] == "budget" and not cut["success"]
    assert cached_baseline(paper_problem, 8) is None  # a search cut short is not a baseline
    # Within the budget the search is the randomized planner's, unchanged.
    full = baseline_figures(paper_problem, seed=8, budget_s=120.0)
    plain = dynshape.plan(paper_problem, planner="randomized", seed=8, check_baseline=False)
    assert full["source"] == "computed" and full["success"] == plain.success
    assert full["deviation_deg"] == plain.check.figures["deviation_deg"]


def test_warm_resolve_takes_fewer_iterations(tmp_cache, paper_problem):
    nlp = get_planner(paper_problem, objective="paper", alignment="constraint")
    prev = nlp.solve()
    assert prev.success and prev.warm_start is not None and prev.warm_start.program == nlp.key
    warm = nlp.solve(w_cond=1.5, initial=prev)
    cold = nlp.solve(w_cond=1.5, initial=dataclasses.replace(prev, warm_start=None))  # the trajectory only
    assert warm.success and cold.success and warm.info["warm_start"] and not cold.info["warm_start"]
    assert warm.solver_iterations < cold.solver_iterations
    assert warm.objective == pytest.approx(cold.objective, rel=1e-7)
    assert warm.min_condition_number == pytest.approx(cold.min_condition_number, rel=1e-6)
    assert warm.max_deviation_deg <= 1e-6
    # Multipliers of another program are not used (another knot count).
    other = get_planner(paper_problem, objective="paper", alignment="constraint", knots=28)
    assert other.warm_start_of(prev) is None
