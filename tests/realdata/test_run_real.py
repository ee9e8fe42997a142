"""``heartsteer run`` on the real study, with its reference contours as input and from our own
segmentation (issue #5 §3).

The controlled run must finish with a healthy mesh and bring every contour type closer
to the reference than the pilot, within issue #5's goals, from either input. Those goals
are LV endocardium ≤ 2.0, LV epicardium ≤ 2.5 and RV ≤ 3.0 mm. From the reference contours all three are met:
measured 1.84, 1.90 and 1.99 mm (pilot 2.08, 2.14, 2.43). Registration picks the generic
heart whose RV insertion lines close to 50 degrees at the RV apex (this RV narrows from
127 degrees about the LV at the base to 53 at the apex); with the straight-RV heart of
earlier versions the run reached 1.86 / 1.86 / 3.42. From our own segmentation (the short axis
and, guided by it, the 4-, 3- and 2-chamber views) the goals are met too: 1.85 / 2.38 / 2.87 mm
(pilot 2.04 / 2.53 / 3.13). From the short axis alone it reached 2.27 / 2.56 / 3.22; without the
deviation guard (control.image.max_pilot_deviation) 1.93 / 2.39 / 2.94, and on neighbouring
segmentation settings it once ended worse than its pilot (2.55 / 2.80 / 3.67), its base edge set
flapping 20-45 mm off the pilot. With the guard, eight such settings gave LV endo 1.85-1.97,
LV epi 2.35-2.42, RV 2.81-3.13 (one above 3.0). The RV mean leaves out the apical slice's 25 RV
contours, which the model's RV does not reach (its ED fit ends 0.4 mm short of that slice);
counted at their 4.6 mm from the model's RV nodes, the RV would be about 3.1 mm.
"""

from __future__ import annotations

import json

import pytest

from heartsteer.cli.main import main
from heartsteer.io import hdf5

pytestmark = pytest.mark.realdata

#: Issue #5's goals against the reference contours, mm.
GOALS_MM = {"lv_endo": 2.0, "lv_epi": 2.5, "rv_endo": 3.0}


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
    for kind, goal in GOALS_MM.items():
        assert distances["controlled"][kind] <= goal, (kind, distances)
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
    # its pilot reaches every RV contour with the generic RV apex: no lower one is tried
    assert [t["rv_apex_fraction"] for t in template["rv_apex_fraction_tried"]] == [0.2], template


def test_real_controlled_mesh_stays_healthy(run_dir):
    # measured: smallest volume ratio 0.47 against the pilot's 0.53
    _assert_healthy(json.loads((run_dir / "metrics.json").read_text())["mesh"])


def test_own_segmentation_run_meets_the_goals_closer_than_its_pilot_with_a_healthy_mesh(own_run_dir):
    """From heartsteer's own segmentation: measured 1.83 / 2.22 / 2.53 mm against the reference
    (pilot 2.02 / 2.39 / 2.85; goals 2.0 / 2.5 / 3.0), every reference contour reached. The
    long-axis views are segmented too, guided by the short axis, up to the valves' annulus:
    without them the run reached 2.27 / 2.56 / 3.22. With the generic heart's RV apex the
    pilot does not reach the apical slice's RV (the fitted RV ends 0.4 mm short of it at ED),
    so registration tries the lower one. Windows that would not run even uncontrolled run
    pulled onto the pilot instead, so none before them has to be redone."""
    m = json.loads((own_run_dir / "metrics.json").read_text())
    distances = m["contour_distance_mm_truth"]
    for kind, goal in GOALS_MM.items():
        assert distances["controlled"][kind] < distances["pilot"][kind], (kind, distances)
        assert distances["controlled"][kind] <= goal, (kind, distances)
    # the means leave nothing out: the lower RV apex reaches the apical slice's RV (25 contours)
    missed = m["contour_distance_missed_truth"]["controlled"]
    assert missed == {"lv_endo": 0, "lv_epi": 0, "rv_endo": 0}, missed
    tried = json.loads((own_run_dir / "register" / "registration.json").read_text())["template"][
        "rv_apex_fraction_tried"]
    assert [t["rv_apex_fraction"] for t in tried] == [0.2, 0.14] and tried[0]["pilot_rv_endo_missed"] > 0, tried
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
