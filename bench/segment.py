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


def real_figures(data: Path, convention: str, stack) -> dict:
    from heartsteer.io import gpfile

    records = gpfile.read_gpfiles(data / "guidepoints")
    t0 = time.perf_counter()
    seg = segment_stack(stack, options=SegmentOptions(contour_convention=convention))
    seconds = time.perf_counter() - t0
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
            stack = dicom.read(data / "dicom", patient_id="bivme-patient1")
            read_s = time.perf_counter() - t0
            out["real"] = {c: real_figures(data, c, stack) for c in ("edge", "bivme")}
            out["real"]["read_seconds"] = read_s
            out["real"]["frames"] = stack.n_frames
            out["real"]["slices"] = len(stack)
        else:
            out["real"] = f"skipped: {data} not found"
    print(json.dumps(_round(out)))


if __name__ == "__main__":
    main()
