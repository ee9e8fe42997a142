"""Wall regions of the heart: LV free wall, septum, RV free wall, and long-axis height."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from heartsteer.errors import InputError
from heartsteer.mesh import NodeLabel, generic_heart
from heartsteer.mesh.regions import WallRegion, lv_wall_low, wall_regions
from heartsteer.mesh.shell import thin_shell


@pytest.fixture(scope="module")
def heart():
    return generic_heart()


def test_regions_lie_where_the_anatomy_puts_them(heart):
    region, height = wall_regions(heart)
    p, labels = heart.points, heart.node_labels
    assert set(np.unique(region)) == {0, 1, 2}
    # every RV endocardial node off the septum is RV free wall; every LV endocardial node is LV wall
    assert np.all(region[labels == NodeLabel.LV_ENDO] != WallRegion.RV_FREE_WALL)
    # the septum lies between the cavities: nearer the RV cavity's surface than the LV free wall is
    rv_endo = cKDTree(p[labels == NodeLabel.RV_ENDO])
    d_sep = rv_endo.query(p[region == WallRegion.SEPTUM])[0]
    d_free = rv_endo.query(p[region == WallRegion.LV_FREE_WALL])[0]
    assert np.median(d_sep) < 0.5 * np.median(d_free)
    # and across the LV from its free wall: the septum's centroid is on the RV's side of the LV axis
    lv = region != WallRegion.RV_FREE_WALL
    axis_xy = p[lv, :2].mean(axis=0)
    rv_side = p[region == WallRegion.RV_FREE_WALL, :2].mean(axis=0) - axis_xy
    assert (p[region == WallRegion.SEPTUM, :2].mean(axis=0) - axis_xy) @ rv_side > 0
    assert (p[region == WallRegion.LV_FREE_WALL, :2].mean(axis=0) - axis_xy) @ rv_side < 0
    # height: 0 at the endocardial apex, 1 about the base ring
    assert height.min() == 0.0 and height.max() <= 1.0
    assert np.median(height[labels == NodeLabel.BASE]) > 0.95
    assert height[labels == NodeLabel.LV_ENDO].min() == 0.0


def test_lv_wall_low_holds_the_lv_endocardium_and_no_rv_node(heart):
    low = lv_wall_low(heart)
    assert np.all(low[(heart.node_labels == NodeLabel.LV_ENDO) & (heart.layer < heart.layer.max())])
    assert not np.any(low & (heart.node_labels == NodeLabel.RV_ENDO))


@settings(max_examples=8, deadline=None)
@given(angle=st.floats(-np.pi, np.pi), scale=st.floats(0.6, 1.8), shift=st.floats(-200, 200))
def test_regions_follow_the_nodes_under_a_similarity(heart, angle, scale, shift):
    """A patient-adapted copy (here: rotated, scaled, moved) keeps every node's region and height."""
    from dataclasses import replace

    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = replace(heart, points=scale * heart.points @ R.T + shift)
    r0, h0 = wall_regions(heart)
    r1, h1 = wall_regions(moved)
    np.testing.assert_array_equal(r0, r1)
    np.testing.assert_allclose(h0, h1, atol=1e-9)


def test_a_mesh_without_layers_is_refused():
    with pytest.raises(InputError, match="tetrahedra|layers"):
        wall_regions(thin_shell(nx=4, ny=4, spacing=1.0, thickness=0.5))
