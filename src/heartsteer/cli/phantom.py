"""``heartsteer phantom``: write a synthetic cine patient with its ground truth.

Usage::

    heartsteer phantom --out DIR [--preset default|variant|random] [--format nifti|dicom|png|all]
                       [--id ID] [--seed N] [--slices N] [--frames N]

``--preset random`` draws the anatomy and the acquisition from the seed
(:func:`heartsteer.imaging.phantom_random.random_case`: the ranges of issue #21): the
slice count, the frames (ED and ES only at their real times, or 8-30 over the
cycle), tilt, roll, spacing, coverage, breath-hold offsets, noise and bias all come
from the draw. ``--slices N`` and ``--frames N`` override the draw's (the stack then
keeps the draw's first slice and spacing; ``--frames 2`` is ED and ES at their real
times, more frames are evenly spaced over the cycle). The seed also seeds the noise.

Layout written (``DIR/<id>/`` is replaced as a whole, atomically)::

    DIR/<id>/
      nifti/                      ACDC layout (ARCHITECTURE §4)
        <id>_4d.nii.gz            image (x = row, y = column, slice, frame), integers (uint8 here)
        Info.cfg                  ED, ES, NbFrame (1-based)
        <id>_frameNN.nii.gz       3-D image of ED and of ES
        <id>_frameNN_gt.nii.gz    label map of every frame NN = 01 ... (0 bg, 1 RV, 2 LV myo, 3 LV cavity)
      dicom/
        slice_SSS/frame_TTT.dcm   one MR series per slice (SeriesNumber = slice id), one file per frame
      png/                        only with --format png or all
        geometry.json, slices/<slice id>/<frame>.png
      truth/
        guidepoints/GPFile_NNN.txt   true contours per frame (biv-me format, ARCHITECTURE §5; 0.1 mm)
        guidepoints/SliceInfoFile.txt
        labels.nii.gz             all label maps, (x, y, slice, frame) uint8, same affine as the image
        truth.json                anatomy, frame times, phase, exact LV/RV volumes (mL), EF, ED/ES frames;
                                  for --preset random also the draw ("case": what was drawn, the
                                  acquisition keywords) and, with breath-hold offsets, the offsets
        guidepoints_anatomical/   --preset random with breath-hold offsets only: the true contours
                                  where the heart is (guidepoints/ shows it where each slice's
                                  images do, displaced by the slice's offset; see below)
        indices.json              the true clinical indices (ARCHITECTURE §12 keys where known):
                                  volumes, EF, rates, mass, thickness per AHA segment, mid-ventricular strain

Slice ids are 1 ... n from base to apex in every format, so contours from any
of them compare with ``truth/guidepoints`` by slice id.

Which truth: ``truth/guidepoints`` (and the labels) are the *image truth*, the heart as
each slice's images show it: what a perfect segmentation returns. With breath-hold
offsets the heart moved between breath holds while the written slice geometry stays
the prescribed one, so these contours are not sections of one heart;
``truth/guidepoints_anatomical`` are (the sections of the one heart whose volumes
truth.json and indices.json give): what a perfect 3-D model passes through. ``--format`` takes one
name, a comma-separated list or ``all``; the default writes NIfTI and DICOM.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from heartsteer import __version__
from heartsteer.config import check_patient_id
from heartsteer.errors import InputError
from heartsteer.imaging.phantom import (
    PRESETS,
    anatomical_contours,
    ed_es_times,
    make_phantom,
    phantom_indices,
)

FORMATS = ("nifti", "dicom", "png")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "phantom",
        help="write a synthetic cine MRI patient with known ground truth",
        description="Write a synthetic cine MRI patient (analytic beating heart, bSSFP-like images) "
                    "with its ground truth: labels, true contours and volumes.",
        epilog="Layout written" + __doc__.split("Layout written", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="parent folder; writes DIR/<id>/")
    p.add_argument("--preset", default="default", choices=[*sorted(PRESETS), "random"],
                   help="anatomy (default: default); random draws anatomy and acquisition from --seed")
    p.add_argument("--format", default="nifti,dicom", metavar="FMT",
                   help="nifti, dicom, png, a comma-separated list, or all (default: nifti,dicom)")
    p.add_argument("--id", default="phantom", dest="patient_id", metavar="ID",
                   help="patient id: folder and file names, DICOM PatientName/PatientID (default: phantom)")
    p.add_argument("--seed", default=0, type=int, metavar="N",
                   help="noise seed, and for --preset random the draw's (default: 0)")
    p.add_argument("--slices", type=int, metavar="N",
                   help="short-axis slices (default: 8; --preset random: the draw's)")
    p.add_argument("--frames", type=int, metavar="N",
                   help="frames per cycle (default: 20; --preset random: the draw's)")
    p.set_defaults(func=run)


def _formats(text: str) -> list[str]:
    names = [w.strip().lower() for w in text.split(",") if w.strip()]
    if names == ["all"]:
        return list(FORMATS)
    bad = [n for n in names if n not in FORMATS]
    if bad or not names:
        raise InputError(f"--format {text!r}: expected nifti, dicom, png, a comma-separated list of them, or all")
    return [f for f in FORMATS if f in names]


def run(args: argparse.Namespace) -> int:
    from heartsteer.io import dicom, gpfile, nifti, png
    from heartsteer.io.atomic import atomic_dir

    formats = _formats(args.format)
    pid = check_patient_id(args.patient_id, source="--id")
    if args.slices is not None and not 1 <= args.slices <= 64:
        raise InputError(f"--slices {args.slices}: expected 1 ... 64")
    if args.frames is not None and not 2 <= args.frames <= 200:
        raise InputError(f"--frames {args.frames}: expected 2 ... 200")
    if args.preset == "random" and args.seed < 0:
        raise InputError(f"--seed {args.seed}: --preset random needs a seed >= 0")

    case = None
    if args.preset == "random":
        from heartsteer.imaging.phantom_random import random_case

        case = random_case(args.seed)
        anatomy, kwargs = case.anatomy, _overridden(case, args.slices, args.frames)
    else:
        anatomy = args.preset
        kwargs = {"n_slices": 8 if args.slices is None else args.slices,
                  "n_frames": 20 if args.frames is None else args.frames}
    stack, labels, contours = make_phantom(anatomy, **kwargs, seed=args.seed, patient_id=pid)
    frames = {"frame_times": kwargs["frame_times"]} if "frame_times" in kwargs else {"n_frames": kwargs["n_frames"]}
    per_frame = {f: labels[:, f] for f in range(stack.n_frames)}
    target = args.out / pid
    with atomic_dir(target) as tmp:
        if "nifti" in formats:
            nifti.write(stack, tmp / "nifti", patient_id=pid, labels=per_frame)
        if "dicom" in formats:
            # NominalInterval: each slice's cycle, the phantom's own (frames that do not span it cannot tell it)
            dicom.write(stack, tmp / "dicom", patient_id=pid)
        if "png" in formats:
            png.write(stack, tmp / "png", patient_id=pid)
        truth = tmp / "truth"
        gp = truth / "guidepoints"
        gpfile.write_gpfiles(gp, contours, n_frames=stack.n_frames, decimals=1)
        gpfile.write_slice_info(gp / "SliceInfoFile.txt", stack.slices)
        if "breath_hold_offsets_lps_mm" in stack.extra["truth"]:
            gp_heart = truth / "guidepoints_anatomical"
            gpfile.write_gpfiles(gp_heart, anatomical_contours(contours, stack.extra["truth"]),
                                 n_frames=stack.n_frames, decimals=1)
            gpfile.write_slice_info(gp_heart / "SliceInfoFile.txt", stack.slices)
        nifti.write_label_volume(stack, truth / "labels.nii.gz", labels)
        record = {
            "patient": pid,
            "preset": args.preset,
            "heartsteer_version": __version__,
            "formats": formats,
            "n_slices": len(stack),
            "n_frames": stack.n_frames,
            "slice_ids_base_to_apex": [s.slice_id for s in stack],
            "units": {"length": "mm", "time": "s", "volume": "mL"},
            **stack.extra["truth"],
        }
        if case is not None:
            record["case"] = {**case.record(), "acquisition_used": kwargs}
        (truth / "truth.json").write_text(json.dumps(record, indent=1, default=_json_default) + "\n", encoding="utf-8")
        indices = {"patient": pid, "preset": args.preset, "units": {"length": "mm", "time": "s", "volume": "mL",
                                                                    "mass": "g", "strain": "percent"},
                   **phantom_indices(anatomy, **frames)}
        (truth / "indices.json").write_text(json.dumps(indices, indent=1, default=_json_default) + "\n",
                                            encoding="utf-8")
    print(f"wrote {target} ({', '.join(formats)} + truth)")
    return 0


def _overridden(case, slices: int | None, frames: int | None) -> dict:
    """The draw's make_phantom keywords with --slices / --frames put in."""
    kwargs = dict(case.acquisition)
    kwargs["matrix"] = tuple(kwargs["matrix"])
    if slices is not None:
        kwargs["n_slices"] = slices
        offsets = kwargs.get("breath_hold_offsets")
        if offsets is not None:  # the draw's offsets, the last one repeated for added slices
            kwargs["breath_hold_offsets"] = [offsets[min(k, len(offsets) - 1)] for k in range(slices)]
    if frames is not None:
        kwargs.pop("frame_times", None)
        kwargs.pop("n_frames", None)
        if frames == 2:
            kwargs["frame_times"] = ed_es_times(case.anatomy).tolist()
        else:
            kwargs["n_frames"] = frames
    return kwargs


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
