"""PNG + geometry.json reader and writer: round trips and bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack
from heartsteer.io import png

X = np.array([0.792067, 0.0, 0.610434]) / np.linalg.norm([0.792067, 0.0, 0.610434])
Y = np.array([0.377686, 0.785613, -0.490067])
Y = Y - (Y @ X) * X
Y /= np.linalg.norm(Y)
N = np.cross(X, Y)


def make_stack(*, floats=False, ids=(3, 5, 8)) -> SliceStack:
    rng = np.random.default_rng(0)
    slices = []
    for k, sid in enumerate(ids):
        img = rng.integers(0, 1000, size=(4, 11, 9)).astype(np.float32)
        if floats:
            img = img / 3.0 - 100.0
        slices.append(Slice(sid, img, np.array([-150.0, -80, -60]) - 9.0 * k * N, np.concatenate([X, Y]),
                            [1.5, 1.7], np.arange(4) * 0.04, thickness=7.0))
    return SliceStack(slices, patient_id="x", ed_frame=0, es_frame=2)


@pytest.mark.parametrize("floats", [False, True])
def test_round_trip(tmp_path, floats):
    stack = make_stack(floats=floats)
    png.write(stack, tmp_path / "p", patient_id="ph01")
    assert sorted(p.name for p in (tmp_path / "p" / "slices" / "5").iterdir()) == [f"{t:03d}.png" for t in range(4)]
    back = png.read(tmp_path / "p", patient_id="ph01")
    assert [s.slice_id for s in back] == [3, 5, 8]
    assert back.ed_frame == 0 and back.es_frame == 2
    span = max(float(s.images.max()) for s in stack) - min(float(s.images.min()) for s in stack)
    for a, b in zip(stack, back):
        np.testing.assert_allclose(b.images, a.images, atol=0 if not floats else 0.51 * span / 65535 + 1e-3)
        np.testing.assert_allclose(b.position, a.position, atol=1e-12)
        np.testing.assert_allclose(b.orientation, a.orientation, atol=1e-12)
        np.testing.assert_allclose(b.frame_times, a.frame_times)
        assert b.thickness == 7.0


def test_hand_made_folder_is_ordered_base_to_apex(tmp_path):
    # an 8-bit RGB export, slices listed apex first, frames without zero padding
    root = tmp_path / "p"
    geo = {}
    for k, sid in enumerate((1, 2)):
        d = root / "slices" / str(sid)
        d.mkdir(parents=True)
        for t in range(3):
            grey = np.full((6, 5), 10 * t + sid, np.uint8)
            cv2.imwrite(str(d / f"{t}.png"), np.dstack([grey] * 3))
        geo[str(sid)] = {"position": (np.array([0.0, 0, 0]) + (k - 1) * 10 * N).tolist(),
                         "orientation": np.concatenate([X, Y]).tolist(), "pixel_spacing": [1, 1],
                         "frame_times": [0, 0.1, 0.2]}
    (root / "geometry.json").write_text(json.dumps(geo))
    stack = png.read(root)
    assert [s.slice_id for s in stack] == [2, 1]  # slice 1 lies 10 mm toward the apex
    assert stack.slices[0].images[2, 0, 0] == 22


@pytest.fixture
def written(tmp_path):
    png.write(make_stack(), tmp_path / "p")
    return tmp_path / "p"


def test_missing_geometry(written):
    (written / "geometry.json").unlink()
    with pytest.raises(InputError, match="no geometry.json"):
        png.read(written)


def test_bad_json(written):
    (written / "geometry.json").write_text("{ not json")
    with pytest.raises(InputError, match="geometry.json: not valid JSON"):
        png.read(written)


def test_slice_without_geometry_or_folder(written):
    geo = json.loads((written / "geometry.json").read_text())
    entry = geo["slices"].pop("5")
    (written / "geometry.json").write_text(json.dumps(geo))
    with pytest.raises(InputError, match=r"no geometry for slice folder\(s\) \[5\]"):
        png.read(written)
    geo["slices"]["5"] = entry
    geo["slices"]["9"] = entry
    (written / "geometry.json").write_text(json.dumps(geo))
    with pytest.raises(InputError, match=r"no folder for slice\(s\) \[9\]"):
        png.read(written)


def test_frame_times_count_and_missing_field(written):
    geo = json.loads((written / "geometry.json").read_text())
    geo["slices"]["3"]["frame_times"] = [0, 1]
    (written / "geometry.json").write_text(json.dumps(geo))
    with pytest.raises(InputError, match="slice 3 has 4 PNG frames but 2 frame_times"):
        png.read(written)
    del geo["slices"]["3"]["frame_times"]
    (written / "geometry.json").write_text(json.dumps(geo))
    with pytest.raises(InputError, match="slice 3: missing 'frame_times'"):
        png.read(written)


def test_unreadable_png_and_mixed_sizes(written):
    bad = written / "slices" / "8" / "002.png"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match="002.png: cannot read PNG"):
        png.read(written)
    cv2.imwrite(str(bad), np.zeros((3, 3), np.uint16))
    with pytest.raises(InputError, match="002.png: image size"):
        png.read(written)


def test_bad_names(written):
    (written / "slices" / "apex").mkdir()
    with pytest.raises(InputError, match="slice folder names must be integer"):
        png.read(written)
    (written / "slices" / "apex").rmdir()
    (written / "slices" / "3" / "first.png").write_bytes(b"")
    with pytest.raises(InputError, match="first.png: frame PNGs must be named by frame number"):
        png.read(written)


def test_bad_orientation_names_the_slice(written):
    geo = json.loads((written / "geometry.json").read_text())
    geo["slices"]["5"]["orientation"] = [1, 0, 0, 1, 0, 0]
    (written / "geometry.json").write_text(json.dumps(geo))
    with pytest.raises(InputError, match="slice 5.*orthonormal"):
        png.read(written)
