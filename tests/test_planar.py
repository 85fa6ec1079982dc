"""Planar 3R arms (dynshape.model.planar): closed-form IK along the self-motion."""

from __future__ import annotations

import numpy as np

from dynshape.model.planar import planar_geometry, planar_ik

from conftest import PAPER_POSTURE_A, PAPER_POSTURE_B


def test_planar_ik_reproduces_the_paper_postures(paper_robot):
    geom = planar_geometry(paper_robot)
    np.testing.assert_allclose(geom.lengths, 0.2, atol=1e-12)
    for q in (PAPER_POSTURE_A, PAPER_POSTURE_B):
        p = paper_robot.position(q)
        psi = np.sum(q)  # all axes along +z, links along x at q = 0: tool-link angle = q1 + q2 + q3
        back = planar_ik(geom, p, np.array([psi]), int(np.sign(q[1])))
        np.testing.assert_allclose(back[0], q, atol=1e-10)
        other = planar_ik(geom, p, np.array([psi]), -int(np.sign(q[1])))
        np.testing.assert_allclose(paper_robot.position(other[0]), p, atol=1e-12)


def test_planar_ik_angles_are_principal_values(paper_robot):
    """Every joint angle of the closed form in (-pi, pi]; a point out of reach gives NaN rows."""
    geom = planar_geometry(paper_robot)
    psi = np.linspace(-np.pi, np.pi, 41)
    for branch in (1, -1):
        q = planar_ik(geom, np.array([0.15, 0.45]), psi, branch)
        q = q[~np.isnan(q[:, 0])]  # tool-link angles whose wrist point is out of reach
        assert len(q) >= 10
        assert np.all((q > -np.pi) & (q <= np.pi))
        np.testing.assert_allclose([paper_robot.position(x) for x in q], np.tile([0.15, 0.45], (len(q), 1)),
                                   atol=1e-12)
    assert np.isnan(planar_ik(geom, np.array([0.7, 0.0]), psi, 1)).all()
