"""``heartsteer run`` on the real study, with its reference contours as input and from our own
segmentation (issue #5 §3).

The controlled run must finish with a healthy mesh and bring every contour type closer
to the reference than the pilot (from our own segmentation: the LV types; its RV stays
at the pilot's level). Issue #5's goals are LV endocardium ≤ 2.0, LV
epicardium ≤ 2.5 and RV ≤ 3.0 mm. From the reference contours all three are met:
measured 1.84, 1.90 and 1.99 mm (pilot 2.08, 2.14, 2.43). Registration picks the generic
heart whose RV insertion lines close to 50 degrees at the RV apex (this RV narrows from
127 degrees about the LV at the base to 53 at the apex); with the straight-RV heart of
earlier versions the run reached 1.86 / 1.86 / 3.42. From our own segmentation (short axis and,
since the long-axis views are segmented too, the 4-, 3- and 2-chamber views) the run reaches
2.03 / 2.49 / 3.00 mm (short axis alone: 2.27 / 2.56 / 3.22): the LV endocardium's goal is not
met, and the other two sit at theirs within the run-to-run spread, which the tests here do not claim.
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
    m = json.loads((run_dir / "metrics.json").read_text())
    distances = m["contour_distance_mm_truth"]
    # measured gains over the pilot: 0.24 / 0.24 / 0.44 mm
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind] - 0.15, (kind, distances)
    # issue #5's goals
    assert distances["controlled"]["lv_endo"] <= 2.0 and distances["controlled"]["lv_epi"] <= 2.5
    assert distances["controlled"]["rv_endo"] <= 3.0
    # the means leave out contours the model does not reach: only the apical slice's LV
    # cavity at end-systole (4 frames of about 190 LV contours), never an RV one
    missed = m["contour_distance_missed_truth"]["controlled"]
    assert missed["lv_endo"] <= 5 and missed["lv_epi"] == 0 and missed["rv_endo"] == 0, missed


def test_registration_backs_the_warp_off_only_where_the_pilot_failed(run_dir):
    summary = json.loads((run_dir / "register" / "registration.json").read_text())
    assert summary["warp_fraction"] == 1.0 and summary["warp_weights"]["min"] < 0.5
    assert 0 < summary["warp_weights"]["nodes_backed_off"] < 0.3 * summary["mesh"]["nodes"]
    ed = summary["ed_contour_distance_mm"]          # measured 1.35 / 1.05 / 1.33 (straight RV: 1.19 / 0.82 / 3.0)
    assert ed["lv_endo"]["symmetric_mm"] <= 1.6 and ed["lv_epi"]["symmetric_mm"] <= 1.3
    assert ed["rv_endo"]["symmetric_mm"] <= 2.0
    # the heart whose RV narrows most fits this RV best after the similarity alone
    template = summary["template"]
    assert template["rv_arc_apex_deg"] == 50.0, template
    assert [c["rv_endo_mm"] for c in template["candidates"]] == sorted(
        (c["rv_endo_mm"] for c in template["candidates"]), reverse=True)


def test_real_controlled_mesh_stays_healthy(run_dir):
    # measured: smallest volume ratio 0.47 against the pilot's 0.53
    _assert_healthy(json.loads((run_dir / "metrics.json").read_text())["mesh"])


def test_own_segmentation_run_finishes_closer_than_its_pilot_with_a_healthy_mesh(own_run_dir):
    """From heartsteer's own segmentation (measured 2.03 / 2.49 / 3.00 mm against the reference,
    pilot 2.23 / 2.64 / 3.20; goals 2.0 / 2.5 / 3.0). The long-axis views are segmented too
    (guided by the short axis): without them the run reached 2.27 / 2.56 / 3.22, its RV 0.03 mm
    above its pilot. Three windows that would not run even uncontrolled run pulled onto the pilot
    instead, so none before them has to be redone."""
    m = json.loads((own_run_dir / "metrics.json").read_text())
    distances = m["contour_distance_mm_truth"]
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind], (kind, distances)
    # the long-axis views' contours reach the registration and the targets
    from heartsteer.io import gpfile

    records = gpfile.read_gpfiles(own_run_dir / "segment" / "guidepoints")
    lax = {(r.slice_id, r.kind) for r in records if r.kind.startswith("LAX_")}
    assert {(sid, "LAX_LV_ENDOCARDIAL") for sid in (7, 8, 9)} <= lax, sorted(lax)
    assert (8, "LAX_RV_SEPTUM") in lax, sorted(lax)
    slices = json.loads((own_run_dir / "segment" / "segment.json").read_text())["slices"]
    assert {s["slice_id"]: s["status"] for s in slices if s["slice_id"] >= 7} == {
        7: "ok", 8: "ok", 9: "ok", 10: "skipped", 11: "skipped"}
    _assert_healthy(m["mesh"])
    attrs = hdf5.read(own_run_dir / "control" / "controlled.h5").attrs
    fallbacks = json.loads(attrs["control_fallbacks_json"])
    assert "pulled onto the pilot" in fallbacks.values(), fallbacks
