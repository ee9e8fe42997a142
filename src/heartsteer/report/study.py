"""The study page ``results/study/report.html``: one comparison across runs (ARCHITECTURE §10).

A study is a sweep over patients × parameter values; each run is a patient results
folder (ARCHITECTURE §1) with its ``metrics.json``. The page has one table of the §8
metrics per run (with a link to the run's own ``report.html`` when it exists),
grouped bar charts of contour distance, targets, effort, pattern and wall time, and the
clinical indices (§12) per run; given reference indices (an ``indices.csv`` with the same
columns, rows matched by ``patient``), Bland-Altman and correlation plots with the bias,
95 % limits of agreement and Pearson r.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from heartsteer.errors import InputError
from heartsteer.report import figures
from heartsteer.report.data import REPORT_TYPES, load_metrics
from heartsteer.report.figures import TYPE_NAMES
from heartsteer.report.patient import _number, fmt

__all__ = ["StudyRun", "build_study_page", "load_runs", "study_columns", "write_study_report"]

#: Stages of a run's wall time (§8 ``timing_s``).
TIMING_STAGES = ("segment", "register", "simulate", "control", "report")


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: its label, folder and metrics (None when unavailable)."""

    label: str
    root: Path
    metrics: dict | None
    note: str = ""

    @property
    def patient_id(self) -> str:
        return str((self.metrics or {}).get("patient_id") or self.root.name)

    def get(self, group: str, key: str, run: str | None = None) -> float | None:
        m = self.metrics or {}
        g = m.get(group) or {}
        if run is not None:
            g = g.get(run) or {}
        return _number(g.get(key)) if isinstance(g, dict) else None


def load_runs(roots: Sequence[str | os.PathLike[str]], labels: Sequence[str] | None = None) -> list[StudyRun]:
    """Read the runs' metrics.

    Parameters
    ----------
    roots : results folders
    labels : one label per run, optional (default: ``patient_id`` / folder name, made unique)

    Raises
    ------
    InputError
        No runs, a folder that does not exist, or a label count that differs from the runs.
    """
    roots = [Path(r) for r in roots]
    if not roots:
        raise InputError("a study needs at least one run")
    if labels is not None and len(labels) != len(roots):
        raise InputError(f"{len(labels)} labels for {len(roots)} runs")
    runs = []
    for k, root in enumerate(roots):
        if not root.is_dir():
            raise InputError(f"{root}: results folder not found")
        metrics, note = load_metrics(root)
        label = labels[k] if labels is not None else None
        if label is None:
            pid = str((metrics or {}).get("patient_id") or "")
            label = f"{pid} ({root.name})" if pid and pid != root.name else root.name
        runs.append(StudyRun(str(label), root, metrics, note))
    seen: dict[str, int] = {}
    unique = []
    for r in runs:
        n = seen.get(r.label, 0)
        seen[r.label] = n + 1
        unique.append(r if n == 0 else StudyRun(f"{r.label} #{n + 1}", r.root, r.metrics, r.note))
    return unique


def study_columns() -> list[tuple[str, str, str, str | None, str]]:
    """Columns of the study table: (heading, group, key, run or None, unit)."""
    cols = []
    for run in ("pilot", "controlled"):
        for t in REPORT_TYPES:
            cols.append((f"{TYPE_NAMES[t]}, {run}", "contour_distance_mm", t, run, "mm"))
    cols += [
        ("targets", "targets", "count", None, ""),
        ("reached", "targets", "reached_fraction", None, "%"),
        ("error median", "targets", "error_mm_median", None, "mm"),
        ("error max", "targets", "error_mm_max", None, "mm"),
        ("Σ|u|²h", "effort", "sum_u2_h", None, "µN²·s"),
        ("max |u|", "effort", "max_u", None, "µN"),
        ("step-length correlation", "pattern", "step_length_correlation", None, ""),
        ("jerk ratio", "pattern", "jerk_ratio", None, ""),
        ("jerk ratio, 10 ms", "pattern", "jerk_ratio_sampled", None, ""),
    ]
    cols += [(f"time {s}", "timing_s", s, None, "s") for s in TIMING_STAGES]
    return cols


def _table(runs: list[StudyRun], out_dir: Path) -> tuple[list[dict], list[dict]]:
    cols = study_columns()
    head = [{"name": c[0], "unit": c[4]} for c in cols]
    rows = []
    for r in runs:
        cells = []
        for _, group, key, run, unit in cols:
            v = r.get(group, key, run)
            if v is not None and unit == "%":
                v = 100 * v
            cells.append(fmt(int(v) if key == "count" and v is not None else v, 4))
        report = r.root / "report.html"
        link = os.path.relpath(report, out_dir) if report.is_file() else None
        rows.append({"label": r.label, "patient": r.patient_id, "cells": cells, "link": link, "note": r.note})
    return head, rows


def _panels(runs: list[StudyRun]) -> list[tuple]:
    def series(group, key, run=None, scale=1.0):
        return [None if (v := r.get(group, key, run)) is None else v * scale for r in runs]

    panels = [
        (
            "Contour distance, pilot",
            "mm",
            {TYPE_NAMES[t]: series("contour_distance_mm", t, "pilot") for t in REPORT_TYPES},
        ),
        (
            "Contour distance, controlled",
            "mm",
            {TYPE_NAMES[t]: series("contour_distance_mm", t, "controlled") for t in REPORT_TYPES},
        ),
        ("Targets reached", "%", {"reached": series("targets", "reached_fraction", scale=100.0)}),
        (
            "Target error",
            "mm",
            {"median": series("targets", "error_mm_median"), "max": series("targets", "error_mm_max")},
        ),
        ("Control effort Σ|u|²h", "µN²·s", {"Σ|u|²h": series("effort", "sum_u2_h")}),
        ("Largest control force", "µN", {"max |u|": series("effort", "max_u")}),
        # a correlation (at most 1) and jerk ratios (far larger) on axes of their own
        ("Step-length correlation with the pilot", "", {"correlation": series("pattern", "step_length_correlation")}),
        (
            "RMS jerk, controlled / pilot",
            "",
            {
                "step by step": series("pattern", "jerk_ratio"),
                "at the output samples": series("pattern", "jerk_ratio_sampled"),
            },
            True,
        ),
        ("Wall time", "s", {s: series("timing_s", s) for s in TIMING_STAGES}),
    ]
    return panels


#: Columns of indices.csv the study page shows per run and compares with a reference: (column, unit).
CLINICAL_COLUMNS = [("lv_edv_ml", "mL"), ("lv_esv_ml", "mL"), ("lv_ef_percent", "%"), ("lv_mass_g", "g"),
                    ("rv_edv_ml", "mL"), ("rv_esv_ml", "mL"), ("rv_ef_percent", "%"),
                    ("images_lv_ef_percent", "%"), ("images_rv_ef_percent", "%"),
                    ("strain_percent_global_circumferential", "%"), ("twist_deg", "°")]


def _clinical(runs: list[StudyRun], reference: list[dict] | None) -> dict | None:
    """The clinical table per run and, with reference rows (matched by ``patient``), the agreement."""
    from heartsteer.clinical import indices_row
    from heartsteer.report.clinical import agreement, bland_altman

    rows = []
    for r in runs:
        c = (r.metrics or {}).get("clinical")
        if c:
            rows.append((r, indices_row(c)))
    if not rows:
        return None
    table = [{"label": r.label, "patient": r.patient_id, "cells": [fmt(row.get(k), 4) for k, _ in CLINICAL_COLUMNS]}
             for r, row in rows]
    out = {"head": [{"name": k, "unit": u} for k, u in CLINICAL_COLUMNS], "rows": table, "agreement": None,
           "plots": None}
    if reference:
        by_patient = {str(x.get("patient")): x for x in reference}
        pairs, stats = {}, []
        for k, u in CLINICAL_COLUMNS:
            if k.startswith("images_"):
                continue
            a, b = [], []
            for r, row in rows:
                ref = by_patient.get(r.patient_id)
                if ref is not None and _number(row.get(k)) is not None and _number(ref.get(k)) is not None:
                    a.append(float(row[k]))
                    b.append(float(ref[k]))
            if a:
                pairs[k] = (a, b)
                st = agreement(a, b)
                stats.append({"name": k, "unit": u, "n": st["n"], "bias": fmt(st["bias"], 4),
                              "loa": f"{fmt(st['loa_low'], 4)} … {fmt(st['loa_high'], 4)}", "r": fmt(st["r"], 3)})
        out["agreement"] = stats
        out["plots"] = bland_altman(pairs, dict(CLINICAL_COLUMNS)) if pairs else None
    return out


def build_study_page(runs: list[StudyRun], *, out_dir: str | os.PathLike[str] = ".", title: str = "Study",
                     progress: Callable[[int, int], None] | None = None,
                     reference_indices: list[dict] | None = None) -> str:
    """The study page's HTML; ``reference_indices`` (rows of an indices CSV) adds the agreement of
    the runs' clinical indices with them."""
    from heartsteer.report.html import render

    head, rows = _table(runs, Path(out_dir))
    if progress is not None:
        progress(1, 2)
    labels = [r.label for r in runs]
    picture = figures.study_bars(labels, _panels(runs), title="Metrics per run")
    if progress is not None:
        progress(2, 2)
    notes = [f"{r.label}: {r.note}" for r in runs if r.note and r.metrics is None]
    return render("study.html.j2", title=title, head=head, rows=rows, comparison=picture, notes=notes,
                  n_runs=len(runs), clinical=_clinical(runs, reference_indices))


def write_study_report(roots: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
                       labels: Sequence[str] | None = None, title: str = "Study",
                       progress: Callable[[int, int], None] | None = None,
                       reference_indices: list[dict] | None = None) -> Path:
    """Read the runs and write the study page to ``out``."""
    from heartsteer.report.html import write_page

    out = Path(out)
    runs = load_runs(roots, labels)
    return write_page(out, build_study_page(runs, out_dir=out.parent, title=title, progress=progress,
                                            reference_indices=reference_indices))
