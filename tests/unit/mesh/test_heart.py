"""The generic biventricular heart: topology, labels, fields and anatomy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay, cKDTree

from heartsteer.mesh import (
    MYOCARDIUM_DENSITY,
    NodeLabel,
    SpringKind,
    boundary_faces,
    cavity_volume,
    generic_heart,
    heart_surfaces,
    lumped_masses,
)


@pytest.fixture(scope="module")
def heart():
    return generic_heart()


@pytest.fixture(scope="module")
def surfaces(heart):
    return heart_surfaces(heart)


def _volumes(points, tets):
    p = points[tets]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6


def _section(points, triangles, z):
    """Points where the triangle edges cross the plane at height z, mm."""
    p = points[triangles]
    a = p[:, [0, 1, 2]].reshape(-1, 3)
    b = p[:, [1, 2, 0]].reshape(-1, 3)
    cross = (a[:, 2] - z) * (b[:, 2] - z) < 0
    a, b = a[cross], b[cross]
    w = (z - a[:, 2]) / (b[:, 2] - a[:, 2])
    return a + w[:, None] * (b - a)


def test_default_size_and_types(heart):
    assert heart.n_nodes == pytest.approx(3372, rel=0.05)
    assert heart.cells.dtype == np.int64 and heart.cells.shape[1] == 4
    assert heart.springs.dtype == np.int64 and heart.spring_kind.dtype == np.int8
    assert set(np.unique(heart.spring_kind)) == set(SpringKind)
    assert heart.name == "heart" and not heart.fixed.any()


@pytest.mark.parametrize("resolution", [0.5, 1.0, 3.0, 10.0])
def test_no_inverted_tetrahedra_and_a_conforming_mesh(resolution):
    mesh = generic_heart(resolution=resolution)
    vol = _volumes(mesh.points, mesh.cells)
    assert vol.min() > 0
    # conforming: every face belongs to one (boundary) or two tetrahedra
    faces = np.sort(mesh.cells[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, counts = np.unique(faces, axis=0, return_counts=True)
    assert counts.max() == 2
    # no overlaps: the boundary encloses exactly the sum of the tetrahedra
    bfaces, _ = boundary_faces(mesh.points, mesh.cells)
    q = mesh.points[bfaces] - mesh.points.mean(axis=0)
    enclosed = np.einsum("ij,ij->i", q[:, 0], np.cross(q[:, 1], q[:, 2])).sum() / 6
    assert enclosed == pytest.approx(vol.sum(), rel=1e-9)
    # every node is used by a cell
    assert np.array_equal(np.unique(mesh.cells), np.arange(mesh.n_nodes))


def _quality(points, tets):
    """6 sqrt(2) V / l_rms³: 1 for a regular tetrahedron, 0.66 for the Kuhn tetrahedra of a
    cube, about 0.25 for those of a 4 x 4 x 1 box."""
    p = points[tets]
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    l2 = np.mean([np.sum((p[:, i] - p[:, j]) ** 2, axis=1) for i, j in pairs], axis=0)
    return 6 * np.sqrt(2) * _volumes(points, tets) / l2**1.5


def _outside_lv(points):
    """Nodes outside the default LV epicardial spheroid (the RV free wall and its junction)."""
    focal = np.sqrt(58.0**2 - 26.0**2)
    a, c = 36.0, np.hypot(focal, 36.0)
    return (points[:, 0] ** 2 + points[:, 1] ** 2) / a**2 + (points[:, 2] - c) ** 2 / c**2 > 1 + 1e-9


@pytest.mark.parametrize("resolution", [0.5, 1.0, 3.0])
def test_tetrahedra_are_well_shaped(resolution):
    # no slivers at the apex, at the RV insertion lines or anywhere (the old structured
    # grid had 0.04 at the apex and RV quality 0.15 median)
    mesh = generic_heart(resolution=resolution)
    q = _quality(mesh.points, mesh.cells)
    assert q.min() >= 0.25
    assert np.median(q) >= 0.45


def test_rv_tetrahedra_are_no_flatter_than_lv_tetrahedra(heart):
    q = _quality(heart.points, heart.cells)
    rv = _outside_lv(heart.points)[heart.cells].any(axis=1)
    assert 0.1 < rv.mean() < 0.5
    assert np.median(q[rv]) >= 0.9 * np.median(q[~rv])
    assert np.percentile(q[rv], 5) >= 0.9 * np.percentile(q[~rv], 5)


def test_apex_is_a_regular_vertex(heart):
    # every LV endocardial node, the apex included, has 5-7 neighbours in its layer:
    # no pole with a fan of slivers, no ring where the columns halve
    s = heart.springs[heart.spring_kind == SpringKind.STRUCTURAL]
    degree = np.bincount(s.ravel(), minlength=heart.n_nodes)
    endo = heart.node_labels == NodeLabel.LV_ENDO
    assert degree[endo].min() >= 5 and degree[endo].max() <= 7
    axis = np.flatnonzero(np.hypot(heart.points[:, 0], heart.points[:, 1]) < 1e-9)
    assert sorted(heart.layer[axis]) == [0, 1, 2, 3]  # one apex node per layer
    assert set(degree[axis]) <= {5, 6, 7}


def test_spring_lengths_are_near_uniform(heart):
    p = heart.points
    length = np.linalg.norm(p[heart.springs[:, 1]] - p[heart.springs[:, 0]], axis=1)
    # the shortest springs cross the 5 mm apical wall (3 intervals); nothing shorter
    assert length.min() >= 1.5
    # the LV wall's 4 layers are 3.3 mm apart, the RV's 2 are 4.5 mm apart
    transmural = heart.spring_kind == SpringKind.TRANSMURAL
    assert np.median(length[transmural]) == pytest.approx(3.3, abs=0.2)
    # edges (all but the two-ring bending springs) spread less than 4x from the 1st to
    # the 99th percentile; all springs less than 13x end to end (the old grid: 11x, 41x)
    edges = length[heart.spring_kind != SpringKind.BENDING]
    assert np.percentile(edges, 99) / np.percentile(edges, 1) < 4.0
    assert length.max() / length.min() < 13.0
    # in-wall edges of the RV are as long as the LV's
    rv = _outside_lv(p)[heart.springs].all(axis=1) & (heart.spring_kind == SpringKind.STRUCTURAL)
    lv = ~_outside_lv(p)[heart.springs].any(axis=1) & (heart.spring_kind == SpringKind.STRUCTURAL)
    assert np.median(length[rv]) == pytest.approx(np.median(length[lv]), rel=0.2)


@pytest.mark.parametrize("resolution", [0.5, 1.0, 3.0])
def test_node_masses_spread_little(resolution):
    # A surface node of any tetrahedral mesh has half the lumped volume of an interior one
    # and a rim node a quarter; the rest of the spread is the thin apex, the small
    # endocardium and the RV junction (three walls meet there). The old grid:
    # 21-41x end to end, 9-9.3x from the 1st to the 99th percentile off the base.
    mesh = generic_heart(resolution=resolution)
    mass = lumped_masses(mesh.points, mesh.cells, density=MYOCARDIUM_DENSITY)
    assert mass.max() / mass.min() < 15.0
    free = mass[mesh.node_labels != NodeLabel.BASE]  # the base is anchored
    assert np.percentile(free, 99) / np.percentile(free, 1) < 5.0


def test_rv_layers_can_be_chosen():
    mesh = generic_heart(rv_layers=3)
    assert mesh.n_nodes > generic_heart().n_nodes
    assert _volumes(mesh.points, mesh.cells).min() > 0
    rv = _outside_lv(mesh.points)
    assert set(np.unique(mesh.layer[rv])) == {0, 2, 3}  # RV layers take the nearest LV layer index
    assert np.all(mesh.layer[mesh.node_labels == NodeLabel.EPI] == 3)


@pytest.mark.parametrize("dt", [2e-3, 1e-2])
def test_no_tetrahedron_inverts_in_a_beat(dt):
    """Two beats of the default pilot: every tetrahedron keeps more than 20 % of its rest
    volume at every step (about 45 % here; the old structured grid inverted tetrahedra
    next to the apex at every step size, and at the RV insertions at 10 ms)."""
    from dataclasses import replace

    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.scenes import build_scene

    config = load_config(scene="heart")
    scene = build_scene(config)
    solver = replace(scene.solver, check_inversion_every=0)
    traj = simulate(scene.model, dt=dt, duration=2 * config["heartbeat"]["period"], solver=solver)
    rest = _volumes(scene.mesh.points, scene.mesh.cells)
    ratio = min(float((_volumes(q, scene.mesh.cells) / rest).min()) for q in traj.positions)
    assert ratio > 0.2, ratio


def test_node_count_scales_with_resolution():
    counts = {r: generic_heart(resolution=r).n_nodes for r in (1.0, 3.0)}
    assert counts[3.0] / counts[1.0] == pytest.approx(3.0, rel=0.1)


def test_labels(heart):
    labels, z = heart.node_labels, heart.points[:, 2]
    assert set(np.unique(labels)) == set(NodeLabel)
    base = labels == NodeLabel.BASE
    assert np.all(z[base] == z.max()) and np.all(z[~base] < z.max())
    assert np.array_equal(np.sort(heart.anchors), np.flatnonzero(base))
    # LV endocardium inside the epicardium
    hull = Delaunay(heart.points[np.isin(labels, [NodeLabel.EPI, NodeLabel.BASE])])
    assert (hull.find_simplex(heart.points[labels == NodeLabel.LV_ENDO]) >= 0).all()
    # RV endocardium on the +x side
    rv = heart.points[labels == NodeLabel.RV_ENDO]
    assert (rv[:, 0] > 0).mean() > 0.95
    # layers: 0 at the endocardia, 3 at the epicardium
    assert heart.layer.min() == 0 and heart.layer.max() == 3
    assert np.all(heart.layer[np.isin(labels, [NodeLabel.LV_ENDO])] == 0)
    assert np.all(heart.layer[labels == NodeLabel.EPI] == 3)


def test_fibres_and_wall_normals(heart):
    f, n = heart.fibres, heart.transmural
    assert np.allclose(np.linalg.norm(f, axis=1), 1.0) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.abs(np.einsum("ij,ij->i", f, n)).max() < 1e-9  # fibres lie in the wall
    # helix angle on the LV free wall (x < 0, mid-height): +60 at endo, -60 at epi
    p = heart.points
    free = (p[:, 0] < -10) & (np.abs(p[:, 2] - 45) < 10)
    circ = np.stack([-p[:, 1], p[:, 0], np.zeros(len(p))], axis=1)
    circ /= np.linalg.norm(circ, axis=1, keepdims=True) + 1e-300
    longitudinal = np.cross(n, circ)
    helix = np.degrees(np.arctan2(np.einsum("ij,ij->i", f, longitudinal), np.einsum("ij,ij->i", f, circ)))
    for k, expected in enumerate([60.0, 20.0, -20.0, -60.0]):
        assert helix[free & (heart.layer == k)] == pytest.approx(expected, abs=1e-6)
    # wall normals point from the endocardium outwards: LV endo nodes away from the axis
    lv = heart.node_labels == NodeLabel.LV_ENDO
    radial = np.einsum("ij,ij->i", n[lv, :2], p[lv, :2])
    assert (radial >= 0).all()


def test_transmural_springs_follow_the_wall_normal(heart):
    s = heart.springs[heart.spring_kind == SpringKind.TRANSMURAL]
    d = heart.points[s[:, 1]] - heart.points[s[:, 0]]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.abs(np.einsum("ij,ij->i", d, heart.transmural[s[:, 0]]))
    assert np.median(cos) > 0.95 and cos.min() > 0.7
    assert (heart.layer[s[:, 0]] != heart.layer[s[:, 1]]).all()


def test_realistic_adult_dimensions(heart, surfaces):
    p = heart.points
    assert np.ptp(p[:, 2]) == pytest.approx(90.0, abs=1e-9)  # apex to base, 85-95 mm
    assert np.linalg.norm(p[np.argmin(p[:, 2])]) < 1e-9  # epicardial apex at the origin
    lv_ml = cavity_volume(p, surfaces["lv_endo"]) / 1000
    rv_ml = cavity_volume(p, surfaces["rv_endo"]) / 1000
    assert 120 <= lv_ml <= 150
    assert 110 <= rv_ml <= 180
    # mid-ventricle (z = 45): LV cavity radius and free-wall thickness in short axis
    endo = _section(p, surfaces["lv_endo"], 45.0)
    epi = _section(p, surfaces["epi"], 45.0)
    r_endo = np.hypot(endo[:, 0], endo[:, 1])
    assert 23.0 <= r_endo.mean() <= 25.0
    free = epi[epi[:, 0] < -20]
    wall = np.hypot(free[:, 0], free[:, 1]).mean() - r_endo.mean()
    assert 9.0 <= wall <= 11.0
    # RV free wall (its middle, away from the insertion lines and the RV apex): from each
    # RV endocardial node to the nearest epicardial node
    labels = heart.node_labels
    rv_endo = p[labels == NodeLabel.RV_ENDO]
    free_wall = rv_endo[(rv_endo[:, 0] > 45) & (np.abs(rv_endo[:, 1]) < 25) & (rv_endo[:, 2] > 40)]
    thickness, _ = cKDTree(p[labels == NodeLabel.EPI]).query(free_wall)
    assert len(free_wall) > 10
    assert 4.0 <= np.median(thickness) <= 5.0
    # the RV cavity lies on +x, outside the LV epicardium
    assert (p[np.unique(surfaces["rv_endo"]), 0] > 0).mean() > 0.95


@pytest.mark.parametrize(
    "bad",
    [{"resolution": 0.0}, {"layers": 1}, {"rv_layers": 1}, {"rv_layers": 2.5}, {"length": 200.0}, {"lv_wall": -1.0}],
)
def test_bad_parameters(bad):
    from heartsteer.errors import InputError

    with pytest.raises(InputError, match="generic_heart"):
        generic_heart(**bad)


def test_a_config_sets_the_generic_hearts_shape():
    """``mesh:`` of scene heart passes the shape parameters on to :func:`generic_heart`, so a
    study can start from a heart whose RV insertion or apex suits its patients."""
    import inspect

    from heartsteer.config import HEART_SHAPE_KEYS, load_config
    from heartsteer.errors import ConfigError
    from heartsteer.scenes import build_mesh

    assert set(HEART_SHAPE_KEYS) <= set(inspect.signature(generic_heart).parameters)
    shape = {"rv_arc_deg": 120.0, "rv_apex_fraction": 0.3, "length": 85.0}
    got = build_mesh(load_config(scene="heart", overrides={"mesh": shape}))
    want = generic_heart(**shape)
    np.testing.assert_array_equal(got.points, want.points)
    np.testing.assert_array_equal(got.cells, want.cells)
    assert np.ptp(got.points[:, 2]) == pytest.approx(85.0)
    assert got.n_nodes != generic_heart().n_nodes          # the narrower RV has fewer nodes
    with pytest.raises(ConfigError, match="rv_arc_deg"):
        load_config(scene="heart", overrides={"mesh": {"rv_arc_deg": -5.0}})


def _rv_extent_deg(mesh, z):
    """Angle about the long axis that the RV endocardium's free wall spans at height z."""
    tri = heart_surfaces(mesh)["rv_endo"]
    p = _section(mesh.points, tri, z)
    free = p[np.hypot(p[:, 0], p[:, 1]) > np.hypot(p[:, 0], p[:, 1]).min() + 3.0]  # off the septum
    a = np.sort(np.arctan2(free[:, 1], free[:, 0]))
    return float(np.degrees(2 * np.pi - np.diff(np.r_[a, a[0] + 2 * np.pi]).max()))


def test_rv_insertion_lines_can_close_toward_the_rv_apex():
    """rv_arc_apex_deg narrows the RV toward its apex, as real RVs do, and the heart still
    beats without inverting a tetrahedron; by default the insertion lines are meridians."""
    from heartsteer.config import load_config
    from heartsteer.dynamics import simulate
    from heartsteer.scenes import build_scene

    levels = (35.0, 55.0, 80.0)
    straight = [_rv_extent_deg(generic_heart(), z) for z in levels]
    tapered_mesh = generic_heart(rv_arc_apex_deg=50.0)
    tapered = [_rv_extent_deg(tapered_mesh, z) for z in levels]
    assert np.ptp(straight) < 12.0                               # about 150 degrees all the way
    assert tapered[0] < tapered[1] < tapered[2] and tapered[2] - tapered[0] > 40.0, tapered
    assert tapered[2] == pytest.approx(straight[2], abs=20.0)    # near the base, as before
    config = load_config(scene="heart", overrides={"mesh": {"rv_arc_apex_deg": 50.0}})
    scene = build_scene(config)
    traj = simulate(scene.model, dt=1e-3, duration=config["heartbeat"]["period"], solver=scene.solver,
                    output_every=10)
    rest = _volumes(scene.mesh.points, scene.mesh.cells)
    assert min(float((_volumes(q, scene.mesh.cells) / rest).min()) for q in traj.positions) > 0.4
