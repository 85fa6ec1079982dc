"""Path geometry and the time law: known answers."""

from __future__ import annotations

import numpy as np
import pytest

from dynshape.errors import ProblemError
from dynshape.task.path import Path
from dynshape.task.timelaw import TimeLaw, quintic_blend


def test_line_points_and_tangent():
    path = Path.line([0.15, 0.45], [-0.15, 0.45], 10)
    assert path.length == pytest.approx(0.3)
    pts = path.points
    assert pts.shape == (10, 2)
    np.testing.assert_allclose(pts[0], [0.15, 0.45])
    np.testing.assert_allclose(pts[-1], [-0.15, 0.45])
    np.testing.assert_allclose(np.diff(pts[:, 0]), -0.3 / 9)
    np.testing.assert_allclose(path.tangent(path.point_s()), np.tile([-1.0, 0.0], (10, 1)))


def test_project_line():
    path = Path.line([0.0, 0.0], [1.0, 0.0])
    s, d = path.project(np.array([[0.5, 0.2], [-1.0, 0.0], [2.0, -1.0]]))
    np.testing.assert_allclose(s, [0.5, 0.0, 1.0])
    np.testing.assert_allclose(d, [0.2, 1.0, np.sqrt(2.0)])


def test_polyline_corner_and_projection():
    path = Path.polyline([[0, 0], [1, 0], [1, 1]], 5)
    assert path.length == pytest.approx(2.0)
    np.testing.assert_allclose(path.point(1.5), [1.0, 0.5])
    np.testing.assert_allclose(path.tangent(1.0), [0.0, 1.0])  # outgoing tangent at the corner
    s, d = path.project(np.array([[1.2, 0.5]]))
    assert s[0] == pytest.approx(1.5) and d[0] == pytest.approx(0.2)


def test_arc_geometry_2d_and_3d():
    arc = Path.arc([0.0, 0.0], [1.0, 0.0], 90.0, 5)
    assert arc.length == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(arc.end, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(arc.tangent(0.0), [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(arc.curvature_vector(0.0), [-1.0, 0.0], atol=1e-15)
    s, d = arc.project(np.array([[2.0, 2.0], [0.0, -3.0]]))
    assert s[0] == pytest.approx(np.pi / 4) and d[0] == pytest.approx(2 * np.sqrt(2) - 1)
    assert s[1] == pytest.approx(0.0)  # below the start: nearest end is the start
    cw = Path.arc([0.0, 0.0], [1.0, 0.0], -90.0)
    np.testing.assert_allclose(cw.end, [0.0, -1.0], atol=1e-15)
    arc3 = Path.arc([0.0, 0.0, 0.5], [0.2, 0.0, 0.5], 180.0, 7, normal=[0, 0, 1])
    np.testing.assert_allclose(arc3.end, [-0.2, 0.0, 0.5], atol=1e-15)
    with pytest.raises(ProblemError, match="orthogonal"):
        Path.arc([0, 0, 0], [1, 0, 0], 90, normal=[1, 0, 0])


@pytest.mark.parametrize("kind", ["line", "polyline", "arc"])
def test_time_law_is_rest_to_rest_and_consistent(kind):
    path = {"line": Path.line([0, 0], [0.3, 0.1]),
            "polyline": Path.polyline([[0, 0], [0.2, 0], [0.2, 0.3]]),
            "arc": Path.arc([0, 0], [0.3, 0], 120.0)}[kind]
    law = TimeLaw(path, 1.2)
    t = np.linspace(0, 1.2, 2401)
    s = law.s(t)
    assert s[0] == 0.0 and s[-1] == pytest.approx(path.length)
    assert np.all(np.diff(s) >= -1e-15)
    assert law.s(0.0, 1) == 0.0 and law.s(1.2, 1) == 0.0
    # Velocity and acceleration are the derivatives of the position (finite differences).
    p = law.position(t)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(p, dt, axis=0)[5:-5], law.velocity(t)[5:-5], atol=1e-4)
    v = law.velocity(t)
    inner = slice(5, -5)
    acc_fd = np.gradient(v, dt, axis=0)[inner]
    ok = np.abs(acc_fd - law.acceleration(t)[inner]).max(axis=1) < 2e-3
    if kind == "polyline":  # the second derivative jumps at the corner times only
        assert ok.mean() > 0.99
    else:
        assert ok.all()
    # time_at inverts s(t).
    s_pts = path.point_s()
    np.testing.assert_allclose(law.s(law.time_at(s_pts)), s_pts, atol=1e-12)


def test_polyline_stops_at_corners():
    path = Path.polyline([[0, 0], [0.2, 0], [0.2, 0.3]])
    law = TimeLaw(path, 1.0)
    t_corner = law.segment_times[1]
    assert law.s(t_corner, 1) == pytest.approx(0.0, abs=1e-12)
    assert law.s(t_corner) == pytest.approx(0.2)


def test_quintic_blend():
    r = np.linspace(0, 1, 11)
    assert quintic_blend(0.0) == 0.0 and quintic_blend(1.0) == 1.0
    np.testing.assert_allclose(quintic_blend(r, 1)[[0, -1]], 0.0)
    np.testing.assert_allclose(quintic_blend(r, 2)[[0, -1]], 0.0)


@pytest.mark.parametrize("make, message", [
    (lambda: Path.line([0, 0], [0, 0]), "zero length"),
    (lambda: Path.polyline([[0, 0]]), ">= 2 points"),
    (lambda: Path.line([0, 0], [1, 0], n_points=1), "points must be an integer >= 2"),
    (lambda: Path.arc([0, 0], [0, 0], 90), "zero radius"),
    (lambda: Path.arc([0, 0], [1, 0], 0), "sweep_deg"),
    (lambda: TimeLaw(Path.line([0, 0], [1, 0]), -1.0), "duration"),
])
def test_bad_paths(make, message):
    with pytest.raises(ProblemError, match=message):
        make()
