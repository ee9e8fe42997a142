"""``heartsteer run`` on a sample patient with known truth: every stage, the §1 layout, and
the controlled heart following the images (issue #5 §2–§3).

The phantom's true contours (``truth/guidepoints``) are the reference: the controlled
heart's slice contours must lie within 1.0 mm (LV endocardium, epicardium) and 1.5 mm
(RV endocardium) of them on average over every frame and slice, closer than the
pilot's, with a healthy mesh and no kinks at the slice planes.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.io import hdf5, vtk

REPO = Path(__file__).resolve().parents[3]
PATIENT = REPO / "sample_data" / "phantom01"
GOALS = {"lv_endo": 1.0, "lv_epi": 1.0, "rv_endo": 1.5}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "phantom01"
    code = main(["run", "--patient", str(PATIENT / "nifti"), "--format", "nifti", "--out", str(out),
                 "--patient-id", "phantom01", "--truth", str(PATIENT / "truth" / "guidepoints"),
                 "--no-report", "--quiet"])
    assert code == 0
    return out


def test_run_writes_the_stage_layout(run_dir):
    for rel in ("segment/guidepoints/SliceInfoFile.txt", "segment/labels.nii.gz", "segment/segment.json",
                "register/mesh_ed.vtu", "register/targets.h5", "register/registration.json",
                "simulate/pilot.h5", "simulate/pilot.pvd", "control/controlled.h5", "control/controlled.pvd",
                "images/images.pvd", "metrics.json", "timing.json"):
        assert (run_dir / rel).is_file(), rel
    pilot = hdf5.read(run_dir / "simulate" / "pilot.h5")
    controlled = hdf5.read(run_dir / "control" / "controlled.h5")
    assert "frames/time" in controlled.extra and len(controlled.extra["frames/time"]) == 20
    # image targets store the pilot's samples and the frames' due steps, not every step; the
    # control nodes are tracked at every step
    steps, track = controlled.extra["steps"], controlled.extra["control_track/steps"]
    assert len(steps) <= len(pilot.time) + 20 and np.array_equal(track, np.arange(track[-1] + 1))
    assert controlled.extra["control_track/positions"].shape == (len(track),
                                                                  len(controlled.extra["control_track/nodes"]), 3)
    # one attempt per window; no window had to be redone with the volume margin
    assert np.all(controlled.attrs["control_attempts"] >= 1)
    assert controlled.attrs["control_redone_with_margin"].shape == (0,)
    # windows that fell back from their planned control, by first step: each a window start
    fallbacks = json.loads(controlled.attrs["control_fallbacks_json"])
    assert set(map(int, fallbacks)) <= set(controlled.extra["control_paths/start"].tolist()), fallbacks
    # The controlled series steps with the pilot's: one frame per pilot sample.
    assert len(vtk.read_pvd(run_dir / "control" / "controlled.pvd")) == len(pilot.time)
    assert pilot.config["scene"] == "heart" and pilot.mesh["node_labels"].max() == 4
    # the slices as image planes, one frame per image frame, at the frames' simulation times
    planes = vtk.read_pvd(run_dir / "images" / "images.pvd")
    assert len(planes) == 20
    assert [t for t, _ in planes] == pytest.approx(list(controlled.extra["frames/time"]))


def test_metrics_have_the_contract_keys(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["patient_id"] == "phantom01"
    for run in ("pilot", "controlled"):
        assert set(m["contour_distance_mm"][run]) == set(GOALS)
    assert {"count", "reached_fraction", "error_mm_median", "error_mm_max"} <= set(m["targets"])
    assert set(m["effort"]) == {"sum_u2_h", "max_u"} and m["effort"]["max_u"] > 0
    assert {"step_length_correlation", "jerk_ratio"} <= set(m["pattern"])
    # from the control nodes' positions at every step (the file stores only the samples)
    assert -1.0 <= m["pattern"]["step_length_correlation"] <= 1.0 and m["pattern"]["paths"] > 1000
    # at the 10 ms output the controlled motion is jerkier than the pilot's (it turns toward
    # each frame's targets: 7.8x measured), far less than step by step, where micrometre
    # ringing after each path opens dominates (182x)
    p = m["pattern"]
    assert p["sampled_dt_s"] == pytest.approx(0.01)
    assert (1.0 < p["jerk_ratio_sampled"] < 0.25 * p["jerk_ratio"]
            and p["jerk_ratio_sampled_max"] >= p["jerk_ratio_sampled"]), p
    assert set(m["timing_s"]) == {"segment", "register", "simulate", "control", "report"}
    assert all(m["timing_s"][k] > 0 for k in ("segment", "register", "simulate", "control"))
    # how the windows ran: each one as planned or by one fallback, all of phantom01's 19 counted
    w = m["windows"]
    assert w["count"] == 19 and w["redone_with_margin"] == 0
    assert sum(v for k, v in w.items() if k not in ("count", "redone_with_margin")) == w["count"], w
    # targets within control.image.anchor_clearance (12 mm) of the apex anchors are measured,
    # not steered; the steered ones are reached
    from heartsteer.control.targets import near_nodes

    traj = hdf5.read(run_dir / "control" / "controlled.h5")
    passive = near_nodes(traj.mesh["points"], traj.mesh["anchors"], 12.0)[traj.targets["node"]]
    assert m["targets"]["count"] == len(traj.targets) > 1000
    assert m["targets"]["steered"] == int((~passive).sum()) and passive.any()
    assert m["targets"]["steered_reached_fraction"] >= 0.95


def test_controlled_heart_follows_the_true_contours(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    truth = m["contour_distance_mm_truth"]
    # every true contour is reached, so none is left out of those means
    assert m["contour_distance_missed_truth"] == {run: {t: 0 for t in truth[run]} for run in ("pilot", "controlled")}
    for typ, goal in GOALS.items():
        assert truth["controlled"][typ] <= goal, (typ, truth)
        assert truth["controlled"][typ] < truth["pilot"][typ], (typ, truth)
    # and by more than 0.1 mm over the three (measured 0.21: LV endo 0.67 -> 0.51, LV epi
    # 0.90 -> 0.80, RV 0.88 -> 0.49; the LV epicardium gains least, 0.10 mm, 0.096 before the
    # base was held at the frame's level)
    gain = np.mean([truth["pilot"][typ] - truth["controlled"][typ] for typ in GOALS])
    assert gain > 0.1, truth
    # and it follows the segmented contours it was steered to at least as well
    for typ, goal in GOALS.items():
        assert m["contour_distance_mm"]["controlled"][typ] <= goal


def test_controlled_mesh_stays_healthy_and_smooth(run_dir):
    m = json.loads((run_dir / "metrics.json").read_text())
    mesh = m["mesh"]
    assert mesh["inverted"] == 0
    assert mesh["min_volume_ratio"] >= 0.5 * mesh["min_volume_ratio_pilot"]
    assert mesh["max_spring_strain"] <= 1.25 * mesh["max_spring_strain_pilot"]
    # no kinks at the slice planes: the deviation from the pilot is as smooth there as between them
    assert m["smoothness"]["kink_ratio"] <= 2.0


def test_controlled_lv_end_systole_matches_the_phantom_truth(run_dir):
    """Issue #20's LV ESV (5 %) and EF (3 points) targets on phantom01 (met since the LV
    endocardium's envelope is no longer rounded out to the profile's radial samples)."""
    m = json.loads((run_dir / "metrics.json").read_text())
    truth = json.loads((PATIENT / "truth" / "indices.json").read_text())
    lv = m["clinical"]["lv"]
    assert lv["esv_ml"] == pytest.approx(truth["lv"]["esv_ml"], rel=0.05)
    assert abs(lv["ef_percent"] - truth["lv"]["ef_percent"]) <= 3.0


def test_run_refuses_bad_input_with_one_line(tmp_path, capsys):
    assert main(["run", "--patient", str(tmp_path / "missing"), "--format", "nifti",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "patient folder not found" in err[0]
    assert main(["run", "--patient", str(PATIENT / "nifti"), "--format", "nifti", "--out", str(tmp_path / "o"),
                 "--truth", str(tmp_path)]) == 2
    assert "SliceInfoFile.txt" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_clinical_rates_are_in_the_patients_time(run_dir):
    """The pilot beats with the scene's own period (0.8 s); phantom01's images span 20 frames of
    45 ms (0.9 s): the ejection and filling rates use the images' frame times."""
    m = json.loads((run_dir / "metrics.json").read_text())
    times = np.asarray(json.loads((run_dir / "segment" / "segment.json").read_text())["cycle"]["frame_times_s"])
    assert len(times) == 20 and np.allclose(np.diff(times), 0.045)
    lv = m["clinical"]["lv"]
    v = np.asarray(lv["ml_per_frame"], float)
    dvdt = (np.roll(v, -1) - np.roll(v, 1)) / (2 * 0.045)   # periodic central differences, patient time
    assert lv["peak_ejection_ml_s"] == pytest.approx(float(np.max(-dvdt)), rel=1e-9)
    assert lv["peak_filling_ml_s"] == pytest.approx(float(np.max(dvdt)), rel=1e-9)


def test_controlled_heart_clinical_indices_match_the_phantom_truth(run_dir):
    """Issue #20's accuracy targets on the controlled heart of phantom01, at the default mesh
    resolution the demo uses (the base level and the volumes depend on the fitted shape, which a
    coarser mesh samples differently): EDV and ESV within 5 %, EF within 3 points, for the LV's
    end-diastole and the RV. Measured with the tuned pilot (the default): LV EDV -0.6 %; RV EDV
    -3.0 %, ESV -1.3 %, EF -0.8 points. The LV's end-systole follows the images' own, as the
    tuned pilot is meant to: its EF lies within 1.5 points of the images' discs (54.7 against
    54.2 %). The truth's is the next test's. Not asserted, as not met: the masses (LV -8.0 %: a
    thinner wall than the truth, 0.1-0.7 mm at ED, where the segmented epicardium lies inside
    the true one, and the generic heart's thin, short apex below the last slice; RV +5.8 %)."""
    m = json.loads((run_dir / "metrics.json").read_text())
    truth = json.loads((PATIENT / "truth" / "indices.json").read_text())
    got = m["clinical"]
    for v in ("lv", "rv"):
        assert got[v]["edv_ml"] == pytest.approx(truth[v]["edv_ml"], rel=0.05), v
    assert got["rv"]["esv_ml"] == pytest.approx(truth["rv"]["esv_ml"], rel=0.05)
    assert abs(got["rv"]["ef_percent"] - truth["rv"]["ef_percent"]) <= 3.0
    assert abs(got["lv"]["ef_percent"] - got["images"]["lv"]["ef_percent"]) <= 1.5
    # the registered base sits at the frame's base level, 6 - 5 = 1 mm below the true base here
    reg = json.loads((run_dir / "register" / "registration.json").read_text())
    assert reg["iterations"]["base_held"] is True
    assert reg["pilot_fit"]["enabled"] is True  # the default: the pilot tuned to the images
