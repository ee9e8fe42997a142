"""Long-axis views segmented with the short-axis result as their guide, on a phantom with exact truth.

The phantom (:func:`tests.unit.imaging._synthetic.ellipsoid_study`) is a beating half-ellipsoid LV
whose short-axis slices stop 16 mm short of the cavity's apex and 4 mm short of its base (the valves'
annulus): a long-axis view through its axis must find the apex from the image, and follow the walls
up to the annulus, though blood (an atrium with a thin wall) continues above it.
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.imaging.metrics import point_to_polyline
from heartsteer.imaging.segment import (
    SegmentOptions,
    lax_guide_point_records,
    segment_long_axis,
    segment_stack,
)
from heartsteer.imaging.segment.lax import Crossings, plane_crossings
from heartsteer.imaging.stack import Slice
from tests.unit.imaging._synthetic import ellipsoid_study


def _ellipse_in_view(view: Slice, a: float, c: float, y: float = 0.0) -> np.ndarray:
    """The true contour (x²/a'² + z²/c² = 1, z < 0, in the plane y) as view pixels, densely sampled."""
    a_y = a * np.sqrt(max(1 - y**2 / a**2, 0.0))
    t = np.linspace(np.pi, 2 * np.pi, 2000)
    xyz = np.stack([a_y * np.cos(t), np.full_like(t, y), c * np.sqrt(max(1 - y**2 / a**2, 0.0)) * np.sin(t)], 1)
    return view.patient_to_pixel(xyz)


@pytest.fixture(scope="module")
def phantom():
    stack, views, axes = ellipsoid_study()
    # 8 frames 100 ms apart, the default options (the 30 ms smoothing barely mixes frames this far
    # apart). Smoothed over 70 ms instead, as this test was until the smoothing kept each frame's
    # areas, the end-systolic long-axis epicardium came out 0.31 mm from the truth on average
    # (0.26 before): a smoothing that wide mixes shapes that differ by a frame's motion
    sax = segment_stack(stack)
    return stack, views, axes, sax, segment_long_axis(views, sax)


def test_plane_crossings_of_a_circle_are_exact():
    view = Slice(1, np.zeros((1, 8, 8), np.float32), np.array([0.0, 0, 0]), np.array([1.0, 0, 0, 0, 0, -1.0]),
                 np.array([1.0, 1.0]), np.array([0.0]))
    t = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    ring = np.stack([10 * np.cos(t) + 2, 10 * np.sin(t) + 3, np.full_like(t, -5.0)], 1)  # z = -5, centre (2, 3)
    hits = plane_crossings(ring, view)  # the plane y = 0: x = 2 ± sqrt(100 - 9)
    assert hits.shape == (2, 2)
    xs = sorted(hits[:, 1])
    chord = np.sqrt(100 - 9) * np.cos(np.pi / 90)  # a polygon's chord is a little inside the circle
    assert xs[0] == pytest.approx(2 - chord, abs=0.05) and xs[1] == pytest.approx(2 + chord, abs=0.05)
    assert np.allclose(hits[:, 0], 5.0)  # rows run along -z
    assert len(plane_crossings(ring + [0, 20, 0], view)) == 0  # a ring that misses the plane


@pytest.mark.parametrize("frame", [0, 4])
def test_lv_contours_follow_the_true_ellipse_and_reach_the_apex(phantom, frame):
    stack, views, axes, sax, results = phantom
    view, res = views[0], results[0]
    assert res.ok, res.reason
    c = res.contours[frame]
    a_f, c_f, a_e, c_e = axes(frame)
    px = view.pixel_spacing[0]
    # mean and largest distance (mm); the epicardium's largest is at the apex in end-systole, where
    # the wall (11 mm) is thicker than the short-axis crossings' median thickness predicts: the
    # edge found there is 1.1 mm short of the true one (2.6 mm with the 70 ms smoothing)
    for kind, (a, cc), mean_mm, max_mm in (("lv_endocardium", (a_f, c_f), 0.5, 1.0),
                                           ("lv_epicardium", (a_e, c_e), 0.3, 1.5)):
        ours = c[kind]
        true = _ellipse_in_view(view, a, cc)
        ventricle = view.pixel_to_patient(ours)[:, 2] <= 0  # the truth: the ellipse below the annulus
        d = point_to_polyline(ours[ventricle], true, closed=False) * px
        assert d.mean() <= mean_mm and d.max() <= max_mm, (kind, frame, d.mean(), d.max())
        # the apex, 16 mm (or more) beyond the last short-axis ring, comes from the image
        apex_z = -(view.pixel_to_patient(ours[np.argmax(ours[:, 0])])[2])
        assert apex_z == pytest.approx(cc, abs=max_mm), (kind, frame)
        # above the most basal short-axis ring (z = -4) the walls go on to the annulus (z = 0), where
        # the myocardium ends and the atrium's thin wall begins: the curve ends there, not in the atrium
        ends_z = view.pixel_to_patient(ours[[0, -1]])[:, 2]
        assert np.all(np.abs(ends_z) <= 2.0), (kind, frame, ends_z)
    assert "lv_epicardium_free" in c and "rv_freewall" not in c  # no RV in this phantom


def test_without_the_basal_reach_the_curves_stop_at_the_basal_ring():
    stack, views, axes = ellipsoid_study(n_frames=4)
    opts = SegmentOptions(lax_base_reach_mm=0)
    (res,) = segment_long_axis(views, segment_stack(stack, options=opts), options=opts)
    px = views[0].pixel_spacing[0]
    for c in res.contours:
        for kind in ("lv_endocardium", "lv_epicardium"):
            ends_z = views[0].pixel_to_patient(c[kind][[0, -1]])[:, 2]
            # within a pixel and a half of the ring (the points on the cut itself are left out;
            # the epicardium lies along the endocardium's normals, which lean apically there)
            below = (1.5 if kind == "lv_endocardium" else 2.5) * px + 0.5
            assert np.all((ends_z <= -4.0 + 0.5) & (ends_z >= -4.0 - below)), (kind, ends_z)


def test_gp_records_are_long_axis_types_in_the_views_plane(phantom):
    stack, views, axes, sax, results = phantom
    recs = lax_guide_point_records(views, results)
    kinds = {r.kind for r in recs}
    assert kinds == {"LAX_LV_ENDOCARDIAL", "LAX_LV_EPICARDIAL"}
    assert {r.frame for r in recs} == set(range(stack.n_frames))
    assert all(np.abs(views[0].distance_to_plane(r.points)).max() < 1e-9 for r in recs)


def test_a_view_that_misses_or_grazes_the_lv_is_skipped_with_the_reason():
    stack, views, axes = ellipsoid_study(lax_y=(45.0, 16.0), n_frames=4)
    results = segment_long_axis(views, segment_stack(stack))
    assert [r.status for r in results] == ["skipped", "skipped"]
    assert all("fewer than two short-axis LV rings" in r.reason for r in results)
    assert not any(n for r in results for n in r.frame_notes)  # said once, in the reason
    # the grazing view does meet the rings: they are left out because their centres lie far off its plane
    sax = segment_stack(stack)
    rings = [{"lv_endocardium": sax.contour(s.slice_id, 0, "lv_endocardium", space="patient"),
              "lv_epicardium": sax.contour(s.slice_id, 0, "lv_epicardium", space="patient")} for s in sax.slices]
    grazing = Crossings.from_rings(views[1], rings)
    assert all(p is None for p in grazing.lv_endo)
    assert any(p is not None for p in Crossings.from_rings(views[1], rings, max_offset=1.0).lv_endo)


def test_a_view_with_other_frame_count_is_skipped(phantom):
    stack, views, axes, sax, results = phantom
    v = views[0]
    short = Slice(v.slice_id, v.images[:3], v.position, v.orientation, v.pixel_spacing, v.frame_times[:3])
    (res,) = segment_long_axis([short], sax)
    assert res.status == "skipped" and "3 frames" in res.reason


def test_long_axis_options_are_checked():
    from heartsteer.errors import InputError

    with pytest.raises(InputError, match="lax_agreement_mm"):
        SegmentOptions(lax_agreement_mm=0)
    with pytest.raises(InputError, match="long_axis"):
        SegmentOptions(long_axis="yes")
    with pytest.raises(InputError, match="lax_base_reach_mm"):
        SegmentOptions(lax_base_reach_mm=-1)
