"""Work the covariance program's first solve no longer repeats: what it computes instead must agree.

* :func:`dynshape.measure.closed_loop.stationary_covariance_function` with a linear-solver plugin
  solves ``M`` numerically (no symbolic Cholesky factor in an SX graph, which took ~0.3 s to build
  for 7 joints inside the roadmap's first pointwise cost): it must agree with the symbolic form and
  with scipy.
* The minimum-norm track from the mid configuration (:func:`dynshape.planners.nlp.guess.mid_track`)
  is a start of every cold solve of a non-paper objective and depends on the program alone: it is
  computed once, with the build, and every solve packs the same arrays.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import dynshape
from dynshape import Tracking
from dynshape.errors import DynshapeError
from dynshape.measure.closed_loop import stationary_covariance, stationary_covariance_function
from dynshape.planners.nlp import guess
from dynshape.planners.nlp.program import NLPPlanner
from dynshape.planners.nlp.transcription import Transcription
from dynshape.task import problem_from_dict

from conftest import PROBLEMS, ROBOTS


def _postures(robot: dynshape.Robot, law, count: int, seed: int) -> list[np.ndarray]:
    """Random postures where the closed loop is stable (a stationary covariance exists)."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.sampling_range()
    out = []
    for q in rng.uniform(lo, hi, (10 * count, robot.n)):
        try:
            stationary_covariance(robot, q, law, np.ones(robot.n))
        except DynshapeError:
            continue
        out.append(q)
        if len(out) == count:
            break
    return out


@pytest.mark.parametrize("tracking", [Tracking("pd", 10.0), Tracking("computed-torque", 8.0)])
@pytest.mark.parametrize("linsol", ["lapacklu", "qr"])
def test_numeric_stationary_form_matches_symbolic_form_and_scipy(tracking, linsol):
    robot = dynshape.Robot.from_urdf(ROBOTS / "paper_3r.urdf")
    law = tracking.law(robot)
    s = np.full(robot.n, 4e-3)
    numeric = stationary_covariance_function(robot, law.kind, linsol)
    symbolic = stationary_covariance_function(robot, law.kind, None)
    postures = _postures(robot, law, 5, seed=3)
    assert len(postures) == 5
    for q in postures:
        ref = stationary_covariance(robot, q, law, s)
        P, X = (np.asarray(v) for v in numeric(q, law.kp, law.kd, s))
        np.testing.assert_allclose(P, np.asarray(symbolic(q, law.kp, law.kd, s)[0]), rtol=1e-10,
                                   atol=1e-12 * np.abs(ref).max())
        np.testing.assert_allclose(P, ref, rtol=1e-9, atol=1e-11 * np.abs(ref).max())
        np.testing.assert_array_equal(X, P[:robot.n, :robot.n])


def _small_ur5():
    data = tomllib.loads((PROBLEMS / "ur5_seam.toml").read_text())
    data["timing"]["duration"] = 0.5
    data["path"]["points"] = 4
    return problem_from_dict(data, base_dir=PROBLEMS, name="ur5_seam_small")


def test_mid_track_is_computed_with_the_build_and_reused(monkeypatch):
    # The mid track starts from the one closest_ik call of the guesses: count those.
    calls = []
    closest = guess.closest_ik
    monkeypatch.setattr(guess, "closest_ik", lambda *a, **kw: calls.append(a) or closest(*a, **kw))
    program = NLPPlanner(_small_ur5(), knots=10, objective="covariance", graph="mx", cache=False)
    assert len(calls) == 1  # with the build
    first = program.initial_guesses(None, 1, 0)
    second = program.initial_guesses(None, 1, 0)
    assert len(calls) == 1  # not again by a solve
    assert len(first) == len(second) and all(np.array_equal(a, b) for a, b in zip(first, second))
    track = guess.mid_track(program.tr)
    assert track is not None and track[0].shape == (program.K, program.robot.n)
    fresh = guess.mid_track(Transcription(program.problem, 10, "mx"))  # another program computes it again
    assert len(calls) == 2
    np.testing.assert_array_equal(track[0], fresh[0])  # the memo is the computation
