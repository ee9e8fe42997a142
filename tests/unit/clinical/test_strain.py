"""Green-Lagrange strain, twist and torsion recovered from known deformations of the generic heart.

Truth is the deformation map itself: its gradient at each tetrahedron's centroid (central
differences of the analytic map, exact to about 1e-9), resolved on the same directions and
averaged over the same volumes. An affine map is exact for linear tetrahedra, element by
element; a torsion and a radial thickening are not (an element sees the mean gradient over
its volume, up to 0.8 % off the centroid's near the apex), and the indices they feed, the
AHA segment and global means, must be recovered to 0.5 % strain (absolute), the issue's
tolerance.
"""

import numpy as np
import pytest

from heartsteer.clinical import (
    aha_segments,
    deformation_gradients,
    green_lagrange,
    heart_parts,
    local_directions,
    lv_frame,
    resolved_strain,
    segment_means,
    strain_field,
    tet_volumes,
    twist_deg,
)
from heartsteer.mesh import generic_heart


@pytest.fixture(scope="module")
def heart():
    mesh = generic_heart(resolution=1.0)
    parts = heart_parts(mesh)
    frame = lv_frame(mesh.points, parts.lv_endo, parts.rv_endo, parts.lv_epi)
    return mesh, parts, frame


def _true_strain(deform, X, cells, directions, h=1e-3):
    centre = X[cells].mean(axis=1)
    F = np.empty((len(centre), 3, 3))
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        F[:, :, j] = (deform(centre + d) - deform(centre - d)) / (2 * h)
    return resolved_strain(green_lagrange(F), directions)


def _recovered(deform, mesh, parts, frame):
    X = mesh.points
    cells = parts.cells[parts.lv_tets]
    dirs = local_directions(X, cells, frame, layer=parts.layer)
    E = green_lagrange(deformation_gradients(X, deform(X), cells))
    return resolved_strain(E, dirs), _true_strain(deform, X, cells, dirs)


def _means(got, want, mesh, parts, frame):
    """Per AHA segment and global volume-weighted means of recovered and true strain: {key: (got, want)}."""
    cells = parts.cells[parts.lv_tets]
    seg = aha_segments(mesh.points[cells].mean(axis=1), frame)
    w = tet_volumes(mesh.points, cells)
    a, b = segment_means(got, seg, w), segment_means(want, seg, w)
    out = {str(s): (a[s], b[s]) for s in range(1, 18)}
    out["global"] = (w @ got / w.sum(), w @ want / w.sum())
    return out


def _about_axis(frame):
    """(apex, e_x, e_y, e_z) of the LV frame, for maps written in its cylindrical coordinates."""
    return frame.apex, frame.septal, frame.anterior, frame.axis


def test_directions_are_orthonormal_and_radial_points_out(heart):
    mesh, parts, frame = heart
    cells = parts.cells[parts.lv_tets]
    R = local_directions(mesh.points, cells, frame, layer=parts.layer)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-9)
    centre = mesh.points[cells].mean(axis=1) - frame.apex
    planar = centre - (centre @ frame.axis)[:, None] * frame.axis
    assert np.mean(np.einsum("ij,ij->i", R[:, 1], planar) > 0) > 0.97   # radial: away from the axis
    assert np.mean(R[:, 2] @ frame.axis > 0) > 0.97                       # longitudinal: toward the base


def test_affine_stretch_is_exact(heart):
    mesh, parts, frame = heart
    A = np.array([[1.08, 0.03, 0.0], [0.0, 0.93, 0.05], [0.02, 0.0, 0.88]])
    got, want = _recovered(lambda p: p @ A.T + [1.0, -2.0, 3.0], mesh, parts, frame)
    assert np.max(np.abs(got - want)) < 1e-9
    assert np.max(np.abs(want)) > 0.05


def test_torsion_about_the_long_axis(heart):
    mesh, parts, frame = heart
    apex, ex, ey, ez = _about_axis(frame)
    k = np.radians(0.25)  # rad per mm: 2.5 degrees per cm

    def torsion(p):
        d = p - apex
        h = d @ ez
        x, y = d @ ex, d @ ey
        c, s = np.cos(k * h), np.sin(k * h)
        return apex + np.outer(x * c - y * s, ex) + np.outer(x * s + y * c, ey) + np.outer(h, ez)

    got, want = _recovered(torsion, mesh, parts, frame)
    for key, (a, b) in _means(got, want, mesh, parts, frame).items():
        assert np.max(np.abs(a - b)) < 0.005, key
    assert np.max(np.abs(want[:, 2])) > 0.005  # longitudinal: the helices the torsion makes
    # the rings turn counterclockwise seen from the base: the apex turns less, so the twist seen
    # from the apex is positive, and torsion is k in degrees per cm
    field = strain_field(parts, mesh.points, torsion(mesh.points)[None])
    twist, distance = twist_deg(mesh.points, torsion(mesh.points)[None], field.node_segments, field.frame)
    assert twist[0] > 0
    assert twist[0] / (distance / 10) == pytest.approx(np.degrees(k) * 10, rel=0.02)


def test_radial_thickening(heart):
    mesh, parts, frame = heart
    apex, ex, ey, ez = _about_axis(frame)

    def thicken(p):  # rho -> 1.15 rho - 2 mm: the wall thickens by 15 %, the cavity narrows
        d = p - apex
        h = d @ ez
        planar = d - np.outer(h, ez)
        rho = np.linalg.norm(planar, axis=1)
        scale = (1.15 * rho - 2.0) / np.maximum(rho, 1e-9)
        return apex + planar * scale[:, None] + np.outer(h, ez)

    got, want = _recovered(thicken, mesh, parts, frame)
    means = _means(got, want, mesh, parts, frame)
    means.pop("17")  # the map folds the axis (rho = 2 mm goes to 0.3 mm): no wall does that
    for key, (a, b) in means.items():
        assert np.max(np.abs(a - b)) < 0.005, key
        assert b[1] > 0.1  # radial: thickening
