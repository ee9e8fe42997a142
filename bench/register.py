"""Benchmark of ``heartsteer.registration``: fit residuals and runtime per stage; prints JSON (last line).

Cases:

- phantoms ``default`` and ``variant`` (:func:`heartsteer.imaging.phantom.make_phantom`,
  8 slices, 20 frames): their exact contours are the input;
- the real study (``$HEARTSTEER_DATA`` or ``../shared/data``, ``bivme-patient1``): biv-me's
  reference guide points.

Per case: the patient frame (and, for the phantoms, its angle to the true long axis and RV
direction), the end-diastolic short-axis contour distances per surface after the
similarity and after the nonrigid fit (symmetric mean in-plane distance, mm, see
:func:`heartsteer.registration.compare_frame`), the mesh quality (inverted tetrahedra, largest
stretch, smallest volume ratio), the targets of a simulated pilot (rows, nodes, median and
largest shift, the pilot's contour distance over all frames) and seconds per stage: contour
reading, frame, similarity, nonrigid, the pilot's simulation (one beat of the heart scene on
the adapted mesh; ``warp_fraction`` < 1 when the full fit buckled in the beat and
:func:`heartsteer.registration.first_stable` backed it off, with ``pilot_ran_mm`` the
distances of the mesh that ran) and the targets. ``slicing`` times one surface cut.

Usage: ``.venv/bin/python bench/register.py [--skip-phantom] [--skip-real] [--no-pilot]``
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

from heartsteer.config import load_config  # noqa: E402
from heartsteer.registration import (  # noqa: E402
    PilotSampler,
    build_image_targets,
    compare_frame,
    contour_set,
    contour_surfaces,
    cut_surface,
    first_stable,
    register_mesh,
    summarize_distances,
)
from heartsteer.scenes import build_mesh, build_scene  # noqa: E402


def _round(x, n=3):
    if isinstance(x, dict):
        return {k: _round(v, n) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_round(v, n) for v in x]
    if isinstance(x, (float, np.floating)):
        return round(float(x), n)
    return x


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _distances(summary: dict) -> dict:
    return {k: {"symmetric_mm": v.get("symmetric_mm"), "max_slice_mm": v.get("max_mm"), "missed": v["missed"]}
            for k, v in summary.items()}


def run_case(contours, *, seconds_read: float, pilot: bool, frame_times=None, truth=None) -> dict:
    from heartsteer.dynamics import simulate
    from heartsteer.dynamics.simulate import output_stride

    config = load_config(None, scene="heart")
    generic = build_mesh(config)
    fit = register_mesh(generic, contours)
    out = {
        "slices": {"short_axis": len(contours.slices("SAX")), "long_axis": len(contours.slices("LAX"))},
        "frames": contours.n_frames,
        "scales": {"radial": fit.similarity.radial_scale, "axial": fit.similarity.axial_scale},
        "similarity_mm": _distances(fit.residuals["similarity"]),
        "nonrigid_mm": _distances(fit.residuals["nonrigid"]),
        "quality": {k: fit.quality[k] for k in ("inverted", "nonrigid_max_stretch", "nonrigid_min_volume_ratio")},
        "iterations": fit.iterations,
        "seconds": {"read": seconds_read, **fit.seconds},
    }
    if "long_axis" in fit.residuals:
        out["long_axis_mm"] = _distances(fit.residuals["long_axis"])
    if truth is not None:
        axes = np.array(truth["heart_axes"])
        out["frame_error_deg"] = {"long_axis": _angle(fit.frame.long_axis, axes[:, 2]),
                                  "rv_direction": _angle(fit.frame.rv_direction, axes[:, 0])}
    surfaces = contour_surfaces(fit.mesh)
    plane = contours.planes[contours.slices("SAX")[len(contours.slices("SAX")) // 2]]
    t0 = time.perf_counter()
    for _ in range(50):
        cut_surface(fit.mesh.points, surfaces["lv_epi"], plane)
    out["seconds"]["slicing_one_cut_ms"] = (time.perf_counter() - t0) / 50 * 1e3
    if pilot:
        t0 = time.perf_counter()
        sim = config["simulation"]

        def run_pilot(mesh):
            scene = build_scene(config, mesh=mesh)
            traj = simulate(scene.model, dt=sim["dt"], duration=config["heartbeat"]["period"], solver=scene.solver,
                            output_every=output_stride(sim["dt"], sim.get("output_dt")))
            return mesh, PilotSampler(traj.time, traj.positions, traj.velocities)

        mesh, sampler, fraction, attempts = first_stable(fit, run_pilot)
        out["seconds"]["pilot"] = time.perf_counter() - t0
        out["warp_fraction"] = fraction
        if fraction < 1.0:
            out["pilot_ran_mm"] = _distances(summarize_distances(compare_frame(
                mesh.points, surfaces, contours, 0)))
        t0 = time.perf_counter()
        tg = build_image_targets(sampler, surfaces, contours, period=config["heartbeat"]["period"],
                           frame_times=frame_times, fixed=mesh.fixed)
        out["seconds"]["targets"] = time.perf_counter() - t0
        s = tg.summary()
        out["targets"] = {"rows": s["rows"], "nodes": s["nodes"], "shift_mm_median": s["shift_mm_median"],
                          "shift_mm_max": s["shift_mm_max"], "band_mm": s["band_mm"],
                          "pilot_contour_distance_mm": {k: v.get("symmetric_mm")
                                                        for k, v in s["pilot_contour_distance_mm"].items()}}
    return out


def phantom_case(name: str, pilot: bool) -> dict:
    from heartsteer.imaging.phantom import make_phantom, preset

    t0 = time.perf_counter()
    stack, _, records = make_phantom(preset(name))
    made = time.perf_counter() - t0
    t0 = time.perf_counter()
    contours = contour_set(records, stack.slices)
    out = run_case(contours, seconds_read=time.perf_counter() - t0, pilot=pilot,
                   frame_times=stack.slices[0].frame_times, truth=stack.extra["truth"])
    out["seconds"]["make_phantom"] = made
    return out


def real_case(pilot: bool) -> dict | None:
    from heartsteer.io import gpfile

    data = Path(os.environ.get("HEARTSTEER_DATA", REPO.parent / "shared" / "data")) / "bivme-patient1" / "guidepoints"
    if not (data / "SliceInfoFile.txt").is_file():
        return None
    t0 = time.perf_counter()
    contours = contour_set(gpfile.read_gpfiles(data), gpfile.read_slice_info(data / "SliceInfoFile.txt"))
    return run_case(contours, seconds_read=time.perf_counter() - t0, pilot=pilot)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-phantom", action="store_true")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--no-pilot", action="store_true", help="skip the pilot simulation and the targets")
    args = ap.parse_args()
    result: dict = {}
    if not args.skip_phantom:
        for name in ("default", "variant"):
            result[f"phantom_{name}"] = phantom_case(name, not args.no_pilot)
            print(f"phantom {name}: {json.dumps(_round(result[f'phantom_{name}']['nonrigid_mm']))}", file=sys.stderr)
    if not args.skip_real:
        real = real_case(not args.no_pilot)
        result["bivme_patient1"] = real if real is not None else "skipped: data folder absent"
    print(json.dumps(_round(result)))


if __name__ == "__main__":
    main()
