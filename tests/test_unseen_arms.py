"""Arms, seams and torches the project was not tuned on, from ``example-robot-data``.

Each case is a welding task built the way a new user would write it (a straight seam on a
horizontal workpiece, a TCP off the flange, the torch axis held down, PD tracking) on an arm the
shipped problem files do not use. The default NLP (closed-loop covariance, with gravity) must give
a plan that passes the post-check and a predicted across-path RMS well below the quintic
comparison trajectory's.

These need the ``robots`` extra and take a minute or two per arm, so they are deselected by
default: ``pip install -e '.[test,robots]' && python -m pytest -q -m robots``.
"""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pytest

import dynshape
from dynshape.task import problem_from_dict

try:
    importlib.metadata.distribution("example-robot-data")
    HAVE_ERD = True
except importlib.metadata.PackageNotFoundError:
    HAVE_ERD = False

pytestmark = [pytest.mark.robots,
              pytest.mark.skipif(not HAVE_ERD, reason="needs example-robot-data (pip install '.[robots]')")]

# arm -> (URDF inside example-robot-data, reach scale relative to a UR5)
ARMS = {
    "ur10": ("ur_description/urdf/ur10_robot.urdf", 1.3 / 0.85),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", 0.5 / 0.85),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", 0.7 / 0.85),
}


def welding_task(arm: str, start, end, offset, rpy_deg) -> dynshape.Problem:
    urdf, scale = ARMS[arm]
    data = {
        "robot": {"urdf": f"example-robot-data:{urdf}", "task": "xyz"},
        "tool": {"offset": [scale * o for o in offset], "rpy_deg": list(rpy_deg)},
        "path": {"kind": "line", "start": [scale * v for v in start], "end": [scale * v for v in end],
                 "normal": [0.0, 0.0, 1.0], "points": 10},
        "orientation": {"axis": "z", "direction": "-path-normal"},
        "timing": {"duration": 2.0},
        "disturbance": {"variance": 1e-4, "period": 1e-3, "trials": 50},
        "tracking": {"controller": "pd", "gains": "inertia", "bandwidth": 20.0, "damping": 1.0},
    }
    return problem_from_dict(data, name=f"{arm}_seam")


CASES = {
    "ur10, seam along y, bent-neck torch": ("ur10", [0.45, -0.15, 0.1], [0.45, 0.15, 0.1], [0, 0.1, 0.3], [35, 0, 0]),
    "ur3, diagonal seam, bent-neck torch": ("ur3", [0.3, 0.2, 0.05], [0.55, 0.05, 0.05], [0, 0.1, 0.3], [35, 0, 0]),
    "xarm7, seam along y, short tilted torch": ("xarm7", [0.45, -0.15, 0.1], [0.45, 0.15, 0.1], [0.05, 0, 0.15],
                                                [0, 25, 0]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_default_nlp_beats_the_quintic_on_an_unseen_arm(case):
    problem = welding_task(*CASES[case])
    quintic = dynshape.plan(problem, planner="quintic")
    nlp = dynshape.plan(problem, planner="nlp")
    assert quintic.check.passed, quintic.check.failures
    assert nlp.status is dynshape.Status.SOLVED, nlp.message
    assert nlp.check.passed, nlp.check.failures
    fig = nlp.check.figures
    assert fig["nominal_path_error_m"] < 1e-6
    ratio = (dynshape.predict(problem, nlp.trajectory).across_rms_m
             / dynshape.predict(problem, quintic.trajectory).across_rms_m)
    # Measured 0.48 (ur10), 0.59 (ur3), 0.27 (xarm7); the issue asks for <= 0.6 on the shipped seams.
    assert ratio <= 0.65, f"{case}: across RMS {ratio:.2f}x the quintic's"
    assert np.isfinite(ratio)


def test_paper_objective_with_gravity_solves_or_names_its_needle():
    # With gravity the paper's condition number has needles (sigma_min falls 1e6x within ~1e-7 rad)
    # and its -log c reward pulls Ipopt into one on this UR3 seam (measured: Maximum_Iterations at
    # path point 5, condition number 1.1e8 against 146 and 228 beside it); the status must say so.
    problem = welding_task(*CASES["ur3, diagonal seam, bent-neck torch"])
    res = dynshape.plan(problem, planner="nlp", objective="paper", check_baseline=False)
    if res.status is dynshape.Status.SOLVED:
        assert res.check.passed, res.check.failures
    else:
        assert res.status is dynshape.Status.NOT_CONVERGED, res.message
        assert "isolated maximum of the paper's condition number at path point" in res.message, res.message
        assert "objective = 'covariance'" in res.message
