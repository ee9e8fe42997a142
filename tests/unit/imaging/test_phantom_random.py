"""The phantom population: deterministic draws within the issue's ranges, and the acquisition
features they need (two-frame studies, steep tilts, roll, breath-hold offsets, missing apex / base);
the default and variant presets unchanged."""

from __future__ import annotations

import hashlib
import math
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heartsteer.imaging.phantom import (
    PRESETS,
    _Heart,
    anatomical_contours,
    ed_es_times,
    make_phantom,
    phantom_indices,
    phantom_phase,
    phantom_volumes,
    slice_normal,
)
from heartsteer.imaging.phantom_random import RANGES, _extent, random_case

LABEL_VENTRICLES = (1, 2, 3)


def _within(value: float, key: str, tol: float = 1e-6) -> bool:
    lo, hi = RANGES[key]
    return lo - tol <= value <= hi + tol


def _check_case(case) -> None:
    an, acq, draw = case.anatomy, case.acquisition, case.draw
    assert _within(draw["true_lv_edv_ml"], "lv_edv_ml") and _within(draw["true_lv_ef"], "lv_ef")
    assert _within(an.lv_wall, "lv_wall_mm") and _within(draw["rv_to_lv_edv"], "rv_to_lv_edv")
    assert _within(draw["true_rv_ef"], "rv_ef") and _within(60 / an.period, "heart_rate_bpm")
    assert _within(acq["plane_tilt"], "plane_tilt_deg") and 0 <= acq["roll"] < 360
    assert _within(acq["n_slices"], "n_slices") and _within(acq["pixel_spacing"], "pixel_spacing_mm")
    assert _within(acq["slice_thickness"] + acq["slice_gap"], "slice_spacing_mm")
    assert _within(acq["slice_gap"], "slice_gap_mm") and acq["slice_thickness"] >= 5.0
    assert acq["matrix"][0] == acq["matrix"][1] <= 256
    assert _within(acq["noise"], "noise") and _within(acq["bias"], "bias")
    if "frame_times" in acq:
        assert draw["frames"] == 2 and acq["frame_times"] == pytest.approx(ed_es_times(an).tolist(), abs=0)
    else:
        assert _within(acq["n_frames"], "n_frames") and draw["frames"] == acq["n_frames"]
    if acq["breath_hold_offsets"] is not None:
        off = np.asarray(acq["breath_hold_offsets"])
        assert off.shape == (acq["n_slices"], 2) and np.hypot(*off.T).max() <= 3.0 + 1e-9
    assert draw["coverage"] in ("full", "missing_apex", "missing_base")
    if draw["coverage"] == "missing_apex":
        assert draw["apex_missed_mm"] >= 10.0
    if draw["coverage"] == "missing_base":
        assert draw["base_missed_mm"] >= 14.0
    # the recorded truths are those phantom_volumes gives for the anatomy
    ed, es = phantom_volumes(an, ed_es_times(an))["lv_cavity_ml"]
    assert draw["true_lv_edv_ml"] == pytest.approx(ed, abs=1e-3)
    assert 1 - es / ed == pytest.approx(draw["true_lv_ef"], abs=1e-3)


def test_a_seed_gives_one_case():
    a, b, c = random_case(21), random_case(21), random_case(22)
    assert a.record() == b.record()
    assert a.record() != c.record()
    assert a.anatomy.name == "random-21"


@pytest.fixture(scope="module")
def population():
    return [random_case(s) for s in range(1, 201)]


@pytest.mark.slow
def test_seeds_1_to_200_stay_in_range_and_span_it(population):
    cases = population
    for case in cases:
        _check_case(case)
    draws = [c.draw for c in cases]
    counts = Counter(d["coverage"] for d in draws)
    # every kind of stack, study and RV is drawn, and the ranges are spanned, not bunched
    assert counts["full"] > 80 and counts["missing_apex"] > 20 and counts["missing_base"] > 20
    assert 20 <= sum(d["frames"] == 2 for d in draws) <= 60
    assert {d["rv_size"] for d in draws} == {"small", "normal", "dilated"}
    assert 30 <= sum(d["breath_hold_max_mm"] == 0 for d in draws) <= 90
    edv = [d["true_lv_edv_ml"] for d in draws]
    ef = [d["true_lv_ef"] for d in draws]
    tilt = [c.acquisition["plane_tilt"] for c in cases]
    wall = [c.anatomy.lv_wall for c in cases]
    assert min(edv) < 90 and max(edv) > 240 and min(ef) < 0.25 and max(ef) > 0.70
    assert min(tilt) < 3 and max(tilt) > 47 and min(wall) < 7 and max(wall) > 15
    assert sum(t > 30 for t in tilt) > 50


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(min_value=0, max_value=2**40))
def test_any_seed_draws_a_valid_case(seed):
    _check_case(random_case(seed))


@pytest.mark.parametrize("bad", [-1, 1.5, "3", True])
def test_bad_seed(bad):
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        random_case(bad)


def test_untilted_extent_is_apex_to_base():
    an = PRESETS["default"]
    heart = _Heart.build(an)
    lo, hi, _ = _extent(heart, slice_normal(0.0), np.array([12.0, 0.0, heart.L / 2]))
    assert lo == pytest.approx(0.0, abs=1e-9)  # the epicardial apex
    assert hi == pytest.approx(heart.L, abs=1e-9)  # the base plane


def _small(case, size: int = 64, **changes):
    """make_phantom of a drawn case on a coarse grid of the same field of view, ED and ES only."""
    acq = dict(case.acquisition)
    fov = acq["matrix"][0] * acq["pixel_spacing"]
    acq.update(matrix=(size, size), pixel_spacing=fov / size, frame_times=ed_es_times(case.anatomy).tolist())
    acq.pop("n_frames", None)
    acq.update(changes)
    return make_phantom(case.anatomy, **acq, seed=case.seed)


def _first(population, test):
    return next(c for c in population if test(c))


def test_two_frame_study_has_its_real_times(population, monkeypatch):
    case = _first(population, lambda c: c.draw["frames"] == 2)
    stack, labels, contours = _small(case)
    an = case.anatomy
    t_es = an.systole_fraction * an.period
    np.testing.assert_array_equal(stack.slices[0].frame_times, [0.0, t_es])  # not [0, period / 2]
    assert stack.n_frames == 2 and stack.ed_frame == 0 and stack.es_frame == 1
    truth = stack.extra["truth"]
    assert truth["frame_times_s"] == [0.0, t_es]
    assert truth["phase"] == pytest.approx([0.0, 1.0], abs=1e-12)
    assert truth["lv_ejection_fraction"] == pytest.approx(an.ejection_fraction, abs=1e-9)
    assert {c.frame for c in contours} == {0, 1} and labels.shape[1] == 2
    # the volume indices are what this checks: the RV wall's mass and the wall thickness, slow to
    # integrate, are left out
    monkeypatch.setattr("heartsteer.imaging.phantom._rv_wall_ml", lambda shape: 0.0)
    monkeypatch.setattr("heartsteer.imaging.phantom._distance_to_spheroid",
                        lambda points, ell, z_top: np.ones(len(points)))
    idx = phantom_indices(an, frame_times=[0.0, t_es])
    assert idx["lv"]["ef_percent"] == pytest.approx(100 * an.ejection_fraction, abs=1e-6)
    assert idx["lv"]["peak_ejection_ml_s"] is None  # two frames give no rate
    # evenly spaced frames snap end-systole onto a frame instead
    assert phantom_phase(an, t_es) == pytest.approx(1.0, abs=1e-12)


def test_frame_times_are_checked():
    an = PRESETS["default"]
    with pytest.raises(ValueError, match="increase from 0"):
        make_phantom(an, frame_times=[0.1, 0.3])
    with pytest.raises(ValueError, match="below the period"):
        make_phantom(an, frame_times=[0.0, an.period])
    with pytest.raises(ValueError, match="differs from the 2 frame_times"):
        make_phantom(an, n_frames=3, frame_times=[0.0, 0.3])


def test_a_steep_tilt_and_a_roll():
    tilt, azimuth, roll = 47.0, 120.0, 75.0
    common = {"n_slices": 4, "frame_times": [0.0, 0.3], "matrix": (64, 64), "pixel_spacing": 3.5, "base_offset": -20.0}
    stack, labels, contours = make_phantom("default", plane_tilt=tilt, tilt_azimuth=azimuth, roll=roll, **common)
    plain, _, _ = make_phantom("default", plane_tilt=tilt, tilt_azimuth=azimuth, **common)
    truth = stack.extra["truth"]
    axes = np.asarray(truth["heart_axes"])
    n = stack.slices[0].normal
    assert math.degrees(math.acos(n @ axes[:, 2])) == pytest.approx(tilt, abs=1e-9)
    np.testing.assert_allclose(axes.T @ n, slice_normal(tilt, azimuth), atol=1e-12)
    # planes thickness + gap apart along their normal, whatever the tilt
    gaps = [stack.slices[k + 1].distance_to_plane(stack.slices[k].position) for k in range(3)]
    np.testing.assert_allclose(np.abs(gaps), 10.0, atol=1e-9)
    # the roll turns the row direction about the normal, and nothing else
    x0, x1 = plain.slices[0].row_direction, stack.slices[0].row_direction
    np.testing.assert_allclose(plain.slices[0].normal, n, atol=1e-12)
    assert math.degrees(math.atan2(np.cross(x0, x1) @ n, x0 @ x1)) == pytest.approx(roll, abs=1e-9)
    assert truth["roll_deg"] == roll and truth["plane_tilt_deg"] == tilt
    # the true contours still lie on the label boundaries of their slice
    k = 2
    endo = [c for c in contours if c.kind == "SAX_LV_ENDOCARDIAL" and c.frame == 0 and c.slice_id == k + 1]
    assert endo
    cav = labels[k, 0] == 3
    for c in endo:
        np.testing.assert_allclose(stack.slices[k].distance_to_plane(c.points), 0, atol=1e-9)
        rc = np.round(stack.slices[k].patient_to_pixel(c.points)).astype(int)
        rc = np.clip(rc, 0, 63)
        # every contour point is within a pixel of a cavity pixel and of a non-cavity pixel
        for r, col in rc:
            win = cav[max(r - 1, 0):r + 2, max(col - 1, 0):col + 2]
            assert win.any() and not win.all()


def test_breath_hold_offsets_move_the_image_truth_only():
    common = {"n_slices": 3, "frame_times": [0.0, 0.3], "matrix": (48, 48), "pixel_spacing": 4.0, "seed": 4}
    offsets = np.array([[4.0, 0.0], [0.0, -4.0], [0.0, 0.0]])  # one pixel along X, along -Y, none
    still, lab0, con0 = make_phantom("default", **common)
    moved, lab1, con1 = make_phantom("default", breath_hold_offsets=offsets, **common)
    # the slice geometry written is the prescribed one
    for a, b in zip(still.slices, moved.slices):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.orientation, b.orientation)
    # the labels show the heart one pixel along +column in slice 1, one row up in slice 2
    np.testing.assert_array_equal(lab1[0][:, :, 1:], lab0[0][:, :, :-1])
    np.testing.assert_array_equal(lab1[1][:, :-1, :], lab0[1][:, 1:, :])
    np.testing.assert_array_equal(lab1[2], lab0[2])
    # the contours: the image truth shifted by the offset in patient mm; anatomical_contours undoes it
    truth = moved.extra["truth"]
    s = moved.slices[0]
    np.testing.assert_allclose(truth["breath_hold_offsets_lps_mm"][0], 4.0 * s.row_direction, atol=1e-12)
    assert [(c.frame, c.slice_id, c.kind) for c in con0] == [(c.frame, c.slice_id, c.kind) for c in con1]
    for a, b in zip(con0, con1):
        shift = offsets[b.slice_id - 1, 0] * moved.slices[b.slice_id - 1].row_direction \
            + offsets[b.slice_id - 1, 1] * moved.slices[b.slice_id - 1].col_direction
        np.testing.assert_allclose(b.points, a.points + shift, atol=1e-9)
    for a, b in zip(con0, anatomical_contours(con1, truth)):
        np.testing.assert_allclose(b.points, a.points, atol=1e-9)
    assert all(a is b for a, b in zip(anatomical_contours(con0, still.extra["truth"]), con0))
    # the heart itself did not change
    assert truth["lv_cavity_ml"] == still.extra["truth"]["lv_cavity_ml"]
    with pytest.raises(ValueError, match="breath_hold_offsets must be 3"):
        make_phantom("default", **{**common, "breath_hold_offsets": offsets[:2]})


def _shows_ventricles(case, shift_mm: float) -> np.ndarray:
    """Per slice, whether the ED labels show any ventricle, for the case's stack moved
    ``shift_mm`` toward the base along the normal (one slice, a coarse grid)."""
    acq = case.acquisition
    cos_t = math.cos(math.radians(acq["plane_tilt"]))
    bo = acq["base_offset"] - shift_mm / cos_t
    offsets = acq["breath_hold_offsets"]
    _, labels, _ = _small(case, base_offset=bo, n_slices=1,
                          breath_hold_offsets=None if offsets is None else offsets[:1])
    return np.isin(labels[0, 0], LABEL_VENTRICLES).sum()


def _last_plane(case) -> float:
    acq = case.acquisition
    return -(acq["n_slices"] - 1) * (acq["slice_thickness"] + acq["slice_gap"])


def test_full_stack_covers_base_to_apex(population):
    case = _first(population, lambda c: c.draw["coverage"] == "full" and c.draw["apex_missed_mm"] < 0)
    assert _shows_ventricles(case, 0.0) > 0  # the first slice cuts the ventricles...
    assert _shows_ventricles(case, case.draw["base_missed_mm"] + 0.5) == 0  # ...and nothing lies above its margin
    assert _shows_ventricles(case, _last_plane(case) - 0.5) == 0  # the last plane is past the apex


def test_missing_apex_stack_ends_above_it(population):
    case = _first(population, lambda c: c.draw["coverage"] == "missing_apex")
    last = _last_plane(case)
    assert _shows_ventricles(case, last) > 20  # the most apical slice still shows a sizeable section
    assert _shows_ventricles(case, last - 8.0) > 0  # and a plane 8 mm further would too


def test_missing_base_stack_starts_below_it(population):
    case = _first(population, lambda c: c.draw["coverage"] == "missing_base")
    assert case.draw["base_missed_mm"] >= 14.0
    assert _shows_ventricles(case, 10.0) > 0  # a plane 10 mm above the first slice is still in the ventricles


def _digest(stack, labels, contours) -> str:
    """A checksum of what make_phantom returns; floats rounded to 1e-6 (mm, s, mL) so that the
    last bits of a platform's arithmetic do not count."""
    h = hashlib.sha256()
    for s in stack.slices:
        h.update(np.ascontiguousarray(s.images, np.int32).tobytes())
        h.update((np.round(np.r_[s.position, s.orientation, s.frame_times], 6) + 0.0).tobytes())
    h.update(np.ascontiguousarray(labels).tobytes())
    for c in contours:
        h.update(f"{c.frame} {c.slice_id} {c.kind} {len(c.points)}".encode())
        h.update((np.round(c.points, 6) + 0.0).tobytes())
    t = stack.extra["truth"]
    h.update((np.round(np.r_[t["lv_cavity_ml"], t["rv_cavity_ml"], t["lv_myocardium_ml"]], 6) + 0.0).tobytes())
    return h.hexdigest()


def test_default_and_variant_presets_unchanged():
    # recorded with the code before the population was added (commit 082ddcd); sample_data/ is made
    # from these presets, and regenerating it gives the same bytes
    got = {
        "default": _digest(*make_phantom("default", n_slices=3, n_frames=4, matrix=(40, 40), pixel_spacing=4.0,
                                         seed=5)),
        "variant": _digest(*make_phantom("variant", n_slices=3, n_frames=5, matrix=(40, 40), pixel_spacing=4.0,
                                         seed=6)),
    }
    assert got == {"default": "08812c3a593943a56796855533fa0c67c1cd18afee0389745b887f76a299a09f",
                   "variant": "47c9d558face1eb5b7f150e4fedbcbcfc684a8f993ba34d8e5ab0a0739e7db56"}


def test_drawn_anatomy_is_a_phantom_anatomy():
    case = random_case(5)
    assert replace(case.anatomy) == case.anatomy  # frozen, validated dataclass
    record = case.record()
    assert record["anatomy"]["name"] == "random-5" and record["seed"] == 5
