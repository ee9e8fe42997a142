"""A real run of the patient workflow on sample_data/phantom01: every stage's files, a second
run with nothing to do, `snakemake --report` with captions, and logs a person can read.

One run (module fixture) serves every test here; FAST_SETTINGS keep it short.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from .conftest import FAST_SETTINGS, copy_workflow, output, snakemake

pytestmark = pytest.mark.slow

RUN = "results/phantom01"
STAGES = ("segment", "register", "simulate", "control", "report")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    work = copy_workflow(tmp_path_factory.mktemp("patient") / "wf", settings=FAST_SETTINGS)
    result = snakemake("--cores", "2", "--configfile", "test.yaml", cwd=work, timeout=3000)
    return work, result


def test_full_run_succeeds(run):
    work, result = run
    assert result.returncode == 0, output(result)[-4000:]
    for name in ("report.html", "metrics.json", "config.yaml"):
        assert (work / RUN / name).is_file(), name


def test_segment_writes_contours_labels_and_overlays(run):
    work, _ = run
    seg = work / RUN / "segment"
    gp = seg / "guidepoints"
    assert (gp / "SliceInfoFile.txt").is_file()
    assert len(list(gp.glob("GPFile_*.txt"))) == 20  # phantom01: 20 frames
    assert len(list((seg / "overlays").glob("*.png"))) == 8  # one per slice
    summary = json.loads((seg / "segment.json").read_text())
    assert summary["patient"] == "phantom01"
    ok = [s for s in summary["slices"] if s["status"] == "ok"]
    assert len(ok) == 8  # the phantom has the LV in every slice
    from heartsteer.io import nifti

    labels = nifti.read_label_volume(seg / "labels.nii.gz")
    assert labels.shape[:2] == (8, 20)  # slices, frames
    assert set(np.unique(labels)) == {0, 1, 2, 3}  # background, RV, myocardium, LV cavity


def test_register_and_simulate_cover_one_beat(run):
    work, _ = run
    from heartsteer.io import hdf5, meshvtu, vtk
    from heartsteer.io.targets import read_frame_times

    mesh = meshvtu.read(work / RUN / "register/mesh_ed.vtu", name="heart")
    registration = json.loads((work / RUN / "register/registration.json").read_text())
    assert registration["mesh"]["nodes"] == mesh.n_nodes
    frame_times = np.asarray(read_frame_times(work / RUN / "register/targets.h5"))
    pilot = hdf5.read(work / RUN / "simulate/pilot.h5")
    assert pilot.positions.shape[1] == mesh.n_nodes
    np.testing.assert_allclose(pilot.positions[0], mesh.points, atol=1e-6)  # starts at the fitted ED mesh
    assert pilot.time[-1] >= frame_times.max() - 1e-9  # every image frame is inside the pilot
    series = vtk.read_pvd(work / RUN / "simulate/pilot.pvd")
    assert len(series) == len(pilot.time)
    assert len(list((work / RUN / "simulate/pilot").glob("*.vtu"))) == len(pilot.time)


def test_control_steers_the_pilot_through_the_targets(run):
    work, _ = run
    from heartsteer.io import hdf5, vtk

    pilot = hdf5.read(work / RUN / "simulate/pilot.h5")
    controlled = hdf5.read(work / RUN / "control/controlled.h5")
    assert controlled.positions.shape[1:] == pilot.positions.shape[1:]
    assert controlled.time[0] == pytest.approx(pilot.time[0]) and controlled.time[-1] == pytest.approx(pilot.time[-1])
    assert controlled.control_forces is not None and np.abs(controlled.control_forces).max() > 0
    # controlled.h5 holds every controlled step; its ParaView series keeps the pilot's
    # samples, so the two series step together in ParaView
    series = vtk.read_pvd(work / RUN / "control/controlled.pvd")
    assert len(series) == len(pilot.time)
    np.testing.assert_allclose([t for t, _ in series], pilot.time, atol=1e-9)
    assert len(list((work / RUN / "control/controlled").glob("*.vtu"))) == len(pilot.time)
    log = (work / "logs/control/phantom01.log").read_text()
    reached, total = map(int, re.search(r"(\d+)/(\d+) targets reached", log).groups())
    assert total > 0 and reached > 0


@pytest.mark.parametrize("stage, name", [("simulate", "pilot"), ("control", "controlled")])
def test_paraview_series_load_in_pyvista(run, stage, name):
    """ParaView's reader (VTK's, through pyvista) finds one step per pilot sample, and each
    step holds the trajectory's positions at that time and the ARCHITECTURE §10 point data."""
    work, _ = run
    import pyvista as pv

    from heartsteer.io import hdf5

    pilot = hdf5.read(work / RUN / "simulate/pilot.h5")
    trajectory = hdf5.read(work / RUN / stage / f"{name}.h5")
    reader = pv.get_reader(str(work / RUN / stage / f"{name}.pvd"))
    assert reader.number_time_points == len(pilot.time)
    np.testing.assert_allclose(reader.time_values, pilot.time, atol=1e-9)
    wanted = {"displacement", "velocity"} | ({"control_force", "deviation_from_pilot"} if stage == "control" else set())
    for step in (0, len(pilot.time) // 2, len(pilot.time) - 1):
        reader.set_active_time_point(step)
        frame = reader.read()[0]
        k = int(np.argmin(np.abs(trajectory.time - pilot.time[step])))
        assert trajectory.time[k] == pytest.approx(pilot.time[step], abs=1e-9)
        assert frame.n_points == trajectory.positions.shape[1]
        np.testing.assert_allclose(frame.points, trajectory.positions[k], atol=1e-9)  # mm, Float64 in the VTU
        assert wanted <= set(frame.point_data.keys()), frame.point_data.keys()


def test_report_writes_metrics_and_page(run):
    work, _ = run
    metrics = json.loads((work / RUN / "metrics.json").read_text())
    for key in ("contour_distance_mm", "targets", "effort", "pattern", "timing_s"):   # ARCHITECTURE §8
        assert key in metrics, key
    assert set(metrics["contour_distance_mm"]) == {"pilot", "controlled"}
    assert all(metrics["timing_s"][stage] > 0 for stage in ("segment", "register", "simulate", "control", "report"))
    page = (work / RUN / "report.html").read_text()
    assert page.lstrip().lower().startswith(("<!doctype html", "<html"))
    assert "phantom01" in page


def test_every_stage_logs_to_its_file(run):
    work, _ = run
    for stage in STAGES:
        assert (work / f"logs/{stage}/phantom01.log").is_file(), stage
    assert (work / "logs/config/phantom01.log").is_file()


def test_progress_in_logs_is_a_few_readable_lines(run):
    """Long stages report progress to their log; a log is read with cat/less/grep, so every
    update is a line of its own (no carriage-return redraws) and there are few of them."""
    work, _ = run
    for stage in ("segment", "simulate", "control"):
        text = (work / f"logs/{stage}/phantom01.log").read_text()
        assert "100%" in text, (stage, text[-500:])
        assert "\r" not in text, (stage, text.count("\r"))
        progress = [line for line in text.splitlines() if "%" in line]
        assert 1 <= len(progress) <= 200, (stage, len(progress))


def test_second_run_has_nothing_to_do(run):
    work, first = run
    assert first.returncode == 0, output(first)[-2000:]
    again = snakemake("--cores", "2", "--configfile", "test.yaml", cwd=work)
    assert again.returncode == 0, output(again)
    assert "Nothing to be done" in output(again)


def test_snakemake_report_has_every_patient_result_with_captions(run):
    work, first = run
    assert first.returncode == 0, output(first)[-2000:]
    r = snakemake("--report", "report.html", "--configfile", "test.yaml", cwd=work)
    assert r.returncode == 0, output(r)
    page = (work / "report.html").read_text(errors="replace")
    assert len(page) > 10_000
    for needle in ("metrics.json", "report.html", "slice_", "Segmentation", "Patients",
                   "locally optimal", "summary table"):  # entries, categories, workflow.rst and captions
        assert needle in page, needle
