"""Surface ∩ plane: analytic cylinders and spheres, orientation, pixels, contour distances."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.registration import (
    SlicePlane,
    contour_distance,
    contour_surfaces,
    cut_surface,
    is_closed,
    model_contours,
)
from heartsteer.registration.slicing import closest_on_polylines, resample_polyline

from ._phantoms import generic_mesh


def cylinder(radius=20.0, height=60.0, n_theta=64, n_z=12, arc=2 * np.pi):
    """Side of a cylinder about z (no caps), triangles oriented outward; ``arc`` < 2π gives an open strip."""
    closed = np.isclose(arc, 2 * np.pi)
    n_t = n_theta if closed else n_theta + 1
    th = np.arange(n_t) * (arc / n_theta)
    z = np.linspace(0.0, height, n_z + 1)
    pts = np.array([[radius * np.cos(t), radius * np.sin(t), zz] for zz in z for t in th])
    tris = []
    for k in range(n_z):
        for i in range(n_theta):
            a, b = k * n_t + i, k * n_t + (i + 1) % n_t
            c, d = a + n_t, b + n_t
            tris += [[a, b, d], [a, d, c]]  # counter-clockwise seen from outside
    return pts, np.array(tris)


def icosphere(radius=30.0, levels=4):
    t = (1 + 5**0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    v = [np.array(x, float) / np.linalg.norm(x) for x in v]
    for _ in range(levels):
        mid = {}

        def m(a, b, mid=mid):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = v[a] + v[b]
                v.append(p / np.linalg.norm(p))
                mid[key] = len(v) - 1
            return mid[key]

        f = [tri for a, b, c in f for tri in ([a, m(a, b), m(c, a)], [b, m(b, c), m(a, b)],
                                              [c, m(c, a), m(b, c)], [m(a, b), m(b, c), m(c, a)])]
    return radius * np.array(v), np.array(f)


def axial_plane(z: float, tilt_deg: float = 0.0) -> SlicePlane:
    a = np.radians(tilt_deg)
    x = np.array([np.cos(a), 0.0, np.sin(a)])  # tilted about y
    y = np.array([0.0, 1.0, 0.0])
    return SlicePlane(1, [0.0, 0.0, z] - 50.0 * x - 50.0 * y, np.r_[x, y], [0.8, 0.8])


def test_cylinder_cut_is_the_circle_ordered_and_closed():
    R = 20.0
    pts, tris = cylinder(R)
    cuts = cut_surface(pts, tris, axial_plane(23.7))
    assert len(cuts) == 1
    c = cuts[0]
    # each of the 64 quads (two triangles) is crossed on a vertical edge and on its diagonal
    assert c.closed and len(c.points) == 128
    r = np.hypot(c.points[:, 0], c.points[:, 1])
    vertical = pts[c.edges[:, 0], 0] == pts[c.edges[:, 1], 0]
    assert vertical.sum() == 64
    assert np.abs(r[vertical] - R).max() < 1e-9  # on the cylinder itself
    assert r.min() >= R * np.cos(np.pi / 64) - 1e-9  # diagonal points lie on chords
    assert np.abs(c.points[:, 2] - 23.7).max() < 1e-9
    # ordered: the angle advances at every step, always the same way, once around
    ang = np.unwrap(np.arctan2(c.points[:, 1], c.points[:, 0]))
    step = np.diff(np.r_[ang, ang[0] + np.sign(ang[1] - ang[0]) * 2 * np.pi])
    assert np.all(step > 0) or np.all(step < 0)
    assert abs(abs(step.sum()) - 2 * np.pi) < 1e-9
    # the points reproduce the nodes of their edges
    rebuilt = (1 - c.t)[:, None] * pts[c.edges[:, 0]] + c.t[:, None] * pts[c.edges[:, 1]]
    assert np.allclose(rebuilt, c.points)
    assert len(c.faces) == len(c.points)


def test_loops_of_one_surface_turn_the_same_way():
    pts, tris = cylinder()
    areas = []
    for z in (5.0, 31.0, 55.0):
        p = cut_surface(pts, tris, axial_plane(z))[0].points
        areas.append(0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
    assert np.all(np.sign(areas) == np.sign(areas[0]))
    # between the inscribed 64-gon and the circle
    assert 0.5 * 64 * 400 * np.sin(2 * np.pi / 64) - 1e-6 <= abs(areas[0]) <= np.pi * 400


def test_tilted_plane_gives_the_ellipse():
    R, tilt = 20.0, 25.0
    pts, tris = cylinder(R, n_theta=96, height=80, n_z=16)
    plane = axial_plane(40.0, tilt)
    c = cut_surface(pts, tris, plane)[0]
    assert c.closed
    assert np.abs(plane.distance_to_plane(c.points)).max() < 1e-9
    vertical = pts[c.edges[:, 0], 0] == pts[c.edges[:, 1], 0]
    uv = plane.to_plane(c.points[vertical]) - plane.to_plane(np.array([0.0, 0.0, 40.0]))
    # semi-axes R / cos(tilt) along the tilted row direction, R along y
    assert np.abs((uv[:, 0] * np.cos(np.radians(tilt)) / R) ** 2 + (uv[:, 1] / R) ** 2 - 1).max() < 1e-9


def test_sphere_cut_radius_within_the_chord_sagitta():
    R = 30.0
    pts, tris = icosphere(R, levels=4)
    for h in (0.0, 12.5, 27.0):
        c = cut_surface(pts, tris, axial_plane(h))
        assert len(c) == 1 and c[0].closed
        r = np.hypot(c[0].points[:, 0], c[0].points[:, 1])
        expected = np.sqrt(R**2 - h**2)
        edge = max(np.linalg.norm(pts[tris[:, i]] - pts[tris[:, j]], axis=1).max() for i, j in ((0, 1), (1, 2), (2, 0)))
        chord = np.sqrt(R**2 - (edge / 2) ** 2)  # points lie on chords: at least this far from the centre
        assert r.max() <= expected + 1e-9
        assert r.min() >= np.sqrt(chord**2 - h**2) - 1e-9


def test_plane_through_nodes_and_missing_plane():
    pts, tris = cylinder(n_z=6, height=60.0)
    c = cut_surface(pts, tris, axial_plane(20.0))  # exactly through a ring of nodes
    assert len(c) == 1 and c[0].closed
    # a node on the plane counts as above it: the cut passes through each ring node once
    assert len(np.unique(np.round(c[0].points, 9), axis=0)) == len(c[0].points) == 64
    assert np.abs(np.hypot(c[0].points[:, 0], c[0].points[:, 1]) - 20.0).max() < 1e-9
    assert cut_surface(pts, tris, axial_plane(75.0)) == []


def test_open_surface_gives_an_open_polyline():
    pts, tris = cylinder(arc=np.pi, n_theta=32)
    c = cut_surface(pts, tris, axial_plane(31.3))
    assert len(c) == 1 and not c[0].closed
    assert len(c[0].points) == 65 and len(c[0].faces) == 64
    ends = np.arctan2(c[0].points[[0, -1], 1], c[0].points[[0, -1], 0])
    assert np.allclose(sorted(np.abs(ends)), [0.0, np.pi], atol=1e-9)


def test_model_contours_pixels_and_convention():
    pts, tris = cylinder()
    plane = axial_plane(31.3)
    mm = model_contours(pts, {"a": tris}, plane)
    px = model_contours(pts, {"a": tris}, plane, pixel=True)
    assert set(mm) == {"a"} and is_closed(mm["a"][0]) and len(mm["a"][0]) == 129  # 128 + the first again
    assert np.allclose(plane.pixel_to_patient(px["a"][0]), mm["a"][0])
    assert px["a"][0].shape == (129, 2)


def test_generic_heart_mid_ventricle_cuts_are_closed():
    mesh = generic_mesh()
    surf = contour_surfaces(mesh)
    mid = 0.5 * mesh.points[:, 2].max()
    got = model_contours(mesh.points, {k: surf[k] for k in ("lv_endo", "lv_epi", "rv_endo")}, axial_plane(mid))
    for k in ("lv_endo", "lv_epi", "rv_endo"):
        assert len(got[k]) == 1 and is_closed(got[k][0]), k
    # the LV epicardium runs outside the LV endocardium all round
    r_endo = np.hypot(*got["lv_endo"][0][:, :2].T)
    r_epi = np.hypot(*got["lv_epi"][0][:, :2].T)
    assert r_epi.min() > r_endo.max()


def test_contour_distance_of_concentric_circles():
    plane = axial_plane(0.0)
    t = np.linspace(0, 2 * np.pi, 721)[:-1]
    circle = lambda r: np.c_[r * np.cos(t), r * np.sin(t), np.zeros_like(t)]  # noqa: E731
    model = [np.vstack([circle(20.0), circle(20.0)[:1]])]
    image = [np.vstack([circle(22.0), circle(22.0)[:1]])]
    d = contour_distance(model, image, plane)
    assert d["reference_closed"]
    for k in ("ref_to_ours", "ours_to_ref", "symmetric"):
        assert abs(d[k] - 2.0) < 0.01, k
    # an open quarter arc as reference: only the model points within its angular extent count
    arc = circle(22.0)[:180]
    d = contour_distance(model, [arc], plane, centre=np.zeros(3))
    assert not d["reference_closed"]
    assert abs(d["ours_to_ref"] - 2.0) < 0.01 and abs(d["ref_to_ours"] - 2.0) < 0.01
    assert contour_distance([], image, plane) is None


def test_closest_on_polylines_and_resampling():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    dist, which, seg, t, q = closest_on_polylines(np.array([[5.0, 2.0], [12.0, 7.0]]), [line])
    assert np.allclose(dist, [2.0, 2.0]) and np.array_equal(seg, [0, 1]) and np.allclose(t, [0.5, 0.7])
    assert np.allclose(q, [[5.0, 0.0], [10.0, 7.0]])
    r = resample_polyline(line, 1.0)
    assert len(r) == 21 and np.allclose(r[[0, -1]], line[[0, -1]])


def test_bad_arguments():
    pts, tris = cylinder()
    with pytest.raises(InputError, match="shape"):
        cut_surface(pts[:, :2], tris, axial_plane(1.0))
    with pytest.raises(InputError, match="outside"):
        cut_surface(pts, tris + len(pts), axial_plane(1.0))
    with pytest.raises(InputError, match="orthonormal"):
        SlicePlane(1, [0, 0, 0], [1, 0, 0, 1, 0, 0], [1, 1])
