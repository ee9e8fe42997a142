"""The real study (biv-me example patient1): DICOM stack and reference guide points.

Skips when ``../shared/data`` (or ``$HEARTSTEER_DATA``) has no ``bivme-patient1``.
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.io import dicom
from heartsteer.io.gpfile import group_contours, read_gpfiles, read_slice_info

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def patient(data_dir):
    path = data_dir / "bivme-patient1"
    if not path.is_dir():
        pytest.skip(f"{path} is absent")
    return path


@pytest.fixture(scope="module")
def study(patient):
    return dicom.read_study(patient / "dicom", patient_id="bivme-patient1")


@pytest.fixture(scope="module")
def reference(patient):
    return read_gpfiles(patient / "guidepoints"), read_slice_info(patient / "guidepoints" / "SliceInfoFile.txt")


def test_eleven_series_and_the_short_axis_stack(study):
    assert len(study.slices) == 11 and not study.skipped
    sax = study.short_axis
    assert len(sax) == 6 and sax.n_frames == 25
    assert all(s.shape == (208, 256) for s in sax)
    # base -> apex is Se11, Se1 ... Se5; slice ids are biv-me's (ranks of SeriesNumber)
    assert [s.source.split("/")[0] for s in sax] == ["Se11", "Se1", "Se2", "Se3", "Se4", "Se5"]
    assert [s.slice_id for s in sax] == [1, 2, 3, 4, 5, 6]
    assert [s.source.split("/")[0] for s in study.long_axis] == ["Se6", "Se7", "Se8", "Se9", "Se10"]
    assert [s.slice_id for s in study.long_axis] == [7, 8, 9, 10, 11]
    for s in study.slices:
        assert s.n_frames == 25 and s.frame_times[0] == 0.0
        assert np.all(np.diff(s.frame_times) > 0) and 0.7 < s.frame_times[-1] < 1.0
        np.testing.assert_allclose(s.pixel_spacing, 1.40625)
        assert s.thickness == 6.0


def test_read_returns_the_short_axis_only(patient):
    stack = dicom.read(patient / "dicom", patient_id="bivme-patient1")
    assert len(stack) == 6 and stack.n_frames == 25 and stack.patient_id == "bivme-patient1"
    assert [s.meta["view"] for s in stack] == ["SAX"] * 6


def test_geometry_matches_slice_info(study, reference):
    _, infos = reference
    by_id = {s.slice_id: s for s in study.slices}
    assert sorted(by_id) == sorted(i.slice_id for i in infos)
    for info in infos:
        s = by_id[info.slice_id]
        np.testing.assert_allclose(s.position, info.position, atol=0.01)
        np.testing.assert_allclose(s.orientation, info.orientation, atol=1e-6)
        np.testing.assert_allclose(s.pixel_spacing, info.pixel_spacing, atol=0.01)
        # every pixel lands within 0.01 mm of where SliceInfoFile puts it
        rows, cols = s.shape
        corners = np.array([[0, 0], [0, cols - 1], [rows - 1, 0], [rows - 1, cols - 1]], float)
        x, y = info.orientation[:3], info.orientation[3:]
        ref = info.position + corners[:, 1:] * info.pixel_spacing[1] * x + corners[:, :1] * info.pixel_spacing[0] * y
        np.testing.assert_allclose(s.pixel_to_patient(corners), ref, atol=0.01)


def test_reference_guide_points_parse(reference):
    contours, infos = reference
    assert sorted({c.frame for c in contours}) == list(range(25))
    kinds = {c.kind for c in contours}
    assert {"SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL", "SAX_RV_FREEWALL", "SAX_RV_SEPTUM", "SAX_RV_EPICARDIAL",
            "LAX_LV_ENDOCARDIAL", "LAX_LV_EPICARDIAL", "LAX_RV_FREEWALL", "LAX_RV_SEPTUM", "LAX_RV_EPICARDIAL",
            "MITRAL_VALVE", "TRICUSPID_VALVE", "AORTA_VALVE", "PULMONARY_VALVE", "APEX_POINT", "RV_INSERT"} <= kinds
    assert {c.slice_id for c in contours} <= {i.slice_id for i in infos}
    grouped = group_contours(contours)
    # the most basal short-axis slice (Se11, id 1) has no short-axis contours
    assert not [k for k in grouped if k[1] == 1 and k[2].startswith("SAX")]
    assert sum(len(c) for c in contours) == 39976 - 25  # every line but the headers


def test_reference_contours_lie_on_our_slices(study, reference):
    # the ids we give the slices are the ids of the reference contours: each contour lies on its plane
    contours, _ = reference
    by_id = {s.slice_id: s for s in study.slices}
    for c in contours:
        assert np.abs(by_id[c.slice_id].distance_to_plane(c.points)).max() < 0.01


def test_our_slice_info_file_matches_the_reference(study, patient, tmp_path):
    from heartsteer.io.gpfile import write_slice_info

    ours = write_slice_info(tmp_path / "SliceInfoFile.txt", study.slices).read_text().splitlines()
    ref = (patient / "guidepoints" / "SliceInfoFile.txt").read_text().splitlines()
    assert len(ours) == len(ref) == 11
    for a, b in zip(ours, ref):
        # same slice id and the same geometry text; the image named may be another frame of the slice
        assert a.split("\t")[1:] == b.split("\t")[1:]


def test_real_stack_converts_to_nifti(study, tmp_path):
    from heartsteer.io import nifti

    nifti.write(study.short_axis, tmp_path / "nii", patient_id="p1")
    back = nifti.read(tmp_path / "nii", patient_id="p1")
    assert [s.slice_id for s in back] == [1, 2, 3, 4, 5, 6]
    for a, b in zip(study.short_axis, back):
        np.testing.assert_array_equal(a.images, b.images)
        np.testing.assert_allclose(b.position, a.position, atol=0.01)
        np.testing.assert_allclose(b.orientation, a.orientation, atol=1e-5)
