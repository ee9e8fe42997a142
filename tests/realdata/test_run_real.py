"""``heartsteer run`` on the real study with its reference contours as input (issue #5 §3).

The controlled run must finish with a healthy mesh and bring every contour type closer
to the reference than the pilot. Issue #5's goals are LV endocardium ≤ 2.0, LV
epicardium ≤ 2.5 and RV ≤ 3.0 mm; measured 2.22, 2.19 and 4.36 mm (pilot 2.57, 2.54,
5.20), so only the epicardium's goal is asserted here: the others are open, and
asserting a looser number would hide that. Before the volume guard rose from 0.25 to 0.35
of the pilot's volume this run stopped with a crushed apical element.
"""

from __future__ import annotations

import json

import pytest

from heartsteer.cli.main import main

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def run_dir(data_dir, tmp_path_factory):
    study = data_dir / "bivme-patient1"
    reference = study / "guidepoints"
    if not (reference / "SliceInfoFile.txt").is_file():
        pytest.skip(f"{reference} lacks the guide points")
    base = tmp_path_factory.mktemp("real")
    config = base / "config.yaml"
    config.write_text(f"segment:\n  method: guidepoints\n  guidepoints: {reference}\n", encoding="utf-8")
    out = base / "bivme-patient1"
    code = main(["run", "--patient", str(study / "dicom"), "--format", "dicom", "--out", str(out),
                 "--config", str(config), "--patient-id", "bivme-patient1", "--truth", str(reference),
                 "--no-report", "--quiet"])
    assert code == 0
    return out


def test_controlled_heart_is_closer_to_the_reference_than_the_pilot(run_dir):
    distances = json.loads((run_dir / "metrics.json").read_text())["contour_distance_mm_truth"]
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind] - 0.2, (kind, distances)
    assert distances["controlled"]["lv_epi"] <= 2.5


def test_real_controlled_mesh_stays_healthy(run_dir):
    mesh = json.loads((run_dir / "metrics.json").read_text())["mesh"]
    assert mesh["inverted"] == 0
    # as on the phantoms (tests/unit/cli/test_run_cli.py); measured 0.39 against the pilot's 0.61
    assert mesh["min_volume_ratio"] >= 0.5 * mesh["min_volume_ratio_pilot"], mesh
    assert mesh["max_spring_strain"] <= 1.25 * mesh["max_spring_strain_pilot"], mesh
