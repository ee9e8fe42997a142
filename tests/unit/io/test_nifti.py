"""ACDC NIfTI reader and writer: geometry against the affine, layout, round trips, bad input."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack
from heartsteer.io import nifti

LPS = np.diag([-1.0, -1.0, 1.0])


def oblique_affine_ras(*, toward_apex: bool = True) -> np.ndarray:
    """A RAS affine whose slice axis k runs toward the apex (or the base)."""
    # a short-axis frame in LPS like the real study's; normal points to the base
    x = np.array([0.792067, 0.0, 0.610434])
    x /= np.linalg.norm(x)
    y = np.array([0.377686, 0.785613, -0.490067])
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    n = np.cross(x, y)
    step = (-10.0 if toward_apex else 10.0) * n
    a_lps = np.eye(4)
    a_lps[:3, 0] = 1.4 * y  # i: rows
    a_lps[:3, 1] = 1.6 * x  # j: columns
    a_lps[:3, 2] = step
    a_lps[:3, 3] = [-150.0, -80.0, -60.0]
    a = a_lps.copy()
    a[:3, :] = LPS @ a_lps[:3, :]
    return a


def write_acdc(folder, data, affine, *, dt=40.0, info="ED: 1\nES: 3\nNbFrame: {nt}\n", labels=None, pid="patient042"):
    folder.mkdir(parents=True, exist_ok=True)
    img = nib.Nifti1Image(data, affine)
    img.header.set_zooms((*img.header.get_zooms()[:3], dt))
    nib.save(img, folder / f"{pid}_4d.nii.gz")
    if info is not None:
        (folder / "Info.cfg").write_text(info.format(nt=data.shape[3]))
    for frame, lab in (labels or {}).items():
        nib.save(nib.Nifti1Image(lab, affine), folder / f"{pid}_frame{frame:02d}_gt.nii.gz")


@pytest.fixture
def acdc(tmp_path):
    rng = np.random.default_rng(0)
    data = rng.integers(0, 500, size=(9, 7, 3, 5)).astype(np.int16)
    lab = rng.integers(0, 4, size=(9, 7, 3)).astype(np.uint8)
    write_acdc(tmp_path / "p", data, oblique_affine_ras(), labels={1: lab, 3: lab[::-1]})
    return tmp_path / "p", data, lab


def test_geometry_matches_the_affine(acdc):
    folder, data, _ = acdc
    stack = nifti.read(folder)
    affine = nib.load(folder / "patient042_4d.nii.gz").affine
    rng = np.random.default_rng(1)
    for s in stack:
        k = s.meta["nifti_k"]
        assert s.slice_id == k + 1
        rc = rng.uniform(0, 6, size=(20, 2))
        ijk1 = np.column_stack([rc, np.full(20, k), np.ones(20)])
        ras = (affine @ ijk1.T).T[:, :3]
        np.testing.assert_allclose(s.pixel_to_patient(rc), ras @ LPS, atol=1e-6)
        # row = first array axis: image [t, r, c] is data[r, c, k, t]
        np.testing.assert_array_equal(s.images[2], data[:, :, k, 2])


def test_layout_fields(acdc):
    folder, _, lab = acdc
    stack = nifti.read(folder, patient_id="P42")
    assert stack.patient_id == "P42" and stack.ed_frame == 0 and stack.es_frame == 2
    np.testing.assert_allclose(stack.slices[0].frame_times, np.arange(5) * 0.040)
    assert sorted(stack.extra["labels"]) == [0, 2]
    order = stack.extra["nifti_slice_index"]
    np.testing.assert_array_equal(stack.extra["labels"][0], np.moveaxis(lab, 2, 0)[order])
    assert nifti.read(folder).patient_id == "patient042"


def test_base_to_apex_order(tmp_path):
    data = np.arange(4 * 4 * 3 * 3, dtype=np.int16).reshape(4, 4, 3, 3)
    write_acdc(tmp_path / "a", data, oblique_affine_ras(toward_apex=True))
    write_acdc(tmp_path / "b", data, oblique_affine_ras(toward_apex=False))
    assert nifti.read(tmp_path / "a").extra["nifti_slice_index"] == [0, 1, 2]
    assert nifti.read(tmp_path / "b").extra["nifti_slice_index"] == [2, 1, 0]
    # an axis-aligned affine carries no scanner orientation: file order (slice 0 = base) is kept
    write_acdc(tmp_path / "c", data, np.diag([1.5, 1.5, -10.0, 1.0]))
    assert nifti.read(tmp_path / "c").extra["nifti_slice_index"] == [0, 1, 2]


def test_frame_times_fall_back_to_the_period(tmp_path):
    data = np.zeros((4, 4, 2, 8), np.int16)
    write_acdc(tmp_path / "p", data, oblique_affine_ras(), dt=1.0, info=None)
    stack = nifti.read(tmp_path / "p", cardiac_period=0.8)
    np.testing.assert_allclose(stack.slices[0].frame_times, np.arange(8) * 0.1)
    assert stack.ed_frame == 0 and stack.es_frame is None


def make_stack(n_slices=3, n_frames=4, shape=(9, 7), floats=False) -> SliceStack:
    a = oblique_affine_ras()
    a_lps = a.copy()
    a_lps[:3, :] = LPS @ a[:3, :]
    rng = np.random.default_rng(2)
    slices = []
    for k in range(n_slices):
        img = rng.integers(0, 300, size=(n_frames, *shape)).astype(np.float32)
        if floats:
            img = img * 0.37
        slices.append(Slice(k + 1, img, a_lps[:3, 3] + k * a_lps[:3, 2],
                            np.concatenate([a_lps[:3, 1] / 1.6, a_lps[:3, 0] / 1.4]), [1.4, 1.6],
                            np.arange(n_frames) * 0.05))
    return SliceStack(slices, patient_id="x", ed_frame=0, es_frame=2)


@pytest.mark.parametrize("floats", [False, True])
def test_writer_round_trip(tmp_path, floats):
    stack = make_stack(floats=floats)
    labels = {f: np.random.default_rng(f).integers(0, 4, size=(3, 9, 7)) for f in range(4)}
    nifti.write(stack, tmp_path / "w", patient_id="ph01", labels=labels)
    names = sorted(p.name for p in (tmp_path / "w").iterdir())
    assert names == ["Info.cfg", "ph01_4d.nii.gz", "ph01_frame01.nii.gz", "ph01_frame01_gt.nii.gz",
                     "ph01_frame02_gt.nii.gz", "ph01_frame03.nii.gz", "ph01_frame03_gt.nii.gz",
                     "ph01_frame04_gt.nii.gz"]
    assert (tmp_path / "w" / "Info.cfg").read_text() == "ED: 1\nES: 3\nNbFrame: 4\n"
    back = nifti.read(tmp_path / "w", patient_id="ph01")
    assert [s.slice_id for s in back] == [1, 2, 3]
    assert back.ed_frame == 0 and back.es_frame == 2
    for a, b in zip(stack, back):
        np.testing.assert_allclose(b.images, a.images, rtol=1e-6)
        np.testing.assert_allclose(b.position, a.position, atol=1e-4)  # float32 affine in the header
        np.testing.assert_allclose(b.orientation, a.orientation, atol=1e-6)
        np.testing.assert_allclose(b.pixel_spacing, a.pixel_spacing, atol=1e-6)
        np.testing.assert_allclose(b.frame_times, a.frame_times, atol=1e-6)
    for f in range(4):
        np.testing.assert_array_equal(back.extra["labels"][f], labels[f])
    # gzip without time stamp: the same stack gives the same bytes
    nifti.write(stack, tmp_path / "w2", patient_id="ph01", labels=labels)
    assert (tmp_path / "w" / "ph01_4d.nii.gz").read_bytes() == (tmp_path / "w2" / "ph01_4d.nii.gz").read_bytes()


def test_label_volume_round_trip(tmp_path):
    stack = make_stack()
    lab = np.random.default_rng(3).integers(0, 4, size=(3, 4, 9, 7)).astype(np.uint8)
    nifti.write_label_volume(stack, tmp_path / "labels.nii.gz", lab)
    np.testing.assert_array_equal(nifti.read_label_volume(tmp_path / "labels.nii.gz"), lab)
    with pytest.raises(ValueError, match="shape"):
        nifti.write_label_volume(stack, tmp_path / "bad.nii.gz", lab[:, :2])


def test_writer_rejects_uneven_slices(tmp_path):
    stack = make_stack()
    s = stack.slices[2]
    moved = Slice(3, s.images, s.position + 3.0 * s.normal, s.orientation, s.pixel_spacing, s.frame_times)
    with pytest.raises(ValueError, match="evenly spaced"):
        nifti.write(SliceStack([*stack.slices[:2], moved]), tmp_path / "w", patient_id="p")


# ---------------------------------------------------------------- bad input


def test_single_frame_names_the_file(tmp_path):
    (tmp_path / "p").mkdir()
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 3), np.int16), oblique_affine_ras()), tmp_path / "p" / "q_4d.nii.gz")
    with pytest.raises(InputError, match="q_4d.nii.gz: a single frame"):
        nifti.read(tmp_path / "p")


def test_nbframe_mismatch_names_info_cfg(tmp_path):
    write_acdc(tmp_path / "p", np.zeros((4, 4, 2, 5), np.int16), oblique_affine_ras(),
               info="ED: 1\nES: 2\nNbFrame: 30\n")
    with pytest.raises(InputError, match="Info.cfg: NbFrame 30"):
        nifti.read(tmp_path / "p")
    (tmp_path / "p" / "Info.cfg").write_text("ED: one\n")
    with pytest.raises(InputError, match="Info.cfg line 1: ED"):
        nifti.read(tmp_path / "p")
    (tmp_path / "p" / "Info.cfg").write_text("ED: 9\n")
    with pytest.raises(InputError, match="ED 9 is outside"):
        nifti.read(tmp_path / "p")


def test_bad_label_maps_name_the_file(tmp_path):
    bad = np.full((4, 4, 2), 7, np.uint8)
    write_acdc(tmp_path / "p", np.zeros((4, 4, 2, 3), np.int16), oblique_affine_ras(), labels={1: bad})
    with pytest.raises(InputError, match="frame01_gt.nii.gz: labels must be"):
        nifti.read(tmp_path / "p")
    write_acdc(tmp_path / "q", np.zeros((4, 4, 2, 3), np.int16), oblique_affine_ras(),
               labels={1: np.zeros((4, 4, 3), np.uint8)})
    with pytest.raises(InputError, match="frame01_gt.nii.gz: label map shape"):
        nifti.read(tmp_path / "q")


def test_missing_and_ambiguous_images(tmp_path):
    with pytest.raises(InputError, match="not found"):
        nifti.read(tmp_path / "absent")
    (tmp_path / "e").mkdir()
    with pytest.raises(InputError, match="no {id}_4d"):
        nifti.read(tmp_path / "e")
    (tmp_path / "e" / "a_4d.nii.gz").write_bytes(b"not a nifti")
    with pytest.raises(InputError, match="a_4d.nii.gz: cannot read"):
        nifti.read(tmp_path / "e")
    (tmp_path / "e" / "b_4d.nii.gz").write_bytes(b"")
    with pytest.raises(InputError, match="several 4-D images"):
        nifti.read(tmp_path / "e")
