"""The NLP's global start for the paper objective: the best chain of exactly aligned postures (issue 11).

Known values are from /work/scratch/aligned/validate.py (starts=8 from the roadmap and IK tracks,
independent of the chain): the default NLP (one start, the chain) must reach them within 0.1.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import dynshape
from dynshape.evaluate import plan
from dynshape.model.control import Tracking
from dynshape.planners.nlp.aligned import aligned_chain, cached_chain, enumerate_aligned, resolve_alignment
from dynshape.task import problem_from_dict

from conftest import PROBLEMS

ISSUE_LINE_BEST = 17.6864  # sum log cond of the best velocity-feasible aligned chain (= starts=8)


def _variant(base: str, name: str, path: dict, planner: dict | None = None) -> dynshape.Problem:
    data = tomllib.loads((PROBLEMS / base).read_text())
    data["path"] = {"points": 10, **path}
    data["planner"] = planner or {}
    return problem_from_dict(data, base_dir=PROBLEMS, name=name)


@pytest.fixture(scope="module")
def issue_line() -> dynshape.Problem:
    """Issue 11's line for the paper arm, no planner options (every default resolved)."""
    return _variant("paper_3r.toml", "issue11_line", {"kind": "line", "start": [0.25, 0.20], "end": [0.05, 0.45]})


def _slc(res) -> float:
    return float(np.log([k.condition_number for k in res.knots]).sum())


def _assert_same_postures(a: np.ndarray, b: np.ndarray, atol: float, where: str) -> None:
    """``a`` and ``b`` (P, n) hold the same postures to ``atol``, in any order (the order of the
    roots found depends on floating-point details such as the BLAS kernel)."""
    assert a.shape == b.shape, (where, a.shape, b.shape)
    dist = np.abs(a[:, None, :] - b[None, :, :]).max(axis=2)  # (P, P) largest joint difference
    match = dist.argmin(axis=1)
    assert sorted(match) == list(range(len(b))), (where, dist)  # one to one
    assert dist[np.arange(len(a)), match].max() <= atol, (where, a, b)


def test_chain_on_issue_line_is_exact_and_best(issue_line):
    out = aligned_chain(issue_line)
    chain = out.chain
    assert chain is not None and out.method == "scan r=1" and not out.missing
    assert abs(chain.sum_log_condition - ISSUE_LINE_BEST) <= 1e-3
    assert chain.deviation_deg.max() <= 1e-6  # exactly aligned (refined to ~1e-13 deg)
    for q, p in zip(chain.q, issue_line.path.points):
        np.testing.assert_allclose(issue_line.robot.position(q), p, atol=1e-10)
    # Every aligned posture on both branches (two per point here), and the reference refinement
    # (brentq per bracket on Pinocchio numerics) finds the same ones.
    assert [len(s) for s in out.sets] == [2] * 10
    tangents = issue_line.path.tangent(issue_line.path.point_s())
    ref = enumerate_aligned(issue_line.robot, issue_line.path.points, tangents, free=chain.free, refine="brentq")
    for k, (a, b) in enumerate(zip(out.sets, ref)):
        _assert_same_postures(a.q, b.q, atol=1e-9, where=f"path point {k}")


def test_default_nlp_reaches_best_chain_on_issue_line(issue_line):
    options, note = resolve_alignment(issue_line, {})
    assert options["alignment"] == "constraint" and options["objective"] == "paper" and note == ""
    assert options["graph"] == "mx"  # the cheaper build, the graph the cache compiles
    res = plan(issue_line, planner="nlp", check_baseline=False)
    assert res.success, res.message
    assert res.alignment == "constraint" and res.starts == 1
    assert abs(_slc(res) - ISSUE_LINE_BEST) <= 0.1
    assert res.max_deviation_deg <= 1e-3
    gs = res.global_start
    if gs is not None:  # forwarded by the program (initial_guesses(...).record)
        assert gs.method.startswith("aligned chain") and gs.chains >= 1
        assert abs(gs.best_objective - ISSUE_LINE_BEST) <= 1e-3


@pytest.mark.parametrize("base, path, best", [
    ("paper_3r.toml", {"kind": "arc", "center": [0.0, 0.30], "start": [0.15, 0.30], "sweep_deg": 120.0}, 16.3498),
    ("planar_4r_arc.toml", {"kind": "line", "start": [0.30, 0.15], "end": [0.05, 0.45]}, 35.8260),
    ("planar_4r_arc.toml", None, 33.5064),
], ids=["3R arc", "4R line", "4R arc"])
def test_default_nlp_reaches_starts8_optimum(base, path, best):
    problem = (dynshape.load_problem(PROBLEMS / base) if path is None
               else _variant(base, "unseen", path))
    chain = cached_chain(problem).chain
    assert chain is not None
    res = plan(problem, planner="nlp", check_baseline=False)
    assert res.success, res.message
    assert res.alignment == "constraint"
    assert res.max_deviation_deg <= 1e-3
    # The NLP from the chain only climbs (the r = 2 chain is a sample of the aligned curves).
    assert _slc(res) >= chain.sum_log_condition - 1e-6
    assert abs(_slc(res) - best) <= 0.1


def test_point_without_aligned_posture_falls_back_to_penalty():
    # Near the edge of the workspace the ends of this line have no aligned posture at all.
    problem = _variant("paper_3r.toml", "reach_edge", {"kind": "line", "start": [0.59, 0.0], "end": [0.0, 0.59]})
    options, note = resolve_alignment(problem, {})
    assert options["alignment"] == "penalty"
    assert "path points 0, 9" in note
    res = plan(problem, planner="nlp", check_baseline=False)
    assert res.alignment == "penalty"
    assert "no exactly aligned posture at path points 0, 9" in res.message
    # An explicit option wins, without a note.
    options, note = resolve_alignment(problem, {"alignment": "constraint"})
    assert options["alignment"] == "constraint" and note == ""


def test_no_velocity_feasible_chain_falls_back_to_penalty():
    # Aligned postures everywhere, but the families cannot be joined within the velocity limits.
    problem = _variant("paper_3r.toml", "no_chain", {"kind": "line", "start": [-0.25, 0.30], "end": [0.20, 0.20]})
    options, note = resolve_alignment(problem, {})
    assert options["alignment"] == "penalty"
    assert "no velocity-feasible step into path point" in note


def test_paper_task_default_alignment_keeps_known_answers(paper_problem):
    # The file asks for the constraint; without it the default resolves to the same program.
    bare = paper_problem.with_changes(planner={})
    options, note = resolve_alignment(bare, {})
    assert options["alignment"] == "constraint" and note == ""
    res = plan(bare, planner="nlp", check_baseline=False)
    assert res.success, res.message
    assert res.max_deviation_deg <= 1e-13
    assert 3.5341 <= res.min_condition_number <= 3.5343
    assert 13.5550 <= _slc(res) <= 13.5552


def test_objective_and_graph_defaults(arm7, paper_problem):
    line = dynshape.Path.line([0.5, -0.1, 0.4], [0.5, 0.1, 0.4], 4)
    open_loop = dynshape.Problem("a7", arm7, line, 1.0, dynshape.Disturbance(np.full(7, 1e-4)))
    options, note = resolve_alignment(open_loop, {})
    assert options["objective"] == "across" and options["graph"] == "mx" and note == ""
    closed = open_loop.with_changes(tracking=Tracking("pd"))
    assert resolve_alignment(closed, {})[0]["objective"] == "covariance"
    # Explicit options win.
    options, _ = resolve_alignment(closed, {"objective": "across", "graph": "sx"})
    assert options["objective"] == "across" and options["graph"] == "sx"
    # No gravity: the paper's criterion.
    assert resolve_alignment(paper_problem.with_changes(planner={}), {})[0]["objective"] == "paper"


def test_multistart_finds_aligned_chain_on_planar_4r():
    problem = dynshape.load_problem(PROBLEMS / "planar_4r_arc.toml")
    # The sample count bounds the work; the wall budget only caps it (a loaded machine must not fail it).
    out = aligned_chain(problem, method="multistart", samples=32, time_budget_s=30.0)
    assert out.method == "multistart" and out.chain is not None
    assert out.chain.deviation_deg.max() <= 1e-6
    for q, p in zip(out.chain.q, problem.path.points):
        np.testing.assert_allclose(problem.robot.position(q), p, atol=1e-10)


def test_aligned_postures_keep_the_cell_margin():
    """With a cell, the aligned sets hold only postures keeping its margin, and a chain through
    the part is no start: the UR5 seam without its held axis, on the paper objective, whose
    multi-start finds aligned postures inside the margin of the workpiece or the table."""
    data = tomllib.loads((PROBLEMS / "ur5_seam.toml").read_text())
    data.pop("orientation")
    data["planner"] = {"nlp": {"objective": "paper"}}
    problem = problem_from_dict(data, base_dir=PROBLEMS, name="ur5_seam_free_axis")
    cell = problem.cell
    out = aligned_chain(problem, samples=16, time_budget_s=30.0)  # bounded by the samples, not the clock
    dropped = sum(s.stats.get("colliding", 0) for s in out.sets)
    assert dropped > 0
    for s in out.sets:
        assert cell.keeps_margin(problem.robot, s.q).all()
        assert len(s.condition_number) == len(s.deviation_deg) == len(s)
    if out.chain is not None:
        assert cell.keeps_margin(problem.robot, out.chain.q).all()
    else:
        assert "keeping the cell's margin" in out.reason
