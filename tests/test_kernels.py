"""Kernels: per-point functions compiled one by one, by content.

The compiled twin must give the virtual machine's numbers to the last bit: a plan must not depend
on whether the cache had a kernel.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dynshape
import dynshape.cache as cache
from dynshape.cache import compiler, kernel, kernel_key
from dynshape.cache.kernels import compile_queue
from dynshape.model.casadi_call import single_threaded_casadi_blas
from dynshape.planners.nlp import NLPPlanner
from dynshape.planners.nlp.transcription import Transcription
from dynshape.planners.result import Status

from conftest import PROBLEMS

needs_cc = pytest.mark.skipif(compiler() is None, reason="no C compiler")


def _rnea_hessian(problem_file: str) -> ca.Function:
    """A real per-point function: the weighted Hessian of a robot's inverse dynamics (SX)."""
    robot = dynshape.load_problem(PROBLEMS / problem_file).robot
    n = robot.n
    z, lam = ca.SX.sym("z", 3 * n), ca.SX.sym("lam", n)
    tau = robot.symbolic.inverse_dynamics(z[:n], z[n:2 * n], z[2 * n:])
    return ca.Function("rnea_hess", [z, lam], [ca.triu(ca.hessian(ca.dot(lam, tau), z)[0])])


def _points(fn: ca.Function, count: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, (fn.size1_in(i), count)) for i in range(fn.n_in())]


def test_without_a_compiled_twin_the_function_itself_is_used(tmp_cache):
    fn = _rnea_hessian("paper_3r.toml")
    assert kernel(fn) is fn  # policy "never", empty cache
    assert not (tmp_cache / "kernel").exists() or not any((tmp_cache / "kernel").iterdir())


@needs_cc
def test_a_compiled_kernel_gives_the_functions_numbers_to_the_last_bit(tmp_cache, monkeypatch):
    monkeypatch.setattr(cache.compiled, "COMPILE_FLAGS", ("-O1",))  # the shipped default
    fn = _rnea_hessian("planar_4r_arc.toml")
    compiled = kernel(fn, policy="sync")
    assert compiled is not fn and compiled.name() == fn.name()
    args = _points(fn, 64)
    want, got = fn.map(64)(*args), compiled.map(64)(*args)
    assert np.array_equal(np.asarray(ca.densify(want)), np.asarray(ca.densify(got)))
    cache.compiled._LOADED.clear()  # as another process: loaded from the cache, not compiled
    assert kernel(fn) is not fn
    assert os.listdir(Path.cwd()) == []


@needs_cc
def test_a_second_sighting_queues_the_kernel_and_the_queue_compiles_it(tmp_cache, monkeypatch):
    fn = _rnea_hessian("paper_3r.toml")
    monkeypatch.setattr(cache.kernels, "run_detached", lambda target: False)  # the child is run below
    assert kernel(fn, policy="auto") is fn
    queue = tmp_cache / "kernel-queue"
    assert not queue.exists() or not any(queue.iterdir())  # one sighting: not worth a compile
    key = kernel_key(fn)
    (tmp_cache / "kernel-seen" / key).write_text(json.dumps({"pid": -1, "time": 0}))  # another process
    assert kernel(fn, policy="auto") is fn
    assert (queue / f"{key}.casadi").is_file()
    (queue / "garbage.casadi").write_text("not a function")  # a bad entry is dropped, not fatal
    assert compile_queue() == 1
    assert list(queue.iterdir()) == []
    assert kernel(fn, policy="never") is not fn


def test_casadis_openblas_runs_on_one_thread():
    import ctypes

    assert single_threaded_casadi_blas()
    lib = ctypes.CDLL(str(Path(ca.__file__).resolve().parent / "libcasadi-tp-openblas.so.0"))
    assert lib.openblas_get_num_threads() == 1


@pytest.mark.parametrize("problem_file, kernels", [("paper_3r.toml", False), ("planar_4r_arc.toml", False),
                                                   ("ur5_seam.toml", True), ("panda_seam.toml", True)])
def test_six_and_seven_joint_programs_use_kernels_and_are_not_compiled_whole(problem_file, kernels):
    problem = dynshape.load_problem(PROBLEMS / problem_file)
    assert Transcription(problem, None, "mx").kernels is kernels
    assert not Transcription(problem, None, "sx").kernels  # an SX graph inlines its per-point functions


@needs_cc
def test_a_plan_with_compiled_kernels_is_the_plan_without(tmp_cache, monkeypatch):
    """The UR5 seam's covariance program, solved before and after its kernels are compiled."""
    plain = NLPPlanner(dynshape.load_problem(PROBLEMS / "ur5_seam.toml"), objective="covariance", knots=13,
                       cache=False)
    monkeypatch.setenv("DYNSHAPE_COMPILE", "sync")
    # A fresh robot: a robot keeps the functions it built (here, without compiled kernels).
    fast = NLPPlanner(dynshape.load_problem(PROBLEMS / "ur5_seam.toml"), objective="covariance", knots=13,
                      cache=True)
    assert fast.compile_scheduled == "kernels"  # kernels instead of a whole-program compile
    with pytest.raises(RuntimeError, match="kernels"):
        fast.compile()
    assert any((tmp_cache / "kernel").glob("*.so"))
    a, b = plain.solve(), fast.solve()
    assert a.status == b.status == Status.SOLVED and a.solver_iterations == b.solver_iterations
    assert np.array_equal(a.knot_q, b.knot_q) and a.objective == b.objective


@needs_cc
def test_a_corrupt_kernel_is_dropped_not_loaded_and_not_compiled_in_the_caller(tmp_cache):
    fn = _rnea_hessian("paper_3r.toml")
    kernel(fn, policy="sync")
    library = tmp_cache / "kernel" / f"{kernel_key(fn)}.so"
    tmp = library.with_name("replacement")
    tmp.write_bytes(b"not a library")
    os.replace(tmp, library)  # renamed over it: the library loaded in this process keeps its old file
    cache.compiled._LOADED.clear()
    assert kernel(fn, policy="never") is fn  # policy "never": no compile here
    assert not library.exists()


def test_the_kernel_benchmark_compares_both_ways_in_fresh_processes():
    from dynshape.planners.nlp.planner import structure_of
    from dynshape.studies.bench import bench_kernels

    out = bench_kernels(PROBLEMS / "paper_3r_pd.toml", knots=(12,), repeats=1)
    assert out["kernels"] is False  # a planar arm: the same code both ways
    assert out["objective"] == structure_of(dynshape.load_problem(PROBLEMS / "paper_3r_pd.toml"))["objective"]
    (row,) = out["rows"]
    assert row["knots"] == 12 and row["success"] and row["same_objective"]
    # Times are reported, not tested: one repeat, so each median is its one sample.
    assert row["vm_solve_samples_s"] == [row["vm_solve_s"]] and row["kernels_solve_samples_s"] == [row["kernels_solve_s"]]
    assert row["kernels_solve_min_s"] == row["kernels_solve_s"] and math.isfinite(out["compile_s"])
    assert row["solve_ratio"] == row["kernels_solve_s"] / row["vm_solve_s"]


@needs_cc
def test_the_least_recently_used_kernels_are_pruned(tmp_cache, monkeypatch):
    old, new = _rnea_hessian("paper_3r.toml"), _rnea_hessian("planar_4r_arc.toml")
    kernel(old, policy="sync")
    library = tmp_cache / "kernel" / f"{kernel_key(old)}.so"
    os.utime(library, (1.0, 1.0))  # used long ago
    crashed = tmp_cache / "kernel" / ".staging-crashed"  # a compile that died half-way
    crashed.mkdir()
    os.utime(crashed, (1.0, 1.0))
    monkeypatch.setattr(cache.kernels, "_KEEP", 1)
    kernel(new, policy="sync")
    assert not library.exists() and not library.with_suffix(".json").exists()
    assert not crashed.exists()
    assert (tmp_cache / "kernel" / f"{kernel_key(new)}.so").is_file()


def test_a_cache_that_cannot_be_written_costs_only_speed(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("DYNSHAPE_CACHE_DIR", str(blocker / "cache"))  # below a file: never a directory
    monkeypatch.setattr(cache.compiled, "_LOADED", {})
    fn = _rnea_hessian("paper_3r.toml")
    for policy in ("never", "auto", "background", "sync"):
        assert kernel(fn, policy=policy) is fn
