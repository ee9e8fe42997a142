"""Metrics of controlled runs, on analytic cases."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control.metrics import (
    effort_metrics,
    locality_metrics,
    minimum_jerk_rms,
    pattern_metrics,
    sampled_jerk_ratio,
    target_metrics,
)

from ._models import small_sheet


def test_target_and_effort_metrics():
    m = target_metrics([0.1, 0.7, 0.3], [True, False, True])
    assert m == {"count": 3, "reached_fraction": pytest.approx(2 / 3), "error_mm_median": 0.3,
                 "error_mm_max": 0.7}
    f = np.zeros((4, 2, 3))
    f[1, 0] = [3.0, 4.0, 0.0]
    f[2, 1] = [0.0, 0.0, 2.0]
    assert effort_metrics(f, 0.5) == {"sum_u2_h": pytest.approx((25 + 4) * 0.5), "max_u": 5.0}


def test_pattern_of_a_scaled_copy_of_the_pilot():
    h = 1e-3
    t = np.arange(201) * h
    pilot = np.zeros((201, 1, 3))
    pilot[:, 0, 0] = np.sin(7 * t)            # jerk -343 cos(7t)
    pilot[:, 0, 1] = t ** 3                   # jerk 6
    ctrl = 1.5 * pilot
    m = pattern_metrics(ctrl, pilot, h, [0], [[0, 200]])
    assert m["step_length_correlation"] == pytest.approx(1.0, abs=1e-12)
    assert m["jerk_ratio"] == pytest.approx(1.5, rel=1e-6)


def test_sampled_jerk_ratio_at_the_pilots_output_samples():
    # The pilot every 10 ms; the controlled run every 1 ms, so it holds those times too.
    tp = np.arange(81) * 0.01
    tc = np.arange(801) * 0.001
    def motion(t):
        q = np.zeros((len(t), 2, 3))
        q[:, 0, 0] = np.sin(7 * t)
        q[:, 1, 2] = t ** 3 + 0.2 * np.cos(3 * t)
        return q
    pilot = motion(tp)
    m = sampled_jerk_ratio(tc, 1.5 * motion(tc), tp, pilot, [0, 1])
    assert m["median"] == pytest.approx(1.5, rel=1e-9) and m["max"] == pytest.approx(1.5, rel=1e-9)
    assert m["nodes"] == 2 and m["dt"] == pytest.approx(0.01)
    # a kink (a 0.5 mm/s velocity step at 0.4 s) in node 0 alone: three third differences
    # of 5000 mm/s³ against the pilot's RMS 243 raise its ratio to 3.6; node 1's stays 1
    kinked = motion(tc)
    kinked[:, 0, 1] += 0.5 * np.maximum(tc - 0.4, 0.0)
    m = sampled_jerk_ratio(tc, kinked, tp, pilot, [0, 1])
    assert 3.0 < m["max"] < 4.0 and m["median"] == pytest.approx((m["max"] + 1.0) / 2, rel=1e-9)
    assert sampled_jerk_ratio(tc, kinked, tp, pilot, [1])["max"] == pytest.approx(1.0, rel=1e-9)
    # not measurable: a pilot time the controlled run lacks, a non-uniform pilot, too few samples
    assert sampled_jerk_ratio(tc[tc != 0.5], motion(tc[tc != 0.5]), tp, pilot, [0]) is None
    assert sampled_jerk_ratio(tc, motion(tc), np.r_[tp[:40], tp[41:]], np.delete(pilot, 40, axis=0), [0]) is None
    assert sampled_jerk_ratio(tc, motion(tc), tp[:3], pilot[:3], [0]) is None


def test_minimum_jerk_of_a_rest_to_rest_move():
    # q = d (10 s^3 - 15 s^4 + 6 s^5): RMS jerk sqrt(720) d / T^3.
    d, T = np.array([2.0, 0.0, 0.0]), 0.5
    z = np.zeros(3)
    assert minimum_jerk_rms(z, d, z, z, z, z, T) == pytest.approx(np.sqrt(720) * 2.0 / T ** 3, rel=1e-12)


def test_minimum_jerk_with_moving_ends_against_quadrature():
    # The quintic through the end states, its jerk from the sampled path by finite
    # differences and the RMS by the trapezoid rule on a fine grid.
    rng = np.random.default_rng(3)
    q0, q1, v0, v1, a0, a1 = rng.normal(size=(6, 3)) * [[1], [1], [5], [5], [40], [40]]
    T = 0.3
    M = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, T, T ** 2, T ** 3, T ** 4, T ** 5], [0, 1, 2 * T, 3 * T ** 2, 4 * T ** 3, 5 * T ** 4],
                  [0, 0, 2, 6 * T, 12 * T ** 2, 20 * T ** 3]])
    c = np.linalg.solve(M, np.stack([q0, v0, a0, q1, v1, a1]))
    t = np.linspace(0.0, T, 20001)
    jerk = 6 * c[3] + 24 * c[4] * t[:, None] + 60 * c[5] * t[:, None] ** 2
    sq = np.sum(jerk ** 2, axis=1)
    rms = np.sqrt(np.sum((sq[1:] + sq[:-1]) / 2 * np.diff(t)) / T)
    assert minimum_jerk_rms(q0, q1, v0, v1, a0, a1, T) == pytest.approx(rms, rel=1e-7)


def test_locality_bins_by_geodesic_distance():
    model = small_sheet(beat=False)
    q0 = model.rest_points
    q = q0.copy()
    q[12] += [0.0, 0.0, 1.0]
    q[24] += [0.0, 0.0, 0.1]
    loc = locality_metrics(model, q, q0, [12], 5.0, bins=(0, 1, 2, np.inf),
                           before_q=q0[None], before_pilot_q=q0[None])
    assert loc["distance_radii"][12] == 0.0
    assert loc["distance_radii"][24] == pytest.approx(2 * np.sqrt(2))
    assert [b["max_deviation_mm"] for b in loc["bins"]] == pytest.approx([1.0, 0.0, 0.1])
    assert loc["outside_windows_max_mm"] == 0.0
