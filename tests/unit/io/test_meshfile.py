"""Mesh files: the OBJ parser, meshio formats, duplicate merging and bad files."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.io.meshfile import mesh_from_file, read
from heartsteer.mesh import SpringKind

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def _obj(tmp_path, text, name="m.obj"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "faces",
    [
        "f 1 2 3\nf 1 3 4\n",
        "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
        "f 1//1 2//1 3//1\nf 1//1 3//1 4//1\n",
        "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n",
        "f -4 -3 -2\nf -4 -2 -1\n",
        "f 1 2 3 4\n",  # a quad, fan-triangulated
        "f -4/1/2 -3/2/2 -2/3/2 -1/4/2\n",
    ],
)
def test_obj_face_formats(tmp_path, faces):
    header = "# comment\nmtllib x.mtl\no square\n"
    extra = "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\ns off\nusemtl m\n"
    points, cells = read(_obj(tmp_path, header + SQUARE + extra + faces))
    assert points.shape == (4, 3) and points.dtype == np.float64
    assert cells.dtype == np.int64
    assert cells.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_obj_negative_indices_are_relative_to_the_vertices_read_so_far(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 1 1 0\nf -3 -1 -2\n"
    _, cells = read(_obj(tmp_path, text))
    assert cells.tolist() == [[0, 1, 2], [1, 3, 2]]


def test_obj_pentagon_is_fanned(tmp_path):
    angle = 2 * np.pi * np.arange(5) / 5
    text = "".join(f"v {np.cos(a)} {np.sin(a)} 0\n" for a in angle) + "f 1 2 3 4 5\n"
    _, cells = read(_obj(tmp_path, text))
    assert cells.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4]]


def test_duplicated_vertices_are_merged_in_order(tmp_path):
    # two triangles written with their own copies of the shared edge
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 0 0\nv 1 1 0\nv -0 1 0\nf 1 2 3\nf 4 5 6\n"
    points, cells = read(_obj(tmp_path, text))
    assert points.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    assert cells.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_vtu_round_trip_of_a_tetrahedral_mesh(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    path = tmp_path / "small.vtu"
    meshio.write(path, meshio.Mesh(points, [("tetra", tets)]))
    got_points, got_cells = read(path)
    assert np.array_equal(got_points, points) and np.array_equal(got_cells, tets)
    mesh = mesh_from_file(path, scale=10.0)
    assert mesh.name == "small" and np.array_equal(mesh.points, 10 * points)
    assert len(mesh.springs) == 9  # the 9 edges; no two edges continue straight


def test_mixed_cells_keep_tetrahedra_and_quads_split(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1]], float)
    mixed = tmp_path / "mixed.vtu"
    meshio.write(mixed, meshio.Mesh(points, [("triangle", [[0, 1, 2]]), ("tetra", [[0, 1, 3, 4]])]))
    assert read(mixed)[1].tolist() == [[0, 1, 3, 4]]
    surface = tmp_path / "surface.vtk"
    meshio.write(surface, meshio.Mesh(points, [("triangle", [[0, 1, 4]]), ("quad", [[0, 1, 2, 3]])]))
    assert read(surface)[1].tolist() == [[0, 1, 4], [0, 1, 2], [0, 2, 3]]


def test_stl_facets_are_welded(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    path = tmp_path / "square.stl"
    meshio.write(path, meshio.Mesh(points, [("triangle", [[0, 1, 2], [0, 2, 3]])]))
    got_points, got_cells = read(path)
    assert len(got_points) == 4 and len(got_cells) == 2


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("empty.obj", "", "the file is empty"),
        ("empty.vtu", "", "the file is empty"),
        ("points.obj", SQUARE, "no triangles or tetrahedra"),
        ("garbage.obj", "hello world\nthis is not a mesh\n", "no vertices"),
        ("garbage.vtu", "\x00\x01 not xml at all", "cannot read it as a mesh"),
        ("badface.obj", SQUARE + "f 1 2 x\n", "line 5: cannot parse"),
        ("missing.obj", SQUARE + "f 1 2 9\n", "refer to vertices that do not exist"),
        ("short.obj", SQUARE + "f 1 2\n", "a face needs three vertices"),
    ],
)
def test_bad_files_raise_input_error_naming_the_file(tmp_path, name, content, message):
    path = _obj(tmp_path, content, name)
    with pytest.raises(InputError, match=name) as info:
        read(path)
    assert message in str(info.value)


def test_file_without_cells_from_meshio(tmp_path):
    path = tmp_path / "vertices.vtu"
    meshio.write(path, meshio.Mesh(np.eye(3), [("vertex", [[0], [1], [2]])]))
    with pytest.raises(InputError, match="no triangles or tetrahedra"):
        read(path)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read(tmp_path / "nope.vtu")


def test_zero_length_spring_is_reported(tmp_path):
    # two vertices 1e-16 mm apart are distinct points but a zero-length spring
    path = _obj(tmp_path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1e-16 0 0\nf 1 2 3\nf 4 3 2\n", "near.obj")
    with pytest.raises(InputError, match=r"mesh near.obj: 1 springs have zero length \(first: nodes 0-3\)"):
        mesh_from_file(path)


@pytest.mark.realdata
def test_standard_biv_template_loads(data_dir):
    path = data_dir / "templates" / "Standard_BiV.obj"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    points, cells = read(path)
    assert points.shape == (3561, 3) and cells.shape == (7118, 3)
    mesh = mesh_from_file(path, scale=100.0, thickness=2.0)
    assert mesh.name == "Standard_BiV" and mesh.thickness == 2.0
    # -1 ... 1 spans 200 mm: the heart is about 80-110 mm across
    assert 70.0 < np.ptp(mesh.points, axis=0).max() < 120.0
    length = np.linalg.norm(mesh.points[mesh.springs[:, 1]] - mesh.points[mesh.springs[:, 0]], axis=1)
    assert length.min() > 1e-3
    # a closed genus-0 surface: V - E + F = 2
    structural = int((mesh.spring_kind == SpringKind.STRUCTURAL).sum())
    assert len(points) - structural + len(cells) == 2
