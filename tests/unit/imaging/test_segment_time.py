"""The segmentation's smoothing over the cycle works in the images' time, not in frames.

A study of end-diastole and end-systole alone (how ACDC hands out its labelled frames) must
keep its two frames apart; a full cine is smoothed over about 30 ms whatever its frame rate.
"""

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging import metrics
from heartsteer.imaging.phantom import PRESETS, make_phantom
from heartsteer.imaging.segment import (
    SegmentOptions,
    produced_contours,
    reference_from_guidepoints,
    segment_stack,
    time_weights,
)


def test_weights_follow_time_apart_and_vanish_beyond_four_sigma():
    t = np.array([0.0, 0.01, 0.03, 0.2])
    w = time_weights(t, 0.01)
    np.testing.assert_allclose(w, w.T)
    np.testing.assert_allclose(np.diag(w), 1.0)
    assert w[0, 1] == pytest.approx(np.exp(-0.5))           # 10 ms apart, σ 10 ms
    assert w[1, 2] == pytest.approx(np.exp(-2.0))           # 20 ms apart
    assert w[0, 3] == 0.0 and w[2, 3] == 0.0                # beyond 4 σ


def test_weights_wrap_around_the_cycle():
    t = np.array([0.0, 0.1, 0.9])
    open_ = time_weights(t, 0.05)
    wrapped = time_weights(t, 0.05, cycle=0.95)
    assert open_[0, 2] == 0.0                               # 900 ms apart in a line
    assert wrapped[0, 2] == pytest.approx(np.exp(-0.5))     # 50 ms apart across the R wave
    assert wrapped[0, 1] == pytest.approx(open_[0, 1])


def test_old_frame_option_is_refused_with_its_new_name():
    with pytest.raises(InputError, match="temporal_sigma_ms"):
        SegmentOptions.from_mapping({"temporal_sigma": 0.7})
    with pytest.raises(InputError, match="temporal_sigma_ms"):
        SegmentOptions(temporal_sigma_ms=-1.0)


def _area(points):
    """Shoelace area of a closed polygon (px²)."""
    r, c = np.asarray(points, float).T
    return 0.5 * abs(np.dot(r, np.roll(c, -1)) - np.dot(c, np.roll(r, -1)))


@pytest.fixture(scope="module")
def two_frames():
    an = PRESETS["default"]
    t_es = an.systole_fraction * an.period
    stack, _, records = make_phantom("default", n_slices=5, frame_times=[0.0, t_es])
    return stack, records


def test_two_frame_study_knows_its_cycle(two_frames):
    stack, _ = two_frames
    assert stack.n_frames == 2
    assert stack.slices[0].cycle == pytest.approx(PRESETS["default"].period)


@pytest.mark.parametrize("periodic", [True, False])
def test_end_systole_of_a_two_frame_study_is_not_averaged_with_end_diastole(two_frames, periodic):
    """Smoothing in frames (σ 0.7 frames) mixed a third of each frame into the other: the ES
    endocardium then lay about 3 mm inside the blood. In time, 300 ms apart, they do not mix."""
    stack, records = two_frames
    seg = segment_stack(stack, options=SegmentOptions(periodic=periodic))
    ref = reference_from_guidepoints(stack, records)
    ours, centres = produced_contours(seg)
    px = {s.slice_id: tuple(s.pixel_spacing) for s in stack.slices}
    res = metrics.compare_with_reference(ref, ours, spacing=px, centres=centres)
    for kind in ("lv_endocardium", "lv_epicardium"):
        es = [res[k]["symmetric"] for k in ref if k[1] == 1 and k[2] == kind and k in res]
        assert len(es) >= 3, (kind, len(es))
        assert np.mean(es) <= 0.8, (kind, es)               # mm; the full cine's accuracy
    # and the ES cavity is the truth's size, not pulled toward end-diastole's
    for sid in {k[0] for k in ref if k[1] == 1 and k[2] == "lv_endocardium"}:
        if (sid, 1, "lv_endocardium") not in ours:
            continue
        a_ours, a_true = _area(ours[(sid, 1, "lv_endocardium")]), _area(ref[(sid, 1, "lv_endocardium")])
        assert a_ours == pytest.approx(a_true, rel=0.12), sid


@pytest.fixture(scope="module")
def cine():
    stack, _, records = make_phantom("default", n_slices=5)
    return stack, records


def test_smoothing_over_time_keeps_each_frames_areas(cine):
    """An average over time raises the cavity's end-systolic minimum: smoothed over 60 ms, the
    phantom's end-systolic LV sections came out up to 9 % large. The smoothing now changes the
    contours' shape and keeps each frame's LV endo-, epicardial and RV areas."""
    stack, _ = cine
    raw = produced_contours(segment_stack(stack, options=SegmentOptions(temporal_sigma_ms=0.0)))[0]
    smooth = produced_contours(segment_stack(stack, options=SegmentOptions(temporal_sigma_ms=60.0)))[0]
    assert raw.keys() == smooth.keys()
    moved = 0.0
    for key, pts in raw.items():
        if key[2] not in ("lv_endocardium", "lv_epicardium", "rv_endocardium"):
            continue
        # the LV radii keep their sum of squares (the epicardium is then moved where it meets the
        # RV septum), the RV mask its pixel count up to ties
        rel = 0.002 if key[2] == "lv_endocardium" else 0.01
        assert _area(smooth[key]) == pytest.approx(_area(pts), rel=rel), key
        if key[2] == "lv_endocardium" and len(pts) == len(smooth[key]):
            moved = max(moved, float(np.abs(smooth[key] - pts).max()))
    assert moved > 0.1                                      # px: the shapes were smoothed
