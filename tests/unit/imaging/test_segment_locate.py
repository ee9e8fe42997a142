"""The LV long-axis locator: the anatomical RV side tells a dilated RV from the LV, and the
LV blood pool spans consecutive slices."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from heartsteer.imaging.phantom import make_phantom
from heartsteer.imaging.phantom_random import random_case
from heartsteer.imaging.segment import SegmentOptions, reference_from_guidepoints, segment_stack
from heartsteer.imaging.segment.locate import Candidate, _contiguous, locate_long_axis, robust_scale, rv_side_factor

RIGHT = np.array([0.0, 1.0])  # RV direction (row, col) of the analytic cases: toward +col


def _blob(row: float, col: float, radius: float) -> Candidate:
    return Candidate(np.array([row, col]), radius, 1.0)


def test_the_blob_on_the_rv_side_of_its_neighbour_loses_and_the_neighbour_gains():
    # two touching pools 5 px apart across the septum, the right one (RV side) bigger
    lv, rv = _blob(50, 40, 10), _blob(50, 67, 12)
    f_lv = rv_side_factor(lv, [lv, rv], RIGHT, px_mm=1.5)
    f_rv = rv_side_factor(rv, [lv, rv], RIGHT, px_mm=1.5)
    assert f_lv == 10.0  # squarely on its RV side, touching: exp(2.5), held at the ceiling
    assert f_rv == 0.1  # exp(-2.5), held at the floor


def test_vessels_and_distant_blobs_do_not_vote():
    lv = _blob(50, 40, 10)
    vessel = _blob(50, 20, 2.5)  # behind the LV but less than 0.3 of its width
    far = _blob(50, 10, 10)  # 10 px gap at 1.5 mm/px = 15 mm: half a vote; at 3 mm/px none
    assert rv_side_factor(lv, [lv, vessel], RIGHT, px_mm=1.5) == 1.0
    assert rv_side_factor(lv, [lv, far], RIGHT, px_mm=3.0) == 1.0
    # the vote falls smoothly with the gap: a 1 µm change moves it by a negligible amount
    a = rv_side_factor(lv, [lv, far], RIGHT, px_mm=1.5)
    b = rv_side_factor(lv, [lv, _blob(50, 10 - 1e-3 / 1.5, 10)], RIGHT, px_mm=1.5)
    assert a == pytest.approx(np.exp(-2.5 * 0.75), rel=1e-9) and abs(a - b) < 1e-4
    # a blob beside a ventricle more than 4 times its width (a vessel, a papillary gap) gets no vote
    small = _blob(50, 40, 2.0)
    assert rv_side_factor(small, [small, _blob(50, 54, 10)], RIGHT, px_mm=1.5) == 1.0


def test_only_the_heaviest_run_of_consecutive_slices_is_kept():
    c = _blob(0, 0, 5)
    chosen = {0: (0.5, c), 1: (0.5, c), 4: (0.4, c), 5: (0.4, c), 7: (0.4, c), 11: (0.9, c)}
    # slices 4, 5 and 7 are one run (one slice missing is allowed), heavier than 0-1 and 11
    assert sorted(_contiguous(chosen)) == [4, 5, 7]
    assert _contiguous({2: (1.0, c), 3: (1.0, c)}) == {2: (1.0, c), 3: (1.0, c)}


@pytest.fixture(scope="module", params=[10, 14])
def dilated_rv(request):
    """Population seeds 10 and 14 (dilated RV, rounder and brighter than the LV), with 8 frames."""
    case = random_case(request.param)
    acq = {k: v for k, v in case.acquisition.items() if k != "frame_times"}
    acq["n_frames"] = 8
    stack, _, contours = make_phantom(case.anatomy, **acq)
    return request.param, stack, reference_from_guidepoints(stack, contours)


def _inside(poly: np.ndarray, pt: np.ndarray) -> bool:
    return cv2.pointPolygonTest(poly[:, ::-1].astype(np.float32).reshape(-1, 1, 2),
                                (float(pt[1]), float(pt[0])), False) > 0


def test_a_dilated_rv_is_not_taken_for_the_lv(dilated_rv):
    seed, stack, ref = dilated_rv
    ed = stack.ed_frame or 0
    truth = sorted(s for (s, f, k) in ref if f == ed and k == "lv_endocardium")
    seg = segment_stack(stack, options=SegmentOptions(min_slices=3))
    on_lv = []
    for sid in seg.ok_slice_ids:
        ours = seg.contour(sid, ed, "lv_endocardium")
        if (sid, ed, "lv_endocardium") not in ref:
            continue  # beyond the true apex (seed 14's last slice: see the branch's report)
        # the slice's LV is the true LV (its centre inside the true cavity), never the RV
        assert ours is not None and _inside(ref[(sid, ed, "lv_endocardium")], ours.mean(axis=0)), (seed, sid)
        on_lv.append(sid)
    assert len(on_lv) >= 0.75 * len(truth), (seed, on_lv, truth)


def test_without_the_rv_direction_prior_the_dilated_rv_wins(dilated_rv):
    """What the locator did before it weighed the blobs by their side: its axis ran through the
    dilated RV in every slice it found. (The segmentation then skipped every slice of both
    seeds; since it re-centres on the cavity's centroid until that stays, seed 10's walks from
    the RV into the LV on seven slices, seed 14's still skips them all.)"""
    _, stack, ref = dilated_rv
    opts = SegmentOptions(rv_direction_lps=None)
    normalized = [np.asarray(s.images, np.float32) / np.float32(robust_scale(s.images)) for s in stack.slices]
    axis = locate_long_axis(stack, normalized, ed_frame=stack.ed_frame or 0, roi_mm=opts.roi_mm,
                            min_radius_mm=opts.min_lv_radius_mm, max_radius_mm=opts.max_lv_radius_mm,
                            line_tolerance_mm=opts.line_tolerance_mm, rv_direction_lps=None)
    ed = stack.ed_frame or 0
    found = [(s.slice_id, c) for s, c, ok in zip(stack.slices, axis.centres, axis.found) if ok]
    assert len(found) >= 5
    for sid, centre in found:
        rv = ref.get((sid, ed, "rv_endocardium"))
        assert rv is not None and _inside(rv, centre), sid
