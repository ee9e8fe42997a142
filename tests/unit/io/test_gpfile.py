"""biv-me guide-point files: round trips, real-file quirks, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceContour
from heartsteer.io.gpfile import (
    GP_HEADER,
    SliceInfo,
    group_contours,
    read_gpfile,
    read_gpfiles,
    read_slice_info,
    write_gpfiles,
    write_slice_info,
)


def _circle(n: int, r: float, z: float) -> np.ndarray:
    t = np.arange(n) * 2 * np.pi / n
    return np.column_stack([r * np.cos(t) - 40.5, r * np.sin(t) + 12.25, np.full(n, z)])


def _contours() -> list[SliceContour]:
    out = []
    for frame in (0, 1, 3):
        for sid in (1, 2):
            out.append(SliceContour(frame, sid, "SAX_LV_ENDOCARDIAL", _circle(30, 20 + frame, -10.0 * sid)))
            out.append(SliceContour(frame, sid, "SAX_RV_FREEWALL", _circle(12, 35, -10.0 * sid)[:12],
                                    np.linspace(0.5, 1.0, 12)))
        out.append(SliceContour(frame, 7, "RV_INSERT", np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])))
    return out


def test_gpfiles_round_trip(tmp_path):
    contours = _contours()
    written = write_gpfiles(tmp_path, contours, n_frames=4)
    assert [p.name for p in written] == [f"GPFile_{i:03d}.txt" for i in range(4)]
    # frame 2 has no contours: a header-only file
    assert (tmp_path / "GPFile_002.txt").read_text().splitlines() == ["\t".join(GP_HEADER)]
    back = read_gpfiles(tmp_path)
    assert len(back) == len(contours)
    for a, b in zip(sorted(contours, key=lambda c: c.frame), back):
        assert (a.frame, a.slice_id, a.kind) == (b.frame, b.slice_id, b.kind)
        np.testing.assert_allclose(b.points, a.points, atol=0.5e-5)  # 5 decimals
        np.testing.assert_allclose(b.weights, a.weights, atol=1e-6)


def test_header_and_columns_are_biv_me(tmp_path):
    write_gpfiles(tmp_path, _contours()[:1])
    lines = (tmp_path / "GPFile_000.txt").read_text().splitlines()
    assert lines[0] == "x\ty\tz\tcontour type\tframeID\tweight\ttime frame"
    cols = lines[1].split("\t")
    assert len(cols) == 7 and cols[3] == "SAX_LV_ENDOCARDIAL" and cols[4] == "1" and cols[5] == "1.0" and cols[6] == "0"


def test_stale_frames_are_removed(tmp_path):
    write_gpfiles(tmp_path, _contours(), n_frames=5)
    write_gpfiles(tmp_path, [c for c in _contours() if c.frame == 0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["GPFile_000.txt"]


def test_frame_comes_from_the_file_name(tmp_path):
    # biv-me's quirk: long-axis rows may say 1.0 in the time frame column whatever the frame
    (tmp_path / "GPFile_007.txt").write_text(
        "\t".join(GP_HEADER) + "\n"
        "1.0\t2.0\t3.0\tLAX_LV_ENDOCARDIAL\t8\t1.0\t1.0\n"
        "1.5\t2.5\t3.5\tLAX_LV_ENDOCARDIAL\t8\t1.0\t7\n"
    )
    (c,) = read_gpfiles(tmp_path)
    assert c.frame == 7 and c.slice_id == 8 and len(c) == 2


def test_combined_gpfile_uses_time_frame_column(tmp_path):
    (tmp_path / "GPFile.txt").write_text(
        "\t".join(GP_HEADER) + "\n"
        "1\t2\t3\tSAX_LV_EPICARDIAL\t2\t1\t0\n"
        "1\t2\t3\tSAX_LV_EPICARDIAL\t2\t1\t4\n"
    )
    assert [c.frame for c in read_gpfiles(tmp_path)] == [0, 4]


def test_runs_are_kept_and_group_joins_them(tmp_path):
    a = SliceContour(0, 8, "LAX_RV_EPICARDIAL", _circle(5, 10, 0))
    b = SliceContour(0, 8, "LAX_LV_ENDOCARDIAL", _circle(4, 5, 0))
    c = SliceContour(0, 8, "LAX_RV_EPICARDIAL", _circle(3, 12, 0))
    write_gpfiles(tmp_path, [a, b, c])
    back = read_gpfiles(tmp_path)
    assert [len(x) for x in back] == [5, 4, 3]
    grouped = group_contours(back)
    assert len(grouped[(0, 8, "LAX_RV_EPICARDIAL")]) == 8
    assert len(grouped) == 2


@pytest.mark.parametrize(
    "line, words",
    [
        ("1.0\t2.0\tSAX_LV_ENDOCARDIAL\t1\t1.0\t0", "line 2"),
        ("1.0\tabc\t3.0\tSAX_LV_ENDOCARDIAL\t1\t1.0\t0", "line 2"),
        ("1.0\t2.0\tnan\tSAX_LV_ENDOCARDIAL\t1\t1.0\t0", "line 2"),
    ],
)
def test_malformed_line_names_file_and_line(tmp_path, line, words):
    p = tmp_path / "GPFile_000.txt"
    p.write_text("\t".join(GP_HEADER) + "\n" + line + "\n")
    with pytest.raises(InputError, match=words) as err:
        read_gpfile(p)
    assert "GPFile_000.txt" in str(err.value)


def test_missing_folder_and_no_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_gpfiles(tmp_path / "absent")
    with pytest.raises(InputError, match="no GPFile"):
        read_gpfiles(tmp_path)


def _slice(sid: int) -> Slice:
    return Slice(
        slice_id=sid,
        images=np.zeros((2, 4, 5), np.float32),
        position=[-202.214, -79.6032, -70.5046 - sid],
        orientation=[0.792067, 7.87262e-07, 0.610434, 0.377686, 0.785613, -0.490067],
        pixel_spacing=[1.40625, 1.5],
        frame_times=[0.0, 0.03],
        meta={"image_file": f"IM {sid}.dcm"},
    )


def test_slice_info_round_trip(tmp_path):
    p = write_slice_info(tmp_path / "SliceInfoFile.txt", [_slice(1), _slice(2)])
    line = p.read_text().splitlines()[0]
    assert line.split("\t")[:4] == ["IM_1.dcm", "sliceID: ", "1", "ImagePositionPatient"]
    back = read_slice_info(p)
    assert [b.slice_id for b in back] == [1, 2]
    for b, s in zip(back, [_slice(1), _slice(2)]):
        np.testing.assert_allclose(b.position, s.position, atol=1e-9)
        np.testing.assert_allclose(b.orientation, s.orientation, atol=1e-12)
        np.testing.assert_allclose(b.pixel_spacing, s.pixel_spacing)
    # and SliceInfo records write back identically
    q = write_slice_info(tmp_path / "again.txt", back)
    assert q.read_text() == p.read_text()


def test_slice_info_variants(tmp_path):
    p = tmp_path / "SliceInfoFile.txt"
    p.write_text(
        "a.dcm frameID: 3 ImagePositionPatient 1 2 3 ImageOrientationPatient 1 0 0 0 1 0 PixelSpacing 1.5 1.5\n\n"
    )
    (info,) = read_slice_info(p)
    assert isinstance(info, SliceInfo) and info.slice_id == 3 and info.image_file == "a.dcm"


def test_slice_info_errors(tmp_path):
    p = tmp_path / "SliceInfoFile.txt"
    good = ("a\tsliceID: \t1\tImagePositionPatient\t1\t2\t3\tImageOrientationPatient\t1\t0\t0\t0\t1\t0"
            "\tPixelSpacing\t1\t1")
    moved = good.replace("\t1\t2\t3\t", "\t1\t2.5\t3\t")
    p.write_text(good + "\n" + moved + "\n")
    with pytest.raises(InputError, match=r"line 2: slice id 1 given on line 1 with another position \(0\.5 apart"):
        read_slice_info(p)
    p.write_text(good.replace("PixelSpacing\t1\t1", "PixelSpacing\t1") + "\n")
    with pytest.raises(InputError, match="SliceInfoFile.txt line 1"):
        read_slice_info(p)
    p.write_text("nothing useful here\n")
    with pytest.raises(InputError, match="line 1"):
        read_slice_info(p)
    with pytest.raises(InputError, match="cannot read"):
        read_slice_info(tmp_path / "absent.txt")


def test_slice_info_as_bivme_ships_it_repeats_each_slice_per_frame(tmp_path):
    """biv-me writes a slice once per frame (each line naming that frame's image): the
    repeats are the same slice; one whose geometry differs is refused naming both lines."""
    slices = [_slice(sid) for sid in range(1, 10)]
    single = write_slice_info(tmp_path / "single.txt", slices).read_text().splitlines()
    lines = []
    for frame in range(2):  # 9 slices x 2 frames = 18 lines, as in biv-me's example output
        lines += [line.replace(f"IM_{sid}.dcm", f"IM_{sid}_{frame:02d}.dcm")
                  for sid, line in zip(range(1, 10), single)]
    p = tmp_path / "SliceInfoFile.txt"
    p.write_text("\n".join(lines) + "\n")
    back = read_slice_info(p)
    assert [b.slice_id for b in back] == list(range(1, 10))
    assert [b.image_file for b in back] == [f"IM_{sid}_00.dcm" for sid in range(1, 10)]
    for b, s in zip(back, slices):
        np.testing.assert_allclose(b.position, s.position, atol=1e-9)
    # a repeat that moves the slice by 1 µm in its own plane is still the same slice
    jitter = lines[15].replace("-77.5046", "-77.5056")
    assert jitter != lines[15]
    p.write_text("\n".join(lines[:15] + [jitter] + lines[16:]) + "\n")
    assert [b.slice_id for b in read_slice_info(p)] == list(range(1, 10))
    # a conflicting repeat (another orientation) is refused, naming both line numbers
    tilted = lines[13].replace("0.792067", "0.795")
    p.write_text("\n".join(lines[:13] + [tilted] + lines[14:]) + "\n")
    with pytest.raises(InputError, match=r"line 14: slice id 5 given on line 5 with another orientation"):
        read_slice_info(p)
