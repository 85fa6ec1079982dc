"""Seams from files: the CSV reader, the arc-length spline and its normals, their errors."""

from __future__ import annotations

from pathlib import Path as FsPath

import numpy as np
import pytest

from dynshape.errors import ProblemError
from dynshape.task import load_problem
from dynshape.task.path import Path

ROOT = FsPath(__file__).resolve().parent.parent


def _seam(n=12):
    th = np.linspace(0, np.pi, n)
    return np.c_[0.5 + 0.1 * np.cos(th), 0.1 * np.sin(th), 0.3 + 0.02 * np.sin(2 * th)]


def test_spline_is_arc_length_parametrized_and_interpolates():
    X = _seam()
    p = Path.from_samples(X, None, 20)
    s = np.linspace(0, p.length, 2001)
    assert np.abs(np.linalg.norm(p.tangent(s), axis=1) - 1).max() < 1e-14
    # The arc length of the chord polygon of a fine sampling matches the path's length.
    chords = np.linalg.norm(np.diff(p.point(s), axis=0), axis=1)
    assert abs(chords.sum() - p.length) < 1e-7 and np.abs(chords - s[1] + s[0]).max() < 1e-9
    assert np.abs(p.point(p.pieces[0].S) - X).max() < 1e-13  # through every sample


def test_spline_derivatives_match_finite_differences():
    p = Path.from_samples(_seam(), None, 20)
    S = p.pieces[0].S
    s, h = (S[:-1] + S[1:]) / 2, 1e-4
    g = 1e-5
    assert np.abs((p.point(s + g) - p.point(s - g)) / (2 * g) - p.tangent(s)).max() < 1e-7
    fd2 = (p.point(s + h) - 2 * p.point(s) + p.point(s - h)) / h ** 2
    assert np.abs(fd2 - p.curvature_vector(s)).max() < 1e-4 * np.abs(p.curvature_vector(s)).max()
    # Not-a-knot ends: one cubic over the first two and over the last two sample intervals.
    c3 = p.pieces[0].c3
    u = p.pieces[0].u
    assert np.allclose(c3(u[1] - 1e-9), c3(u[1] + 1e-9)) and np.allclose(c3(u[-2] - 1e-9), c3(u[-2] + 1e-9))


def test_normals_are_unit_and_orthogonal_and_projection_inverts():
    X = _seam()
    N = np.tile([0.0, 0.0, 1.0], (len(X), 1))
    p = Path.from_samples(X, N, 20).with_leads(0.02, 0.03)
    s = np.linspace(0, p.length, 777)
    n = p.normal_at(s)
    assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-14
    assert np.abs(np.sum(n * p.tangent(s), axis=1)).max() < 1e-14
    s_back, d = p.project(p.point(s) + 1e-3 * n)
    assert np.abs(s_back - s).max() < 1e-12 and np.abs(d - 1e-3).max() < 1e-12
    normal, lateral = p.across_axes(s)
    assert np.allclose(normal, n) and np.abs(np.sum(lateral * n, axis=1)).max() < 1e-14


def _jump(f, s0, h=1e-4):
    """Left and right one-sided values of ``f`` at ``s0`` (f's second differences 2 h away)."""
    return f(np.array([s0 - 2 * h])), f(np.array([s0 + 2 * h]))


def test_leads_continue_the_seam_c3_and_are_as_long_as_asked():
    p = Path.from_samples(_seam(), None, 20)
    e = p.with_leads(0.02, 0.03)
    assert np.allclose(e.seam_range, (0.02, 0.02 + p.length), rtol=0, atol=1e-15)
    assert abs(e.length - p.length - 0.05) < 1e-15
    assert np.abs(e.point([0.02, 0.02 + p.length]) - p.point([0.0, p.length])).max() < 1e-15
    # Arc-length parametrized: unit tangent, and the chords of a fine sampling add up to each lead.
    for a, b in ((0.0, 0.02), (0.02 + p.length, e.length)):
        s = np.linspace(a, b, 4001)
        assert np.abs(np.linalg.norm(e.tangent(s), axis=1) - 1).max() < 1e-14
        assert abs(np.linalg.norm(np.diff(e.point(s), axis=0), axis=1).sum() - (b - a)) < 1e-10
    # C3 across the joins: tangent, curvature vector and its derivative in arc length.
    h = 1e-4
    kappa_s = lambda s: (e.curvature_vector(s + h) - e.curvature_vector(s - h)) / (2 * h)
    for j in (0.02, 0.02 + p.length):
        k = e.curvature_vector(np.array([j - 1e-12, j + 1e-12]))
        assert np.linalg.norm(k[0]) > 1.0 and np.abs(k[0] - k[1]).max() < 1e-9 * np.linalg.norm(k[0])
        lo, hi = _jump(kappa_s, j, h)
        assert np.linalg.norm(lo) > 1.0 and np.abs(lo - hi).max() < 0.02 * np.linalg.norm(lo)
    # The leads curve with the seam's end curvature: their far ends off the straight tangent line.
    kap = np.linalg.norm(p.curvature_vector(0.0))
    assert abs(e.lead_offsets["in"] / (kap * 0.02 ** 2 / 2) - 1) < 0.2
    far = e.point(0.0) - p.point(0.0)
    t0 = p.tangent(0.0)
    assert abs(np.linalg.norm(far - (far @ t0) * t0) - e.lead_offsets["in"]) < 1e-15
    assert e.to_dict()["lead_offsets_m"] == e.lead_offsets
    # A lead long for the end curvature (1/0.1 m here) would turn too far.
    with pytest.raises(ProblemError, match=r"^timing.lead_out = 0.2 m is too long for the seam's end curvature"):
        p.with_leads(0.01, 0.2)
    # Lines and blended polylines keep straight leads.
    b = Path.blended([[0.4, 0, 0.3], [0.6, 0, 0.3], [0.6, 0.2, 0.3]], 0.03, 20).with_leads(0.01, 0.01)
    assert np.abs(b.curvature_vector(np.linspace(0, 0.01, 5))).max() == 0.0 and b.lead_offsets == {}


def _panel(n=24, turn_deg=30.0):
    """A helical seam on a cylinder of radius 0.25 m about y, with the cylinder's normals: they
    still turn at both ends."""
    u = np.linspace(0.0, 1.0, n)
    th = np.radians(turn_deg * (u - 0.5))
    R = 0.25
    X = np.column_stack([0.45 + R * np.sin(th), -0.10 + 0.20 * u, -0.15 + R * np.cos(th)])
    return X, np.column_stack([np.sin(th), np.zeros(n), np.cos(th)])


def test_held_direction_is_c2_across_the_joins_where_the_normals_turn_at_the_ends():
    from dynshape.task.timelaw import ConstantSpeed, TimeLaw
    X, N = _panel()
    seam = Path.from_samples(X, N, 16)
    assert np.abs(seam.normal_at(seam.pieces[0].S) - N).max() < 1e-3  # the file's normals
    path = seam.with_leads(0.008, 0.008)
    cs = ConstantSpeed(0.04, 0.4)
    law = TimeLaw(path, cs.duration(path.length), cs)
    a, b = path.seam_range
    # In arc length: d^2 n / ds^2 on the seam, its end intervals included, stays near its
    # mid-seam size (a clamped normal spline reached ~150x it in the end intervals).
    h = 1e-4
    n_ss = lambda s: (path.normal_at(s + h) - 2 * path.normal_at(s) + path.normal_at(s - h)) / h ** 2
    s = np.linspace(a + 2 * h, b - 2 * h, 3001)
    mag = np.linalg.norm(n_ss(s), axis=1)
    mid = mag[(s > a + 0.05) & (s < b - 0.05)].max()
    assert mid > 1.0 and mag.max() < 1.5 * mid
    # In time along the constant-speed law: the held direction's second derivative is continuous
    # across both joins (the seam's value on either side; it jumped to 0 onto constant-normal leads).
    for j in law.time_at([a, b]):
        _, _, d2 = law.held_directions(np.array([j - 2e-4, j + 2e-4]), -1.0)
        lo, hi = np.linalg.norm(d2, axis=1)
        assert lo > 0.5 * mid * cs.speed ** 2 and np.linalg.norm(d2[0] - d2[1]) < 0.02 * lo


def _write(tmp_path, header, rows, toml_extra="", units=None):
    lines = [header] + [", ".join(str(v) for v in r) for r in rows]
    (tmp_path / "seam.csv").write_text("\n".join(lines) + "\n")
    toml = (ROOT / "problems" / "ur5_s_curve.toml").read_text()
    toml = toml.replace('urdf = "robots/ur5.urdf"', f'urdf = "{ROOT / "problems" / "robots" / "ur5.urdf"}"')
    toml = toml.replace('file = "seams/s_curve.csv"', 'file = "seam.csv"')
    toml = toml.replace('units = "mm"', f'units = "{units}"' if units else "")
    (tmp_path / "p.toml").write_text(toml + toml_extra)
    return tmp_path / "p.toml"


ROWS = [[450 + 50 * np.sin(2 * np.pi * u), -150 + 300 * u, 100, 0, 0, 1] for u in np.linspace(0, 1, 8)]


def test_loader_reads_mm_and_holds_the_normal(tmp_path):
    prob = load_problem(_write(tmp_path, "x, y, z, nx, ny, nz", ROWS, units="mm"))
    assert prob.path.kind == "points" and np.allclose(prob.path.start[:2], [0.45 - 0.01 * 0, -0.15 - 0.0], atol=0.02)
    assert np.allclose(prob.orientation.direction, [0, 0, -1])
    assert prob.path.to_dict()["samples"] == 8


@pytest.mark.parametrize("header, rows, message", [
    ("x, y, z, nx, ny, nz", ROWS[:3], "at least 4 samples"),
    ("x, y, nx, ny, nz", ROWS, "missing column 'z'"),
    ("x, y, z, nx, ny", ROWS, "missing column 'nz'"),
    ("x, y, z, nx, ny, nz", ROWS[:3] + [ROWS[2]] + ROWS[3:], "seam.csv line 5 repeats the point of seam.csv line 4"),
    ("x, y, z, nx, ny, nz", ROWS[:2] + [[1, 2, "nan", 0, 0, 1]] + ROWS[3:], "seam.csv line 4: column 'z' is not a finite"),
    ("x, y, z, nx, ny, nz", ROWS[:2] + [ROWS[2][:3] + [0, 0, 2]] + ROWS[3:], "seam.csv line 4: normal (0, 0, 2) is not a unit"),
    ("x, y, z, nx, ny, nz", ROWS[:2] + [ROWS[2][:3] + [0, 1, 0]] + ROWS[3:], "seam.csv line 4: normal is"),
])
def test_loader_errors_name_the_row_and_column(tmp_path, header, rows, message):
    with pytest.raises(ProblemError, match="^path.file: .*") as exc:
        load_problem(_write(tmp_path, header, rows, units="mm"))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_missing_file(tmp_path):
    f = _write(tmp_path, "x, y, z", ROWS)
    (tmp_path / "seam.csv").unlink()
    with pytest.raises(ProblemError, match="seam file not found"):
        load_problem(f)


def test_turning_normals_are_followed_exactly_or_refused_as_a_cone():
    from dynshape.task.loader import problem_from_dict, read_toml
    data = read_toml(ROOT / "problems" / "panda_saddle.toml", "problem file", ProblemError)
    prob = problem_from_dict(data, base_dir=ROOT / "problems")
    assert prob.orientation.follow == -1.0 and prob.orientation.to_dict()["follow_path_normal"] == -1.0
    d, N, N1, N2 = prob.time_law.held_frames(np.linspace(0, prob.duration, 50), -1.0)
    s = prob.time_law.s(np.linspace(0, prob.duration, 50))
    assert np.allclose(d, -prob.path.normal_at(s)) and np.abs(np.einsum("tij,ti->tj", N, d)).max() < 1e-15
    flat = load_problem(ROOT / "problems" / "ur5_s_curve.toml")
    assert flat.orientation.follow == 0.0 and np.allclose(flat.orientation.direction, [0, 0, -1])
    data["orientation"]["tolerance_deg"] = 5.0
    with pytest.raises(ProblemError, match="normals turn, and an axis following them is held exactly"):
        problem_from_dict(data, base_dir=ROOT / "problems")


def test_blended_corner_report():
    b = Path.blended([[0.4, 0, 0.3], [0.6, 0, 0.3], [0.6, 0.2, 0.3]], 0.03, 20)
    (c,) = b.blend_corners
    assert c.vertex == 1 and abs(c.deviation - 0.03 * (np.sqrt(2) - 1)) < 1e-15
    s_mid = (c.s_start + c.s_end) / 2
    assert abs(np.linalg.norm(b.point(s_mid) - [0.6, 0, 0.3]) - c.deviation) < 1e-15
    s = np.linspace(0, b.length, 3001)
    t = b.tangent(s)
    assert np.abs(np.linalg.norm(t, axis=1) - 1).max() < 1e-14
    assert np.abs(np.diff(t, axis=0)).max() < 0.02  # no tangent jump (0.94 mm steps, 1/r = 33)
    with pytest.raises(ProblemError, match="too large for segment 0"):
        Path.blended([[0.4, 0, 0.3], [0.45, 0, 0.3], [0.45, 0.2, 0.3]], 0.06, 20)


def test_held_frame_time_derivatives_match_differences():
    from dynshape.task.loader import problem_from_dict, read_toml
    data = read_toml(ROOT / "problems" / "panda_saddle.toml", "problem file", ProblemError)
    data["orientation"] = {"axis": "z", "direction": "-path-normal"}
    law = problem_from_dict(data, base_dir=ROOT / "problems").time_law
    t = np.linspace(0.3 * law.duration, 0.7 * law.duration, 7)
    dt = 1e-4
    _, N, N1, N2 = law.held_frames(t, -1.0)
    (_, Nm, N1m, _), (_, Np, N1p, _) = law.held_frames(t - dt, -1.0), law.held_frames(t + dt, -1.0)
    assert np.abs((Np - Nm) / (2 * dt) - N1).max() < 1e-4 * np.abs(N1).max()
    assert np.abs((N1p - N1m) / (2 * dt) - N2).max() < 2e-2 * np.abs(N2).max()


def test_held_directions_are_the_normals_and_their_time_derivatives():
    prob = load_problem(ROOT / "problems" / "ur5_saddle.toml")
    law = prob.time_law
    t = np.linspace(0.3 * law.duration, 0.7 * law.duration, 7)
    d, d1, d2 = law.held_directions(t, -1.0)
    assert np.abs(d + prob.path.normal_at(law.s(t))).max() < 1e-14
    dt = 1e-4
    (dm, d1m, _), (dp, d1p, _) = law.held_directions(t - dt, -1.0), law.held_directions(t + dt, -1.0)
    assert np.abs((dp - dm) / (2 * dt) - d1).max() < 1e-5 * np.abs(d1).max()
    assert np.abs((d1p - d1m) / (2 * dt) - d2).max() < 2e-2 * np.abs(d2).max()
    held = law.held_orientations(t, prob.orientation)
    assert all(np.allclose(o.direction, dk, atol=1e-15) and o.axis == "z" for o, dk in zip(held, d))
    assert law.held_orientations(t, prob.orientation.__class__("z", [0, 0, -1]))[3].direction[2] == -1.0


def test_following_axis_equations_use_each_target_normal():
    from dynshape.model.free_joints import AxisEquations
    from dynshape.model.orientation import Orientation
    from dynshape.planners.randomized.following import FollowingAxisEquations, axis_equations
    prob = load_problem(ROOT / "problems" / "ur5_saddle.toml")
    eqs = axis_equations(prob.robot, prob)
    assert isinstance(eqs, FollowingAxisEquations) and eqs.m == 5 and eqs.n_points == prob.path.n_points
    q = prob.robot.mid_configuration()
    s = prob.path.point_s()
    for k in (0, 7, 15):
        fixed = AxisEquations(prob.robot, prob.path.points, Orientation("z", -prob.path.normal_at(s[k])))
        e, J = eqs(q, k)
        e0, J0 = fixed(q, k)
        assert np.array_equal(e, e0) and np.array_equal(J, J0)
    # A target between the points: the normal at its projection.
    s_mid = 0.5 * (s[3] + s[4])
    p = prob.path.point(s_mid)
    e, _ = eqs.at(q, p)
    e0, _ = AxisEquations(prob.robot, p[None], Orientation("z", -prob.path.normal_at(s_mid))).at(q, p)
    assert np.abs(e - e0).max() < 1e-12
    flat = load_problem(ROOT / "problems" / "ur5_s_curve.toml")
    assert type(axis_equations(flat.robot, flat)) is AxisEquations


@pytest.mark.parametrize("planner", ["quintic", "randomized"])
def test_every_planner_follows_turning_normals(planner):
    import dynshape as ds
    # The normals, not the cell: the saddle's pipes are issue 22's (the quintic's torch meets the branch pipe).
    prob = load_problem(ROOT / "problems" / "ur5_saddle.toml").with_changes(cell=None)
    res = ds.plan(prob, planner=planner, seed=0, check_baseline=False)
    assert res.success, res.message
    assert res.check.passed, res.check.summary
    # The normals turn by 15.5 deg along this seam; the axis stays on them.
    assert res.check.figures["orientation_error_max_deg"] < 1e-4


def test_across_error_splits_along_the_files_turning_normals():
    from dynshape.evaluate.tracking_error import tracking_errors
    prob = load_problem(ROOT / "problems" / "ur5_saddle.toml")
    path, law = prob.path, prob.time_law
    t = np.linspace(0.2 * prob.duration, 0.8 * prob.duration, 9)
    s = law.s(t)
    n = path.normal_at(s)
    lat = np.cross(path.tangent(s), n)
    # The normals turn along this seam: the split follows them, not their mean.
    assert np.degrees(np.arccos(np.clip(n @ path.normal, -1, 1))).max() > 5.0
    off = 1e-4 * n + 2e-4 * lat
    err = tracking_errors(prob, t, law.position(t) + off)
    assert np.abs(err.across_normal - 1e-4).max() < 1e-9 and np.abs(err.across_lateral - 2e-4).max() < 1e-9


def test_reachability_with_one_orientation_per_point(monkeypatch):
    import dynshape.model.reach as reach
    prob = load_problem(ROOT / "problems" / "ur5_saddle.toml")
    pts = prob.path.points[:4]
    held = prob.time_law.held_orientations(prob.point_times()[:4], prob.orientation)
    assert reach.check_reachable(prob.robot, pts, orientation=held) == []
    seen = []
    solve = reach.solve_ik

    def spy(robot, p, q0, orientation=None, **kw):
        seen.append((p.tobytes(), orientation))
        return solve(robot, p, q0, orientation=orientation, **kw)

    monkeypatch.setattr(reach, "solve_ik", spy)
    reach.check_reachable(prob.robot, pts, orientation=held)
    by_point = {p.tobytes(): o for p, o in zip(pts, held)}
    assert len(seen) >= 4 and all(o is by_point[p] for p, o in seen)


def test_nlp_holds_normals_that_turn_at_the_seams_ends(tmp_path):
    import dynshape as ds
    from dynshape.task.loader import problem_from_dict, read_toml
    X, N = _panel(12, 20.0)
    (tmp_path / "panel.csv").write_text("x, y, z, nx, ny, nz\n" + "\n".join(", ".join(f"{v:.12f}" for v in r)
                                                                          for r in np.c_[X, N]) + "\n")
    data = read_toml(ROOT / "problems" / "ur5_saddle.toml", "problem file", ProblemError)
    data["path"] = {"kind": "points", "file": str(tmp_path / "panel.csv"), "points": 12}
    for key in ("obstacle", "cell"):  # the saddle's pipes are not this panel's
        data.pop(key)
    data["timing"] = {"speed": 0.05, "lead_in": 0.008, "lead_out": 0.008, "accel_time": 0.3}
    prob = problem_from_dict(data, base_dir=ROOT / "problems")
    res = ds.plan(prob, planner="nlp", seed=0, check_baseline=False)
    assert res.success, res.message
    assert res.check.passed, res.check.summary
    assert res.check.figures["orientation_error_max_deg"] < 1e-3
