"""``heartsteer run`` on the real study, with its reference contours as input and from our own
segmentation (issue #5 §3).

The controlled run must finish with a healthy mesh and bring every contour type closer
to the reference than the pilot. Issue #5's goals are LV endocardium ≤ 2.0, LV
epicardium ≤ 2.5 and RV ≤ 3.0 mm; measured 1.86, 1.86 and 3.36 mm (pilot 2.04, 2.06,
3.67), with the frames' phases aligned to the pilot's beat (with the linear phase map:
1.99 / 1.92 / 3.34). Both LV goals are asserted; the RV's is open: asserting a looser
number would hide that. The registration keeps the full fit away from the LV base (local
back-offs): with the whole warp halved instead the run reached 2.22 / 2.19 / 4.36 mm.
"""

from __future__ import annotations

import json

import pytest

from heartsteer.cli.main import main
from heartsteer.io import hdf5

pytestmark = pytest.mark.realdata


def _run(data_dir, tmp_path_factory, name: str, reference_as_input: bool):
    """``heartsteer run`` on the real study into a fresh folder; its results folder."""
    study = data_dir / "bivme-patient1"
    reference = study / "guidepoints"
    if not (reference / "SliceInfoFile.txt").is_file():
        pytest.skip(f"{reference} lacks the guide points")
    base = tmp_path_factory.mktemp(name)
    config = []
    if reference_as_input:
        path = base / "config.yaml"
        path.write_text(f"segment:\n  method: guidepoints\n  guidepoints: {reference}\n", encoding="utf-8")
        config = ["--config", str(path)]
    out = base / "bivme-patient1"
    code = main(["run", "--patient", str(study / "dicom"), "--format", "dicom", "--out", str(out), *config,
                 "--patient-id", "bivme-patient1", "--truth", str(reference), "--no-report", "--quiet"])
    assert code == 0
    return out


def _assert_healthy(mesh: dict) -> None:
    """As on the phantoms (tests/unit/cli/test_run_cli.py)."""
    assert mesh["inverted"] == 0
    assert mesh["min_volume_ratio"] >= 0.5 * mesh["min_volume_ratio_pilot"], mesh
    assert mesh["max_spring_strain"] <= 1.25 * mesh["max_spring_strain_pilot"], mesh


@pytest.fixture(scope="module")
def run_dir(data_dir, tmp_path_factory):
    return _run(data_dir, tmp_path_factory, "real", reference_as_input=True)


@pytest.fixture(scope="module")
def own_run_dir(data_dir, tmp_path_factory):
    return _run(data_dir, tmp_path_factory, "real_own", reference_as_input=False)


def test_controlled_heart_is_closer_to_the_reference_than_the_pilot(run_dir):
    distances = json.loads((run_dir / "metrics.json").read_text())["contour_distance_mm_truth"]
    # measured gains over the pilot: 0.18 / 0.19 / 0.32 mm (0.25 / 0.25 / 0.34 with the linear
    # phase map, whose pilot was 0.2 mm farther from the LV contours)
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind] - 0.15, (kind, distances)
    assert distances["controlled"]["lv_endo"] <= 2.0 and distances["controlled"]["lv_epi"] <= 2.5


def test_registration_backs_the_warp_off_only_where_the_pilot_failed(run_dir):
    summary = json.loads((run_dir / "register" / "registration.json").read_text())
    assert summary["warp_fraction"] == 1.0 and summary["warp_weights"]["min"] < 0.5
    assert 0 < summary["warp_weights"]["nodes_backed_off"] < 0.3 * summary["mesh"]["nodes"]
    ed = summary["ed_contour_distance_mm"]          # measured 1.19 / 0.82 / 3.0 (half warp: 2.09 / 1.62 / 5.0)
    assert ed["lv_endo"]["symmetric_mm"] <= 1.5 and ed["lv_epi"]["symmetric_mm"] <= 1.2
    assert ed["rv_endo"]["symmetric_mm"] <= 3.5


def test_real_controlled_mesh_stays_healthy(run_dir):
    # measured: smallest volume ratio 0.47 against the pilot's 0.53
    _assert_healthy(json.loads((run_dir / "metrics.json").read_text())["mesh"])


def test_own_segmentation_run_finishes_closer_than_its_pilot_with_a_healthy_mesh(own_run_dir):
    """From heartsteer's own segmentation (measured 2.32 / 2.53 / 3.97 mm against the reference,
    pilot 2.41 / 2.64 / 4.19; goals 2.0 / 2.5 / 3.0 not met). One window cannot run at all, not
    even uncontrolled, so the three windows before it are redone with a volume margin
    (control.min_volume_margin, control.backtrack_windows)."""
    m = json.loads((own_run_dir / "metrics.json").read_text())
    distances = m["contour_distance_mm_truth"]
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind], (kind, distances)
    _assert_healthy(m["mesh"])
    redone = hdf5.read(own_run_dir / "control" / "controlled.h5").attrs["control_redone_with_margin"]
    assert len(redone) >= 1, redone
