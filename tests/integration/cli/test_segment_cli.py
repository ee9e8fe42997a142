"""``heartsteer segment`` as a user runs it: a tiny synthetic patient, and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.imaging import metrics
from heartsteer.io import gpfile, nifti, png
from tests.unit.imaging._synthetic import ellipsoid_study, ring_stack


def _run(capsys, *argv):
    code = main(list(argv))
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def tiny():
    return ring_stack(n_slices=3, n_frames=5, shape=(64, 64))


def test_png_patient_gives_every_output(tmp_path, capsys, tiny):
    stack, labels, truth = tiny
    src = png.write(stack, tmp_path / "p01", patient_id="p01")
    out = tmp_path / "results" / "p01" / "segment"
    code, err = _run(capsys, "segment", "--input", str(src), "--format", "png", "--out", str(out), "--quiet")
    assert code == 0, err
    gp = out / "guidepoints"
    assert sorted(p.name for p in gp.glob("GPFile_*.txt")) == [f"GPFile_{f:03d}.txt" for f in range(5)]
    infos = gpfile.read_slice_info(gp / "SliceInfoFile.txt")
    assert [i.slice_id for i in infos] == [1, 2, 3]
    np.testing.assert_allclose(infos[1].position, stack.by_id(2).position, atol=1e-6)
    records = gpfile.read_gpfiles(gp)
    assert {r.kind for r in records} >= {"SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL", "SAX_RV_FREEWALL", "SAX_RV_SEPTUM"}
    assert {r.frame for r in records} == set(range(5))
    written = nifti.read_label_volume(out / "labels.nii.gz")
    assert written.shape == labels.shape
    assert metrics.dice(written, labels, 3) > 0.95
    assert sorted(p.name for p in (out / "overlays").glob("*.png")) == ["slice_001.png", "slice_002.png",
                                                                          "slice_003.png"]
    summary = json.loads((out / "segment.json").read_text())
    assert summary["patient"] == "p01" and summary["method"] == "opencv"
    assert [s["status"] for s in summary["slices"]] == ["ok"] * 3
    assert not list(out.parent.glob(".*part"))  # no temporary folder left behind


@pytest.mark.parametrize("long_axis", [True, False])
def test_dicom_study_with_a_long_axis_view(tmp_path, capsys, long_axis):
    """A DICOM study with a long-axis view: its LAX_ contours and geometry join the short axis's
    (``segment.long_axis: false`` leaves the view out)."""
    from heartsteer.io import dicom

    stack, views, axes = ellipsoid_study(n_frames=4)
    src = dicom.write(stack, tmp_path / "p02", patient_id="p02", long_axis=views)
    config = tmp_path / "config.yaml"
    config.write_text(f"segment:\n  long_axis: {str(long_axis).lower()}\n", encoding="utf-8")
    out = tmp_path / "segment"
    code, err = _run(capsys, "segment", "--input", str(src), "--format", "dicom", "--out", str(out),
                     "--config", str(config), "--patient-id", "p02", "--quiet")
    assert code == 0, err
    gp = out / "guidepoints"
    infos = {i.slice_id: i for i in gpfile.read_slice_info(gp / "SliceInfoFile.txt")}
    records = gpfile.read_gpfiles(gp)
    lax = {r.kind for r in records if r.slice_id == 5}
    summary = json.loads((out / "segment.json").read_text())
    # the cycle the frames lie in (NominalInterval), which registration reads with --times
    assert summary["cycle"]["cycle_s"] == pytest.approx(stack.slices[0].cycle, abs=1e-3)
    assert summary["cycle"]["cycle_source"] == "NominalInterval"
    if not long_axis:
        assert sorted(infos) == [1, 2, 3, 4] and not lax
        assert [s["slice_id"] for s in summary["slices"]] == [1, 2, 3, 4]
        return
    assert sorted(infos) == [1, 2, 3, 4, 5]
    np.testing.assert_allclose(infos[5].position, views[0].position, atol=1e-3)
    assert lax == {"LAX_LV_ENDOCARDIAL", "LAX_LV_EPICARDIAL"}
    assert {r.frame for r in records if r.slice_id == 5} == set(range(4))
    assert summary["slices"][-1] == {"slice_id": 5, "status": "ok", "reason": "", "frames_with_contours": 4,
                                     "frame_notes": {}}
    assert (out / "overlays" / "slice_005.png").is_file()
    # the contours lie on the view's plane, round the true apex (c = 50 mm at end-diastole)
    endo = np.vstack([r.points for r in records if r.slice_id == 5 and r.frame == 0 and r.kind == "LAX_LV_ENDOCARDIAL"])
    assert np.abs(endo[:, 1]).max() < 1e-3
    assert endo[:, 2].min() == pytest.approx(-50.0, abs=1.0)


def test_labels_method_uses_the_given_label_maps(tmp_path, capsys, tiny):
    stack, labels, truth = tiny
    given = {f: labels[:, f] for f in (0, 2)}  # ED and one more frame labelled, as ACDC has
    src = nifti.write(stack, tmp_path / "patient001", patient_id="patient001", labels=given)
    out = tmp_path / "out"
    code, err = _run(capsys, "segment", "--input", str(src), "--format", "nifti", "--out", str(out),
                     "--method", "labels", "--quiet", "--no-overlays")
    assert code == 0, err
    written = nifti.read_label_volume(out / "labels.nii.gz")
    for f in (0, 2):
        np.testing.assert_array_equal(written[:, f], labels[:, f])
    frames = {r.frame for r in gpfile.read_gpfiles(out / "guidepoints")}
    assert frames == {0, 2}


def test_guidepoints_method_passes_the_files_through(tmp_path, capsys, tiny):
    stack, labels, truth = tiny
    src = png.write(stack, tmp_path / "p02", patient_id="p02")
    first = tmp_path / "first"
    assert _run(capsys, "segment", "--input", str(src), "--format", "png", "--out", str(first), "--quiet",
                "--no-overlays")[0] == 0
    out = tmp_path / "again"
    code, err = _run(capsys, "segment", "--input", str(src), "--format", "png", "--out", str(out), "--quiet",
                     "--method", "guidepoints", "--guidepoints", str(first / "guidepoints"))
    assert code == 0, err
    for f in range(5):
        name = f"GPFile_{f:03d}.txt"
        assert (out / "guidepoints" / name).read_text() == (first / "guidepoints" / name).read_text()
    a = nifti.read_label_volume(first / "labels.nii.gz")
    b = nifti.read_label_volume(out / "labels.nii.gz")
    assert min(metrics.dice_per_label(a, b).values()) > 0.97


@pytest.mark.parametrize("case", ["missing", "not_dicom", "bad_option", "too_few_slices"])
def test_bad_input_exits_2_with_one_line_and_no_output(tmp_path, capsys, case):
    out = tmp_path / "out"
    argv = ["segment", "--out", str(out), "--quiet"]
    if case == "missing":
        argv += ["--input", str(tmp_path / "nowhere"), "--format", "dicom"]
        needle = "not found"
    elif case == "not_dicom":
        folder = tmp_path / "study"
        folder.mkdir()
        (folder / "image.dcm").write_bytes(b"not a dicom file at all")
        argv += ["--input", str(folder), "--format", "dicom"]
        needle = "image.dcm"
    elif case == "bad_option":
        stack, _, _ = ring_stack(n_slices=3, n_frames=3, shape=(48, 48))
        src = png.write(stack, tmp_path / "p03")
        cfg = tmp_path / "config.yaml"
        cfg.write_text("segment:\n  blood_level: 7\n")
        argv += ["--input", str(src), "--format", "png", "--config", str(cfg)]
        needle = "blood_level"
    else:
        stack, _, _ = ring_stack(n_slices=3, n_frames=3, shape=(48, 48))
        for s in stack.slices:
            s.images[...] = 300.0  # no heart anywhere
        src = png.write(stack, tmp_path / "p04")
        argv += ["--input", str(src), "--format", "png"]
        needle = "slices could be segmented"
    code, err = _run(capsys, *argv)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("heartsteer segment: error:"), err
    assert needle in lines[0]
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".out*"))
