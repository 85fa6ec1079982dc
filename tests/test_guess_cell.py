"""The NLP's starts in a cell: further roadmap chains, each solved, the best kept."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import dynshape as ds
from dynshape.planners.nlp.guess import CLEAR_STARTS, clear_starts, roadmap_guess, roadmap_pool
from dynshape.planners.nlp.planner import get_planner, structure_of
from dynshape.planners.nlp.program import DEFAULT_WEIGHTS

from conftest import PROBLEMS


@pytest.fixture(scope="module")
def arc_program():
    problem = ds.load_problem(PROBLEMS / "ur5_arc.toml")
    return get_planner(problem, **structure_of(problem))


def test_no_cell_no_extra_starts():
    problem = ds.load_problem(PROBLEMS / "ur5_arc.toml").with_changes(cell=None)
    assert clear_starts(SimpleNamespace(tr=SimpleNamespace(problem=problem)), DEFAULT_WEIGHTS, 0, []) == []


def test_one_start_is_the_roadmap_alone(arc_program):
    guesses = arc_program.initial_guesses(None, 1, 0, DEFAULT_WEIGHTS)
    assert len(guesses) == 1 and "clear roadmaps" not in guesses.record.method


def test_a_cell_adds_distinct_roadmap_starts(arc_program):
    guesses = arc_program.initial_guesses(None, 1 + len(CLEAR_STARTS), 0, DEFAULT_WEIGHTS)
    assert "clear roadmaps" in guesses.record.method and "IK tracks" not in guesses.record.method
    assert 2 <= len(guesses) <= 1 + len(CLEAR_STARTS)
    for i in range(len(guesses)):
        for j in range(i):
            assert not np.array_equal(guesses[i], guesses[j])
    # The first is the program's own roadmap, as without the extra starts.
    first = roadmap_guess(arc_program.tr, arc_program.objective, DEFAULT_WEIGHTS, 0)
    assert np.array_equal(guesses[0], arc_program.pack(*first))


def test_pool_keeps_the_margin_it_is_given(arc_program):
    tr = arc_program.tr
    cell, robot = tr.problem.cell, tr.robot
    strict, _ = roadmap_pool(tr, arc_program.objective, DEFAULT_WEIGHTS, 0)
    loose, _ = roadmap_pool(tr, arc_program.objective, DEFAULT_WEIGHTS, 0, margin=0.0)
    for Q, R in zip(strict, loose):
        assert cell.keeps_margin(robot, Q).all() or not cell.keeps_margin(robot, R).any()
        assert len(R) >= len(Q)
    assert sum(len(R) for R in loose) > sum(len(Q) for Q in strict)
