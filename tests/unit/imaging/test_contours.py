"""Polylines by arc length (heartsteer.imaging.contours): resampling against exact answers."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.imaging.contours import arc_length, is_closed, resample_closed, resample_open, resample_polyline


def regular_polygon(m: int, r: float, centre=(40.3, -7.1)) -> np.ndarray:
    t = np.arange(m) * (2 * np.pi / m)
    return np.stack([centre[0] + r * np.cos(t), centre[1] + r * np.sin(t)], axis=1)


def square(a: float = 10.0) -> np.ndarray:
    return np.array([[0.0, 0.0], [a, 0.0], [a, a], [0.0, a]])


# ---------------------------------------------------------------- arc length


def test_arc_length_sums_the_segments_and_closes_on_request():
    ell = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    assert np.array_equal(arc_length(ell), [0.0, 5.0, 11.0])
    assert np.array_equal(arc_length(square(2.0), closed=True), [0.0, 2.0, 4.0, 6.0, 8.0])
    assert np.array_equal(arc_length(np.zeros((1, 3))), [0.0])


def test_arc_length_of_a_circle_is_its_polygon_perimeter():
    r, m = 7.5, 720
    s = arc_length(regular_polygon(m, r), closed=True)
    assert s.shape == (m + 1,)
    assert abs(s[-1] - m * 2 * r * np.sin(np.pi / m)) < 1e-10
    assert abs(s[-1] - 2 * np.pi * r) < 2 * np.pi * r * (np.pi / m) ** 2  # the polygon is inscribed


# ---------------------------------------------------------------- closed contours


@pytest.mark.parametrize("r", [0.8, 5.3, 24.2])
@pytest.mark.parametrize("n", [12, 36, 90])
def test_a_circle_resampled_to_n_points_keeps_every_kth_vertex_at_equal_spacing(r, n):
    m = 720
    poly = regular_polygon(m, r)
    perimeter = m * 2 * r * np.sin(np.pi / m)
    out = resample_closed(poly, perimeter / n)
    assert out.shape == (n, 2)
    # the points at arc lengths k L / n of a 720-gon are its vertices 0, 720/n, ...
    np.testing.assert_allclose(out, poly[:: m // n], rtol=0, atol=1e-12)
    steps = np.linalg.norm(np.diff(np.vstack([out, out[:1]]), axis=0), axis=1)
    np.testing.assert_allclose(steps, 2 * r * np.sin(np.pi / n), rtol=0, atol=1e-12)
    # and along the arc (the polygon) they lie L / n apart
    assert np.ptp(steps) < 1e-12


def test_closed_resampling_walks_round_a_square_from_its_first_point():
    out = resample_closed(square(10.0), 1.0)
    k = np.arange(10.0)
    expected = np.vstack([np.c_[k, 0 * k], np.c_[10 + 0 * k, k], np.c_[10 - k, 10 + 0 * k], np.c_[0 * k, 10 - k]])
    assert out.shape == (40, 2)
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert np.array_equal(out[0], [0.0, 0.0])


def test_closed_resampling_takes_n_round_length_over_spacing_at_least_three():
    sq = square(10.0)  # L = 40
    assert len(resample_closed(sq, 3.0)) == 13  # round(13.33)
    assert len(resample_closed(sq, 3.2)) == 12  # round(12.5), half to even
    assert len(resample_closed(sq, 100.0)) == 3
    three_d = np.c_[sq, np.full(4, 2.5)]
    out = resample_closed(three_d, 1.0)
    assert out.shape == (40, 3) and np.all(out[:, 2] == 2.5)


def test_product_first_places_the_points_at_k_l_over_n_to_the_bit():
    # a closed "polygon" there and back along x: on the way out, x is the arc length itself
    half = 5.15
    poly = np.array([[0.0, 0.0], [half, 0.0]])
    total = 2 * half
    n = int(round(total / 0.1))
    out_default = resample_closed(poly, 0.1)
    out_product = resample_closed(poly, 0.1, product_first=True)
    way_out = np.arange(n) * (total / n) < half
    assert np.array_equal(out_default[way_out, 0], (np.arange(n) * (total / n))[way_out])
    assert np.array_equal(out_product[way_out, 0], (np.arange(n) * total / n)[way_out])
    assert not np.array_equal(out_default, out_product)  # the two orders differ in the last bit
    np.testing.assert_allclose(out_default, out_product, rtol=0, atol=1e-14)


# ---------------------------------------------------------------- open polylines


def test_open_resampling_keeps_the_end_points_and_spaces_the_others_equally():
    ell = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    out = resample_open(ell, 1.0)
    k = np.arange(11.0)
    expected = np.vstack([np.c_[k, 0 * k], np.c_[10 + 0 * k[1:], k[1:]]])
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert np.array_equal(out[0], ell[0]) and np.array_equal(out[-1], ell[-1])
    # 20 / 3 = 6.67 steps: 7 of 20 / 7
    out = resample_open(ell, 3.0)
    assert len(out) == 8 and np.array_equal(out[[0, -1]], ell[[0, -1]])
    t = np.arange(8) * (20.0 / 7)  # arc length of each point: on the first leg (t, 0), then (10, t - 10)
    expected = np.where(t[:, None] < 10, np.c_[t, 0 * t], np.c_[10 + 0 * t, t - 10])
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
    assert len(resample_open(ell, 100.0)) == 2


def test_resample_polyline_steps_at_most_step_where_resample_open_rounds():
    line = np.array([[0.0, 0.0], [20.0, 0.0]])
    # 20 / 6 = 3.33: resample_open takes 3 steps of 6.67, resample_polyline 4 of 5
    np.testing.assert_allclose(resample_open(line, 6.0)[:, 0], [0.0, 20 / 3, 40 / 3, 20.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(resample_polyline(line, 6.0)[:, 0], [0.0, 5.0, 10.0, 15.0, 20.0], rtol=0, atol=1e-12)
    ell = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    r = resample_polyline(ell, 1.0)
    assert len(r) == 21 and np.array_equal(r[[0, -1]], ell[[0, -1]])


def test_resample_polyline_goes_round_a_closed_one_without_repeating_its_start():
    sq = np.vstack([square(10.0), [[0.0, 0.0]]])
    assert is_closed(sq)
    out = resample_polyline(sq, 1.0)
    assert out.shape == (40, 2) and not is_closed(out)
    np.testing.assert_allclose(out, resample_closed(square(10.0), 1.0), rtol=0, atol=1e-12)
    # 40 / 3 = 13.3: 14 steps of 2.86, the 15th point (the start again) left off
    assert len(resample_polyline(sq, 3.0)) == 14


def test_is_closed_needs_four_points_and_an_exact_repeat():
    sq = square()
    assert is_closed(np.vstack([sq, sq[:1]]))
    assert not is_closed(sq)
    assert not is_closed(np.vstack([sq, sq[:1] + 1e-12]))
    assert not is_closed(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]))  # a segment there and back


# ---------------------------------------------------------------- degenerate input


@pytest.mark.parametrize("resample", [resample_closed, resample_open, resample_polyline])
def test_too_short_or_zero_length_polylines_come_back_as_copies(resample):
    one = np.array([[1.0, 2.0]])
    out = resample(one, 1.0)
    assert np.array_equal(out, one) and out is not one
    out[0, 0] = 9.0
    assert one[0, 0] == 1.0
    assert resample(np.zeros((0, 2)), 1.0).shape == (0, 2)
    same = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]])
    assert np.array_equal(resample(same, 1.0), same[:1])


def test_segment_exports_the_same_resamplers():
    from heartsteer.imaging import segment

    assert segment.resample_closed is resample_closed and segment.resample_open is resample_open
