"""Cavity volumes of analytic shapes, the volume-curve indices, AHA segments, and the
summation of discs over a sample phantom's true contours."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from heartsteer.clinical import (
    aha_segments,
    cavity_volumes_ml,
    choose_ed_es,
    disc_volumes_ml,
    heart_parts,
    lv_frame,
    volume_indices,
    wall_mass_g,
    wall_thickness,
)
from heartsteer.errors import InputError
from heartsteer.mesh import generic_heart

REPO = Path(__file__).resolve().parents[3]


def _cup(a, c, z_centre, z_top, *, rings=120, around=240):
    """A truncated ellipsoid (a, a, c) centred at z_centre, open at z = z_top: points and triangles
    oriented with normals out of the enclosed region."""
    mu_top = math.acos((z_top - z_centre) / c)
    mu = np.linspace(math.pi, mu_top, rings + 1)[1:]  # from the bottom pole up to the rim
    th = np.arange(around) * 2 * math.pi / around
    pts = [np.array([0.0, 0.0, z_centre - c])]
    for m in mu:
        pts.append(np.column_stack([a * np.sin(m) * np.cos(th), a * np.sin(m) * np.sin(th),
                                    np.full(around, z_centre + c * np.cos(m))]))
    pts = np.vstack(pts)
    tri = [[0, 1 + (j + 1) % around, 1 + j] for j in range(around)]
    for r in range(rings - 1):
        lo, hi = 1 + r * around, 1 + (r + 1) * around
        for j in range(around):
            j1 = (j + 1) % around
            tri += [[lo + j, lo + j1, hi + j1], [lo + j, hi + j1, hi + j]]
    return pts, np.array(tri)


def _cap_volume(a, c, zc, zb):
    lo, hi = zc - c, min(zb, zc + c)
    return math.pi * a * a * ((hi - lo) - ((hi - zc) ** 3 - (lo - zc) ** 3) / (3 * c * c))


@pytest.mark.parametrize("a, c, zc, top", [(25.0, 60.0, 60.0, 70.0), (20.0, 45.0, 45.0, 45.0),
                                           (30.0, 50.0, 40.0, 80.0)])
def test_truncated_ellipsoid_volume(a, c, zc, top):
    pts, tri = _cup(a, c, zc, top)
    want = _cap_volume(a, c, zc, top) / 1000
    # inscribed polyhedron: short by about (pi/around)^2 / 3 ... well under 0.1 %
    got = cavity_volumes_ml(pts, tri)[0]
    assert got == pytest.approx(want, rel=1e-3)
    # the same cup moved and turned: the same volume
    R = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    assert cavity_volumes_ml((pts @ R.T + [5.0, -7.0, 2.0])[None], tri)[0] == pytest.approx(got, rel=1e-12)


def test_volume_indices_of_a_known_curve():
    n, period = 30, 0.9
    t = np.arange(n) * period / n
    w = 2 * math.pi / period
    v = 120.0 + 40.0 * np.cos(w * t)  # ED at frame 0, ES at frame 15
    ed, es = choose_ed_es(v)
    assert (ed, es) == (0, 15)
    out = volume_indices(v, t, ed_frame=ed, es_frame=es)
    assert out["edv_ml"] == pytest.approx(160.0) and out["esv_ml"] == pytest.approx(80.0)
    assert out["sv_ml"] == pytest.approx(80.0) and out["ef_percent"] == pytest.approx(50.0)
    # central differences of a sampled cosine: the true peak rate 40 w times sin(w h) / (w h)
    h = period / n
    exact = 40.0 * w * math.sin(w * h) / (w * h)
    assert out["peak_ejection_ml_s"] == pytest.approx(exact, rel=0.01)
    assert out["peak_filling_ml_s"] == pytest.approx(exact, rel=0.01)
    assert len(out["ml_per_frame"]) == n
    # frames given by the images win
    assert volume_indices(v, t, ed_frame=2, es_frame=14)["ed_frame"] == 2
    assert choose_ed_es(v, ed_frame=3, es_frame=12) == (3, 12)


def test_volume_indices_of_ed_and_es_only():
    # a study of ED and ES only (ACDC's labelled frames) has volumes and EF but no rates
    out = volume_indices([150.0, 60.0], [0.0, 0.31], ed_frame=0, es_frame=1)
    assert out["ef_percent"] == pytest.approx(60.0) and out["sv_ml"] == pytest.approx(90.0)
    assert out["peak_ejection_ml_s"] is None and out["peak_filling_ml_s"] is None
    with pytest.raises(InputError, match="frame times must increase"):
        volume_indices([150.0, 60.0], [0.31, 0.0], ed_frame=0, es_frame=1)


@pytest.fixture(scope="module")
def heart():
    mesh = generic_heart(resolution=1.0)
    return mesh, heart_parts(mesh)


def test_aha_segments_of_the_generic_heart(heart):
    mesh, parts = heart
    frame = lv_frame(mesh.points, parts.lv_endo, parts.rv_endo, parts.lv_epi)
    # generic frame: long axis +z, RV on +x, anterior +y; the septal patch spans +-75 degrees
    assert frame.axis @ [0, 0, 1] > 0.999 and frame.septal @ [1, 0, 0] > 0.99
    assert frame.anterior_insertion_deg == pytest.approx(75.0, abs=4.0)
    seg = aha_segments(mesh.points[parts.lv_nodes], frame)
    assert set(np.unique(seg)) == set(range(1, 18))
    # the septal segments lie on the septum (between the insertions), the lateral ones opposite
    ang = frame.angle_deg(mesh.points[parts.lv_nodes])
    for s in (2, 3, 8, 9):
        assert np.all(np.abs(ang[seg == s]) <= 76.0)
    for s in (5, 6, 11, 12):
        assert np.all(np.abs(ang[seg == s]) >= 44.0)
    # six equal sectors: the basal ring's node counts agree within a third
    counts = np.bincount(seg[seg <= 6], minlength=7)[1:]
    assert counts.min() > 0.66 * counts.max()


def test_wall_thickness_and_mass_of_the_generic_heart(heart):
    mesh, parts = heart
    endo = np.unique(parts.lv_endo)
    t = wall_thickness(mesh.points, endo, parts.lv_epi)
    frame = lv_frame(mesh.points, parts.lv_endo, parts.rv_endo, parts.lv_epi)
    h = frame.height(mesh.points[endo])
    mid = (h > 0.4) & (h < 0.7)
    assert np.median(t[mid]) == pytest.approx(10.0, abs=0.5)  # generic_heart's lv_wall
    # a uniform scaling by s scales the mass by s**3 and the thickness by s
    s = 1.1
    assert wall_mass_g(mesh.points * s, parts.cells, parts.lv_tets) == pytest.approx(
        s**3 * wall_mass_g(mesh.points, parts.cells, parts.lv_tets), rel=1e-9)
    assert wall_thickness(mesh.points * s, endo, parts.lv_epi) == pytest.approx(s * t, rel=1e-3)


@pytest.mark.parametrize("patient", ["phantom01", "phantom02"])
def test_summation_of_discs_over_the_true_contours(patient):
    from heartsteer.io import gpfile
    from heartsteer.registration import contour_set

    gp = REPO / "sample_data" / patient / "truth" / "guidepoints"
    truth = json.loads((REPO / "sample_data" / patient / "truth" / "truth.json").read_text())
    contours = contour_set(gpfile.read_gpfiles(gp), gpfile.read_slice_info(gp / "SliceInfoFile.txt"))
    for typ, key in (("lv_endo", "lv_cavity_ml"), ("rv_endo", "rv_cavity_ml")):
        v, info = disc_volumes_ml(contours, type=typ)
        assert info["slice_spacing_mm"] == pytest.approx(truth["slice_spacing_mm"], abs=1e-6)
        assert info["long_axis_frames"] == 0  # the phantoms have short-axis slices only
        true = np.asarray(truth[key])
        # end-diastole: within the 3 %. (In systole a slab is in or out whole as the base
        # crosses a slice: up to 11 % off mid-systole, and at ES +4.8 % / +5.9 % (phantom01 LV / RV)
        # with no long-axis view to place the base; measured, not asserted.)
        assert v[0] == pytest.approx(true[0], rel=0.03), typ


@pytest.mark.parametrize("patient", ["phantom01", "phantom02"])
def test_phantom_true_indices_agree_with_its_truth(patient):
    """truth/indices.json (written by heartsteer phantom) holds the analytic volumes of truth.json,
    the anatomy's EFs, and thicknesses that thicken in systole."""
    truth = json.loads((REPO / "sample_data" / patient / "truth" / "truth.json").read_text())
    idx = json.loads((REPO / "sample_data" / patient / "truth" / "indices.json").read_text())
    assert idx["lv"]["ml_per_frame"] == pytest.approx(truth["lv_cavity_ml"], rel=1e-12)
    assert idx["rv"]["ml_per_frame"] == pytest.approx(truth["rv_cavity_ml"], rel=1e-12)
    assert idx["lv"]["ef_percent"] == pytest.approx(100 * truth["anatomy"]["ejection_fraction"], abs=1e-6)
    assert idx["rv"]["ef_percent"] == pytest.approx(100 * truth["anatomy"]["rv_ejection_fraction"], abs=1e-6)
    assert idx["lv"]["es_frame"] == truth["es_frame"]
    assert idx["lv"]["mass_g"] == pytest.approx(1.05 * truth["lv_myocardium_ml"][0], rel=1e-12)
    aha = idx["thickness_mm"]["aha"]
    assert set(aha) == {str(s) for s in range(1, 18)}
    # an axisymmetric wall: every segment of a ring has the same thickness; the mid ring's is the
    # configured mid-ventricular wall (10 mm, 11 mm x 1.1) within the ring's spread of levels
    for ring in (range(1, 7), range(7, 13), range(13, 17)):
        assert len({round(aha[str(s)]["ed"], 6) for s in ring}) == 1
    wall = truth["anatomy"]["lv_wall"] * truth["anatomy"]["scale"]
    assert aha["9"]["ed"] == pytest.approx(wall, rel=0.1)
    assert all(aha[str(s)]["thickening_percent"] > 20 for s in range(1, 17))


@pytest.mark.parametrize("patient", ["phantom01", "phantom02"])
def test_images_lv_mass_closes_an_open_epicardium_along_the_rv_septum(patient):
    """biv-me's LV epicardium leaves out the septum, which the RV septum contour gives: the
    images' LV mass closes each open arc along the septal RV boundary, not by its chord. The
    phantom's true epicardia, opened where they face the RV septum, give the mass of the closed
    ones to 2 % (by the chord: 40-50 % low, what the report showed for our own segmentation)."""
    from heartsteer.clinical.summary import _lv_myocardium_ml
    from heartsteer.imaging.metrics import angular_extent_mask
    from heartsteer.imaging.stack import SliceContour
    from heartsteer.io import gpfile
    from heartsteer.registration import contour_set

    folder = REPO / "sample_data" / patient / "truth" / "guidepoints"
    records = gpfile.read_gpfiles(folder)
    infos = gpfile.read_slice_info(folder / "SliceInfoFile.txt")
    planes = contour_set(records, infos).planes
    opened = []
    for r in records:
        if r.frame == 0 and r.kind == "SAX_LV_EPICARDIAL":
            septum = [q for q in records if q.frame == 0 and q.slice_id == r.slice_id and q.kind == "SAX_RV_SEPTUM"]
            endo = [q for q in records if q.frame == 0 and q.slice_id == r.slice_id and q.kind == "SAX_LV_ENDOCARDIAL"]
            if septum and endo:
                plane = planes[r.slice_id]
                centre = plane.to_plane(endo[0].points.mean(axis=0))
                facing = angular_extent_mask(plane.to_plane(r.points), plane.to_plane(septum[0].points), centre)
                keep = ~facing
                k = int(np.argmax(~keep[:-1] & keep[1:])) + 1 if facing.any() else 0
                r = SliceContour(r.frame, r.slice_id, r.kind, np.roll(r.points, -k, axis=0)[np.roll(keep, -k)])
        opened.append(r)
    closed_mass = _lv_myocardium_ml(contour_set(records, infos), 0)
    open_mass = _lv_myocardium_ml(contour_set(opened, infos), 0)
    assert any(not a.closed for arcs in contour_set(opened, infos).arcs.values() for a in arcs if a.type == "lv_epi")
    assert open_mass == pytest.approx(closed_mass, rel=0.02)
