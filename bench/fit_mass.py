"""End-diastolic fits to phantoms' true contours: LV mass and EDV against the truth, per coupling.

    .venv/bin/python bench/fit_mass.py [--phantoms DIR] [--seeds 1-20] [--coupling 1 0.1]

For each phantom (``sample_data/phantom01`` and ``phantom02``, and ``DIR/popNNN`` for the seeds
given when ``--phantoms`` names a folder that ``bench/population.py --phantoms DIR`` filled), the
generic heart is registered to the phantom's true end-diastolic contours (``truth/guidepoints``)
once per ``register.transmural_coupling`` value, and the fitted mesh's LV myocardial mass
(:func:`heartsteer.clinical.volumes.wall_mass_g`) and LV cavity volume are compared with
``truth/indices.json``; with the contour distances after the nonrigid fit and the smallest
tetrahedron volume ratio. The last line is one JSON object: per case and, per coupling, the
median and the worst of each error's size over the population's cases.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from population import parse_seeds

REPO = Path(__file__).resolve().parents[1]


def fit_case(case: Path, couplings: list[float], mesh) -> dict:
    """One phantom's ED fits of the generic heart ``mesh``, one per coupling."""
    from heartsteer.clinical import heart_parts
    from heartsteer.clinical.volumes import wall_mass_g
    from heartsteer.io import gpfile
    from heartsteer.mesh import cavity_volume
    from heartsteer.registration import contour_set, register_mesh, register_options

    folder = case / "truth" / "guidepoints"
    truth = json.loads((case / "truth" / "indices.json").read_text())
    contours = contour_set(gpfile.read_gpfiles(folder), gpfile.read_slice_info(folder / "SliceInfoFile.txt"))
    out = {"case": case.name}
    for k in couplings:
        try:
            fit = register_mesh(mesh, contours, register_options(transmural_coupling=k))
        except Exception as exc:  # a phantom the registration refuses: say why, go on
            out[str(k)] = {"error": str(exc).splitlines()[0]}
            continue
        parts = heart_parts(fit.mesh)
        edv = cavity_volume(fit.mesh.points, parts.lv_endo) / 1000.0
        mass = wall_mass_g(fit.mesh.points, parts.cells, parts.lv_tets)
        out[str(k)] = {
            "lv_mass_error_percent": round(100.0 * (mass / truth["lv"]["mass_g"] - 1.0), 2),
            "lv_edv_error_percent": round(100.0 * (edv / truth["lv"]["edv_ml"] - 1.0), 2),
            "distance_mm": {t: round(v["symmetric_mm"], 3) for t, v in fit.residuals["nonrigid"].items()},
            "min_volume_ratio": round(fit.quality["min_volume_ratio"], 3),
            "max_stretch": round(fit.quality["max_stretch"], 3),
        }
    return out


def summarize(cases: list[dict], couplings: list[float]) -> dict:
    out = {}
    for k in couplings:
        rows = [c[str(k)] for c in cases if "error" not in c[str(k)]]
        entry = {"n": len(rows)}
        for key in ("lv_mass_error_percent", "lv_edv_error_percent"):
            v = np.abs([r[key] for r in rows])
            entry[key] = ({"median_size": round(float(np.median(v)), 2), "worst_size": round(float(v.max()), 2)}
                          if len(v) else None)
        for t in ("lv_endo", "lv_epi", "rv_endo"):
            v = [r["distance_mm"][t] for r in rows if t in r["distance_mm"]]
            entry[f"{t}_mm"] = ({"median": round(float(np.median(v)), 3), "worst": round(float(max(v)), 3)}
                                if v else None)
        out[str(k)] = entry
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--phantoms", type=Path, help="folder of bench/population.py phantoms (popNNN)")
    ap.add_argument("--seeds", default="1-20", help="population seeds, e.g. 1-20 (default) or 1-8,10-12")
    ap.add_argument("--coupling", type=float, nargs="+", default=[1.0, 0.1],
                    help="register.transmural_coupling values (default 1 0.1)")
    args = ap.parse_args()
    samples = [REPO / "sample_data" / p for p in ("phantom01", "phantom02")]
    population = []
    if args.phantoms is not None:
        population = [args.phantoms / f"pop{s:03d}" for s in parse_seeds(args.seeds)]
        population = [p for p in population if (p / "truth" / "guidepoints" / "SliceInfoFile.txt").is_file()]
    from heartsteer.mesh import generic_heart

    mesh, cases = generic_heart(), []
    for case in samples + population:
        if not (case / "truth" / "indices.json").is_file():
            print(f"{case}: no truth, skipped", file=sys.stderr)
            continue
        row = fit_case(case, args.coupling, mesh)
        print(json.dumps(row), file=sys.stderr, flush=True)
        cases.append(row)
    pop = [c for c in cases if c["case"].startswith("pop")]
    print(json.dumps({"benchmark": "fit_mass", "couplings": args.coupling, "cases": cases,
                      "population": summarize(pop, args.coupling) if pop else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
