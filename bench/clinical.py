"""Clinical indices (ARCHITECTURE §12) against the truth: the sample phantoms and the real study.

    .venv/bin/python bench/clinical.py [--quick] [--out DIR] [--reuse] [--config FILE]

For each sample phantom, ``heartsteer run`` (default settings) into ``DIR/<patient>``
(``--reuse`` keeps a folder that already has its stages' outputs), then the ``clinical``
block of its metrics against ``truth/indices.json``: LV and RV EDV, ESV, EF and mass of the
controlled heart, the pilot and the images (summation of discs over the segmented
contours, and over the phantom's true contours), and the systolic thickening per AHA
segment; with the issue #20 targets (EF within 3 points, EDV/ESV within 5 %, mass within
5 %, thickening per segment within 15 % relative) marked ``ok``. Diagnostics say where a
miss comes from: the model's LV length (endocardial apex to the basal rim's centroid)
against the truth's.

The real study ``bivme-patient1`` (``../shared/data`` or ``$HEARTSTEER_DATA``), run from
its reference contours (``segment.method: guidepoints``), gives the controlled heart's LV
and RV EF and EDV against the images' own (summation of discs over those contours, the
long-axis views bounding apex and base). ``--quick``: phantom01 only. ``--config``: a
``heartsteer run`` config for every run (the real study's adds its ``segment`` method to it).
The last line is one JSON object.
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
TARGETS = {"ef_points": 3.0, "volume_percent": 5.0, "mass_percent": 5.0, "thickening_relative_percent": 15.0}


def run(name: str, images: Path, fmt: str, out: Path, *, truth: Path | None, config: Path | None,
        reuse: bool) -> dict:
    if reuse and (out / "control" / "controlled.h5").is_file():
        return {"status": 0, "seconds": None, "reused": True}
    args = ["run", "--patient", str(images), "--format", fmt, "--out", str(out), "--patient-id", name,
            "--no-report", "--quiet"]
    if truth is not None:
        args += ["--truth", str(truth)]
    if config is not None:
        args += ["--config", str(config)]
    return heartsteer(args)


def heartsteer(args: list[str]) -> dict:
    """One ``heartsteer`` command (this interpreter's): exit status, wall seconds and, when it
    failed, its last line of stderr as ``error``."""
    t0 = time.perf_counter()
    proc = subprocess.run([str(Path(sys.executable).with_name("heartsteer")), *args], capture_output=True, text=True)
    res = {"status": proc.returncode, "seconds": round(time.perf_counter() - t0, 1)}
    if proc.returncode:
        res["error"] = (proc.stderr.strip().splitlines() or [""])[-1]
    return res


def clinical_of(results: Path) -> dict:
    """The clinical block, computed afresh from the stages' outputs (the folder may predate it)."""
    from heartsteer.report.metrics import patient_metrics

    return patient_metrics(results)["clinical"]


def lv_length(results: Path) -> float:
    from heartsteer.clinical import heart_parts, lv_frame
    from heartsteer.io import meshvtu

    mesh = meshvtu.read(results / "register" / "mesh_ed.vtu", name="heart")
    p = heart_parts(mesh)
    return round(lv_frame(mesh.points, p.lv_endo, p.rv_endo, p.lv_epi).length, 2)


def discs_of(guidepoints: Path, frame_times) -> dict:
    from heartsteer.clinical import image_indices
    from heartsteer.io import gpfile
    from heartsteer.registration import contour_set

    cs = contour_set(gpfile.read_gpfiles(guidepoints), gpfile.read_slice_info(guidepoints / "SliceInfoFile.txt"))
    return image_indices(cs, frame_times, n_frames=len(frame_times))


def compare(block: dict, truth: dict) -> dict:
    out = {}
    for v in ("lv", "rv"):
        got, want = block.get(v) or {}, truth[v]
        row = {}
        for k in ("edv_ml", "esv_ml"):
            if got.get(k) is not None:
                err = 100 * (got[k] / want[k] - 1)
                row[k] = {"value": round(got[k], 2), "truth": round(want[k], 2), "error_percent": round(err, 2),
                          "ok": abs(err) <= TARGETS["volume_percent"]}
        if got.get("ef_percent") is not None:
            d = got["ef_percent"] - want["ef_percent"]
            row["ef_percent"] = {"value": round(got["ef_percent"], 2), "truth": round(want["ef_percent"], 2),
                                 "error_points": round(d, 2), "ok": abs(d) <= TARGETS["ef_points"]}
        if got.get("mass_g") is not None:
            err = 100 * (got["mass_g"] / want["mass_g"] - 1)
            row["mass_g"] = {"value": round(got["mass_g"], 2), "truth": round(want["mass_g"], 2),
                             "error_percent": round(err, 2), "ok": abs(err) <= TARGETS["mass_percent"]}
        out[v] = row
    return out


def thickening(block: dict, truth: dict) -> dict:
    rows, worst = {}, 0.0
    for s in range(1, 18):
        got = block["thickness_mm"]["aha"][str(s)]["thickening_percent"]
        want = truth["thickness_mm"]["aha"][str(s)]["thickening_percent"]
        rel = 100 * abs(got - want) / abs(want)
        worst = max(worst, rel) if s < 17 else worst
        rows[str(s)] = {"value": round(got, 1), "truth": round(want, 1), "relative_error_percent": round(rel, 1)}
    ed = {str(s): round(block["thickness_mm"]["aha"][str(s)]["ed"] - truth["thickness_mm"]["aha"][str(s)]["ed"], 2)
          for s in range(1, 18)}
    ok = [s for s in range(1, 18) if rows[str(s)]["relative_error_percent"] <= TARGETS["thickening_relative_percent"]]
    return {"per_segment": rows, "segments_within_target": len(ok), "worst_relative_percent_1_16": round(worst, 1),
            "ed_thickness_error_mm": ed}


def phantom(name: str, images: Path, fmt: str, out: Path, reuse: bool, config: Path | None = None) -> dict:
    truth_dir = images.parent / "truth"
    res = run(name, images, fmt, out / name, truth=truth_dir / "guidepoints", config=config, reuse=reuse)
    if res["status"]:
        return res
    truth = json.loads((truth_dir / "indices.json").read_text(encoding="utf-8"))
    block = clinical_of(out / name)
    frame_times = json.loads((truth_dir / "truth.json").read_text(encoding="utf-8"))["frame_times_s"]
    true_discs = discs_of(truth_dir / "guidepoints", frame_times)
    res.update({
        "controlled": compare(block, truth), "pilot": compare(block["pilot"], truth),
        "images_segmented": compare(block["images"], truth), "images_true_contours": compare(true_discs, truth),
        "thickening_controlled": thickening(block, truth),
        "strain_percent_global": {"controlled": block["strain_percent"]["global"],
                                  "truth_mid_ventricular": truth["strain_percent"]["mid_ventricular"]},
        "twist_deg": block["twist_deg"], "torsion_deg_per_cm": block["torsion_deg_per_cm"],
        "diagnostics": {"lv_length_mm_model": lv_length(out / name),
                        "lv_length_mm_truth": round(truth["frame"]["lv_length_mm"], 2)},
    })
    return res


def real(out: Path, reuse: bool, config: Path | None = None) -> dict:
    import yaml

    study = DATA / "bivme-patient1"
    if not (study / "guidepoints").is_dir():
        return {"skipped": f"{study} not found"}
    cfg = out / "guidepoints.yaml"
    given = yaml.safe_load(config.read_text(encoding="utf-8")) or {} if config is not None else {}
    given.setdefault("segment", {}).update({"method": "guidepoints", "guidepoints": str(study / "guidepoints")})
    cfg.write_text(yaml.safe_dump(given, sort_keys=False), encoding="utf-8")
    res = run("bivme-patient1", study / "dicom", "dicom", out / "bivme-patient1", truth=None, config=cfg, reuse=reuse)
    if res["status"]:
        return res
    block = clinical_of(out / "bivme-patient1")
    for v in ("lv", "rv"):
        c, i = block[v], block["images"].get(v) or {}
        res[v] = {"controlled": {k: round(c[k], 2) for k in ("edv_ml", "esv_ml", "ef_percent", "mass_g")},
                  "pilot": {k: round(block["pilot"][v][k], 2) for k in ("edv_ml", "esv_ml", "ef_percent")},
                  "images": {k: (round(i[k], 2) if i.get(k) is not None else None)
                             for k in ("edv_ml", "esv_ml", "ef_percent", "mass_g")}}
        if i.get("ef_percent") is not None:
            res[v]["ef_difference_points"] = round(c["ef_percent"] - i["ef_percent"], 2)
            res[v]["edv_difference_percent"] = round(100 * (c["edv_ml"] / i["edv_ml"] - 1), 1)
    res["discs"] = block["images"].get("discs")
    res["lv_length_mm_model"] = lv_length(out / "bivme-patient1")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="phantom01 only")
    ap.add_argument("--out", type=Path, help="results folder (default: a temporary one)")
    ap.add_argument("--reuse", action="store_true", help="keep patient folders that already have their outputs")
    ap.add_argument("--config", type=Path, help="heartsteer run --config for every run")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_clinical_"))
    out.mkdir(parents=True, exist_ok=True)
    sample = REPO / "sample_data"
    report = {"targets": TARGETS,
              "phantom01": phantom("phantom01", sample / "phantom01/nifti", "nifti", out, args.reuse, args.config)}
    if not args.quick:
        report["phantom02"] = phantom("phantom02", sample / "phantom02/dicom", "dicom", out, args.reuse, args.config)
        report["bivme-patient1"] = real(out, args.reuse, args.config)
    print(json.dumps(report, allow_nan=False, default=float))


if __name__ == "__main__":
    main()
