"""Image planes for ParaView: written, read back by pyvista and by our reader, at the right place."""

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.io import imageplanes
from heartsteer.io.imageplanes import ImagePlane, plane_corners


def _oblique_planes(n_frames=3):
    x = np.array([0.6, 0.8, 0.0])
    y = np.array([0.0, 0.0, -1.0])
    rng = np.random.default_rng(5)
    planes = []
    for k, sid in enumerate((3, 7)):
        images = rng.random((n_frames, 4, 6)).astype(np.float32) * 100
        planes.append(ImagePlane(sid, np.array([10.0, -20.0, 30.0]) + 8.0 * k * np.cross(x, y), np.r_[x, y],
                                 (1.5, 2.0), images, np.arange(n_frames) * 0.05))
    return planes


def test_corners_are_the_outer_pixel_corners():
    p = _oblique_planes()[0]
    c = plane_corners(p)
    x, y = p.orientation[:3], p.orientation[3:]
    # pixel (0, 0) centre is P; its outer corner half a pixel back along X (Δc = 2) and Y (Δr = 1.5)
    np.testing.assert_allclose(c[0], p.position - 1.0 * x - 0.75 * y)
    np.testing.assert_allclose(c[2], p.position + (6 - 0.5) * 2.0 * x + (4 - 0.5) * 1.5 * y)


def test_series_round_trip_with_pyvista(tmp_path):
    import pyvista as pv

    planes = _oblique_planes()
    times = np.array([0.0, 0.04, 0.08])
    pvd = imageplanes.write(tmp_path, planes, times=times)
    reader = pv.get_reader(str(pvd))
    np.testing.assert_allclose(reader.time_values, times)
    reader.set_active_time_point(2)
    block = reader.read()
    while block.n_blocks == 1 and isinstance(block[0], pv.MultiBlock):   # the .pvd part holding our .vtm
        block = block[0]
    assert block.n_blocks == 2
    for grid, plane in zip(block, planes):
        pts = np.asarray(grid.points)
        for corner in plane_corners(plane):
            assert np.linalg.norm(pts - corner, axis=1).min() < 1e-9
        # cell (r, c) is pixel (r, c): its centre is P + c Δc X + r Δr Y
        centres = np.asarray(grid.cell_centers().points)
        r, c = 2, 5
        expect = plane.position + c * 2.0 * plane.orientation[:3] + r * 1.5 * plane.orientation[3:]
        k = r * 6 + c
        np.testing.assert_allclose(centres[k], expect, atol=1e-9)
        assert grid.cell_data["intensity"][k] == pytest.approx(plane.images[2, r, c])
        assert set(np.asarray(grid.cell_data["slice_id"]).tolist()) == {plane.slice_id}
    back = imageplanes.read(pvd)
    for a, b in zip(planes, back):
        assert b.slice_id == a.slice_id and b.kind == "intensity"
        np.testing.assert_allclose(b.position, a.position, atol=1e-9)
        np.testing.assert_allclose(b.orientation, a.orientation, atol=1e-12)
        np.testing.assert_allclose(b.pixel_spacing, a.pixel_spacing)
        np.testing.assert_array_equal(b.images, a.images)
        np.testing.assert_allclose(b.frame_times, times)


def test_every_keeps_the_last_frame(tmp_path):
    pvd = imageplanes.write(tmp_path, _oblique_planes(5), every=2)
    assert [round(t, 6) for t, _ in __import__("heartsteer.io.vtk", fromlist=["read_pvd"]).read_pvd(pvd)] == \
        [0.0, 0.1, 0.2]


def test_refusals(tmp_path):
    planes = _oblique_planes()
    with pytest.raises(InputError, match="3 frame times|times for 3 frames"):
        imageplanes.write(tmp_path, planes, times=[0.0, 1.0])
    with pytest.raises(InputError, match="nothing to write"):
        imageplanes.write(tmp_path, [])
    with pytest.raises(InputError, match="orthonormal"):
        ImagePlane(1, (0, 0, 0), (1, 0, 0, 1, 0, 0), (1, 1), np.zeros((1, 2, 2)), [0.0])
    with pytest.raises(InputError, match="not a segment folder"):
        imageplanes.planes_from_segment(tmp_path)


def test_nifti_patient_and_segment_folder_agree(tmp_path):
    """The sample patient's images and its label maps written by segment sit on the same planes."""
    from tests.unit.report._results import PHANTOM

    if not (PHANTOM / "nifti").is_dir():
        pytest.skip("sample_data/phantom01 is absent")
    from heartsteer.cli.main import main

    assert imageplanes.detect_format(PHANTOM / "nifti") == "nifti"
    seg = tmp_path / "seg"
    assert main(["segment", "--input", str(PHANTOM / "nifti"), "--format", "nifti", "--method", "labels",
                 "--out", str(seg), "--quiet", "--no-overlays"]) == 0
    assert imageplanes.detect_format(seg) == "segment"
    images = imageplanes.read_planes(PHANTOM / "nifti")
    labels = imageplanes.read_planes(seg)
    assert [p.slice_id for p in images] == [p.slice_id for p in labels] == list(range(1, 9))
    for a, b in zip(images, labels):
        np.testing.assert_allclose(plane_corners(a), plane_corners(b), atol=1e-4)   # SliceInfoFile precision
        assert b.kind == "label" and set(np.unique(b.images)) <= {0, 1, 2, 3}


def test_integer_images_are_stored_as_16_bit_and_read_back_exactly(tmp_path):
    """Issue #19: DICOM-like integer intensities go as uint16 (int16 with negatives), other
    values stay float32; appended raw zlib; the reader gives back the very same values."""
    import pyvista as pv

    planes = _oblique_planes()
    rng = np.random.default_rng(2)
    ints = ImagePlane(9, planes[0].position, planes[0].orientation, (1.5, 2.0),
                      rng.integers(0, 4000, (3, 4, 6)).astype(np.float32), planes[0].frame_times)
    neg = ImagePlane(11, planes[1].position, planes[1].orientation, (1.5, 2.0),
                     rng.integers(-1024, 3000, (3, 4, 6)).astype(np.float32), planes[0].frame_times)
    pvd = imageplanes.write(tmp_path, [planes[0], ints, neg])
    piece = sorted((tmp_path / "images" / "images_0000").glob("*.vti"))
    text = [p.read_bytes() for p in piece]
    assert all(b'<AppendedData encoding="raw">' in t and b"vtkZLibDataCompressor" in t for t in text)
    block = pv.read(tmp_path / "images" / "images_0001.vtm")
    kinds = [np.asarray(g.cell_data["intensity"]).dtype for g in block]
    assert kinds == [np.float32, np.uint16, np.int16]
    back = {p.slice_id: p for p in imageplanes.read(pvd)}
    for p in (planes[0], ints, neg):
        assert back[p.slice_id].images.dtype == np.float32
        np.testing.assert_array_equal(back[p.slice_id].images, p.images)
