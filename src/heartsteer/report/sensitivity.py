"""How far two runs of one patient differ: their figures and the discrete choices behind them.

Used to show that inputs a micrometre apart give the same run (``bench/rounding.py`` on the
real study, ``tests/robustness/test_rounding.py`` on a phantom): every choice the pipeline
makes between alternatives (the generic heart, the RV apex, the pilot's warp back-offs,
each control window's fallback) is the same, and every figure moves by less than the
figures' precision.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["choices", "compare_runs", "figures"]

#: metrics.json sections whose numbers are figures (mm, fractions, µN), by key path.
_FIGURE_SECTIONS = ("contour_distance_mm", "contour_distance_mm_truth", "targets", "effort")


def _flat(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        out[prefix] = float(value)


def figures(results: str | os.PathLike[str]) -> dict[str, float]:
    """The figures of a results folder (§1 layout, with ``metrics.json``), flattened to
    ``{"contour_distance_mm.controlled.lv_endo": mm, ...}``: contour distances, targets,
    effort, the ED fit's distances, and the clinical volumes and EF when present."""
    results = Path(results)
    metrics = json.loads((results / "metrics.json").read_text(encoding="utf-8"))
    out: dict[str, float] = {}
    for section in _FIGURE_SECTIONS:
        if section in metrics:
            _flat(section, metrics[section], out)
    clinical = metrics.get("clinical") or {}
    for side in ("lv", "rv"):
        for key in ("edv_ml", "esv_ml", "ef_percent", "mass_g"):
            value = (clinical.get(side) or {}).get(key)
            if isinstance(value, (int, float)):
                out[f"clinical.{side}.{key}"] = float(value)
    registration = results / "register" / "registration.json"
    if registration.is_file():
        ed = json.loads(registration.read_text(encoding="utf-8")).get("ed_contour_distance_mm", {})
        for kind, summary in ed.items():
            if isinstance(summary, dict) and "symmetric_mm" in summary:
                out[f"ed_contour_distance_mm.{kind}"] = float(summary["symmetric_mm"])
    return out


def choices(results: str | os.PathLike[str]) -> dict:
    """The discrete choices a run made: the generic heart and RV apex registration took,
    the nodes around which it backed the warp off for the pilot, the count of targets,
    and how each control window ran (as planned or by which fallback)."""
    results = Path(results)
    out: dict = {}
    registration = results / "register" / "registration.json"
    if registration.is_file():
        summary = json.loads(registration.read_text(encoding="utf-8"))
        template = summary.get("template") or {}
        out["template"] = {k: template.get(k) for k in ("rv_arc_apex_deg", "rv_apex_fraction")}
        out["rv_apex_fraction_tried"] = [t.get("rv_apex_fraction") for t in template.get("rv_apex_fraction_tried", [])]
        out["pilot_backed_off_at"] = [a.get("backed_off_at") for a in summary.get("pilot_attempts", [])]
        out["warp_fraction"] = summary.get("warp_fraction")
        out["targets"] = (summary.get("targets") or {}).get("count")
    controlled = results / "control" / "controlled.h5"
    if controlled.is_file():
        import h5py

        with h5py.File(controlled, "r") as f:
            fallbacks = f.attrs.get("control_fallbacks_json")
            out["fallbacks"] = json.loads(fallbacks) if fallbacks is not None else {}
            tail = f.attrs.get("control_tail_json")
            out["tail"] = json.loads(tail) if tail is not None else {}
            if "control_paths/start" in f:
                out["windows"] = int(len(f["control_paths/start"]))
    return out


def _is_mm(name: str) -> bool:
    return any(part.endswith("_mm") or "_mm_" in part for part in name.split("."))


def compare_runs(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> dict:
    """How run ``b`` differs from run ``a``.

    Returns
    -------
    dict
        ``choices_same``, ``choices_differ`` ({name: [a, b]}); ``max_abs_difference_mm``
        and ``largest_mm`` over the figures in mm; ``max_relative_difference`` and
        ``largest_relative`` over the others (fractions, effort, mL, %), relative to
        ``|a|`` (or absolute where ``a`` is 0); ``differences`` ({name: b - a});
        ``missing`` (figures only one run has).
    """
    fa, fb = figures(a), figures(b)
    shared = sorted(set(fa) & set(fb))
    differences = {k: fb[k] - fa[k] for k in shared}
    mm = [k for k in shared if _is_mm(k)]
    other = {k: abs(differences[k]) / (abs(fa[k]) if fa[k] else 1.0) for k in shared if not _is_mm(k)}
    largest_mm = max(mm, key=lambda k: abs(differences[k])) if mm else None
    largest_rel = max(other, key=other.get) if other else None
    ca, cb = choices(a), choices(b)
    differ = {k: [ca.get(k), cb.get(k)] for k in sorted(set(ca) | set(cb)) if ca.get(k) != cb.get(k)}
    return {"choices_same": not differ, "choices_differ": differ,
            "max_abs_difference_mm": abs(differences[largest_mm]) if largest_mm else 0.0, "largest_mm": largest_mm,
            "max_relative_difference": other[largest_rel] if largest_rel else 0.0, "largest_relative": largest_rel,
            "missing": sorted(set(fa) ^ set(fb)), "differences": differences}
