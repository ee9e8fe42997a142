"""The epicardium's refinement onto the wall's outer edge, bright outside (fat, the RV's
blood) or dark (lung): the edge's middle is found whichever way it steps."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from heartsteer.imaging._segment_lv import refine_falling_edge, refine_rising_edge

RADII = np.arange(0.0, 40.0, 0.25)  # px


def _profiles(edge: float, wall: float, outside: float, blur: float = 0.6) -> np.ndarray:
    """Two rays: blood (100) to a wall (``wall``) at 10 px, then ``outside`` beyond ``edge`` px,
    each step blurred by a Gaussian of σ ``blur`` px (the window, 2 px either side, then spans the
    whole step: a wider blur biases the crossing toward the first guess, rising or falling)."""
    def step(r0, lo, hi):
        return lo + (hi - lo) * 0.5 * (1 + erf((RADII - r0) / (np.sqrt(2) * blur)))
    p = step(10.0, 100.0, wall) + step(edge, 0.0, outside - wall)
    return np.vstack([p, p]).astype(np.float32)


LOWER = np.array([14.0, 14.0])


def _falling(prof, start, lower=LOWER, **kw):
    return refine_falling_edge(prof, RADII, start, lower=lower, level=0.5, min_drop=10.0, window=2.0, **kw)


def test_the_outer_edge_is_placed_at_its_middle_either_way():
    start = np.array([19.4, 21.1])  # the first guess, within the window either side
    bright = refine_rising_edge(_profiles(edge=20.3, wall=30.0, outside=80.0), RADII, start, level=0.5,
                                min_rise=15.0, window=2.0)
    np.testing.assert_allclose(bright, 20.3, atol=0.05)
    np.testing.assert_allclose(_falling(_profiles(edge=20.3, wall=30.0, outside=5.0), start), 20.3, atol=0.05)


def test_each_refinement_leaves_the_other_kind_of_edge_alone():
    start = np.array([19.4, 21.1])
    dark = refine_rising_edge(_profiles(edge=20.3, wall=30.0, outside=5.0), RADII, start, level=0.5,
                              min_rise=15.0, window=2.0)
    np.testing.assert_array_equal(dark, start)
    np.testing.assert_array_equal(_falling(_profiles(edge=20.3, wall=30.0, outside=80.0), start), start)
    # and only the rays asked for move
    got = _falling(_profiles(edge=20.3, wall=30.0, outside=5.0), start, rays=np.array([True, False]))
    assert got[0] == pytest.approx(20.3, abs=0.05) and got[1] == start[1]


def test_the_fall_is_not_taken_from_the_blood_inside_the_wall():
    # a thin wall (3 px): the window reaches back into the blood, the lower bound keeps it out
    prof = _profiles(edge=13.0, wall=30.0, outside=5.0)
    start = np.array([12.5, 13.4])
    np.testing.assert_allclose(_falling(prof, start, lower=np.array([11.5, 11.5])), 13.0, atol=0.1)


def test_too_small_a_fall_is_not_an_edge():
    prof = _profiles(edge=20.3, wall=30.0, outside=24.0)  # a fall of 6 (liver against myocardium)
    start = np.array([19.4, 21.1])
    np.testing.assert_array_equal(_falling(prof, start), start)
