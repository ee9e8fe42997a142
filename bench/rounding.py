"""Do inputs a micrometre apart give the same run? The real study from its reference contours,
as given and with every guide point moved by 1 µm.

    .venv/bin/python bench/rounding.py [--offset-um 1] [--out DIR] [--phantom]

Runs ``heartsteer run`` on ``bivme-patient1`` (``../shared/data`` or ``$HEARTSTEER_DATA``)
with its reference contours as input (``segment.method: guidepoints``), once as given and
once with every point moved by ``--offset-um`` micrometres along (1, 1, 1)/√3, far below
the contours' precision (biv-me's are pixel-stepped, 1.4 mm). ``--phantom`` runs
phantom01 from its true contours instead. Compares the two
(:func:`heartsteer.report.sensitivity.compare_runs`): whether every discrete choice is the
same (generic heart, RV apex, the pilot's warp back-offs, each control window's fallback),
and how far the figures moved (mm, and relative for the rest). Issue #19's aim: the same
choices, and no figure in mm moved by more than 0.02. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("HEARTSTEER_DATA", REPO.parent / "shared" / "data"))


def run(name: str, images: Path, fmt: str, guidepoints: Path, truth: Path, out: Path) -> dict:
    config = out.parent / f"{name}.yaml"
    config.write_text(f"segment:\n  method: guidepoints\n  guidepoints: {guidepoints}\n", encoding="utf-8")
    exe = Path(sys.executable).with_name("heartsteer")
    t0 = time.perf_counter()
    r = subprocess.run([str(exe), "run", "--patient", str(images), "--format", fmt, "--out", str(out),
                        "--config", str(config), "--patient-id", name, "--truth", str(truth), "--no-report",
                        "--quiet"], capture_output=True, text=True)
    entry = {"exit": r.returncode, "wall_s": round(time.perf_counter() - t0, 1)}
    if r.returncode != 0:
        entry["error"] = (r.stderr.strip().splitlines() or [""])[-1]
    print(f"{name}: {json.dumps(entry)}", file=sys.stderr)
    return entry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--offset-um", type=float, default=1.0, help="how far every guide point moves (µm)")
    parser.add_argument("--out", type=Path, help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--phantom", action="store_true", help="phantom01 from its true contours")
    args = parser.parse_args()
    from heartsteer.io import gpfile
    from heartsteer.report.sensitivity import compare_runs, figures

    if args.phantom:
        patient = REPO / "sample_data" / "phantom01"
        images, fmt, reference = patient / "nifti", "nifti", patient / "truth" / "guidepoints"
    else:
        patient = DATA / "bivme-patient1"
        images, fmt, reference = patient / "dicom", "dicom", patient / "guidepoints"
        if not images.is_dir():
            sys.exit(f"{patient} is absent (set HEARTSTEER_DATA)")
    base = args.out or Path(tempfile.mkdtemp(prefix="heartsteer_rounding_"))
    base.mkdir(parents=True, exist_ok=True)
    moved = gpfile.translate_gpfiles(reference, base / "guidepoints_moved",
                                     np.full(3, args.offset_um * 1e-3 / np.sqrt(3.0)))
    runs = {"as_given": run("as_given", images, fmt, reference, reference, base / "as_given"),
            "moved": run("moved", images, fmt, moved, reference, base / "moved")}
    result: dict = {"patient": patient.name, "offset_um": args.offset_um, "runs": runs, "results_dir": str(base)}
    if all(r["exit"] == 0 for r in runs.values()):
        comparison = compare_runs(base / "as_given", base / "moved")
        given = figures(base / "as_given")
        result.update(choices_same=comparison["choices_same"], choices_differ=comparison["choices_differ"],
                      max_abs_difference_mm=comparison["max_abs_difference_mm"],
                      largest_mm=comparison["largest_mm"],
                      max_relative_difference=comparison["max_relative_difference"],
                      largest_relative=comparison["largest_relative"],
                      controlled_mm={k.split(".")[-1]: round(v, 4) for k, v in given.items()
                                     if k.startswith("contour_distance_mm_truth.controlled.")},
                      differences={k: v for k, v in comparison["differences"].items() if v != 0.0},
                      met=comparison["choices_same"] and comparison["max_abs_difference_mm"] <= 0.02)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
