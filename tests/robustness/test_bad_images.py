"""``heartsteer segment`` on broken patient folders: DICOM, NIfTI and PNG, and bad patient ids.

Each case copies the session's phantom patient, breaks one thing, runs the CLI
and checks the clean refusal of :func:`conftest.assert_refused` (exit 2, one
line naming the file or value, no traceback, ``--out`` untouched).
"""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from .conftest import assert_refused, run_cli, snapshot

pydicom = pytest.importorskip("pydicom")
nib = pytest.importorskip("nibabel")


# ----------------------------------------------------------------------------- DICOM


def _edit_dicom(folder: Path, change, *, files=None) -> None:
    """Apply ``change(ds, path)`` to every DICOM file (or those of ``files``) and save it back."""
    for path in sorted(folder.rglob("*.dcm")) if files is None else files:
        ds = pydicom.dcmread(path)
        change(ds, path)
        ds.save_as(path, enforce_file_format=True)


def _first(folder: Path) -> Path:
    return folder / "slice_002" / "frame_001.dcm"


def dicom_truncated_pixels(d: Path):
    f = _first(d)
    raw = f.read_bytes()
    f.write_bytes(raw[: int(len(raw) * 0.6)])
    return ["slice_002/frame_001.dcm"]


def dicom_truncated_header(d: Path):
    f = _first(d)
    f.write_bytes(f.read_bytes()[:300])
    return ["slice_002/frame_001.dcm"]


def dicom_garbage_bytes(d: Path):
    f = _first(d)
    f.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    return ["slice_002/frame_001.dcm"]


def dicom_corrupt_header_bytes(d: Path):
    f = _first(d)
    raw = bytearray(f.read_bytes())
    raw[132:400] = b"\xff" * 268  # the file meta group after the DICM preamble
    f.write_bytes(bytes(raw))
    return ["slice_002/frame_001.dcm"]


def dicom_zero_spacing(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "PixelSpacing", ["0", "0"]), files=[_first(d)])
    return ["slice_002/frame_001.dcm", "PixelSpacing"]


def dicom_negative_spacing(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "PixelSpacing", ["-1.8", "1.8"]), files=[_first(d)])
    return ["slice_002/frame_001.dcm", "PixelSpacing"]


def dicom_absurd_spacing(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "PixelSpacing", ["5000", "5000"]))
    return ["pixel spacing", "5000"]


def dicom_tiny_spacing(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "PixelSpacing", ["1e-7", "1e-7"]))
    return ["pixel spacing", "1e-07"]


def dicom_nan_position(d: Path):
    import warnings

    with warnings.catch_warnings():  # pydicom rightly warns that 'nan' is no DS value: that is the point
        warnings.simplefilter("ignore")
        _edit_dicom(d, lambda ds, p: setattr(ds, "ImagePositionPatient", ["nan", "0", "0"]), files=[_first(d)])
    return ["slice_002/frame_001.dcm", "ImagePositionPatient"]


def dicom_missing_position(d: Path):
    _edit_dicom(d, lambda ds, p: delattr(ds, "ImagePositionPatient"), files=[_first(d)])
    return ["slice_002/frame_001.dcm", "ImagePositionPatient"]


def dicom_skewed_orientation(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "ImageOrientationPatient", ["1", "0", "0", "0.5", "0.5", "0"]),
                files=[_first(d)])
    return ["slice_002/frame_001.dcm", "ImageOrientationPatient"]


_AXES = {"slice_001": ["1", "0", "0", "0", "1", "0"], "slice_002": ["0", "1", "0", "0", "0", "1"],
         "slice_003": ["1", "0", "0", "0", "0", "1"], "slice_004": ["0.7071068", "0.7071068", "0", "0", "0", "1"]}


def dicom_non_parallel(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "ImageOrientationPatient", _AXES[p.parent.name]))
    return ["no short-axis stack"]


def dicom_mixed_matrix(d: Path):
    def shrink(ds, p):
        ds.Rows, ds.Columns = 64, 64
        ds.PixelData = np.zeros((64, 64), "<u2").tobytes()

    _edit_dicom(d, shrink, files=[_first(d)])
    return ["mixed matrix sizes", "slice_002/frame_001.dcm"]


def dicom_mixed_spacing(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "PixelSpacing", ["1.7", "1.7"]), files=[_first(d)])
    return ["mixed pixel spacings", "slice_002"]


def dicom_missing_frame(d: Path):
    _first(d).unlink()
    return ["3 frames", "4"]


def dicom_single_frame(d: Path):
    for p in d.rglob("frame_00[1-9].dcm"):
        p.unlink()
    return ["no cine slice", "single frame"]


def dicom_empty_folder(d: Path):
    shutil.rmtree(d)
    d.mkdir()
    return ["no DICOM files found"]


def dicom_only_other_files(d: Path):
    shutil.rmtree(d)
    d.mkdir()
    (d / "README.txt").write_text("not an image\n")
    (d / "notes.json").write_text("{}\n")
    return ["no DICOM files found"]


def dicom_missing_input(d: Path):
    shutil.rmtree(d)
    return ["input not found"]


def dicom_repeated_trigger_times(d: Path):
    _edit_dicom(d, lambda ds, p: setattr(ds, "TriggerTime", "100"))
    return ["no cine slice", "repeated trigger times"]


DICOM_CASES = [dicom_truncated_pixels, dicom_truncated_header, dicom_garbage_bytes, dicom_corrupt_header_bytes,
               dicom_zero_spacing, dicom_negative_spacing, dicom_absurd_spacing, dicom_tiny_spacing,
               dicom_nan_position, dicom_missing_position, dicom_skewed_orientation, dicom_non_parallel,
               dicom_mixed_matrix, dicom_mixed_spacing, dicom_missing_frame, dicom_single_frame,
               dicom_empty_folder, dicom_only_other_files, dicom_missing_input, dicom_repeated_trigger_times]


@pytest.mark.parametrize("case", DICOM_CASES, ids=lambda f: f.__name__)
def test_bad_dicom_is_refused(case, phantom_patient, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "dicom", "dicom_in")
    needles = case(d)
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "dicom", "--out", out,
                           "--patient-id", "rb01", "--quiet"), needles, out)


def test_bad_dicom_leaves_an_existing_output_unchanged(phantom_patient, segmented, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "dicom", "dicom_in")
    dicom_truncated_pixels(d)
    out = copy_of(segmented, "previous_seg")
    before = snapshot(out)
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "dicom", "--out", out,
                           "--patient-id", "rb01", "--quiet"), "frame_001.dcm", out, before)


# ----------------------------------------------------------------------------- NIfTI


def _image(d: Path) -> Path:
    return d / "rb01_4d.nii.gz"


def _rewrite_image(d: Path, *, data=None, affine=None) -> None:
    img = nib.load(_image(d))
    header = img.header.copy()
    if affine is not None:  # the sform rules; a degenerate affine has no qform (a rotation)
        header.set_qform(None, code=0)
        header.set_sform(affine, code=1)
    # affine=None: nibabel keeps the header's sform as it is (it cannot decompose a degenerate one)
    nib.save(nib.Nifti1Image(np.asarray(img.dataobj) if data is None else data, None, header), _image(d))


def nifti_truncated_gzip(d: Path):
    raw = _image(d).read_bytes()
    _image(d).write_bytes(raw[: len(raw) // 2])
    return ["rb01_4d.nii.gz"]


def nifti_truncated_raw(d: Path):
    raw = gzip.decompress(_image(d).read_bytes())
    _image(d).write_bytes(gzip.compress(raw[: len(raw) // 3]))
    return ["rb01_4d.nii.gz"]


def nifti_garbage(d: Path):
    _image(d).write_bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    return ["rb01_4d.nii.gz"]


def nifti_single_frame(d: Path):
    data = np.asarray(nib.load(_image(d)).dataobj)[..., :1]
    _rewrite_image(d, data=data)
    return ["rb01_4d.nii.gz", "single frame"]


def nifti_three_axes(d: Path):
    data = np.asarray(nib.load(_image(d)).dataobj)[..., 0]
    _rewrite_image(d, data=data)
    return ["rb01_4d.nii.gz"]


def nifti_zero_spacing(d: Path):
    a = nib.load(_image(d)).affine.copy()
    a[:, 0] = 0.0
    _rewrite_image(d, affine=a)
    return ["rb01_4d.nii.gz"]


def nifti_absurd_spacing(d: Path):
    a = nib.load(_image(d)).affine.copy()
    a[:3, :2] *= 1.0e4
    _rewrite_image(d, affine=a)
    return ["pixel spacing"]


def nifti_sheared(d: Path):
    a = nib.load(_image(d)).affine.copy()
    a[:3, 1] = a[:3, 1] + 0.8 * a[:3, 0]
    _rewrite_image(d, affine=a)
    return ["rb01_4d.nii.gz", "perpendicular"]


def nifti_empty_folder(d: Path):
    shutil.rmtree(d)
    d.mkdir()
    return ["_4d.nii.gz"]


def nifti_two_images(d: Path):
    shutil.copy(_image(d), d / "other_4d.nii.gz")
    return ["several 4-D images"]


def nifti_info_nbframe(d: Path):
    text = (d / "Info.cfg").read_text()
    (d / "Info.cfg").write_text("\n".join("NbFrame: 9" if line.startswith("NbFrame") else line
                                          for line in text.splitlines()) + "\n")
    return ["Info.cfg", "NbFrame 9"]


def nifti_info_not_integer(d: Path):
    text = (d / "Info.cfg").read_text()
    (d / "Info.cfg").write_text("\n".join("ED: first" if line.startswith("ED") else line
                                          for line in text.splitlines()) + "\n")
    return ["Info.cfg", "ED", "'first'"]


def nifti_info_es_outside(d: Path):
    text = (d / "Info.cfg").read_text()
    (d / "Info.cfg").write_text("\n".join("ES: 40" if line.startswith("ES") else line
                                          for line in text.splitlines()) + "\n")
    return ["Info.cfg", "ES 40"]


NIFTI_CASES = [nifti_truncated_gzip, nifti_truncated_raw, nifti_garbage, nifti_single_frame, nifti_three_axes,
               nifti_zero_spacing, nifti_absurd_spacing, nifti_sheared, nifti_empty_folder, nifti_two_images,
               nifti_info_nbframe, nifti_info_not_integer, nifti_info_es_outside]


@pytest.mark.parametrize("case", NIFTI_CASES, ids=lambda f: f.__name__)
def test_bad_nifti_is_refused(case, phantom_patient, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "nifti", "nifti_in")
    needles = case(d)
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "nifti", "--out", out,
                           "--patient-id", "rb01", "--quiet"), needles, out)


def nifti_label_value(d: Path):
    p = d / "rb01_frame01_gt.nii.gz"
    img = nib.load(p)
    lab = np.asarray(img.dataobj).copy()
    lab[0, 0, 0] = 7
    nib.save(nib.Nifti1Image(lab, img.affine, img.header), p)
    return ["rb01_frame01_gt.nii.gz", "labels must be"]


def nifti_label_shape(d: Path):
    p = d / "rb01_frame02_gt.nii.gz"
    img = nib.load(p)
    nib.save(nib.Nifti1Image(np.asarray(img.dataobj)[:-1], img.affine), p)
    return ["rb01_frame02_gt.nii.gz", "shape"]


@pytest.mark.parametrize("case", [nifti_label_value, nifti_label_shape], ids=lambda f: f.__name__)
def test_bad_label_maps_are_refused(case, phantom_patient, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "nifti", "nifti_in")
    needles = case(d)
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "nifti", "--method", "labels",
                           "--out", out, "--patient-id", "rb01", "--quiet"), needles, out)


# ----------------------------------------------------------------------------- PNG


def _geometry(d: Path) -> dict:
    return json.loads((d / "geometry.json").read_text())


def _set_geometry(d: Path, geo: dict) -> None:
    (d / "geometry.json").write_text(json.dumps(geo))


def png_bad_json(d: Path):
    (d / "geometry.json").write_text('{"slices": {"1": ')
    return ["geometry.json", "not valid JSON"]


def png_missing_frame(d: Path):
    (d / "slices" / "2" / "001.png").unlink()
    return ["slices/2", "not consecutive"]


def png_corrupt_image(d: Path):
    (d / "slices" / "3" / "002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 50)
    return ["slices/3/002.png"]


def png_negative_spacing(d: Path):
    geo = _geometry(d)
    geo["slices"]["2"]["pixel_spacing"] = [-1.8, 1.8]
    _set_geometry(d, geo)
    return ["geometry.json", "slice 2", "pixel spacing"]


def png_absurd_spacing(d: Path):
    geo = _geometry(d)
    for entry in geo["slices"].values():
        entry["pixel_spacing"] = [1.0e5, 1.0e5]
    _set_geometry(d, geo)
    return ["geometry.json", "pixel spacing"]


def png_missing_orientation(d: Path):
    geo = _geometry(d)
    del geo["slices"]["4"]["orientation"]
    _set_geometry(d, geo)
    return ["geometry.json", "slice 4", "orientation"]


PNG_CASES = [png_bad_json, png_missing_frame, png_corrupt_image, png_negative_spacing, png_absurd_spacing,
             png_missing_orientation]


@pytest.mark.parametrize("case", PNG_CASES, ids=lambda f: f.__name__)
def test_bad_png_is_refused(case, phantom_patient, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "png", "png_in")
    needles = case(d)
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "png", "--out", out,
                           "--patient-id", "rb01", "--quiet"), needles, out)


# ----------------------------------------------------------------------------- patient ids

#: Path separators and parent references are refused: the id names files and folders.
#: HTML-special characters are refused too (the same rule as ``heartsteer phantom --id``:
#: 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit), so an id is
#: always safe in a file name, a URL and an HTML report without escaping.
BAD_IDS = ["../evil", "a/b", "..", "a\\b", "<script>", "a&b", 'say"hi"', "", " "]


@pytest.mark.parametrize("pid", BAD_IDS)
def test_segment_refuses_unsafe_patient_ids(pid, phantom_patient, tmp_path, capsys):
    out = tmp_path / "seg"
    line = assert_refused(run_cli(capsys, "segment", "--input", phantom_patient / "png", "--format", "png",
                                  "--out", out, "--patient-id", pid, "--quiet"), "--patient-id", out)
    assert repr(pid) in line


@pytest.mark.parametrize("pid", ["../evil", "a/b", "<b>", "x&y"])
def test_phantom_refuses_the_same_ids(pid, tmp_path, capsys):
    out = tmp_path / "ph"
    assert_refused(run_cli(capsys, "phantom", "--out", out, "--id", pid, "--slices", "2", "--frames", "2"),
                   ["--id", repr(pid)], out)


def test_segment_refuses_an_unsafe_folder_name_as_default_id(phantom_patient, copy_of, tmp_path, capsys):
    d = copy_of(phantom_patient / "png", "<b>patient")
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", d, "--format", "png", "--out", out, "--quiet"),
                   ["'<b>patient'", "--patient-id"], out)


def test_segment_accepts_a_safe_patient_id(phantom_patient, tmp_path, capsys):
    out = tmp_path / "seg"
    code, _, err = run_cli(capsys, "segment", "--input", phantom_patient / "png", "--format", "png", "--out", out,
                           "--patient-id", "Pat-01_v2.3", "--quiet", "--no-overlays")
    assert code == 0, err
    assert json.loads((out / "segment.json").read_text())["patient"] == "Pat-01_v2.3"
