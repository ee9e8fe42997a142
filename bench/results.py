"""Write ``docs/results.md`` from the stored benchmark results (``bench/results/*.json``).

    .venv/bin/python bench/results.py [--check]

Every figure of the page comes from a stored result, which ``bench/record.py`` made by
running a benchmark: nothing on it is typed by hand. Each section names the command, the
commit and the date of its measurement. ``--check`` exits 1 if ``docs/results.md`` is not
what the stored results give (``make test`` runs the same check as a test).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
PAGE = ROOT / "docs" / "results.md"
TYPES = (("lv_endo", "LV endo"), ("lv_epi", "LV epi"), ("rv_endo", "RV"))


def _f(x, digits: int = 2) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return out + [""]


def _patient(r: dict) -> list[str]:
    """bench/patient.py: contour distances per patient, pilot and controlled, against the goals."""
    rows = []
    for name, p in r["patients"].items():
        goals, pilot, ctl = p.get("goals_mm", {}), p.get("pilot_mm", {}), p.get("controlled_mm", {})
        row = [name]
        for key, _ in TYPES:
            row.append(f"{_f(pilot.get(key))} → {_f(ctl.get(key))} ({_f(goals.get(key), 1)})")
        targets = p.get("targets", {})
        row += [_f(targets.get("steered_reached_fraction")), _f(p.get("wall_s"), 0)]
        rows.append(row)
    lines = ["Mean contour distance over frames and slices, mm: pilot → controlled heart (goal), "
             "against the phantoms' true contours and the real study's reference contours; the "
             "fraction of steered targets reached; the run's wall seconds.", ""]
    return lines + _table(["patient", *(n for _, n in TYPES), "steered reached", "wall s"], rows)


def _clinical(r: dict) -> list[str]:
    """bench/clinical.py: clinical indices of the controlled heart against the truth or the images."""
    lines = ["Controlled heart against the phantoms' truth (and the real study's images), "
             "with the issue #20 targets: " + ", ".join(f"{k} {v:g}" for k, v in r.get("targets", {}).items()) + ".",
             ""]
    rows = []
    for name, case in r.items():
        if not isinstance(case, dict) or "controlled" not in case:
            continue
        for side in ("lv", "rv"):
            for key, entry in case["controlled"].get(side, {}).items():
                err = entry.get("error_points", entry.get("error_percent"))
                unit = "points" if "error_points" in entry else "%"
                rows.append([name, side.upper(), key, _f(entry.get("value")),
                             _f(entry.get("truth", entry.get("images"))), f"{_f(err)} {unit}",
                             _f(entry.get("ok")) if "ok" in entry else "–"])
    lines += _table(["case", "", "index", "model", "truth", "error", "within target"], rows)
    real = [(name, case) for name, case in r.items()
            if isinstance(case, dict) and "images" in (case.get("lv") or {})]
    for name, case in real:
        rows = []
        for side in ("lv", "rv"):
            part = case[side]
            for key in ("edv_ml", "esv_ml", "ef_percent", "mass_g"):
                rows.append([side.upper(), key, _f(part["controlled"].get(key)), _f(part.get("pilot", {}).get(key)),
                             _f(part["images"].get(key))])
            rows.append([side.upper(), "EF difference, points / EDV difference, %",
                         _f(part.get("ef_difference_points")), "", _f(part.get("edv_difference_percent"))])
        lines += [f"{name} (a real study): the controlled heart and the pilot against the images' own "
                  "indices (summation of discs).", ""]
        lines += _table(["", "index", "controlled", "pilot", "images"], rows)
    limit = r.get("targets", {}).get("thickening_relative_percent", 15.0)
    for name, case in r.items():
        per = (case.get("thickening_controlled") or {}).get("per_segment") if isinstance(case, dict) else None
        if per:
            within = sum(1 for s in per.values() if abs(s.get("relative_error_percent", 1e9)) <= limit)
            lines += [f"{name}: systolic thickening within {limit:g} % relative of the truth in {within} of "
                      f"{len(per)} AHA segments.", ""]
    return lines


def _control(r: dict) -> list[str]:
    """bench/control.py: the locally optimal controller against the adjoint and naive baselines."""
    rows = [["locally optimal", _f(r.get("lo_final_error_mm"), 4), _f(r.get("lo_effort"), 0),
             _f(r.get("locally_optimal_s"), 3)],
            ["adjoint (L-BFGS-B)", _f(r.get("adjoint_final_error_mm"), 4), _f(r.get("adjoint_effort"), 0),
             _f(r.get("adjoint_s"), 2)],
            ["naive spring", _f(r.get("naive_final_error_mm"), 2), _f(r.get("naive_effort"), 0),
             _f(r.get("naive_s"), 3)]]
    lines = ["Fig. 3 single drag: final error, effort Σ|u|²h (µN² s) and seconds on the window.", ""]
    lines += _table(["controller", "error mm", "effort", "seconds"], rows)
    heart = [[mode, _f(r.get(key, {}).get("overhead_ratio")), _f(r.get(key, {}).get("reached_fraction"))]
             for mode, key in (("image (default)", "heart_image"), ("exact", "heart_exact"),
                               ("predict", "heart_predict")) if key in r]
    lines += ["Heart with 300 control nodes: controlled run's stepping time over the pilot's "
              "(medians of three runs) and the fraction of targets reached.", ""]
    return lines + _table(["step mode", "overhead ×", "reached"], heart)


def _goal(goal: list | None) -> str:
    """A (median, worst) goal as ``0.8 / 1.5``; ``–`` without one."""
    return " / ".join(_f(g, 1) for g in goal) if goal else "–"


def _population(r: dict) -> list[str]:
    """bench/population.py: the random phantoms, tune and held-out seeds apart."""
    lines = []
    for part, s in r.get("summary", {}).items():
        lines += [f"**{part.replace('_', ' ')}**: {s.get('ran')} of {s.get('cases')} cases ran.", ""]
        rows = []
        for block, label in (("segmentation_mm", "segmentation"), ("pilot_mm", "pilot"),
                             ("controlled_mm", "controlled")):
            for key, name in TYPES:
                e = s.get(block, {}).get(key)
                if e:
                    rows.append([label, name, _f(e.get("median")), _f(e.get("worst")), _goal(e.get("goal"))])
        for key, name in (("lv_ef_error_points", "LV EF error, points"), ("rv_ef_error_points", "RV EF error, points"),
                          ("lv_edv_error_percent", "LV EDV error, %"), ("rv_edv_error_percent", "RV EDV error, %"),
                          ("run_s", "seconds per run")):
            e = s.get(key)
            if e:
                rows.append(["clinical" if "error" in key else "speed", name, _f(e.get("median")),
                             _f(e.get("worst")), _goal(e.get("goal"))])
        for key, name in TYPES:
            e = (s.get("sparse_es_over_ed") or {}).get(key)
            if e and e.get("n"):
                rows.append([f"two-frame studies ({e['n']})", f"{name} ES / ED distance", _f(e.get("median")),
                             _f(e.get("worst")), _goal(e.get("goal"))])
        for key, name in (("steered_reached", "steered targets reached"),
                          ("windows_as_planned", "windows run as planned")):
            e = (s.get("controller") or {}).get(key)
            if e and e.get("n"):
                rows.append(["controller", name, _f(e.get("median")), _f(e.get("lowest")), "–"])
        cov = s.get("segmentation_lv_coverage")
        if cov:
            rows.append(["segmentation", "LV slice-frames covered", _f(cov.get("median")), _f(cov.get("lowest")),
                         f"≥ {_f(cov.get('goal_min'))}"])
        lines += _table(["stage", "figure", "median", "worst", "goal"], rows)
    return lines


def _generic(r: dict) -> list[str]:
    """Any other result: its scalar figures."""
    rows = [[k, _f(v, 4) if isinstance(v, float) else str(v)] for k, v in r.items()
            if isinstance(v, (int, float, str, bool))]
    return _table(["figure", "value"], rows)


RENDERERS: dict[str, tuple[str, Callable[[dict], list[str]]]] = {
    "patient": ("Patients end to end", _patient),
    "clinical": ("Clinical indices", _clinical),
    "population": ("The phantom population", _population),
    "control": ("The controller against its baselines", _control),
}


def render(results: Path = RESULTS) -> str:
    """The page for the stored results in ``results``."""
    records = {p.stem: json.loads(p.read_text(encoding="utf-8")) for p in sorted(results.glob("*.json"))}
    order = [n for n in RENDERERS if n in records] + sorted(n for n in records if n not in RENDERERS)
    lines = ["# Results", "",
             "Generated by `bench/results.py` from `bench/results/*.json`; do not edit. Each result was "
             "made by `bench/record.py NAME -- COMMAND` on the commit named.", ""]
    for name in order:
        rec = records[name]
        title, make = RENDERERS.get(name, (name, _generic))
        lines += [f"## {title}", "",
                  f"`{rec['command']}` · commit {rec['commit']} · {rec['date_utc']} UTC · {rec['machine']}", ""]
        lines += make(rec["result"])
    return "\n".join(lines).rstrip("\n") + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/results.md is out of date")
    args = ap.parse_args()
    page = render()
    if args.check:
        if not PAGE.is_file() or PAGE.read_text(encoding="utf-8") != page:
            sys.exit("docs/results.md is out of date: run .venv/bin/python bench/results.py")
        return
    PAGE.parent.mkdir(exist_ok=True)
    PAGE.write_text(page, encoding="utf-8")
    print(f"bench/results.py: {PAGE.relative_to(ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    main()
