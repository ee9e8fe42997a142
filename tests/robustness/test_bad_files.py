"""Broken guide-point folders (register, segment --method guidepoints), mesh files and HDF5 files."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from .conftest import assert_refused, run_cli

# ----------------------------------------------------------------------------- GP files and SliceInfo


def _replace_line(path: Path, lineno: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[lineno - 1] = text
    path.write_text("\n".join(lines) + "\n")


def gp_garbage_line(d: Path):
    _replace_line(d / "GPFile_001.txt", 5, "this is not\ta guide point\tline\tat\tall\t!\t?")
    return ["GPFile_001.txt line 5", "cannot parse"]


def gp_binary_junk(d: Path):
    with open(d / "GPFile_002.txt", "ab") as f:
        f.write(np.random.default_rng(2).integers(0, 256, 300, dtype=np.uint8).tobytes())
    return ["GPFile_002.txt line"]


def gp_too_few_columns(d: Path):
    _replace_line(d / "GPFile_000.txt", 3, "1.0\t2.0\t3.0")
    return ["GPFile_000.txt line 3", "expected 7", "got 3"]


def gp_nan_coordinate(d: Path):
    cols = (d / "GPFile_003.txt").read_text().splitlines()[4].split("\t")
    cols[1] = "nan"
    _replace_line(d / "GPFile_003.txt", 5, "\t".join(cols))
    return ["GPFile_003.txt line 5", "non-finite"]


def gp_infinite_slice_id(d: Path):
    cols = (d / "GPFile_001.txt").read_text().splitlines()[2].split("\t")
    cols[4] = "inf"
    _replace_line(d / "GPFile_001.txt", 3, "\t".join(cols))
    return ["GPFile_001.txt line 3"]


def gp_unknown_slice(d: Path):
    """GP files that refer to a slice id SliceInfoFile.txt does not have."""
    for p in d.glob("GPFile_*.txt"):
        lines = p.read_text().splitlines()
        out = [lines[0]]
        for line in lines[1:]:
            cols = line.split("\t")
            if cols[4] == "2":
                cols[4] = "9"
            out.append("\t".join(cols))
        p.write_text("\n".join(out) + "\n")
    return ["slice 9", "SliceInfoFile.txt"]


def gp_duplicate_frame(d: Path):
    shutil.copy(d / "GPFile_001.txt", d / "GPFile_1.txt")
    return ["more than one GP file for frame", "1"]


def gp_no_files(d: Path):
    for p in d.glob("GPFile_*.txt"):
        p.unlink()
    return ["no GPFile_NNN.txt"]


def info_missing(d: Path):
    (d / "SliceInfoFile.txt").unlink()
    return ["no SliceInfoFile.txt"]


def info_garbage_line(d: Path):
    _replace_line(d / "SliceInfoFile.txt", 2, "garbage garbage garbage")
    return ["SliceInfoFile.txt line 2"]


def info_bad_number(d: Path):
    _replace_line(d / "SliceInfoFile.txt", 3, (d / "SliceInfoFile.txt").read_text().splitlines()[2]
                  .replace("ImagePositionPatient\t", "ImagePositionPatient\tabc\t", 1))
    return ["SliceInfoFile.txt line 3", "cannot parse"]


def info_duplicate_id(d: Path):
    """Slice 1 given again with another slice's geometry (an identical repeat, as biv-me's own
    files list every slice once per frame, is the same slice and is read)."""
    lines = (d / "SliceInfoFile.txt").read_text().splitlines()
    other = lines[1].split("\t")
    other[2] = lines[0].split("\t")[2]
    (d / "SliceInfoFile.txt").write_text("\n".join([*lines, "\t".join(other)]) + "\n")
    return ["SliceInfoFile.txt line 5", "slice id 1 given on line 1 with another position"]


def info_zero_spacing(d: Path):
    lines = (d / "SliceInfoFile.txt").read_text().splitlines()
    head, _ = lines[1].split("PixelSpacing")
    lines[1] = head + "PixelSpacing\t0\t0"
    (d / "SliceInfoFile.txt").write_text("\n".join(lines) + "\n")
    return ["slice 2", "pixel spacing"]


def info_not_orthonormal(d: Path):
    lines = (d / "SliceInfoFile.txt").read_text().splitlines()
    head, rest = lines[0].split("ImageOrientationPatient")
    _, sp = rest.split("PixelSpacing")
    lines[0] = head + "ImageOrientationPatient\t1\t0\t0\t1\t0\t0\tPixelSpacing" + sp
    (d / "SliceInfoFile.txt").write_text("\n".join(lines) + "\n")
    return ["slice 1", "orientation"]


def info_planes_off_the_points(d: Path):
    """Every slice of SliceInfoFile.txt 40 mm away from the guide points said to lie in it."""
    from heartsteer.io import gpfile

    infos = gpfile.read_slice_info(d / "SliceInfoFile.txt")
    moved = [gpfile.SliceInfo(i.image_file, i.slice_id, i.position + 40.0 * np.cross(i.orientation[:3],
                              i.orientation[3:]), i.orientation, i.pixel_spacing) for i in infos]
    gpfile.write_slice_info(d / "SliceInfoFile.txt", moved)
    return ["mm", "plane"]


GP_CASES = [gp_garbage_line, gp_binary_junk, gp_too_few_columns, gp_nan_coordinate, gp_infinite_slice_id,
            gp_unknown_slice, gp_duplicate_frame, gp_no_files, info_missing, info_garbage_line, info_bad_number,
            info_duplicate_id, info_zero_spacing, info_not_orthonormal, info_planes_off_the_points]


@pytest.mark.parametrize("case", GP_CASES, ids=lambda f: f.__name__)
def test_bad_contours_are_refused_by_register(case, segmented, copy_of, tmp_path, capsys):
    d = copy_of(segmented / "guidepoints", "gp")
    needles = case(d)
    out = tmp_path / "reg"
    assert_refused(run_cli(capsys, "register", "--contours", d, "--quiet", "--out", out), needles, out)


def test_missing_contour_folder_is_refused(tmp_path, capsys):
    out = tmp_path / "reg"
    assert_refused(run_cli(capsys, "register", "--contours", tmp_path / "nowhere", "--quiet", "--out", out),
                   ["nowhere", "contour folder not found"], out)


@pytest.mark.parametrize("case", [gp_garbage_line, gp_unknown_slice, info_planes_off_the_points],
                         ids=lambda f: f.__name__)
def test_bad_contours_are_refused_by_segment_guidepoints(case, phantom_patient, segmented, copy_of, tmp_path,
                                                         capsys):
    d = copy_of(segmented / "guidepoints", "gp")
    needles = case(d)
    if case is gp_unknown_slice:
        needles = ["SliceInfoFile.txt", "slice(s) [9]"]
    elif case is info_planes_off_the_points:
        needles = ["SliceInfoFile.txt", "does not match the images"]
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", phantom_patient / "dicom", "--format", "dicom",
                           "--method", "guidepoints", "--guidepoints", d, "--patient-id", "rb01", "--quiet",
                           "--out", out), needles, out)


# ----------------------------------------------------------------------------- mesh files

MESHES = {
    "obj_no_faces": ("m.obj", "v 0 0 0\nv 10 0 0\nv 0 10 0\n", ["m.obj", "no triangles or tetrahedra"]),
    "obj_zero_length_spring": ("m.obj", "v 0 0 0\nv 10 0 0\nv 0 10 0\nv 10 10 0\nv 10 10 1e-13\n"
                               "f 1 2 3\nf 2 4 3\nf 2 5 4\n", ["zero length", "nodes 3-4"]),
    "obj_all_degenerate": ("m.obj", "v 0 0 0\nv 10 0 0\nv 0 0 0\nf 1 2 3\n", ["m.obj", "degenerate"]),
    "obj_garbage_line": ("m.obj", "v 0 0 0\nv 10 0 0\nv zero 10 0\nf 1 2 3\n", ["m.obj", "line 3"]),
    "obj_nan_vertex": ("m.obj", "v 0 0 0\nv 10 0 0\nv nan 10 0\nf 1 2 3\n", ["m.obj", "not finite"]),
    "obj_face_out_of_range": ("m.obj", "v 0 0 0\nv 10 0 0\nv 0 10 0\nf 1 2 7\n", ["m.obj", "do not exist"]),
    "empty_file": ("m.stl", "", ["m.stl", "empty"]),
    "stl_garbage": ("m.stl", "solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0\n", ["m.stl"]),
}


@pytest.mark.parametrize("name", MESHES)
def test_bad_mesh_files_are_refused(name, tmp_path, capsys):
    filename, text, needles = MESHES[name]
    path = tmp_path / filename
    path.write_text(text)
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--mesh", path, "--duration", "0.01", "--quiet", "--out", out),
                   needles, out)


def test_vtu_without_cells_is_refused(tmp_path, capsys):
    import meshio

    path = tmp_path / "points_only.vtu"
    meshio.write(path, meshio.Mesh(np.random.default_rng(0).random((5, 3)), []))
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--mesh", path, "--duration", "0.01", "--quiet", "--out", out),
                   "points_only.vtu", out)


def test_missing_mesh_file_is_refused(tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--mesh", tmp_path / "none.vtu", "--quiet", "--out", out),
                   ["none.vtu", "not found"], out)


# ----------------------------------------------------------------------------- HDF5 inputs


def _edits(tmp_path: Path) -> Path:
    path = tmp_path / "e.yaml"
    path.write_text("edits:\n  - {node: 210, time: 0.05, offset: [0, 0, 5], window: 0.1}\n")
    return path


def h5_incomplete(p: Path):
    with h5py.File(p, "a") as f:
        del f.attrs["complete"]
    return ["incomplete trajectory file"]


def h5_complete_false(p: Path):
    with h5py.File(p, "a") as f:
        f.attrs["complete"] = False
    return ["incomplete trajectory file"]


def h5_truncated(p: Path):
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    return ["not a readable HDF5 file"]


def h5_garbage(p: Path):
    p.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 500)
    return ["not a readable HDF5 file"]


def h5_no_positions(p: Path):
    with h5py.File(p, "a") as f:
        del f["positions"]
    return ["not a heartsteer trajectory", "positions"]


def h5_no_config(p: Path):
    with h5py.File(p, "a") as f:
        del f.attrs["config_json"]
    return ["no config"]


def h5_corrupt_config(p: Path):
    with h5py.File(p, "a") as f:
        f.attrs["config_json"] = "{not json"
    return ["config"]


H5_CASES = [h5_incomplete, h5_complete_false, h5_truncated, h5_garbage, h5_no_positions, h5_no_config,
            h5_corrupt_config]


@pytest.mark.parametrize("case", H5_CASES, ids=lambda f: f.__name__)
def test_bad_pilot_files_are_refused_by_control(case, shell_pilot, copy_of, tmp_path, capsys):
    p = copy_of(shell_pilot, "pilot.h5")
    needles = [p.name, *case(p)]
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", p, "--edits", _edits(tmp_path), "--quiet", "--out", out),
                   needles, out)


@pytest.mark.parametrize("case", [h5_incomplete, h5_truncated], ids=lambda f: f.__name__)
def test_bad_trajectories_are_refused_by_export(case, shell_pilot, copy_of, tmp_path, capsys):
    p = copy_of(shell_pilot, "pilot.h5")
    needles = [p.name, *case(p)]
    out = tmp_path / "vtk"
    assert_refused(run_cli(capsys, "export", p, "--out", out), needles, out)


def test_incomplete_image_targets_are_refused(shell_pilot, tmp_path, capsys):
    from heartsteer.io import edits as edits_io

    t = edits_io.write_target_table(tmp_path / "targets.h5", node=[100], time=[0.1], target=[[0.0, 0.0, 0.0]],
                               normal=[[0, 0, 1.0]], frame=[1], slice=[1])
    with h5py.File(t, "a") as f:
        del f.attrs["complete"]
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", shell_pilot, "--targets", t, "--quiet", "--out", out),
                   ["targets.h5", "incomplete"], out)


def test_image_targets_without_a_column_are_refused(shell_pilot, tmp_path, capsys):
    from heartsteer.io import edits as edits_io

    t = edits_io.write_target_table(tmp_path / "targets.h5", node=[100], time=[0.1], target=[[0.0, 0.0, 0.0]],
                               normal=[[0, 0, 1.0]], frame=[1], slice=[1])
    with h5py.File(t, "a") as f:
        del f["targets/time"]
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", shell_pilot, "--targets", t, "--quiet", "--out", out),
                   ["targets.h5", "/targets/time"], out)


# ----------------------------------------------------------------------------- a real process

#: In-process runs hide what a library prints or warns straight to the process's stderr
#: (pytest captures warnings); these cases run ``heartsteer`` as a user does.
_SUBPROCESS_CASES = ["dicom_corrupt_header", "nifti_zero_spacing", "vtu_without_cells"]


@pytest.mark.parametrize("case", _SUBPROCESS_CASES)
def test_refusals_are_one_line_in_a_real_process(case, phantom_patient, tmp_path):
    import os
    import subprocess
    import sys

    from . import test_bad_images as images
    from .conftest import REPO, leftovers

    out = tmp_path / "out"
    if case == "dicom_corrupt_header":
        d = tmp_path / "dicom"
        shutil.copytree(phantom_patient / "dicom", d)
        needles = images.dicom_corrupt_header_bytes(d)
        argv = ["segment", "--input", d, "--format", "dicom", "--patient-id", "rb01", "--out", out]
    elif case == "nifti_zero_spacing":
        d = tmp_path / "nifti"
        shutil.copytree(phantom_patient / "nifti", d)
        needles = images.nifti_zero_spacing(d)
        argv = ["segment", "--input", d, "--format", "nifti", "--patient-id", "rb01", "--out", out]
    elif case == "vtu_without_cells":
        import meshio

        mesh = tmp_path / "points_only.vtu"
        meshio.write(mesh, meshio.Mesh(np.random.default_rng(0).random((5, 3)), []))
        needles = ["points_only.vtu"]
        argv = ["simulate", "--mesh", mesh, "--duration", "0.01", "--out", out]
    else:
        raise AssertionError(case)
    env = dict(os.environ, PYTHONWARNINGS="default")   # warnings shown, as a user's shell may do
    env.setdefault("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))
    proc = subprocess.run([sys.executable, "-m", "heartsteer.cli.main", *map(str, argv)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert all(n in lines[0] for n in needles), lines[0]
    assert not out.exists() and leftovers(out) == []
