"""Segmentation of the real cine study against biv-me's reference contours.

``bivme-patient1`` (see ``../shared/data/README.md``): six short-axis slices
(ids 1 … 6, base → apex), 25 frames. Every slice and frame where the reference
has a contour is compared (:func:`heartsteer.imaging.metrics.compare_with_reference`):
the symmetric mean distance averages the distance from the reference points
to our contour and from our points (within an open reference's angular
extent: biv-me's LV epicardium leaves out the septum) to the reference.

Targets (acceptance criteria): LV endocardium ≤ 2.0 mm, LV epicardium
≤ 2.5 mm, RV endocardium ≤ 3.0 mm, each with ≥ 90 % of the reference
contours covered, for both contour conventions: ``edge`` (the default,
contours on the tissue boundaries) and ``bivme`` (on the myocardium's
outermost pixels, as the reference is drawn).
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.imaging import metrics
from heartsteer.imaging.segment import SegmentOptions, produced_contours, reference_from_guidepoints, segment_stack

pytestmark = pytest.mark.realdata

TARGET_MM = {"lv_endocardium": 2.0, "lv_epicardium": 2.5, "rv_endocardium": 3.0}
MIN_COVERAGE = 0.90


def _study_folder(data_dir):
    folder = data_dir / "bivme-patient1"
    if not (folder / "dicom").is_dir() or not (folder / "guidepoints").is_dir():
        pytest.skip(f"{folder} lacks dicom/ or guidepoints/")
    return folder


@pytest.fixture(scope="module")
def study(data_dir):
    folder = _study_folder(data_dir)
    from heartsteer.io import dicom, gpfile

    stack = dicom.read(folder / "dicom", patient_id="bivme-patient1")
    records = gpfile.read_gpfiles(folder / "guidepoints")
    return stack, reference_from_guidepoints(stack, records)


@pytest.fixture(scope="module", params=["edge", "bivme"])
def result(request, study):
    stack, ref = study
    seg = segment_stack(stack, options=SegmentOptions(contour_convention=request.param))
    produced, centres = produced_contours(seg)
    spacing = {s.slice_id: tuple(s.pixel_spacing) for s in stack.slices}
    res = metrics.compare_with_reference(ref, produced, spacing=spacing, centres=centres)
    return request.param, seg, ref, produced, metrics.summarize_comparison(ref, produced, res)


@pytest.mark.parametrize("kind", list(TARGET_MM))
def test_contour_distance_and_coverage(result, kind):
    convention, seg, ref, produced, summary = result
    s = summary[kind]
    per_slice = {k: round(v["symmetric_mm"], 2) for k, v in s["per_slice"].items() if v["symmetric_mm"] is not None}
    assert s["coverage"] >= MIN_COVERAGE, f"{convention} {kind}: coverage {s['coverage']:.3f}"
    assert s["symmetric_mm"] <= TARGET_MM[kind], (f"{convention} {kind}: {s['symmetric_mm']:.2f} mm; "
                                                  f"per slice {per_slice}")


def test_no_ventricles_invented_at_the_valves(result):
    convention, seg, ref, produced, summary = result
    # Se11 (id 1) lies at the valves: no ventricle contours in any frame
    assert not any(seg.by_id(1).contours), convention
    # Se1 (id 2) has none in the reference around end-systole (frames 7 … 12): neither may we
    ref_frames = {k[1] for k in ref if k[0] == 2}
    empty = [f for f in range(seg.stack.n_frames) if f not in ref_frames]
    assert empty, "the reference has contours in every frame of slice 2"
    assert all(not seg.by_id(2).contours[f] for f in empty), [f for f in empty if seg.by_id(2).contours[f]]


def test_every_contour_is_closed_and_sampled_per_pixel(result):
    convention, seg, ref, produced, summary = result
    for (sid, f, kind), pts in produced.items():
        steps = np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)
        assert 0.8 < np.median(steps) < 1.2, (sid, f, kind)


@pytest.fixture(scope="module")
def long_axis(data_dir):
    """Our long-axis contours of the real study (default options) and biv-me's, by (view, frame, type)."""
    from heartsteer.imaging.segment import segment_long_axis
    from heartsteer.io import dicom, gpfile

    folder = _study_folder(data_dir)
    study = dicom.read_study(folder / "dicom", patient_id="bivme-patient1")
    results = segment_long_axis(study.long_axis, segment_stack(study.short_axis))
    views = {v.slice_id: v for v in study.long_axis}
    ref: dict = {}
    for r in gpfile.read_gpfiles(folder / "guidepoints"):
        if r.slice_id in views:
            ref.setdefault((r.slice_id, r.frame, r.kind), []).append(r.points)
    return views, {r.slice_id: r for r in results}, ref


def test_long_axis_lv_contours_lie_on_the_reference(long_axis):
    """The 4-chamber (id 7), 3-chamber (8) and 2-chamber (9) views, both ways, mean over frames.
    Measured: endocardium ours → reference 0.96 / 0.85 / 1.07 mm and reference → ours 1.17 / 1.65 /
    1.08 (the walls followed up to the annulus; stopped at the most basal short-axis ring instead,
    the reference's basal part was 3.1-3.7 mm from ours); epicardium (where the view's RV septum
    does not replace it) ours → reference 1.89 / 1.39 / 1.22."""
    views, results, ref = long_axis
    limits = {"lv_endocardium": ("LAX_LV_ENDOCARDIAL", 1.5, 2.0),
              "lv_epicardium_free": ("LAX_LV_EPICARDIAL", 2.5, None)}
    for sid in (7, 8, 9):
        assert results[sid].ok, (sid, results[sid].reason)
        for kind, (gp, to_ref, from_ref) in limits.items():
            d, back = [], []
            for f, c in enumerate(results[sid].contours):
                if kind not in c or (sid, f, gp) not in ref:
                    continue
                ours, theirs = views[sid].pixel_to_patient(c[kind]), np.vstack(ref[(sid, f, gp)])
                d.append(metrics.point_to_polyline(ours, theirs, closed=False).mean())
                back.append(metrics.point_to_polyline(theirs, ours, closed=False).mean())
            assert len(d) >= 20, (sid, kind, len(d))
            assert np.mean(d) <= to_ref, (sid, kind, np.mean(d))
            if from_ref is not None:
                assert np.mean(back) <= from_ref, (sid, kind, np.mean(back))


def test_long_axis_views_without_an_lv_are_skipped(long_axis):
    """The RV outflow view (id 11) grazes the LV rings; the second 2-chamber view (id 10) lies
    outside them. The reference has no LV contours in either."""
    views, results, ref = long_axis
    for sid in (10, 11):
        assert results[sid].status == "skipped", sid
        assert "short-axis LV rings" in results[sid].reason
        assert not any(k[0] == sid and "_LV_" in k[2] for k in ref)
