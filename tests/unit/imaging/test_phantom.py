"""The synthetic patient: determinism, truth consistency, physiology in range."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.imaging.phantom import PRESETS, PhantomAnatomy, make_phantom, phantom_phase, preset
from heartsteer.imaging.stack import order_base_to_apex


@pytest.fixture(scope="module")
def default():
    # full-size geometry, fewer frames (ED, ES and two others) to stay fast
    return make_phantom("default", n_frames=6, seed=3)


@pytest.fixture(scope="module")
def variant():
    return make_phantom("variant", n_slices=8, n_frames=10, matrix=(96, 96), pixel_spacing=1.8 * 128 / 96, seed=1)


def test_deterministic_with_seed():
    a = make_phantom("default", n_slices=2, n_frames=3, matrix=(48, 48), seed=7)
    b = make_phantom("default", n_slices=2, n_frames=3, matrix=(48, 48), seed=7)
    c = make_phantom("default", n_slices=2, n_frames=3, matrix=(48, 48), seed=8)
    for sa, sb, sc in zip(a[0], b[0], c[0]):
        np.testing.assert_array_equal(sa.images, sb.images)
        assert np.abs(sa.images - sc.images).mean() > 0.5  # the noise differs
        np.testing.assert_array_equal(sa.position, sb.position)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[1], c[1])  # the anatomy does not depend on the seed
    assert len(a[2]) == len(b[2])
    for ca, cb in zip(a[2], b[2]):
        assert (ca.frame, ca.slice_id, ca.kind) == (cb.frame, cb.slice_id, cb.kind)
        np.testing.assert_array_equal(ca.points, cb.points)


def test_stack_layout(default):
    stack, labels, _ = default
    assert len(stack) == 8 and stack.n_frames == 6
    assert [s.slice_id for s in stack] == list(range(1, 9))
    assert labels.shape == (8, 6, 128, 128) and labels.dtype == np.uint8
    assert set(np.unique(labels)) <= {0, 1, 2, 3}
    assert [s.slice_id for s in order_base_to_apex(stack.slices)] == list(range(1, 9))  # base -> apex
    s = stack.slices[0]
    assert s.shape == (128, 128) and s.thickness == 8.0
    np.testing.assert_allclose(s.pixel_spacing, [1.8, 1.8])
    gaps = [stack.slices[k + 1].distance_to_plane(stack.slices[k].position) for k in range(7)]
    np.testing.assert_allclose(gaps, 10.0, atol=1e-9)
    # MRI-like contrast: blood pool bright, myocardium dark
    blood = stack.slices[3].images[0][labels[3, 0] == 3].mean()
    myo = stack.slices[3].images[0][labels[3, 0] == 2].mean()
    assert blood > 2.5 * myo
    assert np.all(s.images == np.round(s.images)) and s.images.min() >= 0


def _boundary_points(mask: np.ndarray) -> np.ndarray:
    """Midpoints (row, col) between 4-neighbour pixels on either side of the mask's boundary."""
    pts = []
    dr = mask[1:, :] != mask[:-1, :]
    r, c = np.nonzero(dr)
    pts.append(np.column_stack([r + 0.5, c]))
    dc = mask[:, 1:] != mask[:, :-1]
    r, c = np.nonzero(dc)
    pts.append(np.column_stack([r, c + 0.5]))
    return np.vstack(pts)


def test_true_contours_lie_on_label_boundaries(default):
    stack, labels, contours = default
    # label regions each contour bounds; the RV crescent's horns are thinner than a pixel near the
    # insertion points, where its boundary meets the heart's outline (labels {1, 2, 3})
    regions = {"SAX_LV_ENDOCARDIAL": [{3}], "SAX_LV_EPICARDIAL": [{2, 3}],
               "SAX_RV_FREEWALL": [{1}, {1, 2, 3}], "SAX_RV_SEPTUM": [{1}, {1, 2, 3}]}
    checked = 0
    for c in contours:
        if c.kind not in regions:
            continue
        k = c.slice_id - 1
        s = stack.slices[k]
        np.testing.assert_allclose(s.distance_to_plane(c.points), 0, atol=1e-9)
        bnd = np.vstack([_boundary_points(np.isin(labels[k, c.frame], list(r))) for r in regions[c.kind]])
        rc = s.patient_to_pixel(c.points)
        d = np.sqrt(((rc[:, None, :] - bnd[None, :, :]) ** 2).sum(-1)).min(axis=1)
        assert d.max() < 1.0, (c.kind, c.slice_id, c.frame, d.max())
        checked += 1
    assert checked > 150


def test_contour_sampling_and_kinds(default):
    stack, labels, contours = default
    kinds = {c.kind for c in contours}
    assert {"SAX_LV_ENDOCARDIAL", "SAX_LV_EPICARDIAL", "SAX_RV_FREEWALL", "SAX_RV_SEPTUM",
            "SAX_RV_EPICARDIAL", "RV_INSERT"} <= kinds
    steps = np.concatenate([np.linalg.norm(np.diff(c.points, axis=0), axis=1)
                            for c in contours if c.kind.startswith("SAX") and len(c) > 5])
    assert 0.9 * 1.8 < np.median(steps) < 1.1 * 1.8  # about one point per pixel
    # the most basal slice leaves the ventricles at end-systole: no labels, no contours there
    es = stack.es_frame
    assert labels[0, 0].any() and not labels[0, es].any()
    assert not [c for c in contours if c.slice_id == 1 and c.frame == es]
    # the apical slice has a small cavity and no RV
    assert 0 < (labels[7, 0] == 3).sum() < 0.25 * (labels[3, 0] == 3).sum()
    assert not (labels[7] == 1).any()


def _label_ef(stack, labels, code):
    vox = float(np.prod(stack.slices[0].pixel_spacing)) * stack.extra["truth"]["slice_spacing_mm"] / 1000
    v = (labels == code).sum(axis=(0, 2, 3)) * vox
    return v, (v[0] - v.min()) / v[0]


@pytest.mark.parametrize("name", ["default", "variant"])
def test_ejection_fraction_and_motion(name, default, variant):
    stack, labels, _ = default if name == "default" else variant
    an = PRESETS[name]
    truth = stack.extra["truth"]
    lv = np.array(truth["lv_cavity_ml"])
    es = stack.es_frame
    assert es == int(np.argmin(lv)) and stack.ed_frame == 0
    # the analytic heart ejects exactly the configured fraction
    assert truth["lv_ejection_fraction"] == pytest.approx(an.ejection_fraction, abs=1e-9)
    assert truth["rv_ejection_fraction"] == pytest.approx(an.rv_ejection_fraction, abs=1e-6)
    assert 0.5 <= truth["lv_ejection_fraction"] <= 0.65
    # slice summation of the labels (as cine analysis does) agrees within a few points
    v_lab, ef_lab = _label_ef(stack, labels, 3)
    assert ef_lab == pytest.approx(an.ejection_fraction, abs=0.05)
    assert v_lab[0] == pytest.approx(lv[0], rel=0.05)
    _, ef_rv = _label_ef(stack, labels, 1)
    assert ef_rv == pytest.approx(an.rv_ejection_fraction, abs=0.06)
    # myocardium is incompressible; the base descends; the wall thickens
    np.testing.assert_allclose(truth["lv_myocardium_ml"], truth["lv_myocardium_ml"][0], rtol=1e-9)
    ab = truth["apex_to_base_mm"]
    assert 1 - ab[es] / ab[0] == pytest.approx(an.longitudinal_shortening, abs=1e-9)
    w = truth["mid_wall_thickness_mm"]
    assert w[es] / w[0] - 1 > 0.3
    assert 85 <= ab[0] <= 95 * 1.1 + 1e-9


def test_default_anatomy_is_a_generic_heart():
    an = preset("default")
    assert 85 <= an.lv_length * an.scale <= 95
    assert 22 <= an.lv_cavity_radius <= 26 and 9 <= an.lv_wall <= 11
    assert 0.55 <= an.ejection_fraction <= 0.60 and 0.8 <= an.period <= 1.0
    v = preset("variant")
    assert v.scale == pytest.approx(1.1) and v.period != an.period and v.ejection_fraction != an.ejection_fraction


def test_phase_curve():
    an = preset("default")
    t = np.linspace(0, an.period, 2001)
    phi = phantom_phase(an, t)
    assert phi[0] == 0 and phi.max() == pytest.approx(1.0) and phi.min() >= 0
    assert t[np.argmax(phi)] == pytest.approx(an.systole_fraction * an.period, abs=1e-3)
    assert phantom_phase(an, an.period) == pytest.approx(0.0, abs=1e-12)  # periodic
    assert np.abs(np.diff(phi)).max() < 0.01  # smooth enough at this sampling


def test_bad_parameters():
    with pytest.raises(ValueError, match="ejection_fraction"):
        PhantomAnatomy(ejection_fraction=1.2)
    with pytest.raises(ValueError, match="unknown phantom preset 'huge'"):
        make_phantom("huge")
    with pytest.raises(ValueError, match="n_frames"):
        make_phantom("default", n_frames=1)
    with pytest.raises(ValueError, match="pixel_spacing"):
        make_phantom("default", pixel_spacing=0.0)


def test_tilted_planes_keep_the_truth_consistent():
    stack, labels, contours = make_phantom("default", n_slices=3, n_frames=2, matrix=(96, 96),
                                           pixel_spacing=2.4, plane_tilt=8.0)
    n = stack.slices[0].normal
    axis = -np.asarray(stack.extra["truth"]["heart_axes"])[:, 2]
    assert np.degrees(np.arccos(abs(n @ axis))) == pytest.approx(8.0, abs=1e-6)
    endo = [c for c in contours if c.kind == "SAX_LV_ENDOCARDIAL" and c.frame == 0]
    for c in endo:
        k = c.slice_id - 1
        bnd = _boundary_points(labels[k, 0] == 3)
        rc = stack.slices[k].patient_to_pixel(c.points)
        d = np.sqrt(((rc[:, None, :] - bnd[None, :, :]) ** 2).sum(-1)).min(axis=1)
        assert d.max() < 1.0


@pytest.mark.parametrize("a, c", [(30.0, 30.0), (30.0, 80.0), (40.0, 25.0)])
def test_distance_to_a_truncated_spheroid_is_exact(a, c):
    """The thickness truth's point-to-wall distance, against what is known: on a sphere it is
    | |p - centre| - R | (to the arc's end above the cut); on a spheroid, the distance to points
    sampled densely on the surface, which it may undercut only by the sampling."""
    from heartsteer.imaging.phantom import _distance_to_spheroid, _Ellipsoid

    rng = np.random.default_rng(1)
    ell = _Ellipsoid(center=np.array([0.0, 0.0, 5.0]), semi=np.array([a, a, c]))
    z_top = 5.0 + 0.5 * c
    p = rng.uniform(-1.2, 1.2, (4000, 3)) * ell.semi + ell.center
    d = _distance_to_spheroid(p, ell, z_top)
    mu = np.linspace(0.0, np.pi - np.arccos(0.5), 400_001)   # the meridian arc below z_top, dense
    r_arc, z_arc = a * np.sin(mu), 5.0 - c * np.cos(mu)
    from scipy.spatial import cKDTree

    rz = np.column_stack([np.hypot(p[:, 0], p[:, 1]), p[:, 2]])
    sampled = cKDTree(np.column_stack([r_arc, z_arc])).query(rz)[0]
    assert np.all(d <= sampled + 1e-9)
    assert np.max(sampled - d) < 1e-3                       # mm; the sampling's own error
    if a == c:
        rho = np.linalg.norm(p - ell.center, axis=1)
        below = (p[:, 2] - 5.0) / np.maximum(rho, 1e-12) * a + 5.0 <= z_top   # nearest point under the cut
        np.testing.assert_allclose(d[below], np.abs(rho[below] - a), atol=1e-9)
