"""``heartsteer segment``: contours and label maps of a patient's short-axis cine (and long-axis views).

Writes, under ``--out DIR`` (all or nothing: a temporary folder renamed when complete)::

    DIR/guidepoints/GPFile_NNN.txt      biv-me guide points, one file per frame
    DIR/guidepoints/SliceInfoFile.txt   slice geometry
    DIR/labels.nii.gz                   ACDC labels (row, col, slice, frame) of the short axis
    DIR/overlays/slice_NNN.png          contours drawn on every frame of each slice
    DIR/segment.json                    per-slice status and reasons, method, options; ``cycle``:
                                        the images' frame times (s), the image cycle they lie in
                                        (``cycle_s``: DICOM NominalInterval, else the frames' count
                                        times their interval), and the ED and ES frames when the
                                        images give them (Info.cfg)

Methods: ``opencv`` segments the images (a DICOM study's long-axis views too, guided by the
short-axis result, unless ``segment.long_axis: false``: ``LAX_`` contours, and the views in
SliceInfoFile.txt); ``labels`` takes given label maps
(ACDC ``{id}_frameNN_gt.nii.gz``, NIfTI input only); ``guidepoints`` takes
biv-me GP files (``--guidepoints DIR`` or the config's ``segment.guidepoints``, default
``PATH/guidepoints``) and
passes them through after checking them against the images.

Privacy: only the configured patient id (``--patient-id``, default the input
folder's name) is written or printed; no DICOM header field is. The id must be
1-64 letters, digits, '.', '_' or '-', starting with a letter or digit
(:func:`heartsteer.config.check_patient_id`): path separators, ``..`` and
HTML-special characters are refused (exit 2), never escaped or rewritten.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from heartsteer.cli._config_file import SEGMENT_METHODS
from heartsteer.errors import InputError

FORMATS = ("dicom", "nifti", "png")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment", help="segment a short-axis cine: biv-me guide points, labels.nii.gz, overlays",
        description="Find the LV endo- and epicardium and the RV endocardium in every slice and frame.")
    p.add_argument("--input", type=Path, required=True, metavar="PATH", help="patient folder")
    p.add_argument("--format", choices=FORMATS, required=True, help="input format")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (replaced as a whole)")
    p.add_argument("--config", type=Path, help="YAML config; its 'segment' mapping sets method and options")
    p.add_argument("--patient-id", help="patient id written to the outputs (default: the input folder's name)")
    p.add_argument("--method", choices=SEGMENT_METHODS, help="segmentation method (default: config, else opencv)")
    p.add_argument("--guidepoints", type=Path, metavar="DIR",
                   help="folder of GPFile_NNN.txt for --method guidepoints (default PATH/guidepoints)")
    p.add_argument("--no-overlays", action="store_true", help="skip the overlay pictures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _read_stack(args: argparse.Namespace, patient_id: str, *, long_axis: bool = False):
    """The short-axis stack and, for a DICOM study read with ``long_axis``, its long-axis views."""
    if not args.input.exists():
        raise InputError(f"{args.input}: input not found")
    if args.format == "dicom":
        from heartsteer.io import dicom

        if long_axis:
            study = dicom.read_study(args.input, patient_id=patient_id)
            return study.short_axis, study.long_axis
        return dicom.read(args.input, patient_id=patient_id), []
    if args.format == "nifti":
        from heartsteer.io import nifti

        return nifti.read(args.input, patient_id=patient_id), []
    from heartsteer.io import png

    return png.read(args.input, patient_id=patient_id), []


def _segment(args, stack, method: str, options, progress):
    import numpy as np

    from heartsteer.imaging import segment as seg

    if method == "opencv":
        return seg.segment_stack(stack, options=options, progress=progress), None
    if method == "labels":
        given = stack.extra.get("labels") or {}
        if not given:
            raise InputError(
                f"{args.input}: --method labels needs label maps ({{id}}_frameNN_gt.nii.gz beside a NIfTI input)"
            )
        per_slice = []
        for k, sl in enumerate(stack.slices):
            vol = np.zeros((sl.n_frames,) + sl.shape, np.uint8)
            for f, lab in given.items():
                vol[f] = lab[k]
            per_slice.append(vol)
        return seg.segmentation_from_labels(stack, per_slice, options=options), None
    from heartsteer.io import gpfile

    folder = args.guidepoints or (args.input / "guidepoints" if (args.input / "guidepoints").is_dir() else args.input)
    records = gpfile.read_gpfiles(folder)
    info_path = folder / "SliceInfoFile.txt"
    infos = gpfile.read_slice_info(info_path) if info_path.is_file() else None
    _check_guidepoints(stack, records, infos, folder)
    return seg.segmentation_from_guidepoints(stack, records, min_slices=1), (records, infos)


def _check_guidepoints(stack, records, infos, folder: Path) -> None:
    """The GP files must fit the images: frames in range, and slice geometry matching where both know it."""
    import numpy as np

    bad = sorted({r.frame for r in records if not 0 <= r.frame < stack.n_frames})
    if bad:
        raise InputError(f"{folder}: guide points for frame(s) {bad[:5]} but the images have {stack.n_frames} frames")
    sax_ids = {s.slice_id for s in stack.slices}
    if not any(r.slice_id in sax_ids for r in records):
        raise InputError(f"{folder}: no guide point belongs to the short-axis slices {sorted(sax_ids)}")
    if infos:
        known = {i.slice_id for i in infos}
        unknown = sorted({r.slice_id for r in records} - known)
        if unknown:
            raise InputError(f"{folder}: guide points on slice(s) {unknown[:5]} that SliceInfoFile.txt "
                             f"does not list (it has {sorted(known)})")
    for info in infos or []:
        if info.slice_id in sax_ids:
            sl = stack.by_id(info.slice_id)
            if (
                np.abs(info.position - sl.position).max() > 0.5
                or np.abs(info.orientation - sl.orientation).max() > 1e-3
            ):
                raise InputError(
                    f"{folder}/SliceInfoFile.txt: slice {info.slice_id} does not match the images' geometry"
                )


def _write_labels(stack, path: Path, labels) -> None:
    """labels.nii.gz on the stack's least-squares slice grid; real stacks are a little
    uneven, which a label volume can bear."""
    from heartsteer.io import nifti

    try:
        nifti.write_label_volume(stack, path, labels, grid_tolerance=0.5)
    except ValueError as exc:
        print(f"heartsteer segment: labels.nii.gz not written: {exc}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from heartsteer.cli._common import Progress
    from heartsteer.cli._config_file import read_stage_config, section
    from heartsteer.config import check_patient_id
    from heartsteer.imaging.segment import SegmentOptions, guide_point_records, lax_guide_point_records
    from heartsteer.io import gpfile
    from heartsteer.io.atomic import atomic_dir

    config = section(read_stage_config(args.config), "segment")
    method = args.method or config.pop("method", None) or "opencv"
    config.pop("method", None)
    folder = config.pop("guidepoints", None)
    if args.guidepoints is None and folder is not None:
        args.guidepoints = Path(str(folder))
    if method not in SEGMENT_METHODS:
        raise InputError(f"segment method must be one of {', '.join(SEGMENT_METHODS)}, got {method!r}")
    options = SegmentOptions.from_mapping(config)
    if args.patient_id is not None:
        patient_id = check_patient_id(args.patient_id)
    else:
        patient_id = args.input.resolve().name or "patient"
        check_patient_id(patient_id, source="patient id (the input folder's name; give --patient-id)")

    t0 = time.perf_counter()
    stack, views = _read_stack(args, patient_id, long_axis=method == "opencv" and options.long_axis)
    progress = Progress(f"segment {patient_id}", enabled=not args.quiet, unit="slice")
    try:
        segmentation, passthrough = _segment(args, stack, method, options, progress)
    finally:
        progress.close()
    long_axis = []
    if views:
        from heartsteer.imaging.segment import segment_long_axis

        long_axis = segment_long_axis(views, segmentation, options=options)
    seconds = time.perf_counter() - t0

    with atomic_dir(args.out) as tmp:
        gp_dir = tmp / "guidepoints"
        if passthrough is not None:
            records, infos = passthrough
            gpfile.write_gpfiles(gp_dir, records, n_frames=max(stack.n_frames, 1 + max(r.frame for r in records)))
            gpfile.write_slice_info(gp_dir / "SliceInfoFile.txt", infos if infos else stack.slices)
        else:
            lax_ok = [(v, r) for v, r in zip(views, long_axis) if r.ok]
            records = guide_point_records(segmentation) + lax_guide_point_records(
                [v for v, _ in lax_ok], [r for _, r in lax_ok])
            gpfile.write_gpfiles(gp_dir, sorted(records, key=lambda r: r.frame), n_frames=stack.n_frames)
            gpfile.write_slice_info(gp_dir / "SliceInfoFile.txt", [*stack.slices, *(v for v, _ in lax_ok)])
        shapes = {s.labels.shape[1:] for s in segmentation.slices}
        if len(shapes) > 1:  # series of different matrix sizes: pad to the largest
            rows = max(r for r, _ in shapes)
            cols = max(c for _, c in shapes)
            labels = np.zeros((len(segmentation.slices), stack.n_frames, rows, cols), np.uint8)
            for k, s in enumerate(segmentation.slices):
                labels[k, :, : s.labels.shape[1], : s.labels.shape[2]] = s.labels
        else:
            labels = np.stack([s.labels for s in segmentation.slices])
        _write_labels(stack, tmp / "labels.nii.gz", labels)
        if not args.no_overlays:
            from heartsteer.report.overlays import write_segmentation_overlays

            write_segmentation_overlays(tmp / "overlays", segmentation, long_axis=zip(views, long_axis))
        summary = {
            "patient": patient_id,
            "method": method,
            "seconds": round(seconds, 3),
            "slices": [
                {"slice_id": s.slice_id, "status": s.status, "reason": s.reason,
                 "frames_with_contours": int(sum(1 for c in s.contours if c)),
                 "frame_notes": {str(f): n for f, n in enumerate(s.frame_notes) if n}}
                for s in [*segmentation.slices, *long_axis]
            ],
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()},
        }
        # the images' own frame times: the clinical indices' ejection and filling rates are in the
        # patient's time, not the simulation's (whose beat has its own period)
        first = stack.slices[0]
        summary["cycle"] = {"frame_times_s": [float(t) for t in first.frame_times]}
        if first.cycle is not None:
            # the cycle the frames lie in: registration places a study of a few frames (ED and ES)
            # at its real phases by it (heartsteer register --times)
            given = first.meta.get("cycle_s") == first.cycle   # Slice.cycle keeps the source's when it can
            summary["cycle"].update(cycle_s=first.cycle, cycle_source="NominalInterval" if given
                                    else "frames spread evenly over the cycle")
        if stack.extra.get("format") == "nifti" and stack.es_frame is not None:
            # ACDC Info.cfg names the ED and ES frames: the clinical indices use them (ARCHITECTURE §12)
            summary["cycle"].update(ed_frame=int(stack.ed_frame or 0), es_frame=int(stack.es_frame),
                                    source="Info.cfg")
        (tmp / "segment.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    skipped = {**segmentation.skipped, **{r.slice_id: r.reason for r in long_axis if not r.ok}}
    if skipped and not args.quiet:
        for sid, reason in skipped.items():
            print(f"heartsteer segment: slice {sid} skipped: {reason}", file=sys.stderr)
    return 0
