"""Problem factories with known answers, reused for every planner (as rockit's tests/problems.py).

Each factory returns a :class:`Case`: the problem, the options each planner is run with, and what
is known about the answer of each planner (its status and the figures it must reach). The
harness in ``test_planners.py`` runs every planner on every case and checks both the known answers
and the properties every plan must have.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import dynshape
from dynshape import Status
from dynshape.task import problem_from_dict

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
ROBOTS = PROBLEMS / "robots"


@dataclass(frozen=True)
class Expect:
    """What is known about one planner's answer on one case.

    Attributes
    ----------
    status : Status
    max_deviation_deg : float or None
        Upper bound of the largest deviation angle at the path points, deg.
    min_condition : tuple (low, high) or None
        Range of the smallest condition number at the path points.
    sum_log_condition : tuple (low, high) or None
        Range of the sum of log condition numbers over the path points (the paper objective).
    path_error_m : float or None
        Upper bound of the noise-free distance from the path on the check's 1 ms grid, m.
    message_contains : str
        Words the message must contain (for failures: what it names).
    """

    status: Status = Status.SOLVED
    max_deviation_deg: float | None = None
    min_condition: tuple[float, float] | None = None
    sum_log_condition: tuple[float, float] | None = None
    path_error_m: float | None = None
    message_contains: str = ""


@dataclass(frozen=True)
class Case:
    name: str
    problem: dynshape.Problem
    options: dict = field(default_factory=dict)  # planner -> options
    expect: dict = field(default_factory=dict)  # planner -> Expect


@lru_cache(maxsize=None)
def paper_3r() -> Case:
    """The paper's task (Secs. III-IV): known aligned chain with min condition number 3.534."""
    problem = dynshape.load_problem(PROBLEMS / "paper_3r.toml")  # asks for the alignment constraint
    return Case("paper_3r", problem, expect={
        "randomized": Expect(max_deviation_deg=1e-3, min_condition=(3.533, 3.535), path_error_m=1e-3),
        "quintic": Expect(min_condition=(9.47, 9.48), path_error_m=1e-9),
        "nlp": Expect(max_deviation_deg=1e-13, min_condition=(3.5341, 3.5343), sum_log_condition=(13.5550, 13.5552),
                      path_error_m=1e-8),
    })


@lru_cache(maxsize=None)
def planar_4r_arc() -> Case:
    """A planar 4R arm on a quarter circle: a two-dimensional self-motion at every point."""
    problem = dynshape.load_problem(PROBLEMS / "planar_4r_arc.toml")
    return Case("planar_4r_arc", problem, options={"nlp": {"alignment": "constraint"}}, expect={
        "randomized": Expect(max_deviation_deg=1e-3, min_condition=(5.80, 5.82), path_error_m=1e-3),
        "quintic": Expect(path_error_m=1e-9),
        # From the best aligned chain (33.16) the NLP reaches 33.506, what 8 roadmap/IK-track starts find.
        "nlp": Expect(max_deviation_deg=1e-10, sum_log_condition=(33.40, 33.60), path_error_m=1e-4),
    })


@lru_cache(maxsize=None)
def arm7_line() -> Case:
    """A 7-joint arm with gravity on a 0.2 m line in space.

    The randomized planner frees joints 3, 5, 6 and 7 here (the first n - m = 4 would leave only
    the wrist to place the tool: singular) and finds postures at every point, but i_max = 20 is
    far too short for the paper's search to reach 0.001 deg; on a spatial task a missed threshold
    is followed by a descent along the self-motion (point 0), and by following point k-1's
    posture along it (points k >= 1), which bring every point there (about 1 s).
    """
    problem = problem_from_dict({
        "robot": {"urdf": str(ROBOTS / "arm7.urdf")},
        "path": {"kind": "line", "start": [0.5, -0.1, 0.4], "end": [0.5, 0.1, 0.4], "points": 4},
        "timing": {"duration": 1.0},
        "planner": {"nlp": {"objective": "across"}, "randomized": {"i_max": 20}},
    }, name="arm7_line")
    return Case("arm7_line", problem, expect={
        "randomized": Expect(max_deviation_deg=1e-3),
        "quintic": Expect(path_error_m=1e-9),
        "nlp": Expect(path_error_m=1e-4),
    })


CASES = (paper_3r, planar_4r_arc, arm7_line)
