"""The epicardium's refinement onto the wall's outer edge, bright outside (fat, the RV's
blood) or dark (lung): the edge's middle is found whichever way it steps. And the wall
thickness the epicardium's first prior expects, from the image's own edges."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import erf

from heartsteer.imaging.segment import lv as segment_lv
from heartsteer.imaging.segment.lv import own_wall_thickness, refine_falling_edge, refine_rising_edge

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


# ---------------------------------------------------------------- the wall the image shows

def _rays(n: int, segments: list[tuple[float, float]], blur: float = 0.8) -> np.ndarray:
    """``n`` identical rays: blood (100) to 10 px, then each (radius, level) step in turn."""
    def step(r0, lo, hi):
        return lo + (hi - lo) * 0.5 * (1 + erf((RADII - r0) / (np.sqrt(2) * blur)))
    p, level = np.full(RADII.shape, 100.0), 100.0
    for r0, value in [(10.0, 30.0)] + segments:
        p += step(r0, 0.0, value - level)
        level = value
    return np.tile(p, (n, 1)).astype(np.float32)


KW = dict(blood=100.0, myo=30.0, threshold=65.0, min_thickness=2.0, max_thickness=20.0, prior_weight=0.3,
          smooth_weight=0.3, falling_edge_weight=0.5, passed_edge_weight=0.5)


def _own(prof, default=5.0):
    return own_wall_thickness(prof, RADII, np.full(len(prof), 10.0), default, 6.0, KW)


def test_a_wall_far_thicker_than_expected_sets_the_prior():
    # a 12 px wall against a default of 5: the image's own thickness
    assert _own(_rays(24, [(22.0, 90.0)])) == pytest.approx(12.0, abs=0.5)


def test_a_wall_near_the_default_leaves_the_prior_alone():
    # 7 px: within half the prior's scale (3 px) of the default, where an edge wins anyway
    assert _own(_rays(24, [(17.0, 90.0)])) == 5.0


def test_an_edge_beyond_a_darker_band_is_not_the_wall(monkeypatch):
    # the wall ends at 14 px against the lung (5), a bright chest wall rises at 24 px: the nearly
    # flat prior's path takes the chest wall's rise (14 px out), which lies beyond the lung's
    # dark band and so is no wall thickness; the prior stays at the default
    prof = _rays(24, [(14.0, 5.0), (24.0, 90.0)])
    assert _own(prof) == 5.0
    monkeypatch.setattr(segment_lv, "OWN_WALL_DARKER", np.inf)  # without the band's check
    assert _own(prof) == pytest.approx(14.0, abs=0.5)


def test_the_blood_falling_into_the_wall_is_no_lung_edge():
    """A 9 px wall against the lung, darker than the wall by a quarter of the blood's contrast,
    the cavity's edge blurred (σ 1.2 px; pop014's apical slice, 10-90 % over 2.6 px, is about
    1): the blood's fall reaches on past the pool's edge, and taken for the wall's outer edge
    left the prior at the default (on pop014's apical slice, from its DICOM files, a 13 mm wall
    then came out at the thinnest allowed). A fall counts only a pixel past the wall's dark foot."""
    def step(r0, lo, hi, blur):
        return lo + (hi - lo) * 0.5 * (1 + erf((RADII - r0) / (np.sqrt(2) * blur)))
    ray = step(10.0, 100.0, 30.0, 1.2) + step(19.0, 0.0, -18.0, 0.8)
    assert _own(np.tile(ray, (24, 1)).astype(np.float32)) == pytest.approx(9.0, abs=0.5)


@pytest.mark.parametrize("offset", np.linspace(0.0, 0.45, 10))
def test_the_endocardial_envelope_is_not_rounded_out_to_the_next_radial_sample(offset):
    """The quantile envelope (inside costs 0.9, outside 0.1) of a target between two radial samples
    sits on the target, not on the outer sample: on the profile's own 0.5 px grid it was rounded
    out nearly always (by up to a whole step), which put the LV endocardium outside the truth."""
    from heartsteer.imaging.segment.lv import envelope_dp

    radii = np.arange(0.0, 40.0, 0.5)
    angles = np.linspace(0.0, 2 * np.pi, 96, endpoint=False)
    target = 12.0 + offset + 0.3 * np.cos(3 * angles)  # a smooth, slightly lobed cavity
    env = envelope_dp(target, radii, quantile=0.9, smoothness=1.0, max_step_px=1.0,
                      lower=target - 3.0, upper=target + 3.0)
    assert np.max(np.abs(env - target)) <= 0.1  # px: a fifth of the profile's radial step


def test_the_edge_width_is_the_blur_of_the_clean_edges_not_the_trabeculae():
    """A wall whose rays partly cross trabeculae (a grey ramp before the step) still has the
    image's blur on its clean rays: the width is theirs (the lower quartile), where a median
    over the rays took in the trabeculae and moved the endocardium too far into the blood."""
    from heartsteer.imaging.segment.lv import edge_width, outermost_bright

    blur, n = 0.8, 40
    clean = 100.0 + (30.0 - 100.0) * 0.5 * (1 + erf((RADII - 10.0) / (np.sqrt(2) * blur)))
    ramp = np.where((RADII > 7.5) & (RADII < 10.0), -12.0 * (RADII - 7.5), 0.0)  # trabeculae: greyer blood
    prof = np.vstack([clean] * (n // 3) + [np.maximum(clean + ramp, 30.0)] * (n - n // 3)).astype(np.float32)
    low, high = 30.0 + 0.2 * 70.0, 30.0 + 0.8 * 70.0
    foot = outermost_bright(prof, RADII, np.full(n, 5.0), np.full(n, 15.0), low)
    expected = 2 * 0.8416 * blur  # a Gaussian step's 20-80 % width
    assert edge_width(prof, RADII, foot, high) == pytest.approx(expected, abs=0.1)
    assert edge_width(prof, RADII, foot, high, quantile=0.5) > expected + 0.3  # the median takes in the ramp
