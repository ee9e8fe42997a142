"""Inputs a micrometre apart give the same run (issue #19): a phantom from its true contours,
as given and with every guide point moved by 1 µm, makes the same choices (generic heart,
RV apex, the pilot's warp back-offs, every control window's fallback) and figures within
0.02 mm. Before the registration's fits converged (its ICP swung a node near the base
for as long as it ran, and the nonrigid fit stiffened whichever tetrahedra crossed a
threshold), such a change moved the real study's controlled distances by far more;
``bench/rounding.py`` measures it there.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.io import gpfile
from heartsteer.report.sensitivity import compare_runs

from .conftest import REPO

PATIENT = REPO / "sample_data" / "phantom01"


def _run(base, name: str, guidepoints) -> object:
    config = base / f"{name}.yaml"
    config.write_text(f"segment:\n  method: guidepoints\n  guidepoints: {guidepoints}\nmesh:\n  resolution: 0.5\n",
                      encoding="utf-8")
    out = base / name
    code = main(["run", "--patient", str(PATIENT / "nifti"), "--format", "nifti", "--out", str(out),
                 "--config", str(config), "--patient-id", "phantom01",
                 "--truth", str(PATIENT / "truth" / "guidepoints"), "--no-report", "--quiet"])
    assert code == 0
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("rounding")
    truth = PATIENT / "truth" / "guidepoints"
    moved = gpfile.translate_gpfiles(truth, base / "moved_guidepoints", np.full(3, 1e-3 / np.sqrt(3.0)))
    return _run(base, "as_given", truth), _run(base, "moved", moved)


def test_guide_points_moved_by_a_micrometre_are_written_so(runs, tmp_path):
    truth = PATIENT / "truth" / "guidepoints"
    given = gpfile.read_gpfiles(truth)
    moved = gpfile.read_gpfiles(runs[1].parent / "moved_guidepoints")
    assert len(given) == len(moved)
    shift = np.concatenate([m.points - g.points for g, m in zip(given, moved)])
    np.testing.assert_allclose(np.linalg.norm(shift, axis=1), 1e-3, atol=2e-6)


def test_a_micrometre_moves_no_choice_and_no_figure(runs):
    comparison = compare_runs(*runs)
    assert comparison["choices_same"], comparison["choices_differ"]
    assert comparison["missing"] == []
    assert comparison["max_abs_difference_mm"] <= 0.02, (comparison["largest_mm"], comparison["max_abs_difference_mm"])
    assert comparison["max_relative_difference"] <= 0.01, (comparison["largest_relative"],
                                                           comparison["max_relative_difference"])
    # the fits behind it converged, and say so
    for run in runs:
        iterations = json.loads((run / "register" / "registration.json").read_text())["iterations"]
        assert iterations["nonrigid_converged"] and iterations["nonrigid_last_step_mm"] <= 1e-4, iterations
