"""Boundary surfaces and cavity volumes."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.mesh import NodeLabel, boundary_faces, cavity_volume, generic_heart, heart_surfaces


def _hemisphere(radius, n_lat, n_lon):
    """An open cup: the lower half of a sphere, pole at the bottom, rim at z = 0."""
    phi = np.linspace(0, np.pi / 2, n_lat + 1)[1:]  # polar angle from the bottom pole
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    x = np.outer(np.sin(phi), np.cos(lon))
    y = np.outer(np.sin(phi), np.sin(lon))
    z = -np.outer(np.cos(phi), np.ones(n_lon))
    ring = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    points = radius * np.vstack([[0, 0, -1], ring])
    tri = []
    for j in range(n_lon):
        tri.append([0, 1 + (j + 1) % n_lon, 1 + j])
    for i in range(n_lat - 1):
        for j in range(n_lon):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + (j + 1) % n_lon
            c, d = a + n_lon, b + n_lon
            tri += [[a, b, d], [a, d, c]]
    return points, np.array(tri)


def test_hemisphere_cup_volume():
    radius = 30.0
    points, tri = _hemisphere(radius, 60, 240)
    exact = 2 / 3 * np.pi * radius**3
    assert cavity_volume(points, tri) == pytest.approx(exact, rel=0.01)
    # either orientation gives |V|; the signed value tells which way the normals point
    assert cavity_volume(points, tri[:, ::-1]) == pytest.approx(cavity_volume(points, tri), rel=1e-12)
    forward = cavity_volume(points, tri, signed=True)
    assert cavity_volume(points, tri[:, ::-1], signed=True) == pytest.approx(-forward, rel=1e-12)
    # the error falls like h**2: four times smaller at twice the resolution
    coarse = abs(cavity_volume(*_hemisphere(radius, 15, 60)) - exact)
    fine = abs(cavity_volume(*_hemisphere(radius, 30, 120)) - exact)
    assert coarse / fine == pytest.approx(4.0, rel=0.1)


def test_outward_hemisphere_is_positive():
    points, tri = _hemisphere(10.0, 8, 16)
    centroid = points[tri].mean(axis=1)
    normal = np.cross(points[tri[:, 1]] - points[tri[:, 0]], points[tri[:, 2]] - points[tri[:, 0]])
    outward = np.einsum("ij,ij->i", normal, centroid) > 0
    tri = np.where(outward[:, None], tri, tri[:, ::-1])
    assert cavity_volume(points, tri, signed=True) > 0


def test_two_open_ends_are_capped_separately():
    # an open cylinder (no caps): the volume of the capped tube
    n, radius, height = 400, 10.0, 30.0
    lon = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(lon), radius * np.sin(lon)], axis=1)
    points = np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.full(n, height)])])
    j = np.arange(n)
    k = (j + 1) % n
    tri = np.concatenate([np.stack([j, k, k + n], 1), np.stack([j, k + n, j + n], 1)])
    exact = np.pi * radius**2 * height
    assert cavity_volume(points, tri) == pytest.approx(exact, rel=1e-3)


def test_inconsistent_orientation_is_refused():
    points = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    assert cavity_volume(points, [[0, 1, 2], [0, 2, 3]]) == 0.0  # consistent, flat
    with pytest.raises(InputError, match="not consistently oriented"):
        cavity_volume(points, [[0, 1, 2], [0, 3, 2]])  # edge 2->0 used twice


def test_heart_surfaces_cover_the_boundary_and_point_out_of_the_muscle():
    mesh = generic_heart(resolution=0.5)
    surfaces = heart_surfaces(mesh)
    faces, _ = boundary_faces(mesh.points, mesh.cells)
    assert sum(len(v) for v in surfaces.values()) == len(faces)
    # the boundary, outward, encloses exactly the myocardium (divergence theorem)
    p = mesh.points[mesh.cells]
    muscle = np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])).sum() / 6
    q = mesh.points[faces] - mesh.points.mean(axis=0)
    enclosed = np.einsum("ij,ij->i", q[:, 0], np.cross(q[:, 1], q[:, 2])).sum() / 6
    assert enclosed == pytest.approx(muscle, rel=1e-9)
    # endocardia point into their cavities: negative signed cavity volume
    assert cavity_volume(mesh.points, surfaces["lv_endo"], signed=True) < 0
    assert cavity_volume(mesh.points, surfaces["rv_endo"], signed=True) < 0
    # each surface's faces carry the label it is named after
    labels = mesh.node_labels
    assert (labels[surfaces["lv_endo"]] == NodeLabel.LV_ENDO).any(axis=1).all()
    assert not (labels[surfaces["epi"]] == NodeLabel.RV_ENDO).any()
    assert (mesh.points[surfaces["base"], 2] == mesh.points[:, 2].max()).all()
    # the RV cavity is closed except at the base: one boundary loop, in the base plane
    rv = surfaces["rv_endo"]
    edges = np.concatenate([rv[:, [0, 1]], rv[:, [1, 2]], rv[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    uniq, counts = np.unique(key, axis=0, return_counts=True)
    rim = np.unique(uniq[counts == 1])
    assert (labels[rim] == NodeLabel.BASE).all()


def test_boundary_faces_of_one_tetrahedron_point_outward_either_way():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    for tet in ([0, 1, 2, 3], [0, 2, 1, 3]):
        faces, owner = boundary_faces(points, [tet])
        assert len(faces) == 4 and (owner == 0).all()
        assert cavity_volume(points, faces, signed=True) == pytest.approx(1 / 6)
