"""``heartsteer run`` on the real study, with its reference contours as input and from our own
segmentation (issue #5 §3).

The controlled run must finish with a healthy mesh and bring every contour type closer
to the reference than the pilot, within issue #5's goals, from either input. Those goals
are LV endocardium ≤ 2.0, LV epicardium ≤ 2.5 and RV ≤ 3.0 mm. From the reference contours
all three are met: measured 1.65, 1.55 and 2.07 mm (pilot 1.84, 1.74, 2.46), since the ED
fit converges (before: 1.84 / 1.90 / 1.99, from an ED fit stopped while still moving).
Registration picks the generic heart whose RV insertion lines close to 50 degrees at the RV
apex (this RV narrows from 127 degrees about the LV at the base to 53 at the apex). From our
own segmentation (the short axis and, guided by it, the 4-, 3- and 2-chamber views) the goals
are met too: 1.78 / 2.20 / 2.75 mm (pilot 1.92 / 2.31 / 2.99), every reference contour
reached. Without the long-axis views it reached 2.27 / 2.56 / 3.22 (session 9), and without
the deviation guard (control.image.max_pilot_deviation) a neighbouring segmentation setting
once ended worse than its pilot, its base edge flapping 20-45 mm off the pilot.
"""

from __future__ import annotations

import json

import pytest

from heartsteer.cli.main import main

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
    """As on the phantoms (tests/integration/cli/test_run_cli.py)."""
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
    # measured gains over the pilot: 0.19 / 0.19 / 0.39 mm
    for kind in ("lv_endo", "lv_epi", "rv_endo"):
        assert distances["controlled"][kind] < distances["pilot"][kind] - 0.15, (kind, distances)
    for kind, goal in GOALS_MM.items():
        assert distances["controlled"][kind] <= goal, (kind, distances)
    # the means leave out contours the model does not reach: at most the apical slice's LV
    # cavity at end-systole (4 frames of about 190 LV contours before the fit converged; none
    # now), never an RV one
    missed = m["contour_distance_missed_truth"]["controlled"]
    assert missed["lv_endo"] <= 5 and missed["lv_epi"] == 0 and missed["rv_endo"] == 0, missed


def test_registration_keeps_most_of_the_fit_and_converges(run_dir):
    summary = json.loads((run_dir / "register" / "registration.json").read_text())
    # wherever the pilot needs the warp backed off, most of the mesh keeps all of it
    assert summary["warp_fraction"] == 1.0
    assert summary["warp_weights"]["nodes_backed_off"] < 0.3 * summary["mesh"]["nodes"]
    iterations = summary["iterations"]
    assert iterations["nonrigid_converged"] and iterations["nonrigid_last_step_mm"] <= 1e-4, iterations
    ed = summary["ed_contour_distance_mm"]          # measured 0.84 / 0.63 / 1.05 (1.35 / 1.05 / 1.33 unconverged)
    assert ed["lv_endo"]["symmetric_mm"] <= 1.6 and ed["lv_epi"]["symmetric_mm"] <= 1.3
    assert ed["rv_endo"]["symmetric_mm"] <= 2.0
    # the heart whose RV narrows most fits this RV best after the similarity alone
    template = summary["template"]
    assert template["rv_arc_apex_deg"] == 50.0, template
    assert [c["rv_endo_mm"] for c in template["candidates"]] == sorted(
        (c["rv_endo_mm"] for c in template["candidates"]), reverse=True)


def test_real_controlled_mesh_stays_healthy(run_dir):
    # measured: smallest volume ratio 0.36 against the pilot's 0.49 (at the 10 ms samples)
    _assert_healthy(json.loads((run_dir / "metrics.json").read_text())["mesh"])


def test_own_segmentation_run_meets_the_goals_closer_than_its_pilot_with_a_healthy_mesh(own_run_dir):
    """From heartsteer's own segmentation: measured 1.75 / 2.31 / 2.64 mm against the reference
    (pilot 1.89 / 2.39 / 3.00; goals 2.0 / 2.5 / 3.0), every reference contour reached. The
    long-axis views are segmented too, guided by the short axis, up to the valves' annulus:
    without them the run reached 2.27 / 2.56 / 3.22."""
    m = json.loads((own_run_dir / "metrics.json").read_text())
    distances = m["contour_distance_mm_truth"]
    for kind, goal in GOALS_MM.items():
        assert distances["controlled"][kind] < distances["pilot"][kind], (kind, distances)
        assert distances["controlled"][kind] <= goal, (kind, distances)
    # the means leave nothing out: the lower RV apex reaches the apical slice's RV (25 contours)
    missed = m["contour_distance_missed_truth"]["controlled"]
    assert missed == {"lv_endo": 0, "lv_epi": 0, "rv_endo": 0}, missed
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
