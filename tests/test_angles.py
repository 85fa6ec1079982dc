"""Joint angles modulo a turn (dynshape.model.angles): the principal value, the shift into the limits."""

from __future__ import annotations

import numpy as np
import pytest

import dynshape
from dynshape.model.angles import TWO_PI, shift_into_limits, wrap_angle

from conftest import ROBOTS


@pytest.fixture(scope="module")
def ur5() -> dynshape.Robot:
    return dynshape.Robot.from_urdf(ROBOTS / "ur5.urdf", frame="tool0", task="xyz")


def test_wrap_angle_is_the_principal_value():
    rng = np.random.default_rng(0)
    a = rng.uniform(-30.0, 30.0, 10000)
    w = wrap_angle(a)
    assert np.all((w > -np.pi) & (w <= np.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-13)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-13)
    inside = a[np.abs(a) < np.pi]
    np.testing.assert_array_equal(wrap_angle(inside), inside)  # exact where nothing is to wrap
    np.testing.assert_array_equal(wrap_angle(np.array([-np.pi, np.pi, 3 * np.pi])), [np.pi, np.pi, np.pi])
    assert isinstance(wrap_angle(7.0), np.floating) and wrap_angle(7.0) == 7.0 - TWO_PI


def test_shift_into_limits_moves_whole_turns_only_where_that_fits(ur5):
    lo, hi = ur5.position_limits.T  # wide joints +-2 pi, the elbow (joint 2) +-pi
    q = np.array([7.0, -7.0, 4.0, 0.1, 13.0, -0.2])
    out = shift_into_limits(ur5, q)
    # The lowest representative above the lower limit.
    np.testing.assert_allclose(out, [7.0 - 2 * TWO_PI, -7.0 + TWO_PI, 4.0 - TWO_PI, 0.1, 13.0 - 3 * TWO_PI, -0.2])
    assert np.all((out >= lo) & (out <= hi))
    np.testing.assert_array_equal(out[[3, 5]], q[[3, 5]])  # inside already: untouched, bit for bit
    only = shift_into_limits(ur5, q, [0])
    np.testing.assert_array_equal(only[1:], q[1:])
    # A batch (S, n) is shifted row by row as one posture is; NaN stays NaN.
    Q = np.array([q, np.full(6, np.nan)])
    batch = shift_into_limits(ur5, Q)
    np.testing.assert_array_equal(batch[0], out)
    assert np.isnan(batch[1]).all()
    # Nothing fits: the angle stays (the caller's limit check rejects it).
    tight = ur5.with_limits(position=np.tile([-0.5, 0.5], (6, 1)))
    np.testing.assert_array_equal(shift_into_limits(tight, np.full(6, 3.0)), np.full(6, 3.0))
