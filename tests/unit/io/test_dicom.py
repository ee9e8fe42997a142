"""DICOM cine reader and writer: round trips, grouping and ordering, bad input, privacy."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.sequence import Sequence
from pydicom.uid import ExplicitVRLittleEndian, generate_uid

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack
from heartsteer.io import dicom

# a short-axis orientation as the real study's: normal X × Y points toward the base
X = np.array([0.792067, 0.0, 0.610434])
Y = np.array([0.377686, 0.785613, -0.490067])
N = np.cross(X, Y) / np.linalg.norm(np.cross(X, Y))
X = X / np.linalg.norm(X)
Y = np.cross(N, X)


def make_stack(n_slices=3, n_frames=4, shape=(12, 10), *, seed=0, floats=False, spacing=10.0) -> SliceStack:
    rng = np.random.default_rng(seed)
    slices = []
    for k in range(n_slices):
        imgs = rng.integers(0, 3000, size=(n_frames, *shape)).astype(np.float32)
        if floats:
            imgs = imgs / 7.0 - 3.25
        slices.append(
            Slice(
                slice_id=k + 1,
                images=imgs,
                position=np.array([-190.0, -90.0, -80.0]) - k * spacing * N,  # toward the apex
                orientation=np.concatenate([X, Y]),
                pixel_spacing=np.array([1.5, 1.25]),
                frame_times=np.arange(n_frames) * 0.045 + 0.01,
                thickness=8.0,
            )
        )
    return SliceStack(slices, patient_id="p", ed_frame=0)


def lax_slice(sid: int, n_frames=4, shape=(12, 10)) -> Slice:
    rng = np.random.default_rng(sid)
    # a plane containing the long axis
    return Slice(
        slice_id=sid,
        images=rng.integers(0, 3000, size=(n_frames, *shape)).astype(np.float32),
        position=np.array([-150.0, -120.0, 90.0]),
        orientation=np.concatenate([X, N]),
        pixel_spacing=np.array([1.5, 1.5]),
        frame_times=np.arange(n_frames) * 0.05,
    )


def files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*.dcm"))


def assert_same(a: SliceStack, b: SliceStack, *, atol_img=0.0):
    assert [s.slice_id for s in a] == [s.slice_id for s in b]
    for sa, sb in zip(a, b):
        np.testing.assert_allclose(sb.images, sa.images, atol=atol_img)
        np.testing.assert_allclose(sb.position, sa.position, atol=1e-6)
        np.testing.assert_allclose(sb.orientation, sa.orientation, atol=1e-9)
        np.testing.assert_allclose(sb.pixel_spacing, sa.pixel_spacing, atol=1e-9)
        np.testing.assert_allclose(sb.frame_times, sa.frame_times, atol=1e-9)


def test_round_trip(tmp_path):
    stack = make_stack()
    dicom.write(stack, tmp_path / "d", patient_id="p01")
    assert len(files(tmp_path / "d")) == 12
    back = dicom.read(tmp_path / "d", patient_id="p01")
    assert_same(stack, back)
    assert back.patient_id == "p01" and back.ed_frame == 0
    assert all(s.thickness == 8.0 and s.meta["view"] == "SAX" for s in back)
    ds = pydicom.dcmread(files(tmp_path / "d")[0])
    assert ds.SOPClassUID == "1.2.840.10008.5.1.4.1.1.4" and ds.Modality == "MR"
    assert str(ds.PatientName) == "p01" and ds.PatientID == "p01" and ds.PatientBirthDate == ""
    assert ds.Rows == 12 and ds.Columns == 10 and ds.BitsAllocated == 16


def test_uncompressed_and_float_images(tmp_path):
    stack = make_stack(floats=True)
    dicom.write(stack, tmp_path / "d", patient_id="p01", compress=False)
    back = dicom.read(tmp_path / "d", patient_id="p01")
    lo = min(float(s.images.min()) for s in stack)
    hi = max(float(s.images.max()) for s in stack)
    assert_same(stack, back, atol_img=0.51 * (hi - lo) / 4095 + 1e-4)
    assert pydicom.dcmread(files(tmp_path / "d")[0]).file_meta.TransferSyntaxUID == ExplicitVRLittleEndian


def test_uids_are_deterministic(tmp_path):
    stack = make_stack()
    dicom.write(stack, tmp_path / "a", patient_id="p01")
    dicom.write(stack, tmp_path / "b", patient_id="p01")
    dicom.write(stack, tmp_path / "c", patient_id="p02")
    fa, fb, fc = files(tmp_path / "a"), files(tmp_path / "b"), files(tmp_path / "c")
    assert all(x.read_bytes() == y.read_bytes() for x, y in zip(fa, fb))
    uids = lambda fs: {pydicom.dcmread(f).SOPInstanceUID for f in fs}  # noqa: E731
    assert len(uids(fa)) == 12 and not uids(fa) & uids(fc)


def test_any_file_names_and_order_base_to_apex(tmp_path):
    stack = make_stack(n_slices=4)
    dicom.write(stack, tmp_path / "d", patient_id="p01")
    mixed = tmp_path / "mixed"
    rng = np.random.default_rng(1)
    for i, f in enumerate(rng.permutation(files(tmp_path / "d"))):
        target = mixed / f"sub{i % 3}" / f"IMG{rng.integers(1e6):06d}_{i}"
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(f, target)
    (mixed / "README.txt").write_text("not an image")
    study = dicom.read_study(mixed, patient_id="p01")
    assert_same(stack, study.short_axis)
    assert ("README.txt", "not a DICOM file") in study.skipped
    # the order is anatomical (apex to the patient's left, anterior, inferior), not the file order
    depths = [s.position @ np.array([1, -1, -1]) for s in study.short_axis]
    assert depths == sorted(depths)


def test_frames_sorted_by_trigger_time_not_instance_number(tmp_path):
    stack = make_stack(n_slices=2)
    dicom.write(stack, tmp_path / "d", patient_id="p01")
    for f in files(tmp_path / "d"):
        ds = pydicom.dcmread(f)
        ds.InstanceNumber = 100 - int(ds.InstanceNumber)  # reversed
        ds.save_as(f)
    assert_same(stack, dicom.read(tmp_path / "d", patient_id="p01"))


def test_without_trigger_time_uses_instance_number_and_nominal_interval(tmp_path):
    stack = make_stack(n_slices=2)
    dicom.write(stack, tmp_path / "d", patient_id="p01")
    for f in files(tmp_path / "d"):
        ds = pydicom.dcmread(f)
        del ds.TriggerTime
        ds.NominalInterval = 800
        ds.save_as(f)
    back = dicom.read(tmp_path / "d", patient_id="p01")
    np.testing.assert_allclose(back.slices[0].frame_times, np.arange(4) * 0.2)
    np.testing.assert_array_equal(back.slices[0].images, stack.slices[0].images)
    assert back.slices[0].meta["frame_time_source"] == "NominalInterval"


def test_a_two_frame_study_keeps_its_cycle(tmp_path):
    """End-diastole and end-systole alone: the R-R interval (NominalInterval) is the one thing
    that says where in the cycle the second frame lies; it travels as ``Slice.cycle``."""
    stack = make_stack(n_slices=2, n_frames=2)          # frames at 10 and 55 ms
    assert stack.slices[0].cycle == pytest.approx(0.09)  # no source cycle: frames spread evenly
    dicom.write(stack, tmp_path / "d", patient_id="p01", nominal_interval=0.85)
    back = dicom.read(tmp_path / "d", patient_id="p01")
    for s in back.slices:
        assert s.cycle == pytest.approx(0.85) and s.meta["cycle_s"] == pytest.approx(0.85)
    # written without one, a slice's own cycle is written: the round trip keeps it
    dicom.write(back, tmp_path / "e", patient_id="p01")
    assert dicom.read(tmp_path / "e", patient_id="p01").slices[0].cycle == pytest.approx(0.85)


def test_long_axis_and_slice_ids(tmp_path):
    stack = make_stack(n_slices=3)
    dicom.write(stack, tmp_path / "d", patient_id="p01", long_axis=[lax_slice(4), lax_slice(5)])
    study = dicom.read_study(tmp_path / "d", patient_id="p01")
    assert [s.slice_id for s in study.short_axis] == [1, 2, 3]
    assert [s.slice_id for s in study.long_axis] == [4, 5]
    assert [s.meta["view"] for s in study.slices] == ["SAX"] * 3 + ["LAX"] * 2
    assert [s.meta["series_number"] for s in study.slices] == [1, 2, 3, 4, 5]


def test_slice_ids_follow_series_numbers(tmp_path):
    # ids are ranks of SeriesNumber (biv-me's SliceInfoFile numbering), not folder names
    stack = make_stack(n_slices=3)
    dicom.write(stack, tmp_path / "d", patient_id="p01")
    renumber = {1: 9001, 2: 7001, 3: 8001}  # the basal slice acquired second
    for f in files(tmp_path / "d"):
        ds = pydicom.dcmread(f)
        ds.SeriesNumber = renumber[int(ds.SeriesNumber)]
        ds.save_as(f)
    back = dicom.read(tmp_path / "d", patient_id="p01")
    assert [s.meta["series_number"] for s in back] == [9001, 7001, 8001]  # still base -> apex
    assert [s.slice_id for s in back] == [3, 1, 2]


def test_repeated_plane_keeps_the_later_series(tmp_path):
    stack = make_stack(n_slices=3)
    dicom.write(stack, tmp_path / "a", patient_id="p01")
    repeat = SliceStack([Slice(9, stack.slices[1].images + 1, stack.slices[1].position, stack.slices[1].orientation,
                               stack.slices[1].pixel_spacing, stack.slices[1].frame_times)], patient_id="p")
    dicom.write(repeat, tmp_path / "b", patient_id="p01-repeat")
    study = dicom.read_study(tmp_path, patient_id="p01")
    assert len(study.short_axis) == 3
    np.testing.assert_array_equal(study.short_axis.slices[1].images, stack.slices[1].images + 1)
    assert any("same plane" in reason for _, reason in study.skipped)


def test_enhanced_multiframe(tmp_path):
    stack = make_stack(n_slices=2, n_frames=3)
    folder = tmp_path / "enh"
    folder.mkdir()
    for s in stack:
        ds = Dataset()
        ds.file_meta = FileMetaDataset()
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.4.1"
        uid = generate_uid()
        ds.file_meta.MediaStorageSOPInstanceUID = uid
        ds.SOPClassUID, ds.SOPInstanceUID = "1.2.840.10008.5.1.4.1.1.4.1", uid
        ds.SeriesInstanceUID, ds.SeriesNumber, ds.Modality = generate_uid(), s.slice_id, "MR"
        ds.Rows, ds.Columns = s.shape
        ds.NumberOfFrames = s.n_frames
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        shared = Dataset()
        pm = Dataset()
        pm.PixelSpacing = [f"{v:.6g}" for v in s.pixel_spacing]
        pm.SliceThickness = "8"
        po = Dataset()
        po.ImageOrientationPatient = [f"{v:.10g}" for v in s.orientation]
        shared.PixelMeasuresSequence = Sequence([pm])
        shared.PlaneOrientationSequence = Sequence([po])
        ds.SharedFunctionalGroupsSequence = Sequence([shared])
        per = []
        for t in reversed(range(s.n_frames)):  # frames stored out of order
            fg = Dataset()
            pp = Dataset()
            pp.ImagePositionPatient = [f"{v:.10g}" for v in s.position]
            cs = Dataset()
            cs.NominalCardiacTriggerDelayTime = float(s.frame_times[t] * 1000)
            fg.PlanePositionSequence = Sequence([pp])
            fg.CardiacSynchronizationSequence = Sequence([cs])
            per.append(fg)
        ds.PerFrameFunctionalGroupsSequence = Sequence(per)
        ds.PixelData = s.images[::-1].astype("<u2").tobytes()
        ds.save_as(folder / f"enh{s.slice_id}.dcm", enforce_file_format=True)
    back = dicom.read(folder, patient_id="p01")
    assert_same(stack, back)


# ---------------------------------------------------------------- bad input


@pytest.fixture
def written(tmp_path) -> Path:
    dicom.write(make_stack(), tmp_path / "d", patient_id="p01", compress=False)
    return tmp_path / "d"


def test_truncated_file_names_the_file(written):
    f = files(written)[5]
    f.write_bytes(f.read_bytes()[:-100])
    with pytest.raises(InputError, match=f.name):
        dicom.read(written, patient_id="p01")


def test_garbage_dcm_file_names_the_file(written):
    (written / "broken.dcm").write_bytes(b"\x00" * 50)
    with pytest.raises(InputError, match="broken.dcm"):
        dicom.read(written, patient_id="p01")


def test_missing_geometry_names_the_file(written):
    f = files(written)[2]
    ds = pydicom.dcmread(f)
    del ds.ImagePositionPatient
    ds.save_as(f)
    with pytest.raises(InputError, match=f"{f.name}.*ImagePositionPatient"):
        dicom.read(written, patient_id="p01")


def test_mixed_matrix_sizes_names_the_slice(written):
    f = files(written)[1]
    ds = pydicom.dcmread(f)
    ds.Rows, ds.Columns = 10, 12
    ds.save_as(f)
    with pytest.raises(InputError, match="mixed matrix sizes") as err:
        dicom.read(written, patient_id="p01")
    assert "slice 1" in str(err.value) and "slice_001" in str(err.value)


def test_single_frame_is_not_a_cine(tmp_path):
    dicom.write(make_stack(n_slices=2, n_frames=2), tmp_path / "d", patient_id="p01")
    for f in files(tmp_path / "d"):
        if f.name != "frame_000.dcm":
            f.unlink()
    with pytest.raises(InputError, match="single frame") as err:
        dicom.read(tmp_path / "d", patient_id="p01")
    assert "frame_000.dcm" in str(err.value)


def test_no_short_axis(tmp_path):
    one = SliceStack([lax_slice(1)], patient_id="p")
    dicom.write(one, tmp_path / "d", patient_id="p01")
    with pytest.raises(InputError, match="no short-axis stack"):
        dicom.read(tmp_path / "d", patient_id="p01")


def test_frame_counts_differ(tmp_path):
    dicom.write(make_stack(n_slices=3, n_frames=4), tmp_path / "d", patient_id="p01")
    (tmp_path / "d" / "slice_002" / "frame_003.dcm").unlink()
    with pytest.raises(InputError, match="slice 2 .* 3 frames"):
        dicom.read(tmp_path / "d", patient_id="p01")


def test_empty_or_missing_folder(tmp_path):
    with pytest.raises(InputError, match="not found"):
        dicom.read(tmp_path / "absent", patient_id="p01")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="no DICOM files"):
        dicom.read(tmp_path, patient_id="p01")


# ---------------------------------------------------------------- privacy

PHI = {"PatientName": "Doe^Jane", "PatientBirthDate": "19700101", "PatientID": "MRN-4711-XYZ",
       "OtherPatientNames": "Roe^Janet", "InstitutionName": "St Elsewhere Hospital",
       "ReferringPhysicianName": "Kildare^James", "AccessionNumber": "ACC998877"}


def _strings(obj) -> list[str]:
    """Every string reachable from an object (dataclass fields, dicts, lists)."""
    out = []
    if isinstance(obj, str):
        out.append(obj)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            out += _strings(k) + _strings(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            out += _strings(v)
    elif hasattr(obj, "__dataclass_fields__"):
        for name in obj.__dataclass_fields__:
            out += _strings(getattr(obj, name))
    return out


def test_identifying_header_fields_never_leave_the_reader(tmp_path):
    dicom.write(make_stack(), tmp_path / "in", patient_id="p01")
    for f in files(tmp_path / "in"):
        ds = pydicom.dcmread(f)
        for key, value in PHI.items():
            setattr(ds, key, value)
        ds.SeriesDescription = "cine Doe^Jane"
        ds.save_as(f)
    study = dicom.read_study(tmp_path / "in", patient_id="anon01")
    text = "\n".join(_strings(study)) + repr(study)
    for needle in ("Doe", "Jane", "19700101", "MRN-4711", "Elsewhere", "Kildare", "ACC998877", "Roe^"):
        assert needle not in text
    dicom.write(study.short_axis, tmp_path / "out", patient_id="anon01", compress=False)
    blob = b"".join(f.read_bytes() for f in (tmp_path / "out").rglob("*") if f.is_file())
    for needle in (b"Doe", b"Jane", b"19700101", b"MRN-4711", b"Elsewhere", b"Kildare", b"ACC998877"):
        assert needle not in blob
    ds = pydicom.dcmread(files(tmp_path / "out")[0])
    assert str(ds.PatientName) == "anon01" and ds.PatientBirthDate == ""
