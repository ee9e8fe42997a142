"""``heartsteer phantom`` as a user runs it: every format reads back the same patient."""

from __future__ import annotations

import json

import numpy as np

from heartsteer.cli.main import main
from heartsteer.io import dicom, gpfile, nifti, png


def _run(capsys, *argv):
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.err


def test_all_formats_and_truth(tmp_path, capsys):
    code, err = _run(capsys, "phantom", "--out", str(tmp_path), "--id", "ph07", "--preset", "variant",
                     "--format", "all", "--slices", "3", "--frames", "4", "--seed", "5")
    assert code == 0, err
    root = tmp_path / "ph07"
    assert sorted(p.name for p in root.iterdir()) == ["dicom", "nifti", "png", "truth"]
    stacks = [nifti.read(root / "nifti", patient_id="ph07"), dicom.read(root / "dicom", patient_id="ph07"),
              png.read(root / "png", patient_id="ph07")]
    ref = stacks[0]
    assert [s.slice_id for s in ref] == [1, 2, 3] and ref.n_frames == 4
    for other in stacks[1:]:
        assert [s.slice_id for s in other] == [1, 2, 3]
        for a, b in zip(ref, other):
            np.testing.assert_array_equal(a.images, b.images)
            np.testing.assert_allclose(a.position, b.position, atol=1e-4)
            np.testing.assert_allclose(a.orientation, b.orientation, atol=1e-6)
            np.testing.assert_allclose(a.frame_times, b.frame_times, atol=1e-6)
    truth = json.loads((root / "truth" / "truth.json").read_text())
    assert truth["patient"] == "ph07" and truth["preset"] == "variant" and truth["n_frames"] == 4
    assert ref.es_frame == truth["es_frame"] and ref.ed_frame == 0
    contours = gpfile.read_gpfiles(root / "truth" / "guidepoints")
    assert sorted({c.frame for c in contours}) == [0, 1, 2, 3]
    infos = gpfile.read_slice_info(root / "truth" / "guidepoints" / "SliceInfoFile.txt")
    assert [i.slice_id for i in infos] == [1, 2, 3]
    by_id = {s.slice_id: s for s in ref}
    for c in contours:  # the truth lies on the slices the readers return, by slice id
        assert np.abs(by_id[c.slice_id].distance_to_plane(c.points)).max() < 0.1
    labels = nifti.read_label_volume(root / "truth" / "labels.nii.gz")
    assert labels.shape == (3, 4, 128, 128)
    for f in range(4):
        np.testing.assert_array_equal(ref.extra["labels"][f], labels[:, f])


def test_default_formats_and_rerun_replaces(tmp_path, capsys):
    args = ("phantom", "--out", str(tmp_path), "--slices", "2", "--frames", "3")
    assert _run(capsys, *args)[0] == 0
    assert sorted(p.name for p in (tmp_path / "phantom").iterdir()) == ["dicom", "nifti", "truth"]
    assert _run(capsys, *args, "--format", "png")[0] == 0
    assert sorted(p.name for p in (tmp_path / "phantom").iterdir()) == ["png", "truth"]


def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys):
    for extra, words in ((["--format", "jpeg"], "--format 'jpeg'"), (["--id", "../x"], "--id '../x'"),
                         (["--frames", "1"], "--frames 1")):
        code, err = _run(capsys, "phantom", "--out", str(tmp_path), *extra)
        assert code == 2
        assert words in err and len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_random_preset_records_the_draw(tmp_path, capsys, monkeypatch):
    from heartsteer.imaging.phantom_random import random_case

    # the wall-thickness truth integrates slowly and is not what this checks
    monkeypatch.setattr("heartsteer.imaging.phantom._distance_to_spheroid",
                        lambda points, ell, z_top: np.ones(len(points)))
    case = random_case(2)
    assert case.acquisition["breath_hold_offsets"] is not None and case.draw["frames"] != 2
    code, err = _run(capsys, "phantom", "--out", str(tmp_path), "--id", "r2", "--preset", "random", "--seed", "2",
                     "--slices", "3", "--frames", "2")
    assert code == 0, err
    root = tmp_path / "r2"
    truth = json.loads((root / "truth" / "truth.json").read_text())
    an = case.anatomy
    t_es = an.systole_fraction * an.period
    assert truth["preset"] == "random" and truth["seed"] == 2 and truth["n_slices"] == 3
    assert truth["case"]["draw"] == case.draw and truth["case"]["anatomy"]["name"] == "random-2"
    assert truth["case"]["acquisition_used"]["frame_times"] == [0.0, t_es]
    assert truth["frame_times_s"] == [0.0, t_es] and truth["es_frame"] == 1
    # the readers see the real acquisition times, and DICOM the real cycle
    for stack in (dicom.read(root / "dicom", patient_id="r2"), nifti.read(root / "nifti", patient_id="r2")):
        np.testing.assert_allclose(stack.slices[0].frame_times, [0.0, t_es], atol=1e-6)
    import pydicom

    ds = pydicom.dcmread(next((root / "dicom").rglob("*.dcm")))
    assert int(ds.NominalInterval) == round(1000 * an.period)
    # the image truth and the anatomical truth differ by each slice's breath-hold offset
    shifts = np.asarray(truth["breath_hold_offsets_lps_mm"])
    image = gpfile.read_gpfiles(root / "truth" / "guidepoints")
    heart = gpfile.read_gpfiles(root / "truth" / "guidepoints_anatomical")
    assert len(image) == len(heart) > 0
    for a, b in zip(image, heart):
        assert (a.frame, a.slice_id, a.kind) == (b.frame, b.slice_id, b.kind)
        np.testing.assert_allclose(a.points - b.points, np.broadcast_to(shifts[a.slice_id - 1], a.points.shape),
                                   atol=0.11)  # the files keep 0.1 mm
    indices = json.loads((root / "truth" / "indices.json").read_text())
    assert abs(indices["lv"]["ef_percent"] - 100 * an.ejection_fraction) < 1e-6
    assert indices["lv"]["ml_per_frame"] == truth["lv_cavity_ml"]
