"""Benchmark of ``heartsteer.imaging.segment``: accuracy and speed; prints JSON (last line).

Phantoms (``heartsteer.imaging.phantom.make_phantom``, presets ``default`` and
``variant``): Dice of LV cavity, LV myocardium and RV cavity over all slices
and frames, and the symmetric mean contour distance (px) of LV endocardium,
LV epicardium and RV endocardium (free wall + septum) to the exact contours.

Real study (``$HEARTSTEER_DATA`` or ``../shared/data``, ``bivme-patient1``):
every short-axis slice and frame where biv-me's reference has a contour.
What is computed (see :func:`heartsteer.imaging.metrics.compare_with_reference`):

- ``ref_to_ours_mm``: mean distance from each reference point to our closed
  contour (point-to-segment), mm;
- ``symmetric_mm``: the mean of that and of the distance from our points to
  the reference polyline, where for an open reference (biv-me's LV
  epicardium leaves out the septum, which its RV septum contour gives; some
  RV free walls start mid-way) only our points within the reference's
  angular extent about our LV centre count and the reference is not closed;
- ``coverage``: fraction of reference contours for which we gave one.

``long_axis``: the study's long-axis views segmented guided by the short axis
(:func:`heartsteer.imaging.segment.segment_long_axis`), per view and kind the frames
compared and the mean distances ours → reference and reference → ours (mm; both open
curves: our LV curves run from annulus to annulus, the RV's to its most basal ring).

The reference LV epicardium is compared with our full LV epicardium (its
septal part lies outside the reference's angular extent); the reference RV
endocardium is SAX_RV_FREEWALL joined with SAX_RV_SEPTUM. Both contour
conventions are run (``edge``, the default, and ``bivme``).

Usage: ``.venv/bin/python bench/segment.py [--skip-phantom] [--skip-real]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from heartsteer.imaging import metrics  # noqa: E402
from heartsteer.imaging.segment import (  # noqa: E402
    SegmentOptions,
    produced_contours,
    reference_from_guidepoints,
    segment_stack,
)


def _round(x, n=3):
    if isinstance(x, dict):
        return {k: _round(v, n) for k, v in x.items()}
    if isinstance(x, float):
        return round(x, n)
    return x


def phantom_figures(name: str) -> dict:
    from heartsteer.imaging.phantom import make_phantom

    stack, labels, records = make_phantom(name)
    t0 = time.perf_counter()
    seg = segment_stack(stack)
    seconds = time.perf_counter() - t0
    pred = np.stack([s.labels for s in seg.slices])
    dice = metrics.dice_per_label(pred, labels)
    ref = reference_from_guidepoints(stack, records)
    produced, centres = produced_contours(seg)
    spacing = {s.slice_id: (1.0, 1.0) for s in stack.slices}  # pixels
    res = metrics.compare_with_reference(ref, produced, spacing=spacing, centres=centres)
    summ = metrics.summarize_comparison(ref, produced, res)
    truth_keys = {k[:2] for k in ref if k[2] == "lv_endocardium"}
    extra = sorted({k[:2] for k in produced if k[2] == "lv_endocardium"} - truth_keys)
    return {
        "dice": dice,
        "contour_distance_px": {k: v["symmetric_mm"] for k, v in summ.items()},
        "coverage": {k: v["coverage"] for k, v in summ.items()},
        "lv_frames_without_truth": len(extra),
        "slices": len(stack), "frames": stack.n_frames,
        "seconds": seconds,
    }


#: Long-axis contour kinds and the reference's guide-point types they are compared with.
_LAX_TYPES = {"lv_endocardium": ("LAX_LV_ENDOCARDIAL",), "lv_epicardium_free": ("LAX_LV_EPICARDIAL",),
              "rv_endocardium": ("LAX_RV_FREEWALL", "LAX_RV_SEPTUM")}


def long_axis_figures(views, results, records) -> dict:
    """Per long-axis view: status, and per kind the frames compared and the mean distances (mm)
    ours -> reference and reference -> ours (open curves both)."""
    ref: dict = {}
    for r in records:
        ref.setdefault((r.slice_id, r.frame, r.kind), []).append(r.points)
    out = {}
    for view, res in zip(views, results):
        figs: dict = {"status": res.status if res.ok else f"skipped: {res.reason}"}
        for kind, gp in _LAX_TYPES.items():
            to_ref, from_ref = [], []
            for f, c in enumerate(res.contours):
                theirs = [p for g in gp for p in ref.get((view.slice_id, f, g), [])]
                if kind not in c or not theirs:
                    continue
                ours, theirs = view.pixel_to_patient(c[kind]), np.vstack(theirs)
                to_ref.append(metrics.point_to_polyline(ours, theirs, closed=False).mean())
                from_ref.append(metrics.point_to_polyline(theirs, ours, closed=False).mean())
            if to_ref:
                figs[kind] = {"frames": len(to_ref), "ours_to_ref_mm": float(np.mean(to_ref)),
                              "ref_to_ours_mm": float(np.mean(from_ref))}
        out[str(view.slice_id)] = figs
    return out


def real_figures(data: Path, convention: str, stack, views=()) -> dict:
    from heartsteer.imaging.segment import segment_long_axis
    from heartsteer.io import gpfile

    records = gpfile.read_gpfiles(data / "guidepoints")
    t0 = time.perf_counter()
    options = SegmentOptions(contour_convention=convention)
    seg = segment_stack(stack, options=options)
    seconds = time.perf_counter() - t0
    t1 = time.perf_counter()
    lax = segment_long_axis(views, seg, options=options) if views else []
    lax_seconds = time.perf_counter() - t1
    ref = reference_from_guidepoints(stack, records)
    produced, centres = produced_contours(seg)
    spacing = {s.slice_id: tuple(s.pixel_spacing) for s in stack.slices}
    res = metrics.compare_with_reference(ref, produced, spacing=spacing, centres=centres)
    summ = metrics.summarize_comparison(ref, produced, res)
    ref_frames = {k[:2] for k in ref}
    invented = sorted({k[:2] for k in produced} - ref_frames)
    return {
        "convention": convention,
        "contours": summ,
        "slices": {str(s.slice_id): s.status if s.ok else f"skipped: {s.reason}" for s in seg.slices},
        "frames_with_contours_but_no_reference": [list(k) for k in invented],
        "seconds": seconds,
        "long_axis": long_axis_figures(views, lax, records),
        "long_axis_seconds": lax_seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-phantom", action="store_true")
    ap.add_argument("--skip-real", action="store_true")
    args = ap.parse_args()
    out: dict = {"benchmark": "segment"}
    if not args.skip_phantom:
        out["phantom"] = {name: phantom_figures(name) for name in ("default", "variant")}
    data = Path(os.environ.get("HEARTSTEER_DATA", REPO.parent / "shared" / "data")) / "bivme-patient1"
    if not args.skip_real:
        if data.is_dir():
            from heartsteer.io import dicom

            t0 = time.perf_counter()
            study = dicom.read_study(data / "dicom", patient_id="bivme-patient1")
            stack = study.short_axis
            read_s = time.perf_counter() - t0
            out["real"] = {c: real_figures(data, c, stack, study.long_axis) for c in ("edge", "bivme")}
            out["real"]["read_seconds"] = read_s
            out["real"]["frames"] = stack.n_frames
            out["real"]["slices"] = len(stack)
        else:
            out["real"] = f"skipped: {data} not found"
    print(json.dumps(_round(out)))


if __name__ == "__main__":
    main()
