"""Image contours into arcs, and the patient frame from the short-axis stack."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.imaging.stack import SliceContour
from heartsteer.registration import SlicePlane, contour_set, patient_frame
from heartsteer.registration.contours import split_arcs

from ._phantoms import load_phantom


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_split_arcs_cuts_at_the_jump_and_keeps_loops():
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    ring = np.c_[20 * np.cos(t), 20 * np.sin(t), np.zeros(60)]
    [(loop, closed)] = split_arcs(ring)
    assert closed and len(loop) == 60
    # biv-me's RV free wall: starts mid-way, jumps across the open part, comes back
    arc = ring[:40]
    rotated = np.roll(arc, -15, axis=0)  # starts mid-way: the jump is inside the sequence
    [(piece, closed)] = split_arcs(rotated)
    assert not closed and len(piece) == 40
    assert np.allclose(piece, arc)  # reordered into one continuous arc


def _plane(sid: int, z: float) -> SlicePlane:
    return SlicePlane(sid, [-100.0, -100.0, z], [1, 0, 0, 0, 1, 0], [1.0, 1.0])


def _ring(r, z, cx=0.0, n=80, arc=2 * np.pi, start=0.0):
    t = start + np.linspace(0, arc, n, endpoint=not np.isclose(arc, 2 * np.pi))
    return np.c_[cx + r * np.cos(t), r * np.sin(t), np.full(n, z)]


def _synthetic(levels=(80.0, 70.0, 60.0, 50.0), rv=True):
    """A cylinder-like LV about z with an RV on +x; slice ids 1.. from base (high z) to apex."""
    recs, planes = [], []
    for k, z in enumerate(levels):
        sid = k + 1
        planes.append(_plane(sid, z))
        recs.append(SliceContour(0, sid, "SAX_LV_ENDOCARDIAL", _ring(20, z)))
        recs.append(SliceContour(0, sid, "SAX_LV_EPICARDIAL", _ring(30, z)))
        if rv:
            recs.append(SliceContour(0, sid, "SAX_RV_FREEWALL", _ring(25, z, cx=30, arc=np.pi, start=-np.pi / 2)))
            recs.append(SliceContour(0, sid, "SAX_RV_SEPTUM", np.c_[np.full(20, 30.0), np.linspace(25, -25, 20),
                                                                      np.full(20, z)]))
    return recs, planes


def test_rv_free_wall_and_septum_join_into_a_loop():
    recs, planes = _synthetic()
    cs = contour_set(recs, planes)
    [loop] = cs.get(0, 1, "rv_endo")
    assert loop.closed and loop.kinds == ("RV_FREEWALL", "RV_SEPTUM")
    assert cs.views == {1: "SAX", 2: "SAX", 3: "SAX", 4: "SAX"} and cs.n_frames == 1


def test_frame_of_a_synthetic_stack():
    recs, planes = _synthetic()
    # the apex hint says which end is the apex: put the stack along it
    R = _along_apex_hint()
    z_axis = R[:, 2]
    moved = [SliceContour(r.frame, r.slice_id, r.kind, r.points @ R.T) for r in recs]
    moved_planes = [SlicePlane(p.slice_id, R @ p.position, np.r_[R @ p.row_direction, R @ p.col_direction],
                               p.pixel_spacing) for p in planes]
    fr = patient_frame(contour_set(moved, moved_planes), base_margin=0.5)
    assert _angle(fr.long_axis, z_axis) < 1e-6
    assert _angle(fr.rv_direction, R[:, 0]) < 1.0  # the RV lies on +x of the synthetic heart
    assert fr.basal_slice == 1 and fr.apical_slice == 4
    assert fr.spacing == pytest.approx(10.0)
    assert fr.slice_levels[1] == pytest.approx(-5.0)  # half a spacing below the base
    assert fr.lv_radius[2] == pytest.approx(20.0, rel=0.01)


def _along_apex_hint():
    """Rotation taking a heart's local frame (z toward the base) to the stack the apex hint expects."""
    hint = np.array([1.0, -1.0, -1.0]) / np.sqrt(3)
    z_axis = -hint  # toward the base
    x = np.cross([0, 1.0, 0], z_axis)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z_axis, x), z_axis])


def test_base_of_a_stack_tilted_from_the_long_axis_is_above_its_highest_ring():
    """A cylindrical LV (epicardium 30 mm, base at z = 100) cut by planes tilted 30° about x,
    10 mm apart: each complete ring rises 30 tan 30° = 17 mm above where the axis crosses its
    plane, all of it below the base. The slice above the last complete ring cuts the base and
    has no contours. The base is the basal ring's top plus half the spacing along the axis."""
    tilt = np.radians(30.0)
    c, s = np.cos(tilt), np.sin(tilt)
    step = 10.0 / c  # the slices' spacing along the axis
    R = _along_apex_hint()
    recs, planes = [], []
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    for k, z0 in enumerate(100.0 - 8.0 - step * np.arange(5)):
        sid = k + 1
        planes.append(SlicePlane(sid, R @ np.array([-100.0, -100.0 * c, z0 - 100.0 * s]),
                                 np.r_[R @ [1.0, 0, 0], R @ [0, c, s]], [1.0, 1.0]))

        def on_plane(x, y, z0=z0):
            return np.c_[x, y, z0 + np.tan(tilt) * y] @ R.T

        if z0 + 30.0 * np.tan(tilt) > 100.0:
            continue  # this plane cuts the base: no complete ring
        recs.append(SliceContour(0, sid, "SAX_LV_ENDOCARDIAL", on_plane(20 * np.cos(t), 20 * np.sin(t))))
        recs.append(SliceContour(0, sid, "SAX_LV_EPICARDIAL", on_plane(30 * np.cos(t), 30 * np.sin(t))))
        recs.append(SliceContour(0, sid, "SAX_RV_FREEWALL", on_plane(45 + 12 * np.cos(t), 12 * np.sin(t))))
    fr = patient_frame(contour_set(recs, planes), base_margin=0.5)
    assert _angle(fr.long_axis, R[:, 2]) < 1e-6
    assert fr.basal_slice == 2  # slice 1 (z0 = 92) reaches 109 mm: above the base
    top = 100.0 - 8.0 - step + 30.0 * np.tan(tilt)
    base = float(R.T @ fr.origin @ [0, 0, 1.0])
    assert base == pytest.approx(top + 0.5 * step, abs=1e-6)
    assert abs(base - 100.0) < 0.5 * step  # where the axis crosses slice 2 is 19.5 mm below the base
    assert fr.slice_levels[2] == pytest.approx(-(base - (100.0 - 8.0 - step)), abs=1e-6)


def _ellipsoid_stack(levels, *, endo=(25.0, 70.0), epi=(35.0, 78.0), epi_arc=np.radians(300.0)):  # noqa: B008 (a float)
    """Sections of two prolate ellipsoids of revolution (radius, semi-axis) about z sharing
    the centre z = 0 (apices at -70 and -78 mm); the epicardium given as an open arc, as a
    segmentation that leaves out the septum gives it."""
    recs, planes = [], []
    for k, z in enumerate(levels):
        sid = k + 1
        planes.append(_plane(sid, z))
        for kind, (r, c), arc in (("SAX_LV_ENDOCARDIAL", endo, 2 * np.pi), ("SAX_LV_EPICARDIAL", epi, epi_arc)):
            if abs(z) < c:
                recs.append(SliceContour(0, sid, kind, _ring(r * np.sqrt(1 - (z / c) ** 2), z, n=120, arc=arc)))
        recs.append(SliceContour(0, sid, "SAX_RV_FREEWALL", _ring(12, z, cx=45, n=40)))
    return recs, planes


def test_apex_below_the_stack_is_extrapolated_from_the_sections_taper():
    """An ellipsoidal cavity's section area is a quadratic in height, zero at its tip: from
    the four most apical slices the tips come out where they are (-70, -78 mm), where the
    secant of the last two would put them 1.8 and 4.6 mm beyond. With two slices, the
    secant it is. An epicardial apex less than 2 mm below the endocardial one is not taken. A
    stack that ends where the taper has not begun says nothing of its apex."""
    from heartsteer.registration.frame import apex_levels

    recs, planes = _ellipsoid_stack(np.arange(10.0, -65.0, -10.0))
    cs = contour_set(recs, planes)
    fr = patient_frame(cs)
    base = float(fr.origin[2])
    apex = apex_levels(cs, fr)
    assert apex["lv_endo"][0] + base == pytest.approx(-70.0, abs=0.05)
    assert apex["lv_epi"][0] + base == pytest.approx(-78.0, abs=0.3)
    assert apex["lv_endo"][1] + base == pytest.approx(-60.0, abs=0.5)
    # two slices: the secant, beyond the tip
    two = contour_set(*_ellipsoid_stack([-30.0, -60.0]))
    fr2 = patient_frame(two, min_slices=2)
    a30, a60 = (625.0 * np.pi * (1 - (z / 70.0) ** 2) for z in (-30.0, -60.0))
    secant = apex_levels(two, fr2)["lv_endo"][0] + float(fr2.origin[2])
    assert secant == pytest.approx(-60.0 - 30.0 * a60 / (a30 - a60), abs=0.1)
    # an epicardial taper that ends within 2 mm of the endocardium's misleads: left out
    thin = contour_set(*_ellipsoid_stack(np.arange(10.0, -65.0, -10.0), epi=(35.0, 71.0)))
    assert set(apex_levels(thin, patient_frame(thin))) == {"lv_endo"}
    # a stack that stops at the equator
    half = contour_set(*_ellipsoid_stack([30.0, 20.0, 10.0, 0.0]))
    assert apex_levels(half, patient_frame(half)) == {}


def test_frame_of_the_phantoms_matches_their_truth(phantom_name):
    contours, truth = load_phantom(phantom_name)
    fr = patient_frame(contours)
    axes = np.array(truth["heart_axes"])
    assert _angle(fr.long_axis, axes[:, 2]) < 1.0
    assert _angle(fr.rv_direction, axes[:, 0]) < 2.0
    assert fr.spacing == pytest.approx(truth["slice_spacing_mm"], abs=0.01)
    # the base plane: the phantoms' most basal slice lies 6 mm below it, we assume half a spacing
    base = np.array(truth["heart_origin"]) + truth["apex_to_base_mm"][0] * axes[:, 2]
    assert abs((fr.origin - base) @ axes[:, 2]) < 2.0


@pytest.mark.parametrize("case, message", [
    ("two_slices", "too few short-axis slices with LV contours"),
    ("no_lv", "no LV"),
    ("no_rv", "no RV contour"),
    ("tilted", "inconsistent geometry"),
    ("one_level", "inconsistent geometry"),
])
def test_unusable_stacks(case, message):
    recs, planes = _synthetic(rv=case != "no_rv")
    if case == "two_slices":
        recs = [r for r in recs if r.slice_id <= 2]
    elif case == "no_lv":
        recs = [r for r in recs if "LV" not in r.kind]
    elif case == "tilted":  # slice 4 turned by 40° about x, its contours with it
        c, s = np.cos(np.radians(40)), np.sin(np.radians(40))
        Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        centre = np.array([0.0, 0.0, 50.0])
        planes[3] = SlicePlane(4, Rx @ (planes[3].position - centre) + centre,
                               np.r_[Rx @ planes[3].row_direction, Rx @ planes[3].col_direction], [1.0, 1.0])
        recs = [r if r.slice_id != 4 else SliceContour(0, 4, r.kind, (r.points - centre) @ Rx.T + centre)
                for r in recs]
    elif case == "one_level":
        recs, planes = _synthetic(levels=(60.0, 60.0, 60.0))
    with pytest.raises(InputError, match=message):
        patient_frame(contour_set(recs, planes))


def test_contour_set_rejects_bad_records():
    recs, planes = _synthetic()
    with pytest.raises(InputError, match="off its slice plane"):
        contour_set(recs, [_plane(p.slice_id, p.position[2] + 5.0) for p in planes])
    with pytest.raises(InputError, match="no geometry"):
        contour_set(recs, planes[:2])
    with pytest.raises(InputError, match="no ventricular contours"):
        contour_set([SliceContour(0, 1, "APEX_POINT", [0.0, 0.0, 80.0])], planes)
    with pytest.raises(InputError, match="non-finite"):
        SliceContour(0, 1, "SAX_LV_ENDOCARDIAL", [[0.0, np.nan, 1.0], [1.0, 2.0, 3.0]])
