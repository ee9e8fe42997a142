"""One ``heartsteer run`` per patient: stage times and how closely the hearts follow the contours.

    .venv/bin/python bench/patient.py [--quick] [--out DIR]

Patients: the two sample phantoms (against their true contours, ``truth/guidepoints``)
and, when ``../shared/data`` (or ``$HEARTSTEER_DATA``) is there, the real study
``bivme-patient1`` against its reference contours, three times: with the reference
contours as input (``segment.method: guidepoints``), with heartsteer's own segmentation
(default settings), and with its own segmentation drawing the contours as biv-me's
annotators do (``segment.contour_convention: bivme``, like for like with the reference).
``--quick`` runs phantom01 only.

For each run: the exit status (a failed stage gives its one-line reason), wall seconds
per stage (``timing.json``), and the contour distances (mean over frames and slices, mm)
of the pilot and of the controlled heart to the reference, per type, with the goals of
issue #5 (1.0 / 1.0 / 1.5 mm on phantoms, 2.0 / 2.5 / 3.0 mm on the real study). When the
controlled run fails, the pilot's figures are still measured. The last line is one JSON
object.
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

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("HEARTSTEER_DATA", REPO.parent / "shared" / "data"))
PHANTOM_GOALS = {"lv_endo": 1.0, "lv_epi": 1.0, "rv_endo": 1.5}
REAL_GOALS = {"lv_endo": 2.0, "lv_epi": 2.5, "rv_endo": 3.0}


def pilot_distances(results: Path, reference: Path) -> dict:
    """Contour distances of the pilot alone (when the controlled run is missing)."""
    from heartsteer.io import gpfile, hdf5, meshvtu
    from heartsteer.io.targets import read_frame_times
    from heartsteer.registration import PilotSampler, contour_distances_over_time, contour_set, contour_surfaces

    mesh = meshvtu.read(results / "register" / "mesh_ed.vtu", name="heart")
    contours = contour_set(gpfile.read_gpfiles(reference), gpfile.read_slice_info(reference / "SliceInfoFile.txt"))
    pilot = hdf5.read(results / "simulate" / "pilot.h5")
    summary, _ = contour_distances_over_time(PilotSampler(pilot.time, pilot.positions, pilot.velocities),
                                             contour_surfaces(mesh), contours,
                                             read_frame_times(results / "register" / "targets.h5"))
    return {k: round(v["symmetric_mm"], 3) for k, v in summary.items() if "symmetric_mm" in v}


def run_patient(name: str, images: Path, fmt: str, reference: Path, goals: dict, out: Path,
                config: Path | None = None) -> dict:
    exe = Path(sys.executable).with_name("heartsteer")
    cmd = [str(exe), "run", "--patient", str(images), "--format", fmt, "--out", str(out),
           "--patient-id", name, "--truth", str(reference), "--quiet"]
    if config is not None:
        cmd += ["--config", str(config)]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    entry: dict = {"exit": r.returncode, "wall_s": round(wall, 1), "goals_mm": goals}
    timing = out / "timing.json"
    if timing.is_file():
        entry["timing_s"] = json.loads(timing.read_text())
    if r.returncode != 0:
        entry["error"] = (r.stderr.strip().splitlines() or [""])[-1]
    metrics = out / "metrics.json"
    if r.returncode == 0 and metrics.is_file():
        m = json.loads(metrics.read_text())
        entry["pilot_mm"] = {k: round(v, 3) for k, v in m["contour_distance_mm_truth"]["pilot"].items()}
        entry["controlled_mm"] = {k: round(v, 3) for k, v in m["contour_distance_mm_truth"]["controlled"].items()}
        entry["met"] = all(entry["controlled_mm"][k] <= g for k, g in goals.items())
        entry["targets"] = m["targets"]
        entry["mesh"] = m["mesh"]
        entry["smoothness"] = m["smoothness"]
        entry["pattern"] = m["pattern"]
    elif (out / "simulate" / "pilot.h5").is_file():
        entry["pilot_mm"] = pilot_distances(out, reference)
        entry["met"] = False
    print(f"{name}: {json.dumps(entry)}", file=sys.stderr)
    return entry


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="phantom01 only")
    parser.add_argument("--out", type=Path, help="keep the results here (default: a temporary folder)")
    args = parser.parse_args()
    base = args.out or Path(tempfile.mkdtemp(prefix="heartsteer_bench_"))
    sample = REPO / "sample_data"
    jobs = [("phantom01", sample / "phantom01/nifti", "nifti", sample / "phantom01/truth/guidepoints",
             PHANTOM_GOALS, None)]
    if not args.quick:
        jobs.append(("phantom02", sample / "phantom02/dicom", "dicom", sample / "phantom02/truth/guidepoints",
                     PHANTOM_GOALS, None))
        real = DATA / "bivme-patient1"
        if (real / "dicom").is_dir():
            ref = real / "guidepoints"
            cfg = base / "guidepoints.yaml"
            base.mkdir(parents=True, exist_ok=True)
            cfg.write_text(f"segment:\n  method: guidepoints\n  guidepoints: {ref}\n", encoding="utf-8")
            jobs.append(("real_reference_contours", real / "dicom", "dicom", ref, REAL_GOALS, cfg))
            jobs.append(("real_own_segmentation", real / "dicom", "dicom", ref, REAL_GOALS, None))
            bivme = base / "bivme_convention.yaml"
            bivme.write_text("segment:\n  contour_convention: bivme\n", encoding="utf-8")
            jobs.append(("real_own_segmentation_bivme", real / "dicom", "dicom", ref, REAL_GOALS, bivme))
    results = {name: run_patient(name, images, fmt, ref, goals, base / name, cfg)
               for name, images, fmt, ref, goals, cfg in jobs}
    print(json.dumps({"patients": results, "results_dir": str(base)}))


if __name__ == "__main__":
    main()
