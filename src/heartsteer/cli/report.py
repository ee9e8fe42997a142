"""``heartsteer report``: a patient's self-contained ``report.html`` (ARCHITECTURE §10).

    heartsteer report --results R [--images PATH [--image-format F]] [--config FILE] [--out R/report.html]

Reads the results folder of ARCHITECTURE §1 (whatever stages have run) and
``R/metrics.json`` (computed and written when missing: the report stage's output) and
``R/indices.csv`` (its clinical indices as one row). The
page inlines every picture and its data and makes no network request. ``--images``
gives the patient's MR images (else the label maps of ``R/segment/labels.nii.gz``
stand in). ``--paraview DIR`` also writes the ParaView series of the pilot, the
controlled run (with ``deviation_from_pilot``) and the image planes to DIR.
The config's ``report:`` section is described in :mod:`heartsteer.report.options`.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from heartsteer.cli._common import Progress


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report", help="write a patient's self-contained report.html",
        description="Summary, segmentation and registration overlays, pilot against controlled contours, "
                    "node paths, error and effort, 3D snapshots and an interactive 3D view, in one HTML file.")
    p.add_argument("--results", type=Path, required=True, metavar="DIR", help="patient results folder")
    p.add_argument("--out", type=Path, metavar="FILE.html", help="output page (default RESULTS/report.html)")
    p.add_argument("--config", type=Path, help="YAML config; its report: section chooses frames, nodes, views")
    p.add_argument("--images", type=Path, metavar="PATH",
                   help="the patient's image folder (DICOM, NIfTI, PNG) or a segment folder")
    p.add_argument("--image-format", choices=("dicom", "nifti", "png", "segment"),
                   help="format of --images (default: detected)")
    p.add_argument("--paraview", type=Path, metavar="DIR",
                   help="also write ParaView series (pilot, controlled, images) to DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def write_paraview(results: Path, out: Path, *, images: Path | None, image_format: str | None) -> list[Path]:
    """ParaView series of a results folder: pilot.pvd, controlled.pvd (with deviation) and images.pvd."""
    from heartsteer.cli.export import export_images, export_trajectory
    from heartsteer.io.targets import read_frame_times

    written = []
    pilot = results / "simulate" / "pilot.h5"
    controlled = results / "control" / "controlled.h5"
    if pilot.is_file():
        written.append(export_trajectory(pilot, out, name="pilot"))
    if controlled.is_file():
        mesh = results / "register" / "mesh_ed.vtu"
        written.append(export_trajectory(controlled, out, pilot=pilot if pilot.is_file() else None, name="controlled",
                                         heart_mesh=mesh if mesh.is_file() else None))
    source = images if images is not None else (results / "segment" if (results / "segment").is_dir() else None)
    if source is not None:
        targets = results / "register" / "targets.h5"
        times = read_frame_times(targets) if targets.is_file() else None
        written.append(export_images(source, out, image_format=image_format if images is not None else "segment",
                                     frame_times=times))
    return written


def run(args: argparse.Namespace) -> int:
    from heartsteer.cli._config_file import read_stage_config, section
    from heartsteer.errors import InputError
    from heartsteer.report.options import report_options
    from heartsteer.report.patient import write_patient_report

    if not args.results.is_dir():
        raise InputError(f"{args.results}: results folder not found")
    options = report_options(section(read_stage_config(args.config), "report"))
    t0 = time.perf_counter()
    progress = Progress(f"report {args.results.name}", enabled=not args.quiet, unit="stage")
    try:
        page = write_patient_report(args.results, args.out, images=args.images, image_format=args.image_format,
                                    options=options, progress=progress)
        if args.paraview is not None:
            for pvd in write_paraview(args.results, args.paraview, images=args.images,
                                      image_format=args.image_format):
                print(pvd)
    finally:
        progress.close()
    _record_report_time(args.results / "metrics.json", time.perf_counter() - t0)
    _ensure_indices(args.results)
    print(page)
    return 0


def _ensure_indices(results: Path) -> None:
    """``indices.csv`` beside ``metrics.json`` (a report stage output): from the metrics' ``clinical``
    block, computing the metrics again when an older ``metrics.json`` lacks it."""
    import json

    from heartsteer.report.metrics import write_indices, write_metrics

    if (results / "indices.csv").is_file() or not (results / "metrics.json").is_file():
        return
    metrics = json.loads((results / "metrics.json").read_text(encoding="utf-8"))
    if "clinical" not in metrics:
        timing = metrics.get("timing_s")
        metrics = write_metrics(results, timing=timing)
    write_indices(results, metrics)


def _record_report_time(path: Path, seconds: float) -> None:
    """Put the report stage's own wall time into ``metrics.json`` when nothing has yet."""
    import json

    from heartsteer.io.atomic import atomic_path

    if not path.is_file():
        return
    metrics = json.loads(path.read_text(encoding="utf-8"))
    timing = metrics.setdefault("timing_s", {})
    if timing.get("report"):
        return
    timing["report"] = round(seconds, 3)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False, default=float) + "\n", encoding="utf-8")
