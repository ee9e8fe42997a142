"""Phase alignment of image frames with the pilot's beat by LV cavity area landmarks."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from heartsteer.dynamics.heartbeat import Activation
from heartsteer.registration import (
    PilotSampler,
    build_image_targets,
    contour_surfaces,
    phase_alignment,
    register_options,
    simulation_times,
)
from heartsteer.registration.phase import image_area_curve, phase_landmarks

from ._phantoms import fitted, load_phantom

LEVELS = (0.3, 0.6, 0.85)
PERIOD = 0.8


def _beat_landmarks(beat: Activation, levels=LEVELS) -> np.ndarray:
    """Where ``n = 1 - a(t)`` falls through and rises back through each level, and its minimum."""
    s, r = beat.systole, beat.relaxation
    down = [2 * s / np.pi * np.arcsin(np.sqrt(1 - L)) for L in levels]
    up = [s + (r - s) * 2 / np.pi * np.arccos(np.sqrt(1 - L)) for L in levels]
    return np.r_[sorted(down), s, sorted(up)] * beat.period


def test_landmarks_of_an_analytic_beat():
    beat = Activation(period=PERIOD, systole=0.35, relaxation=0.6)
    t = np.linspace(0.0, PERIOD, 161)
    area = 1000.0 * (1.0 - 0.45 * np.array([beat(x) for x in t]))
    lm = phase_landmarks(t, area, LEVELS)
    got = np.r_[np.sort(lm["down"]), lm["min"], np.sort(lm["up"])]
    np.testing.assert_allclose(got, _beat_landmarks(beat), atol=1.5e-3)
    # a heart that refills only half way within the cycle: no crossing of 0.6 on the way up
    half = area.copy()
    after = t > beat.systole * PERIOD
    half[after] = area.min() + 0.5 * (area[after] - area.min())
    lm = phase_landmarks(t, half, [0.4, 0.6])
    assert np.isfinite(lm["up"][0]) and np.isnan(lm["up"][1]) and np.all(np.isfinite(lm["down"]))


def _squeezing_pilot(mesh, contours, beat: Activation, drop: float = 0.45):
    """The fitted mesh squeezed across the slice normal so that any slice's cut area is
    ``(1 - drop a(t))`` times its end-diastolic one: its LV area curve is known exactly."""
    normal = np.mean([contours.planes[s].normal for s in contours.slices("SAX")], axis=0)
    normal /= np.linalg.norm(normal)
    X = mesh.points
    c = X.mean(axis=0)
    along = ((X - c) @ normal)[:, None] * normal
    t = np.linspace(0.0, PERIOD, 81)
    rho = np.sqrt(1.0 - drop * np.array([beat(x) for x in t]))
    q = c + along[None] + rho[:, None, None] * (X - c - along)[None]
    return PilotSampler(t, q)


@pytest.fixture(scope="module")
def phantom02():
    contours, truth = load_phantom("phantom02")
    mesh = fitted("phantom02").mesh
    lin = simulation_times(period=PERIOD, frame_times=truth["frame_times_s"])
    return contours, mesh, lin


def test_aligned_frames_see_the_pilot_at_the_same_point_of_its_beat(phantom02):
    """phantom02 contracts on its own schedule (end-systole at 0.38 of the cycle); the pilot
    here peaks at 0.30 and relaxes by 0.50. Aligned, the pilot's normalized LV area at each
    frame's time matches the images' at that frame to within 0.2 (linear: off by up to 0.68),
    and the pilot's landmarks are where its beat puts them."""
    contours, mesh, lin = phantom02
    beat = Activation(period=PERIOD, systole=0.30, relaxation=0.50)
    pilot = _squeezing_pilot(mesh, contours, beat)
    al = phase_alignment(contours, pilot, contour_surfaces(mesh)["lv_endo"], lin, period=PERIOD, levels=LEVELS)
    assert al.method == "lv_area" and al.reason == "" and len(al.slices) >= 2
    np.testing.assert_allclose(al.pilot_landmarks, _beat_landmarks(beat), atol=4e-3)
    assert al.times[0] == 0.0 and np.all(np.diff(al.times) > 0) and al.times[-1] < PERIOD
    image = image_area_curve(contours, al.slices)
    n_image = (image - image.min()) / (image[0] - image.min())
    n_pilot = lambda t: np.array([beat(x) for x in t])  # noqa: E731  (1 - n of the pilot)
    aligned = np.abs(n_image - (1.0 - n_pilot(al.times)))
    linear = np.abs(n_image - (1.0 - n_pilot(lin)))
    # measured: aligned 0.14 at most (between the landmarks, where the phantom's relaxation is
    # not the pilot's cos² shape), 0.047 on average; linear 0.68 and 0.21
    assert aligned.max() < 0.2, aligned.round(3)
    assert linear.max() > 0.5 and aligned.mean() < 0.3 * linear.mean()
    # a pilot stored up to 0.78 s only (an output interval that does not divide the period)
    short = PilotSampler(pilot.time[:-1], pilot.positions[:-1])
    cut = phase_alignment(contours, short, contour_surfaces(mesh)["lv_endo"], lin, period=PERIOD, levels=LEVELS)
    assert cut.method == "lv_area"
    np.testing.assert_allclose(cut.pilot_landmarks, al.pilot_landmarks, atol=4e-3)
    summary = al.summary()
    assert summary["method"] == "lv_area" and summary["largest_shift_s"] > 0.02
    assert summary["area_ratio_es"]["pilot"] == pytest.approx(0.55, abs=0.01)


def test_alignment_falls_back_to_the_linear_map_and_says_why(phantom02):
    contours, mesh, lin = phantom02
    lv_endo = contour_surfaces(mesh)["lv_endo"]
    still = PilotSampler(np.array([0.0, PERIOD]), np.stack([mesh.points, mesh.points]))
    al = phase_alignment(contours, still, lv_endo, lin, period=PERIOD)
    assert al.method == "linear" and "pilot's LV cavity area shrinks by 0%" in al.reason
    np.testing.assert_array_equal(al.times, lin)
    beat = Activation(period=PERIOD, systole=0.30, relaxation=0.50)
    pilot = _squeezing_pilot(mesh, contours, beat)
    # one short-axis slice with an LV endocardium: nothing to sum over
    assert len(al.slices) >= 2
    keep = al.slices[0]
    one = replace(contours, arcs={k: v for k, v in contours.arcs.items() if k[2] != "lv_endo" or k[1] == keep})
    al = phase_alignment(one, pilot, lv_endo, lin, period=PERIOD)
    assert al.method == "linear" and al.reason.startswith("1 short-axis slice(s)")
    # through build_image_targets: the option, and the summary it leaves
    targets = build_image_targets(pilot, contour_surfaces(mesh), contours, period=PERIOD,
                            frame_times=np.asarray(lin) / PERIOD * 0.8, measure=False,
                            options=register_options({"phase_alignment": "linear"}))
    np.testing.assert_allclose(targets.frame_times, lin)
    assert targets.summary()["phase_alignment"]["method"] == "linear"
    aligned = build_image_targets(pilot, contour_surfaces(mesh), contours, period=PERIOD,
                            frame_times=np.asarray(lin) / PERIOD * 0.8, measure=False)
    assert aligned.summary()["phase_alignment"]["method"] == "lv_area"
    assert np.abs(aligned.frame_times - lin).max() > 0.02
    # every row's time is its frame's aligned time
    np.testing.assert_allclose(aligned.time, aligned.frame_times[aligned.frame])


def test_a_pilot_that_relaxes_at_once_does_not_squeeze_the_frames_together(phantom02):
    """A pilot relaxing within 8 ms matched level by level to a patient relaxing over 150 ms
    would put the frames of early diastole a fraction of a millisecond apart, shorter than a
    time step (control then finds one node's windows inside another's). Landmarks that would
    warp time by a slope below MIN_WARP_SLOPE (or above its inverse) are dropped."""
    from heartsteer.registration.phase import MIN_WARP_SLOPE

    contours, mesh, lin = phantom02
    beat = Activation(period=PERIOD, systole=0.30, relaxation=0.31)
    pilot = _squeezing_pilot(mesh, contours, beat)
    al = phase_alignment(contours, pilot, contour_surfaces(mesh)["lv_endo"], lin, period=PERIOD, levels=LEVELS)
    kx = np.r_[0.0, al.image_landmarks, PERIOD]
    ky = np.r_[0.0, al.pilot_landmarks, PERIOD]
    slope = np.diff(ky) / np.diff(kx)
    assert MIN_WARP_SLOPE >= 0.1
    assert np.all(slope >= MIN_WARP_SLOPE) and np.all(slope <= 1 / MIN_WARP_SLOPE), slope
    # measured: 1.0 ms apart at the closest with every landmark matched, 4.3 ms with the guard
    assert np.diff(al.times).min() > 4e-3
    # the contraction and end-systole are still matched; a relaxation level went
    assert al.method == "lv_area" and len(al.pilot_landmarks) < 2 * len(LEVELS) + 1
    assert al.pilot_landmarks[len(LEVELS)] == pytest.approx(0.30 * PERIOD, abs=4e-3)
