"""bench/population.py's figures for a study of ED and ES only (issue #21, item 5): the
distance at ES over that at ED, per case and over the two-frame cases; and how the
controller ran (targets reached, windows as planned)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def population():
    spec = importlib.util.spec_from_file_location("bench_population", ROOT / "bench" / "population.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _metrics(per_slice: dict) -> dict:
    """metrics.json's contour_distance_mm_per_frame: model -> type -> slice -> [mm per frame]."""
    return {"contour_distance_mm_per_frame": per_slice}


def test_es_over_ed_takes_the_slices_contoured_at_both_frames(population):
    m = _metrics({
        "pilot": {"lv_endo": {"3": [0.2, 1.0], "4": [0.4, 1.4], "5": [0.3, None]}},
        "controlled": {"lv_endo": {"3": [0.2, 0.3], "4": [0.4, 0.6]}, "rv_endo": {"3": [0.0, 0.5]},
                       "lv_epi": {"3": [None, 0.5]}},
    })
    d = population.ed_es_distances(m, es_frame=1)
    assert d["pilot"]["lv_endo"] == {"ed_mm": 0.3, "es_mm": 1.2, "es_over_ed": 4.0}   # slice 5 has no ES
    assert d["controlled"]["lv_endo"] == {"ed_mm": 0.3, "es_mm": 0.45, "es_over_ed": 1.5}
    assert d["controlled"]["rv_endo"]["es_over_ed"] is None                           # 0 at ED: no ratio
    assert "lv_epi" not in d["controlled"]
    # a cine: ES is its own frame, not the second
    cine = _metrics({"controlled": {"lv_endo": {"3": [0.5, 9.0, 1.0, 9.0]}}, "pilot": {}})
    assert population.ed_es_distances(cine, es_frame=2)["controlled"]["lv_endo"]["es_over_ed"] == 2.0


def test_the_summary_judges_the_two_frame_cases_only(population):
    def case(seed, frames, ratio):
        return {"seed": seed, "drawn": {"frames": frames},
                "sparse": {"controlled": {t: {"es_over_ed": ratio} for t in population.TYPES}}}

    s = population.summarize([case(1, 2, 1.2), case(2, 2, 1.4), case(3, 30, 9.0)])["sparse_es_over_ed"]
    assert s["lv_endo"] == {"n": 2, "median": 1.3, "worst": 1.4, "goal": [1.5, 1.5], "met": True}
    s = population.summarize([case(1, 2, 1.2), case(2, 2, 1.6)])["sparse_es_over_ed"]
    assert s["rv_endo"]["met"] is False and s["rv_endo"]["worst"] == 1.6
    assert population.summarize([case(3, 30, 9.0)])["sparse_es_over_ed"]["lv_endo"] == {"n": 0}


def test_the_summary_gives_how_the_controller_ran(population):
    def case(seed, reached, planned, count):
        return {"seed": seed, "targets": {"steered_reached_fraction": reached},
                "windows": {"count": count, "as_planned": planned}}

    cases = [case(1, 0.9, 3, 4), case(2, 0.5, 0, 1), case(3, 1.0, 10, 10),
             {"seed": 4, "error": "segmentation failed"}]
    c = population.summarize(cases)["controller"]
    assert c["steered_reached"] == {"n": 3, "median": 0.9, "lowest": 0.5}
    assert c["windows_as_planned"] == {"n": 3, "median": 0.75, "lowest": 0.0}
    assert population.summarize([{"seed": 4, "error": "x"}])["controller"]["steered_reached"] == {"n": 0}


def test_the_results_page_shows_the_controller_rows():
    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "bench" / "results.py")
    results = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(results)
    lines = results._population({"summary": {"tune": {"cases": 2, "ran": 2, "controller": {
        "steered_reached": {"n": 2, "median": 0.98, "lowest": 0.75},
        "windows_as_planned": {"n": 2, "median": 1.0, "lowest": 0.71}}}}})
    assert "| controller | steered targets reached | 0.98 | 0.75 | – |" in lines
    assert "| controller | windows run as planned | 1.00 | 0.71 | – |" in lines
