"""``heartsteer run``: every stage for one patient, without Snakemake (ARCHITECTURE §1, §11).

    heartsteer run --patient PATH --format dicom|nifti|png [--config FILE] --out DIR
                   [--patient-id ID] [--truth GUIDEPOINTS_DIR] [--no-report] [--quiet]

Runs, in order, exactly the stage commands the workflow's rules call, with the same
``--config`` file, and writes the §1 layout under DIR::

    DIR/segment/   guidepoints/, labels.nii.gz, overlays/, segment.json
    DIR/register/  mesh_ed.vtu, targets.h5, registration.json, pilot.yaml
    DIR/simulate/  pilot.h5, pilot.pvd + pilot/*.vtu
    DIR/control/   controlled.h5, controlled.pvd + controlled/*.vtu
    DIR/images/    images.pvd + images/*.vtm: the slices as planes in patient mm, per frame
    DIR/timing.json   wall seconds of every stage
    DIR/metrics.json  ARCHITECTURE §8 keys (heartsteer.report.metrics)
    DIR/report.html   the patient's page

Each stage writes all or nothing, so a failed run leaves the stages before it
complete and nothing half-written; the error is the failing stage's own one line.
``--truth`` (a guide-point folder of known contours, e.g. a phantom's
``truth/guidepoints``) adds ``contour_distance_mm_truth`` to the metrics.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

#: Stages in order; the keys of ``timing_s`` in metrics.json.
STAGES = ("segment", "register", "simulate", "control", "report")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help="run every stage for one patient: segment, register, pilot, control, metrics, report",
        description="Segment a patient's images, register the generic heart, simulate the pilot, steer the "
                    "controlled run onto the image contours, and write metrics.json and report.html.")
    p.add_argument("--patient", type=Path, required=True, metavar="PATH", help="patient image folder")
    p.add_argument("--format", choices=("dicom", "nifti", "png"), required=True, help="image format")
    p.add_argument("--config", type=Path, help="stage config YAML (simulation keys, segment:, register:, "
                                               "control:, report: sections)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="results folder of this patient")
    p.add_argument("--patient-id", help="patient id (default: the patient folder's name)")
    p.add_argument("--truth", type=Path, metavar="DIR",
                   help="guide-point folder of known true contours to measure against (phantoms)")
    p.add_argument("--no-report", action="store_true", help="stop after metrics.json (no report.html)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def stage_commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The ``heartsteer`` argument lists of each stage, as the workflow's rules give them."""
    out = args.out
    common = (["--config", str(args.config)] if args.config is not None else []) + \
             (["--quiet"] if args.quiet else [])
    segment = ["segment", "--input", str(args.patient), "--format", args.format, "--out", str(out / "segment")]
    if args.patient_id:
        segment += ["--patient-id", args.patient_id]
    return [
        ("segment", segment + common),
        ("register", ["register", "--contours", str(out / "segment" / "guidepoints"),
                      "--times", str(out / "segment" / "segment.json"), "--out", str(out / "register")] + common),
        ("simulate", ["simulate", "--mesh", str(out / "register" / "mesh_ed.vtu"),
                      "--out", str(out / "simulate" / "pilot.h5"), "--vtk", str(out / "simulate")] + common
                     + ["--config", str(out / "register" / "pilot.yaml")]),
        ("control", ["control", "--pilot", str(out / "simulate" / "pilot.h5"),
                     "--targets", str(out / "register" / "targets.h5"),
                     "--out", str(out / "control" / "controlled.h5"), "--vtk", str(out / "control")] + common),
    ]


def run(args: argparse.Namespace) -> int:
    from heartsteer.cli.main import build_parser
    from heartsteer.errors import InputError
    from heartsteer.io.atomic import atomic_path

    if not args.patient.exists():
        raise InputError(f"{args.patient}: patient folder not found")
    if args.truth is not None and not (args.truth / "SliceInfoFile.txt").is_file():
        raise InputError(f"{args.truth}: no SliceInfoFile.txt (--truth takes a guide-point folder)")
    args.out.mkdir(parents=True, exist_ok=True)
    parser = build_parser()
    timing: dict[str, float] = {}

    def write_timing() -> None:
        with atomic_path(args.out / "timing.json") as tmp:
            tmp.write_text(json.dumps({k: round(v, 3) for k, v in timing.items()}, indent=2) + "\n",
                           encoding="utf-8")

    for name, argv in stage_commands(args):
        t0 = time.perf_counter()
        stage_args = parser.parse_args(argv)
        stage_args.func(stage_args)
        timing[name] = time.perf_counter() - t0
        write_timing()

    from heartsteer.report.metrics import write_metrics

    t0 = time.perf_counter()
    images = ["export", "--images", str(args.patient), "--image-format", args.format,
              "--frame-times", str(args.out / "register" / "targets.h5"), "--out", str(args.out / "images")]
    images_args = parser.parse_args(images)
    images_args.func(images_args)
    metrics = write_metrics(args.out, timing=timing, truth=args.truth)
    if not args.no_report:
        argv = ["report", "--results", str(args.out), "--images", str(args.patient), "--image-format", args.format] \
            + (["--config", str(args.config)] if args.config else []) + (["--quiet"] if args.quiet else [])
        report_args = parser.parse_args(argv)
        report_args.func(report_args)
    timing["report"] = time.perf_counter() - t0
    write_timing()
    # Only the report's own time is new: update it rather than measure everything again.
    metrics["timing_s"]["report"] = round(timing["report"], 3)
    with atomic_path(args.out / "metrics.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False, default=float) + "\n", encoding="utf-8")
    cd = metrics["contour_distance_mm"]
    line = ", ".join(f"{k} {cd['pilot'].get(k, float('nan')):.2f} → {cd['controlled'].get(k, float('nan')):.2f} mm"
                     for k in ("lv_endo", "lv_epi", "rv_endo"))
    print(f"{args.out}: contour distance pilot → controlled: {line}; "
          f"{sum(timing.values()):.1f} s")
    return 0
