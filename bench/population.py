"""The phantom population through ``heartsteer run``: segmentation, controlled heart and EFs against the truth.

    .venv/bin/python bench/population.py [--seeds 1-30] [--jobs 1] [--format dicom] [--config FILE]
                                         [--out DIR] [--keep] [--phantoms DIR] [--segment-only]

For each seed, ``heartsteer phantom --preset random --seed N`` (the draw of
:func:`heartsteer.imaging.phantom_random.random_case`) writes patient ``popNNN`` under
``DIR/phantoms``, and ``heartsteer run --no-report`` (default settings, or ``--config``)
runs it into ``DIR/results/popNNN`` against its true contours. Per case:

- ``drawn``: the draw in brief (coverage, frames, slices, spacing, tilt, LV/RV EDV and EF,
  breath-hold amplitude ...);
- ``segmentation``: our contours (``segment/guidepoints``, the LV epicardium closed along the
  RV septum) against the image truth
  (``truth/guidepoints``: the heart where each slice's images show it), per type the
  symmetric contour distance (mm; :func:`heartsteer.imaging.metrics.compare_with_reference`)
  as mean, median and worst over the slice-frames compared, and the coverage: the fraction
  of the truth's slice-frames given a contour of the type; ``lv_slice_frames_without_truth``
  counts LV contours where the truth has none; ``lv_section_area_bias_percent`` at ED and
  ES, the median over the slices both contour of our LV endocardial section's area against
  the truth's (a size bias, which distances hide and the ejection fraction feels);
- ``controlled`` and ``pilot``: mean contour distances (mm, over frames x slices; the
  ``contour_distance_mm_truth`` of metrics.json) against the anatomical truth
  (``truth/guidepoints_anatomical``, the one heart's sections, when the case has breath-hold
  offsets; else the image truth, which is then the same) and, as ``*_image_truth``, against
  the image truth; the goals are judged on the first (a 3-D heart cannot follow a slice's
  breath-hold shift, nor should it);
- ``clinical``: LV and RV EDV and EF of the controlled heart against the truth (EF in
  points, EDV in percent);
- ``sparse``: the pilot's and the controlled heart's mean contour distance (mm, over the
  slices contoured at both frames) to the case's own contours (the targets: metrics.json's
  ``contour_distance_mm_per_frame``) at ED and at ES, and ES over ED; the summary's
  ``sparse_es_over_ed`` takes the controlled ratio over the two-frame cases, against issue
  #21's goal for a study of ED and ES only (ES at most 1.5 times ED on each);
- ``targets`` and ``windows``: metrics.json's targets and the control windows' count and how
  many ran as planned; the summary's ``controller`` gives the fraction of steered targets
  reached and of windows as planned, median and lowest;
- ``inverted`` elements of the controlled run, ``wall_s`` (phantom and run), the stages'
  seconds, and ``error`` (the failing stage's one line) for a case that did not run through.

``--segment-only`` runs ``heartsteer segment`` alone and reports the segmentation figures
(a few seconds a case instead of minutes).

The summary takes seeds 1-20 (``tune``) and 21-30 (``held_out``) apart (other seeds:
``other``): per figure the median and the worst over the cases that ran, against the goals of
issue #21, and the seeds that failed. Progress goes to stderr, one JSON line per case; the last
line of stdout is one JSON object ``{"goals", "cases", "summary", ...}``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _bench_module(name: str):
    """A sibling bench script as a module (not put on sys.path: its names would shadow others)."""
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", Path(__file__).resolve().parent / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_clinical = _bench_module("clinical")
#: bench/clinical.py's ``heartsteer run --no-report --quiet`` of one patient: {status, seconds, error}
run_stages = _clinical.run
#: bench/clinical.py's one ``heartsteer`` command: {status, seconds, error}
heartsteer = _clinical.heartsteer

TYPES = ("lv_endo", "lv_epi", "rv_endo")
#: segment's kinds (heartsteer.imaging.metrics) by the contour types of metrics.json
KINDS = {"lv_endo": "lv_endocardium", "lv_epi": "lv_epicardium", "rv_endo": "rv_endocardium"}
GOALS = {
    "segmentation_mm": {"lv_endo": [0.8, 1.5], "lv_epi": [1.2, 2.0], "rv_endo": [1.5, 2.5]},
    "segmentation_coverage_min": 0.95,
    "controlled_mm": {"lv_endo": [0.8, 1.5], "lv_epi": [1.0, 1.5], "rv_endo": [1.2, 2.0]},
    "ef_points": {"lv": [3.0, 6.0], "rv": [5.0, 8.0]},
    "inverted": 0,
    "sparse_es_over_ed": [1.5, 1.5],
}
GROUPS = {"tune": range(1, 21), "held_out": range(21, 31)}


def parse_seeds(text: str) -> list[int]:
    """``"1-30"``, ``"1,4,7-9"`` -> sorted distinct seeds."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise SystemExit(f"--seeds {text!r}: expected numbers and ranges like 1-30 or 1,4,7-9") from None
        if a < 0 or b < a:
            raise SystemExit(f"--seeds {text!r}: {part!r} is not a range of seeds >= 0")
        seeds.update(range(a, b + 1))
    if not seeds:
        raise SystemExit(f"--seeds {text!r}: no seed")
    return sorted(seeds)


def _r(x, n: int = 3):
    if isinstance(x, dict):
        return {k: _r(v, n) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_r(v, n) for v in x]
    if isinstance(x, (float, np.floating)):
        return round(float(x), n) if math.isfinite(x) else None
    return x


def drawn_in_brief(truth: dict) -> dict:
    case = truth["case"]
    d, a = case["draw"], case["acquisition_used"]
    return _r({
        "coverage": d["coverage"], "frames": len(truth["frame_times_s"]), "slices": a["n_slices"],
        "slice_spacing_mm": a["slice_thickness"] + a["slice_gap"], "pixel_mm": a["pixel_spacing"],
        "matrix": a["matrix"][0], "tilt_deg": a["plane_tilt"], "roll_deg": a["roll"],
        "breath_hold_max_mm": d["breath_hold_max_mm"], "noise": a["noise"], "bias": a["bias"],
        "lv_edv_ml": d["true_lv_edv_ml"], "lv_ef_percent": 100 * d["true_lv_ef"],
        "lv_wall_mm": case["anatomy"]["lv_wall"],
        "rv_edv_ml": d["true_rv_edv_ml"], "rv_ef_percent": 100 * d["true_rv_ef"], "rv_size": d["rv_size"],
        "heart_rate_bpm": d["heart_rate_bpm"],
    }, 2)


def _read_stack(images: Path, fmt: str, pid: str):
    from heartsteer.io import dicom, nifti, png

    reader = {"dicom": dicom.read, "nifti": nifti.read, "png": png.read}[fmt]
    return reader(images, patient_id=pid)


def segmentation_figures(stack, truth_gp: Path, ours_gp: Path, es_frame: int | None = None) -> dict:
    """Our segmentation's contours against the image truth (see the module docstring)."""
    from heartsteer.imaging import metrics
    from heartsteer.imaging.segment import (
        produced_contours,
        reference_from_guidepoints,
        segmentation_from_guidepoints,
    )
    from heartsteer.io import gpfile

    ref = reference_from_guidepoints(stack, gpfile.read_gpfiles(truth_gp))
    # our guide points leave the septum out of SAX_LV_EPICARDIAL (biv-me's convention): closed again
    # with SAX_RV_SEPTUM, as `segment.method: guidepoints` reads them
    ours, centres = produced_contours(segmentation_from_guidepoints(stack, gpfile.read_gpfiles(ours_gp)))
    spacing = {s.slice_id: tuple(s.pixel_spacing) for s in stack.slices}
    res = metrics.compare_with_reference(ref, ours, spacing=spacing, centres=centres)
    out: dict = {}
    for t, kind in KINDS.items():
        keys = [k for k in ref if k[2] == kind]
        d = [res[k]["symmetric"] for k in keys if k in res]
        out[t] = {"mean_mm": float(np.mean(d)) if d else None, "median_mm": float(np.median(d)) if d else None,
                  "worst_mm": float(np.max(d)) if d else None,
                  "coverage": len(d) / len(keys) if keys else None, "truth_slice_frames": len(keys)}
    truth_lv = {k[:2] for k in ref if k[2] == "lv_endocardium"}
    ours_lv = {k[:2] for k in ours if k[2] == "lv_endocardium"}
    out["lv_slice_frame_coverage"] = len(truth_lv & ours_lv) / len(truth_lv) if truth_lv else None
    out["lv_slice_frames_without_truth"] = len(ours_lv - truth_lv)
    if es_frame is not None:
        out["lv_section_area_bias_percent"] = section_area_bias(stack, truth_gp, ours_gp, {"ed": 0, "es": es_frame})
    return _r(out)


def section_area_bias(stack, truth_gp: Path, ours_gp: Path, frames: dict[str, int]) -> dict:
    """Per named frame, the median over the short-axis slices both contour of (ours / truth - 1) %
    of the LV endocardial section area (:func:`heartsteer.clinical.discs.section_area`): a
    size bias that distances average away, and that the ejection fraction feels."""
    from heartsteer.clinical.discs import section_area
    from heartsteer.io import gpfile
    from heartsteer.registration.contours import contour_set

    sets = [contour_set(gpfile.read_gpfiles(g), stack.slices, n_frames=stack.n_frames) for g in (ours_gp, truth_gp)]

    def area(cs, f, sid):
        return section_area(cs.get(f, sid, "lv_endo"), cs.planes[sid].normal)

    out = {}
    for name, f in frames.items():
        ratios = []
        for sid in set(sets[0].slices("SAX", type="lv_endo")) & set(sets[1].slices("SAX", type="lv_endo")):
            a, b = area(sets[0], f, sid), area(sets[1], f, sid)
            if a > 0 and b > 0:
                ratios.append(100.0 * (a / b - 1.0))
        out[name] = float(np.median(ratios)) if ratios else None
    return out


def model_distances(results: Path, reference: Path) -> dict:
    """Mean contour distances (mm) of the pilot and the controlled heart to a guide-point folder."""
    from heartsteer.io import gpfile, hdf5, meshvtu
    from heartsteer.io.targets import read_frame_times
    from heartsteer.registration import (
        PilotSampler,
        contour_distances_over_time,
        contour_set,
        contour_surfaces,
    )

    mesh = meshvtu.read(results / "register" / "mesh_ed.vtu", name="heart")
    contours = contour_set(gpfile.read_gpfiles(reference), gpfile.read_slice_info(reference / "SliceInfoFile.txt"))
    times = read_frame_times(results / "register" / "targets.h5")
    out = {}
    for name, path in (("pilot", results / "simulate" / "pilot.h5"),
                       ("controlled", results / "control" / "controlled.h5")):
        if not path.is_file():
            continue
        traj = hdf5.read(path)
        summary, _ = contour_distances_over_time(PilotSampler(traj.time, traj.positions, traj.velocities),
                                                 contour_surfaces(mesh), contours, times, types=TYPES)
        out[name] = {k: v["symmetric_mm"] for k, v in summary.items() if "symmetric_mm" in v}
    return _r(out)


def clinical_figures(metrics: dict, truth: dict) -> dict:
    es = int(truth["es_frame"])
    out = {}
    for v, key in (("lv", "lv_cavity_ml"), ("rv", "rv_cavity_ml")):
        vol = truth[key]
        t_edv, t_ef = vol[0], 100 * (vol[0] - vol[es]) / vol[0]
        got = (metrics.get("clinical") or {}).get(v) or {}
        row = {"edv_ml": got.get("edv_ml"), "edv_ml_truth": t_edv, "ef_percent": got.get("ef_percent"),
               "ef_percent_truth": t_ef}
        if got.get("edv_ml") is not None:
            row["edv_error_percent"] = 100 * (got["edv_ml"] / t_edv - 1)
        if got.get("ef_percent") is not None:
            row["ef_error_points"] = got["ef_percent"] - t_ef
        out[v] = row
    return _r(out, 2)


def ed_es_distances(metrics: dict, es_frame: int) -> dict:
    """Per model (pilot, controlled) and contour type, the mean over the slices contoured at
    both frames of the distance (mm) to the case's own contours at ED (frame 0) and at ES, and
    ES over ED (None when the ED distance is 0); a type without such a slice is left out."""
    per_frame = metrics.get("contour_distance_mm_per_frame") or {}
    out: dict = {}
    for who in ("pilot", "controlled"):
        rows = {}
        for t in TYPES:
            pairs = [(v[0], v[es_frame]) for v in ((per_frame.get(who) or {}).get(t) or {}).values()
                     if len(v) > es_frame and v[0] is not None and v[es_frame] is not None]
            if pairs:
                ed, es = (float(np.mean(x)) for x in zip(*pairs))
                rows[t] = {"ed_mm": ed, "es_mm": es, "es_over_ed": es / ed if ed > 0 else None}
        out[who] = rows
    return _r(out)


def run_case(seed: int, base: Path, fmt: str, config: Path | None, keep: bool, given: Path | None = None,
             segment_only: bool = False) -> dict:
    pid = f"pop{seed:03d}"
    phantoms, results = given or base / "phantoms", base / "results" / pid
    exe = Path(sys.executable).with_name("heartsteer")
    entry: dict = {"seed": seed, "patient": pid}
    t0 = time.perf_counter()
    try:
        if given is None or not (phantoms / pid / fmt).is_dir():
            proc = subprocess.run([str(exe), "phantom", "--preset", "random", "--seed", str(seed), "--out",
                                   str(phantoms), "--id", pid, "--format", fmt], check=False, capture_output=True,
                                  text=True)
            if proc.returncode:
                entry["error"] = "phantom: " + ((proc.stderr.strip().splitlines() or [""])[-1])
                return entry
        entry["phantom_s"] = round(time.perf_counter() - t0, 1)
        root = phantoms / pid
        truth = json.loads((root / "truth" / "truth.json").read_text(encoding="utf-8"))
        entry["drawn"] = drawn_in_brief(truth)
        image_truth = root / "truth" / "guidepoints"
        heart_truth = root / "truth" / "guidepoints_anatomical"
        if not heart_truth.is_dir():
            heart_truth = image_truth
        if segment_only:
            res = segment_stage(pid, root / fmt, fmt, results / "segment", config)
        else:
            res = run_stages(pid, root / fmt, fmt, results, truth=heart_truth, config=config, reuse=False)
        entry["run_s"] = res["seconds"]
        if res["status"]:
            entry["error"] = res.get("error") or f"heartsteer run exited {res['status']}"
        timing = results / "timing.json"
        if timing.is_file():
            entry["timing_s"] = json.loads(timing.read_text())
        if (results / "segment" / "guidepoints" / "SliceInfoFile.txt").is_file():
            stack = _read_stack(root / fmt, fmt, pid)
            entry["segmentation"] = segmentation_figures(stack, image_truth, results / "segment" / "guidepoints",
                                                         int(truth["es_frame"]))
        metrics_file = results / "metrics.json"
        if not res["status"] and metrics_file.is_file():
            m = json.loads(metrics_file.read_text(encoding="utf-8"))
            entry["controlled"] = _r(m["contour_distance_mm_truth"]["controlled"])
            entry["pilot"] = _r(m["contour_distance_mm_truth"]["pilot"])
            if heart_truth != image_truth:
                on_image = model_distances(results, image_truth)
                entry["controlled_image_truth"] = on_image.get("controlled")
                entry["pilot_image_truth"] = on_image.get("pilot")
            entry["clinical"] = clinical_figures(m, truth)
            entry["sparse"] = ed_es_distances(m, int(truth["es_frame"]))
            entry["inverted"] = int(m["mesh"]["inverted"])
            entry["targets"] = _r(m["targets"])
            if "windows" in m:
                entry["windows"] = {k: m["windows"][k] for k in ("count", "as_planned")}
        elif (results / "simulate" / "pilot.h5").is_file() and (results / "register" / "targets.h5").is_file():
            entry["pilot"] = model_distances(results, heart_truth).get("pilot")
    except Exception as exc:  # noqa: BLE001 (a case that breaks the bench is recorded, not fatal)
        entry["error"] = entry.get("error") or f"bench: {type(exc).__name__}: {exc}"
    finally:
        entry["wall_s"] = round(time.perf_counter() - t0, 1)
        if not keep:
            if given is None:
                shutil.rmtree(phantoms / pid, ignore_errors=True)
            shutil.rmtree(results, ignore_errors=True)
    return entry


def segment_stage(pid: str, images: Path, fmt: str, out: Path, config: Path | None) -> dict:
    """``heartsteer segment`` alone (``--segment-only``): exit status, seconds, the error line."""
    return heartsteer(["segment", "--input", str(images), "--format", fmt, "--out", str(out), "--patient-id", pid,
                       "--no-overlays", "--quiet"] + (["--config", str(config)] if config is not None else []))


def _stat(values: list, goal: list | None = None, *, absolute: bool = False) -> dict:
    v = [abs(x) if absolute else x for x in values if x is not None]
    if not v:
        return {"n": 0}
    out = {"n": len(v), "median": float(np.median(v)), "worst": float(np.max(v))}
    if goal is not None:
        out["goal"] = goal
        out["met"] = out["median"] <= goal[0] and out["worst"] <= goal[1]
    return _r(out)


def _fraction_stat(values: list) -> dict:
    """Median and lowest of fractions (higher is better), over the values given."""
    v = [x for x in values if x is not None]
    return _r({"n": len(v), "median": float(np.median(v)), "lowest": float(np.min(v))}) if v else {"n": 0}


def controller_figures(cases: list[dict]) -> dict:
    """How the controller ran over the cases that ran: the fraction of steered targets reached and
    the fraction of windows that ran as planned (not on a gentler fallback), median and lowest."""
    ran = [c for c in cases if "error" not in c]
    reached = [(c.get("targets") or {}).get("steered_reached_fraction") for c in ran]
    windows = [c["windows"]["as_planned"] / c["windows"]["count"] for c in ran
               if (c.get("windows") or {}).get("count")]
    return {"steered_reached": _fraction_stat(reached), "windows_as_planned": _fraction_stat(windows)}


def summarize(cases: list[dict]) -> dict:
    ran = [c for c in cases if "error" not in c]
    out: dict = {"cases": len(cases), "ran": len(ran),
                 "failed": {str(c["seed"]): c["error"] for c in cases if "error" in c}}
    seg = [c["segmentation"] for c in cases if c.get("segmentation")]
    out["segmentation_mm"] = {t: _stat([s[t]["mean_mm"] for s in seg], GOALS["segmentation_mm"][t]) for t in TYPES}
    out["segmentation_worst_slice_frame_mm"] = {t: _stat([s[t]["worst_mm"] for s in seg]) for t in TYPES}
    cov = [s["lv_slice_frame_coverage"] for s in seg if s["lv_slice_frame_coverage"] is not None]
    out["segmentation_lv_coverage"] = _r({"n": len(cov), "median": float(np.median(cov)) if cov else None,
                                          "lowest": min(cov) if cov else None,
                                          "goal_min": GOALS["segmentation_coverage_min"],
                                          "met": bool(cov) and min(cov) >= GOALS["segmentation_coverage_min"]})
    out["segmentation_lv_slice_frames_without_truth"] = sum(s["lv_slice_frames_without_truth"] for s in seg)
    out["segmentation_lv_section_area_bias_percent"] = {
        f: _stat([(s.get("lv_section_area_bias_percent") or {}).get(f) for s in seg]) for f in ("ed", "es")}
    for name in ("controlled", "pilot", "controlled_image_truth"):
        rows = [c[name] for c in ran if c.get(name)]
        goals = GOALS["controlled_mm"] if name == "controlled" else {}
        out[f"{name}_mm"] = {t: _stat([r.get(t) for r in rows], goals.get(t)) for t in TYPES}
    for v in ("lv", "rv"):
        rows = [c["clinical"][v] for c in ran if c.get("clinical")]
        out[f"{v}_ef_error_points"] = _stat([r.get("ef_error_points") for r in rows], GOALS["ef_points"][v],
                                            absolute=True)
        out[f"{v}_ef_error_points_signed_median"] = _r(float(np.median(
            [r["ef_error_points"] for r in rows if r.get("ef_error_points") is not None]))) if rows else None
        out[f"{v}_edv_error_percent"] = _stat([r.get("edv_error_percent") for r in rows], absolute=True)
    two = [c["sparse"]["controlled"] for c in ran if c.get("sparse") and (c.get("drawn") or {}).get("frames") == 2]
    out["sparse_es_over_ed"] = {t: _stat([(r.get(t) or {}).get("es_over_ed") for r in two],
                                         GOALS["sparse_es_over_ed"]) for t in TYPES}
    out["controller"] = controller_figures(cases)
    inv = [c["inverted"] for c in ran if "inverted" in c]
    out["inverted"] = {"cases_with_any": sum(i > 0 for i in inv), "max": max(inv) if inv else None}
    out["wall_s"] = _stat([c.get("wall_s") for c in cases])
    out["run_s"] = _stat([c.get("run_s") for c in cases])
    out["all_goals_met"] = bool(
        ran and len(ran) == len(cases)
        and all(out["segmentation_mm"][t].get("met") for t in TYPES) and out["segmentation_lv_coverage"]["met"]
        and out["segmentation_lv_slice_frames_without_truth"] == 0
        and all(out["controlled_mm"][t].get("met") for t in TYPES)
        and out["lv_ef_error_points"].get("met") and out["rv_ef_error_points"].get("met")
        and all(e.get("met", True) for e in out["sparse_es_over_ed"].values())
        and out["inverted"]["cases_with_any"] == 0)
    return out


def group_of(seed: int) -> str:
    return next((g for g, r in GROUPS.items() if seed in r), "other")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-30", help="seeds, e.g. 1-30 or 1,4,7-9 (default: 1-30)")
    ap.add_argument("--jobs", type=int, default=1, help="cases run at once (default: 1)")
    ap.add_argument("--format", default="dicom", choices=("dicom", "nifti", "png"),
                    help="image format the phantoms are written and read in (default: dicom, whose trigger times "
                         "carry the real acquisition times)")
    ap.add_argument("--config", type=Path, help="heartsteer run --config")
    ap.add_argument("--out", type=Path, help="folder for the phantoms and results (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep each case's phantom and results (default: remove)")
    ap.add_argument("--phantoms", type=Path, metavar="DIR",
                    help="read (and keep) the phantoms here, DIR/popNNN, writing those missing (default: written "
                         "under --out and removed unless --keep); the draw depends on the seed alone, so a folder "
                         "serves any number of runs")
    ap.add_argument("--segment-only", action="store_true",
                    help="run heartsteer segment alone and report the segmentation figures (minutes, not an hour)")
    args = ap.parse_args()
    if args.jobs < 1:
        raise SystemExit(f"--jobs {args.jobs}: expected 1 or more")
    seeds = parse_seeds(args.seeds)
    base = args.out or Path(tempfile.mkdtemp(prefix="heartsteer_population_"))
    base.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def one(seed: int) -> dict:
        entry = run_case(seed, base, args.format, args.config, args.keep, args.phantoms, args.segment_only)
        print(json.dumps(entry, allow_nan=False, default=float), file=sys.stderr, flush=True)
        return entry

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        cases = list(pool.map(one, seeds))
    groups: dict[str, list[dict]] = {}
    for c in cases:
        c["group"] = group_of(c["seed"])
        groups.setdefault(c["group"], []).append(c)
    summary = {g: summarize(groups[g]) for g in (*GROUPS, "other") if g in groups}
    print(json.dumps({"benchmark": "population", "goals": GOALS, "seeds": seeds, "format": args.format,
                      "config": str(args.config) if args.config else None, "results_dir": str(base),
                      "segment_only": args.segment_only,
                      "kept": args.keep, "wall_s": round(time.perf_counter() - t0, 1),
                      "cases": cases, "summary": summary}, allow_nan=False, default=float))


if __name__ == "__main__":
    main()
