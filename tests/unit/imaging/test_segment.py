"""Segmentation of short-axis cines: analytic disc-and-ring images and the phantom."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging import metrics
from heartsteer.imaging.segment import (
    CONTOUR_KINDS,
    SegmentOptions,
    guide_point_records,
    mask_outline,
    produced_contours,
    reference_from_guidepoints,
    resample_closed,
    segment_stack,
    segmentation_from_guidepoints,
    segmentation_from_labels,
)
from heartsteer.imaging.segment.locate import robust_scale
from heartsteer.imaging.segment.masks import fill_polygon
from heartsteer.imaging.segment.pipeline import _segment_slice
from heartsteer.imaging.segment.polar import points_to_polar, polar_centroid, polar_to_points
from heartsteer.imaging.stack import SliceStack

from ._synthetic import circle, ring_stack


@pytest.fixture(scope="module")
def rings():
    stack, labels, truth = ring_stack()
    return stack, labels, truth, segment_stack(stack)


# ---------------------------------------------------------------- helpers with exact answers


@pytest.mark.parametrize("radius", [2.6, 5.3, 11.8, 24.2])
def test_fill_polygon_takes_exactly_the_pixel_centres_inside(radius):
    c = np.array([40.3, 41.7])
    mask = fill_polygon((90, 90), circle(c, radius, 720))
    rr, cc = np.mgrid[0:90, 0:90]
    exact = (rr - c[0]) ** 2 + (cc - c[1]) ** 2 < radius**2
    # a 720-gon lies inside the circle by at most r(1 - cos(pi/720)) < 0.0003 px: only
    # pixel centres that close to the circle may differ
    d = np.abs(np.hypot(rr - c[0], cc - c[1]) - radius)
    assert np.all((mask.astype(bool) == exact) | (d < 1e-3))


def test_mask_outline_follows_the_region_edge():
    c = np.array([30.2, 33.9])
    rr, cc = np.mgrid[0:64, 0:64]
    mask = (rr - c[0]) ** 2 + (cc - c[1]) ** 2 < 12.0**2
    out = mask_outline(mask)
    r = np.hypot(out[:, 0] - c[0], out[:, 1] - c[1])
    # a digital disc's edge follows the circle on average; its staircase corners stray up to
    # half a pixel's diagonal (0.71 px)
    assert abs(r.mean() - 12.0) < 0.15
    assert np.abs(r - 12.0).max() < 0.71


def test_resample_closed_spaces_points_one_pixel_apart():
    pts = resample_closed(circle((0, 0), 10.0, 37))
    steps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
    assert abs(len(pts) - 2 * np.pi * 10.0) <= 1.5
    assert np.allclose(steps, steps.mean(), rtol=0.05) and abs(steps.mean() - 1.0) < 0.05


# ---------------------------------------------------------------- metrics


def test_concentric_circles_are_their_radius_difference_apart():
    a, b = circle((5, 5), 10.0, 400), circle((5, 5), 12.5, 400)
    # polygon chords lie inside their circles by at most r(1 - cos(pi/400)) = 4e-4
    assert metrics.mean_contour_distance(a, b) == pytest.approx(2.5, abs=1e-3)
    assert metrics.mean_contour_distance(a, b, spacing=(2.0, 2.0)) == pytest.approx(5.0, abs=2e-3)


def test_point_to_polyline_measures_to_segments_not_vertices():
    line = np.array([[0.0, 0.0], [0.0, 10.0]])
    d = metrics.point_to_polyline([[3.0, 5.0], [-4.0, 12.0]], line, closed=False)
    assert d == pytest.approx([3.0, np.hypot(4.0, 2.0)])


def test_dice_counts_overlap():
    a = np.zeros((10, 10), int)
    b = np.zeros((10, 10), int)
    a[2:6, 2:6] = 3  # 16 px
    b[4:8, 2:6] = 3  # 16 px, 8 shared
    assert metrics.dice(a, b, 3) == pytest.approx(0.5)
    assert np.isnan(metrics.dice(a, b, 1))


def test_angular_extent_of_an_open_arc():
    arc = circle((0, 0), 10, 360)[:91]  # 0 .. 90 degrees
    probe = circle((0, 0), 5, 8)  # 0, 45, 90, ... degrees
    m = metrics.angular_extent_mask(probe, arc, (0, 0), margin=0.01)
    assert m.tolist() == [True, True, True, False, False, False, False, False]


def test_compare_with_reference_restricts_an_open_reference_to_its_extent():
    ours = circle((0, 0), 10.0, 360)
    ref_arc = circle((0, 0), 11.0, 360)[:180]  # half of a circle 1 px outside ours
    res = metrics.compare_with_reference(
        {(1, 0, "lv_epicardium"): ref_arc}, {(1, 0, "lv_epicardium"): ours},
        spacing={1: (1.5, 1.5)}, centres={(1, 0): np.zeros(2)},
    )[(1, 0, "lv_epicardium")]
    assert not res["reference_closed"]
    assert res["ref_to_ours"] == pytest.approx(1.5, abs=1e-3)
    # our points off the arc's half would be up to 21 px from its open ends; they do not count
    assert res["ours_to_ref"] == pytest.approx(1.5, abs=0.02)


# ---------------------------------------------------------------- options


def test_options_are_checked_and_named():
    with pytest.raises(InputError, match="blood_level"):
        SegmentOptions(blood_level=1.5)
    with pytest.raises(InputError, match="contour_convention"):
        SegmentOptions(contour_convention="nearest")
    with pytest.raises(InputError, match="unknown segment option.*bogus"):
        SegmentOptions.from_mapping({"bogus": 1})
    assert SegmentOptions.from_mapping({"min_slices": 2}).min_slices == 2


# ---------------------------------------------------------------- disc-and-ring cine


def test_rings_every_slice_and_frame_is_segmented(rings):
    stack, labels, truth, seg = rings
    assert [s.status for s in seg.slices] == ["ok"] * len(stack)
    for s in seg.slices:
        for f, c in enumerate(s.contours):
            assert {"lv_endocardium", "lv_epicardium", "rv_endocardium", "rv_freewall", "rv_septum"} <= set(c), \
                (s.slice_id, f)
            assert set(c) <= set(CONTOUR_KINDS)


def test_rings_dice(rings):
    stack, labels, truth, seg = rings
    pred = np.stack([s.labels for s in seg.slices])
    d = metrics.dice_per_label(pred, labels)
    # exact area-weighted edges with 3 % noise: boundaries within a fraction of a pixel; the
    # smallest cavity (r = 6.2 px at the apex in systole) loses ~2 % per 0.1 px of radius
    assert d["lv_cavity"] >= 0.95
    assert d["lv_myocardium"] >= 0.94
    # the RV's thin tips at the insertion points are the hard part
    assert d["rv_cavity"] >= 0.90


def test_rings_contours_lie_on_the_circles(rings):
    stack, labels, truth, seg = rings
    endo, epi = [], []
    for (sid, f), t in truth.items():
        endo.append(metrics.mean_contour_distance(seg.contour(sid, f, "lv_endocardium"),
                                                  circle(t["centre"], t["endo"])))
        epi.append(metrics.mean_contour_distance(seg.contour(sid, f, "lv_epicardium"), circle(t["centre"], t["epi"])))
    # subpixel edges on exact partial volume: mean error well under half a pixel
    assert np.mean(endo) < 0.3 and max(endo) < 0.6
    assert np.mean(epi) < 0.3 and max(epi) < 0.6


def test_rings_contours_in_patient_coordinates_and_spacing(rings):
    stack, labels, truth, seg = rings
    px = seg.contour(2, 0, "lv_endocardium")
    mm = seg.contour(2, 0, "lv_endocardium", space="patient")
    np.testing.assert_allclose(mm, stack.by_id(2).pixel_to_patient(px))
    steps = np.linalg.norm(np.diff(px, axis=0), axis=1)
    assert 0.9 < np.median(steps) < 1.1  # about one point per pixel of arc


def test_guide_points_round_trip_to_a_segmentation(rings):
    stack, labels, truth, seg = rings
    records = guide_point_records(seg)
    kinds = {r.kind for r in records}
    assert kinds == {"SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL", "SAX_RV_FREEWALL", "SAX_RV_SEPTUM", "RV_INSERT"}
    back = segmentation_from_guidepoints(stack, records)
    pred = np.stack([s.labels for s in seg.slices])
    again = np.stack([s.labels for s in back.slices])
    d = metrics.dice_per_label(again, pred)
    assert min(d.values()) > 0.97  # the same curves drawn again (open LV epicardium closed by the septum)


def test_labels_give_contours_on_the_label_edges(rings):
    stack, labels, truth, seg = rings
    from_labels = segmentation_from_labels(stack, list(labels))
    d = []
    for (sid, f), t in truth.items():
        d.append(metrics.mean_contour_distance(from_labels.contour(sid, f, "lv_endocardium"),
                                               circle(t["centre"], t["endo"])))
    # a label map's edge is the circle to within its pixel steps
    assert np.mean(d) < 0.35


def test_one_bad_slice_is_skipped_and_too_few_raise():
    stack, _, _ = ring_stack(n_slices=3, n_frames=6, shape=(72, 72))
    flat = stack.slices[2]
    blank = type(flat)(slice_id=flat.slice_id, images=np.full_like(flat.images, 200.0), position=flat.position,
                       orientation=flat.orientation, pixel_spacing=flat.pixel_spacing, frame_times=flat.frame_times)
    broken = SliceStack([stack.slices[0], stack.slices[1], blank], patient_id="synthetic")
    seg = segment_stack(broken, options=SegmentOptions(min_slices=2))
    assert [s.status for s in seg.slices] == ["ok", "ok", "skipped"]
    assert seg.skipped[3]
    with pytest.raises(InputError, match=r"only 2 of 3 slices.*slice 3"):
        segment_stack(broken)  # default min_slices = 3


def test_progress_reports_every_slice():
    stack, _, _ = ring_stack(n_slices=3, n_frames=4, shape=(64, 64))
    calls = []
    segment_stack(stack, progress=lambda done, total: calls.append((done, total)))
    assert calls[-1] == (3, 3) and len(calls) == 3


# ---------------------------------------------------------------- phantom with ground truth


@pytest.fixture(scope="module")
def phantom():
    from heartsteer.imaging.phantom import make_phantom

    stack, labels, records = make_phantom("default")
    return stack, labels, records, segment_stack(stack)


def test_phantom_dice(phantom):
    stack, labels, records, seg = phantom
    pred = np.stack([s.labels for s in seg.slices])
    d = metrics.dice_per_label(pred, labels)
    assert d["lv_cavity"] >= 0.95, d
    assert d["lv_myocardium"] >= 0.85, d
    assert d["rv_cavity"] >= 0.85, d


def test_phantom_contour_distance_below_a_pixel(phantom):
    stack, labels, records, seg = phantom
    ref = reference_from_guidepoints(stack, records)
    produced, centres = produced_contours(seg)
    res = metrics.compare_with_reference(ref, produced, spacing={s.slice_id: (1.0, 1.0) for s in stack.slices},
                                         centres=centres)
    summary = metrics.summarize_comparison(ref, produced, res)
    for kind in ("lv_endocardium", "lv_epicardium", "rv_endocardium"):
        assert summary[kind]["symmetric_mm"] <= 1.0, (kind, summary[kind]["symmetric_mm"])  # px (unit spacing)
        assert summary[kind]["coverage"] >= 0.95, (kind, summary[kind]["coverage"])


def test_phantom_no_ventricle_is_invented_above_the_base(phantom):
    stack, labels, records, seg = phantom
    truth_frames = {(r.slice_id, r.frame) for r in records if r.kind == "SAX_LV_ENDOCARDIAL"}
    ours = {(sid, f) for sid, f, kind, _ in seg.iter_contours() if kind == "lv_endocardium"}
    # the basal slice leaves the ventricles in systole (the base descends): no contours there
    assert ours == truth_frames


@pytest.mark.parametrize("periodic", [True, False])
def test_a_cavity_found_again_after_the_lv_was_lost_is_dropped(periodic):
    from heartsteer.imaging.segment.pipeline import _keep_run_through_ed

    # found (1) or not (0) per frame; end-diastole is frame 0. Frame 3 is one missing frame
    # inside the run (kept on both sides: two found frames follow it); frame 7 is a lone frame
    # between misses, the valve plane's edge (the real study's basal slice); frames 10-12 come
    # back after the LV was lost for frames 7-9: the atrium of a basal slice in systole
    # (population seed 19)
    found = [1, 1, 1, 0, 1, 1, 0, 1, 0, 0, 1, 1, 1, 0, 0, 1]
    lvs = [object() if v else None for v in found]
    notes = [""] * len(found)
    _keep_run_through_ed(lvs, notes, 0, periodic)
    kept = [i for i, lv in enumerate(lvs) if lv is not None]
    # across the cycle's end frame 15 is joined to end-diastole; without wrapping it is not
    assert kept == ([0, 1, 2, 4, 5, 15] if periodic else [0, 1, 2, 4, 5])
    assert all("atrium" in notes[i] for i in (7, 10, 11, 12))


def test_a_slice_whose_cavity_is_far_greyer_than_the_stacks_is_the_tip_beyond_the_apex():
    from types import SimpleNamespace

    from heartsteer.imaging.segment.pipeline import _drop_grey_cavities

    def work(blood, myo=0.2):
        return SimpleNamespace(lv=[SimpleNamespace(blood=blood, myo=myo)]), ""

    # population seed 3: eight slices at contrast ~0.75, the slice beyond the apex at 0.13
    # (a grey dot: the cavity's tip within the slab); a small apical cavity at 0.7 of the
    # typical contrast (seed 8's last slice, which the truth has) stays
    works = [work(0.95)] * 6 + [work(0.78), work(0.33), (None, "no LV blood pool on the long axis")]
    _drop_grey_cavities(works, 0, SegmentOptions())
    assert [w is None for w, _ in works] == [False] * 7 + [True, True]
    assert "beyond the apex" in works[7][1] and works[8][1] == "no LV blood pool on the long axis"
    # too few slices to know what is typical: nothing is dropped
    few = [work(0.95), work(0.3)]
    _drop_grey_cavities(few, 0, SegmentOptions())
    assert all(w is not None for w, _ in few)


def test_a_thick_wall_is_found_whole():
    """A 16 mm wall (10.7 px), twice the 8 mm the epicardium's first prior expects: the wall
    the image shows sets that prior, and the epicardium lies on its circle (before, it stopped
    4.8 px, 7 mm, inside this hypertrophied wall, in the dark myocardium)."""
    stack, _, truth = ring_stack(n_slices=3, n_frames=4, shape=(112, 112), wall=16.0, rv=False)
    seg = segment_stack(stack)
    assert [s.status for s in seg.slices] == ["ok"] * len(stack)
    epi = [metrics.mean_contour_distance(seg.contour(sid, f, "lv_epicardium"), circle(t["centre"], t["epi"]))
           for (sid, f), t in truth.items()]
    assert np.mean(epi) < 0.3 and max(epi) < 0.6


@pytest.mark.parametrize("offset", [(4.0, -3.0), (-7.0, 2.0)])
def test_polar_centroid_is_the_area_centroid_from_an_off_centre_point(offset):
    """Rays evenly spaced in angle from a point inside a circle: the mean of where they meet it
    lies only part of the way to its centre; the area centroid is the centre."""
    centre, radius = np.array([40.0, 50.0]), 12.0
    start = centre + np.array(offset)
    angles = np.arange(360) * (2 * np.pi / 360)
    r = points_to_polar(circle(centre, radius, n=4096), start, angles)
    assert np.linalg.norm(polar_centroid(start, angles, r) - centre) < 1e-3
    mean = polar_to_points(start, angles, r).mean(axis=0)
    assert np.linalg.norm(mean - centre) > 0.4 * np.linalg.norm(np.array(offset))


def test_a_start_far_off_the_cavity_is_recentred_onto_it():
    """The long axis can cross a slice well off the cavity's centre (a tilted heart's locator).
    Re-centred once on the mean of the endocardium's ray points, which moves only part of the
    way, the rays still met the wall obliquely: this slice was taken for a valve plane (a ring
    on 89 % of the rays) and skipped, and on the population's pop014 the epicardium's path,
    smooth about the wrong centre, cut 5 mm into the far wall. Re-centred on the cavity's
    centroid until it stays, the centre is the ring's and the epicardium lies on its circle."""
    stack, _, truth = ring_stack(n_slices=1, n_frames=2, shape=(112, 112), wall=12.0, rv=False)
    sl = stack.slices[0]
    images = np.asarray(sl.images, np.float32) / np.float32(robust_scale(sl.images))
    t = truth[(1, 0)]
    start = t["centre"] + np.array([0.55, 0.35]) * t["endo"]
    work, reason = _segment_slice(sl, images, start, 0.5 * t["endo"], 0, SegmentOptions())
    assert work is not None, reason
    lv = work.lv[0]
    assert np.linalg.norm(lv.centre - t["centre"]) < 1.0
    epi = polar_to_points(lv.centre, np.arange(len(lv.epi)) * (2 * np.pi / len(lv.epi)), lv.epi)
    assert np.abs(np.linalg.norm(epi - t["centre"], axis=1) - t["epi"]).max() < 1.0
