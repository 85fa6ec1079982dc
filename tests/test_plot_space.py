"""Path-frame and 3-D figures: the drawn data equal the simulation's errors and loci (scaled)."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

import dynshape
from dynshape.errors import DynshapeError
from dynshape.evaluate.tracking_error import tracking_errors
from dynshape.output import plot, report
from dynshape.output.plot.common import arm_points
from dynshape.output.plot.space import default_exaggeration, exaggerated, signed_across_2d
from dynshape.studies.comparison import ComparisonResult
from dynshape.task import problem_from_dict

from conftest import PROBLEMS

TRIALS = 6


def _gid(ax, gid):
    return [line for line in ax.get_lines() if line.get_gid() == gid]


@pytest.fixture(scope="module")
def seam():
    """The UR5 seam made cheap: 0.5 s, 4 path points, a stronger noise (errors of ~0.05 mm)."""
    data = tomllib.loads((PROBLEMS / "ur5_seam.toml").read_text())
    data["timing"]["duration"] = 0.5
    data["path"]["points"] = 4
    data["disturbance"]["variance"] = 1e-2
    # Computed torque needs no inertia bound over the joint ranges (the PD gains' 2.5 s search).
    data["tracking"] = {"controller": "computed-torque", "bandwidth": 20.0, "damping": 1.0}
    problem = problem_from_dict(data, base_dir=PROBLEMS, name="ur5_seam_short")
    result = dynshape.plan(problem, "quintic", check=False)
    assert result.trajectory is not None and len(result.knots) == 4
    sim = dynshape.simulate(problem, result.trajectory, trials=TRIALS, jit=False)
    assert sim.across_normal is not None and np.std(sim.across_normal) > 1e-6
    return problem, result, sim


@pytest.fixture(scope="module")
def planar(paper_problem):
    result = dynshape.plan(paper_problem, "quintic", check=False)
    return paper_problem, result, dynshape.simulate(paper_problem, result.trajectory, trials=3, jit=False)


def test_path_frame_errors_draw_the_signed_parts_in_mm(seam):
    problem, _, sim = seam
    fig = plot.path_frame_errors(problem, sim, max_trials=4)
    axes = fig.get_axes()
    assert [ax.get_label() for ax in axes] == ["along", "lateral", "normal"]
    nominal = tracking_errors(problem, sim.t, sim.nominal)
    for ax, data, nom in zip(axes, (sim.along, sim.across_lateral, sim.across_normal),
                             (sim.nominal_along, nominal.across_lateral, nominal.across_normal)):
        lines = _gid(ax, "disturbed")
        assert len(lines) == 4  # max_trials
        for line, trial in zip(lines, data):
            np.testing.assert_array_equal(line.get_xdata(), sim.t)
            np.testing.assert_allclose(line.get_ydata(), 1e3 * trial, rtol=1e-12, atol=0)
        (rms,) = _gid(ax, "rms")  # over all trials, not the drawn ones
        np.testing.assert_allclose(rms.get_ydata(), 1e3 * np.sqrt(np.mean(data ** 2, axis=0)), rtol=1e-12)
        (line,) = _gid(ax, "nominal")
        np.testing.assert_allclose(line.get_ydata(), 1e3 * nom, rtol=1e-12, atol=1e-15)
        assert f"RMS {1e3 * np.sqrt(np.mean(data ** 2)):.3g} mm" in ax.get_title()
    # The two across parts make up the simulation's across error, of the trials and the noise-free run.
    lat, nor = (np.array([ln.get_ydata() for ln in _gid(ax, "disturbed")]) for ax in axes[1:])
    np.testing.assert_allclose(np.hypot(lat, nor), 1e3 * sim.across[:4], rtol=1e-9, atol=1e-12)
    nom_lat, nom_nor = (_gid(ax, "nominal")[0].get_ydata() for ax in axes[1:])
    np.testing.assert_allclose(np.hypot(nom_lat, nom_nor), 1e3 * sim.nominal_across, rtol=1e-6, atol=1e-12)


def test_path_frame_errors_of_a_planar_path_sign_the_across_error(planar):
    problem, _, sim = planar
    axes = plot.path_frame_errors(problem, sim).get_axes()
    assert [ax.get_label() for ax in axes] == ["along", "across"]
    across = np.array([ln.get_ydata() for ln in _gid(axes[1], "disturbed")])
    np.testing.assert_allclose(np.abs(across), 1e3 * sim.across, rtol=1e-9, atol=1e-12)
    assert across.min() < -0.1 and across.max() > 0.1  # signed: the trials scatter to both sides (mm)
    for line, trial in zip(_gid(axes[0], "disturbed"), sim.along):
        np.testing.assert_allclose(line.get_ydata(), 1e3 * trial, rtol=1e-12)
    # + is left of the direction of travel: the tangent turned +90 deg about z.
    path = problem.path
    s = np.array([0.1, 0.5]) * path.length
    t = path.tangent(s)
    left = np.stack([-t[:, 1], t[:, 0]], axis=1)
    np.testing.assert_allclose(signed_across_2d(path, path.point(s) + 0.01 * left), [0.01, 0.01], atol=1e-12)
    np.testing.assert_allclose(signed_across_2d(path, path.point(s) - 0.003 * left), [-0.003, -0.003], atol=1e-12)


def test_loci_3d_draws_z_and_exaggerates_deviations_from_the_desired_point(seam):
    problem, result, sim = seam
    q = np.array([k.q for k in result.knots[::3]])
    fig = plot.loci_3d(problem, sim, q=q, exaggerate=50.0)
    (ax,) = fig.get_axes()
    assert "x50" in ax.get_title()
    loci = _gid(ax, "locus")
    assert len(loci) == TRIALS
    for line, p in zip(loci, sim.positions):
        drawn = np.array(line.get_data_3d()).T
        s, offset = problem.path.project_extended(p)
        np.testing.assert_allclose(drawn, (p - offset) + 50.0 * offset, rtol=0, atol=1e-12)
        # only the across part is scaled: the drawn point lies on the same normal plane
        np.testing.assert_allclose(problem.path.project_extended(drawn)[0], s, atol=1e-9)
    z = np.array([line.get_data_3d()[2] for line in loci])
    # z is drawn: the seam lies at z = 0.1 m and the exaggerated normal errors lift the loci off it.
    assert np.max(np.abs(z - 0.1)) > 50.0 * 0.5 * np.max(np.abs(sim.across_normal))
    (nominal,) = _gid(ax, "nominal")
    np.testing.assert_allclose(np.array(nominal.get_data_3d()).T, exaggerated(problem, sim.nominal, 50.0),
                               atol=1e-12)
    arms = _gid(ax, "arm")  # true to scale
    assert len(arms) == 2
    for line, qi in zip(arms, q):
        np.testing.assert_allclose(np.array(line.get_data_3d()).T, arm_points(problem.robot, qi), atol=1e-12)
    spans = np.array([np.diff(lim)[0] for lim in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())])
    box = np.array(ax.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-9)  # 1 m is 1 m on every axis


def test_loci_3d_default_exaggeration_draws_the_across_rms_at_a_few_percent_of_the_path(seam):
    problem, _, sim = seam
    k = default_exaggeration(problem, sim)
    drawn_rms = k * sim.across_rms_m / problem.path.length
    assert 0.01 < drawn_rms <= 0.05
    assert k / 10 ** np.floor(np.log10(k)) in (1.0, 2.0, 5.0)
    ax = plot.loci_3d(problem, sim).get_axes()[0]
    assert f"x{k:g}" in ax.get_title()
    line = _gid(ax, "locus")[0]
    np.testing.assert_allclose(np.array(line.get_data_3d()).T, exaggerated(problem, sim.positions[0], k),
                               atol=1e-12)
    with pytest.raises(DynshapeError, match="positive"):
        plot.loci_3d(problem, sim, exaggerate=0.0)


def test_cross_section_scatters_lateral_against_normal_with_the_covariance_ellipse(seam):
    problem, _, sim = seam
    ax = plot.cross_section(problem, sim).get_axes()[0]
    (samples,) = _gid(ax, "samples")
    np.testing.assert_allclose(samples.get_xdata(), 1e3 * sim.across_lateral.ravel(), rtol=1e-12)
    np.testing.assert_allclose(samples.get_ydata(), 1e3 * sim.across_normal.ravel(), rtol=1e-12)
    (ellipse,) = _gid(ax, "ellipse")
    x = 1e3 * np.vstack([sim.across_lateral.ravel(), sim.across_normal.ravel()])
    mean = x.mean(axis=1)
    cov = (x - mean[:, None]) @ (x - mean[:, None]).T / x.shape[1]
    d = np.vstack([ellipse.get_xdata(), ellipse.get_ydata()]) - mean[:, None]
    np.testing.assert_allclose(np.einsum("ik,ij,jk->k", d, np.linalg.inv(cov), d), 1.0, rtol=1e-9)
    ax = plot.cross_section(problem, sim, at=100).get_axes()[0]
    (samples,) = _gid(ax, "samples")
    np.testing.assert_allclose(samples.get_xdata(), 1e3 * sim.across_lateral[:, 100], rtol=1e-12)
    assert f"t = {sim.t[100]:.3f} s" in ax.get_title()
    with pytest.raises(DynshapeError, match="time index"):
        plot.cross_section(problem, sim, at=sim.t.size)


def test_cross_section_rejects_a_planar_path(planar):
    problem, _, sim = planar
    with pytest.raises(DynshapeError, match="needs a 3-D path"):
        plot.cross_section(problem, sim)


def test_reports_draw_the_path_frame_figures(seam, planar, tmp_path, monkeypatch):
    drawn = {}

    def keep(fig, path):  # rendering twenty PNGs would take most of the test time
        drawn[f"{path.parent.name}/{path.name}"] = fig
        return path

    monkeypatch.setattr(report, "save_figure", keep)
    problem, result, sim = seam
    for sub in ("seam", "planar", "compare"):
        (tmp_path / sub).mkdir()
    names = {p.name for p in report.solve_report(problem, result, sim, tmp_path / "seam")}
    assert {"errors_path_frame.png", "loci_3d.png", "cross_section.png", "loci.png"} <= names
    assert "(x-y projection)" in drawn["seam/loci.png"].get_axes()[0].get_title()
    arms = _gid(drawn["seam/loci_3d.png"].get_axes()[0], "arm")  # first, middle and last of 4 knots
    for line, k in zip(arms, (0, 2, 3), strict=True):
        np.testing.assert_allclose(np.array(line.get_data_3d()).T, arm_points(problem.robot, result.knots[k].q))
    assert [ax.get_label() for ax in drawn["seam/errors_path_frame.png"].get_axes()] == ["along", "lateral", "normal"]

    problem2, result2, sim2 = planar
    names = {p.name for p in report.solve_report(problem2, result2, sim2, tmp_path / "planar")}
    assert "errors_path_frame.png" in names and not {"loci_3d.png", "cross_section.png"} & names
    assert "projection" not in drawn["planar/loci.png"].get_axes()[0].get_title()

    louder = dataclasses.replace(sim, positions=sim.desired + 3.0 * (sim.positions - sim.desired),
                                 across=3.0 * sim.across)
    comparison = ComparisonResult(problem, {"a": result, "b": result}, simulations={"a": sim, "b": louder})
    names = {p.name for p in report.compare_report(comparison, tmp_path / "compare")}
    assert {"errors_path_frame.png", "loci_3d.png", "loci.png"} <= names
    axes = drawn["compare/errors_path_frame.png"].get_axes()
    assert [ax.get_label() for ax in axes] == ["along", "along", "lateral", "lateral", "normal", "normal"]
    assert axes[0].get_title().startswith("a\nalong") and axes[1].get_title().startswith("b\nalong")
    # Each 3-D panel its own exaggeration: the louder plan's is smaller.
    k = [default_exaggeration(problem, s) for s in (sim, louder)]
    assert k[1] < k[0]
    titles = [ax.get_title() for ax in drawn["compare/loci_3d.png"].get_axes()]
    assert [f"x{f:g}\n" in t for t, f in zip(titles, k, strict=True)] == [True, True]
