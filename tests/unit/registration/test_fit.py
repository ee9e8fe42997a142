"""The generic heart fitted to the phantoms' true end-diastolic contours.

Tolerances: the phantoms' contours are exact intersections of analytic surfaces with
the slice planes (1.8 mm pixels), so the fit can be judged against them directly.
Mean in-plane contour distance (symmetric, ``compare_frame``) ≤ 1 mm for the LV
endo- and epicardium and ≤ 1.5 mm for the RV endocardium: below a pixel, and what a
manual contour of cine MRI is good for. Measured: ``phantom01`` (preset default)
0.10 / 0.18 / 0.45 mm, ``phantom02`` (variant) 0.15 / 0.22 / 0.95 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.registration import tet_quality, warp_directions

from ._phantoms import fitted, generic_mesh, load_phantom

AIM_MM = {"lv_endo": 1.0, "lv_epi": 1.0, "rv_endo": 1.5}


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _shape_quality(points, tets) -> np.ndarray:
    """6√2 V / l_rms³: 1 for a regular tetrahedron."""
    p = points[tets]
    e = [p[:, i] - p[:, j] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))]
    l_rms = np.sqrt(np.mean([np.sum(x**2, axis=1) for x in e], axis=0))
    vol = np.abs(np.einsum("ij,ij->i", e[0], np.cross(e[1], e[2]))) / 6
    return 6 * np.sqrt(2) * vol / l_rms**3


def test_fitted_contours_match_the_truth(phantom_name):
    fit = fitted(phantom_name)
    after, before = fit.residuals["nonrigid"], fit.residuals["similarity"]
    print(phantom_name, {k: round(v["symmetric_mm"], 3) for k, v in after.items()})
    for typ, aim in AIM_MM.items():
        assert after[typ]["missed"] == 0, typ
        assert after[typ]["symmetric_mm"] <= aim, (typ, after[typ])
        assert after[typ]["symmetric_mm"] < before[typ]["symmetric_mm"], typ  # the warp helps
    for typ in ("lv_endo", "lv_epi"):  # every slice, not only on average
        assert max(after[typ]["per_slice_mm"].values()) <= 1.0, typ


def test_similarity_finds_the_phantom_orientation(phantom_name):
    fit = fitted(phantom_name)
    _, truth = load_phantom(phantom_name)
    axes = np.array(truth["heart_axes"])
    R = fit.similarity.rotation
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    # the frame itself is found within 1° (test_contours_frame); the similarity may lean the
    # generic heart a few degrees more to fit its differently shaped RV
    assert _angle(R[:, 2], axes[:, 2]) < 4.0  # long axis
    assert _angle(R[:, 0], axes[:, 0]) < 6.0  # toward the RV
    assert 0.8 < fit.similarity.radial_scale < 1.4 and 0.8 < fit.similarity.axial_scale < 1.4


def test_adapted_mesh_is_healthy(phantom_name):
    fit = fitted(phantom_name)
    generic, mesh = generic_mesh(), fit.mesh
    assert fit.quality["inverted"] == 0
    assert fit.quality["nonrigid_min_volume_ratio"] >= 0.25 and fit.quality["nonrigid_max_stretch"] <= 2.5
    q0, q1 = _shape_quality(generic.points, generic.cells), _shape_quality(mesh.points, mesh.cells)
    assert q1.min() >= 0.5 * q0.min() and np.median(q1) >= 0.8 * np.median(q0)
    # same topology and labels, only the points moved
    assert np.array_equal(mesh.cells, generic.cells) and np.array_equal(mesh.node_labels, generic.node_labels)
    assert np.array_equal(mesh.layer, generic.layer) and np.array_equal(mesh.anchors, generic.anchors)
    assert np.all(np.isfinite(mesh.points))
    f, n = mesh.fibres, mesh.transmural
    assert np.allclose(np.linalg.norm(f, axis=1), 1) and np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.abs(np.einsum("ij,ij->i", f, n)).max() < 1e-9
    # directions follow the heart: they turn with the similarity's rotation, about
    rotated = generic.transmural @ fit.similarity.rotation.T
    assert np.median(np.einsum("ij,ij->i", rotated, n)) > 0.95


def test_warp_directions_of_a_rotation_is_the_rotation():
    mesh = generic_mesh()
    a = np.radians(30.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) @ \
        np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    moved = mesh.points @ R.T + [5.0, -3.0, 7.0]
    f, n = warp_directions(mesh, moved)
    f0 = mesh.fibres - np.einsum("ij,ij->i", mesh.fibres, mesh.transmural)[:, None] * mesh.transmural
    f0 /= np.linalg.norm(f0, axis=1, keepdims=True)
    assert np.allclose(n, mesh.transmural @ R.T, atol=1e-9)
    assert np.allclose(f, f0 @ R.T, atol=1e-9)


def test_tet_quality_matches_the_deformation_gradients_svd():
    # Random affine-plus-noise maps of the generic heart, one nearly flattening some
    # tetrahedra and one inverting a few: the kernel against numpy's batched SVD.
    mesh = generic_mesh()
    X, tets = mesh.points, np.asarray(mesh.cells, np.int64)
    rng = np.random.default_rng(11)
    for noise in (0.05, 0.6, 1.5):
        Y = X @ (np.eye(3) + 0.2 * rng.normal(size=(3, 3))).T + noise * rng.normal(size=X.shape)
        D0 = np.stack([X[tets[:, k]] - X[tets[:, 0]] for k in (1, 2, 3)], axis=-1)
        D1 = np.stack([Y[tets[:, k]] - Y[tets[:, 0]] for k in (1, 2, 3)], axis=-1)
        v0, v1 = np.linalg.det(D0), np.linalg.det(D1)
        sv = np.linalg.svd(D1 @ np.linalg.inv(D0), compute_uv=False)
        stretch = np.maximum(sv[:, 0], 1.0 / np.maximum(sv[:, 2], 1e-12))
        q = tet_quality(X, Y, tets)
        assert q["inverted"] == int(((v1 / v0) <= 0).sum())
        assert q["min_volume_ratio"] == pytest.approx((v1 / v0).min(), rel=1e-10)
        assert q["max_stretch"] == pytest.approx(stretch.max(), rel=1e-8)
        assert q["min_tet_volume_mm3"] == pytest.approx(v1.min() / 6.0, rel=1e-10)
    assert q["inverted"] > 0     # the roughest map did invert some


def test_tet_quality_of_simple_maps():
    mesh = generic_mesh()
    q = tet_quality(mesh.points, mesh.points, mesh.cells)
    assert q["inverted"] == 0 and q["min_volume_ratio"] == pytest.approx(1) and q["max_stretch"] == pytest.approx(1)
    q = tet_quality(mesh.points, 2.0 * mesh.points, mesh.cells)
    assert q["min_volume_ratio"] == pytest.approx(8) and q["max_stretch"] == pytest.approx(2)
    mirrored = mesh.points * [-1.0, 1.0, 1.0]
    assert tet_quality(mesh.points, mirrored, mesh.cells)["inverted"] == len(mesh.cells)
    # the smallest ratio over a sequence of states: which state and which tetrahedron
    from heartsteer.registration import smallest_volume_ratio

    squeezed = mesh.points.copy()
    t = mesh.cells[7]
    squeezed[t[0]] = squeezed[t[1:]].mean(axis=0) * 0.9 + squeezed[t[0]] * 0.1    # flatten tet 7
    states = [mesh.points, 2.0 * mesh.points, squeezed]
    ratio, k, worst = smallest_volume_ratio(states, mesh.points, mesh.cells)
    assert k == 2 and ratio == pytest.approx(tet_quality(mesh.points, squeezed, mesh.cells)["min_volume_ratio"])
    assert t[0] in mesh.cells[worst] and ratio < 0.2
    assert smallest_volume_ratio(states[:2], mesh.points, mesh.cells)[:2] == (pytest.approx(1.0), 0)


def test_backing_off_the_warp():
    from heartsteer.errors import DivergenceError, InputError
    from heartsteer.registration import first_stable

    fit = fitted("phantom01")
    X_sim = fit.similarity.apply(generic_mesh().points)
    assert np.allclose(fit.with_warp_fraction(0.0).points, X_sim)
    half = fit.with_warp_fraction(0.5)
    assert np.allclose(half.points, 0.5 * (X_sim + fit.mesh.points))
    assert np.allclose(np.linalg.norm(half.fibres, axis=1), 1)
    assert fit.with_warp_fraction(1.0) is fit.mesh
    tried = []

    def run_pilot(mesh):  # a beat that only survives a mild warp
        f = float(np.abs(mesh.points - X_sim).max() / np.abs(fit.mesh.points - X_sim).max())
        tried.append(round(f, 6))
        if f > 0.65:
            raise DivergenceError("inverted element", step=3, time=0.2, node=16)
        return mesh, "pilot"

    # Without local back-offs (the default): the global fractions in turn.
    mesh, pilot, weights, attempts = first_stable(fit, run_pilot)
    assert np.all(weights == 0.6) and pilot == "pilot" and tried == [1.0, 0.9, 0.8, 0.7, 0.6]
    assert [a["warp_fraction"] for a in attempts] == [1.0, 0.9, 0.8, 0.7]
    with pytest.raises(InputError, match="diverged on every adapted mesh"):
        first_stable(fit, run_pilot, fractions=(1.0, 0.9), local_tries=0)
    # Local back-offs do not cure a global failure: after them, the global fractions too.
    tried.clear()
    following = []
    mesh, pilot, weights, attempts = first_stable(fit, run_pilot, local_tries=2,
                                                  on_retry=lambda failed, exc, then: following.append(then))
    assert len(attempts) == 3 + 4 - 1 and attempts[2]["backed_off_at"] == [16, 16]
    # the warnings name each node once, with how often the warp was halved around it
    assert following[:3] == ["1 of the warp, halved around node 16", "1 of the warp, halved around node 16 (2 times)",
                             "0.9 of the warp, halved around node 16 (2 times)"]
    assert weights.max() <= 0.65 and weights.min() < weights.max()


def test_backing_off_the_warp_where_the_pilot_fails():
    """A beat that fails at one node while the warp there is over 0.3: the warp is halved
    around that node (twice), and kept whole farther than the back-off radius."""
    from heartsteer.errors import DivergenceError
    from heartsteer.registration import LOCAL_RADIUS_MM, first_stable

    fit = fitted("phantom01")
    rest = generic_mesh().points
    X_sim = fit.similarity.apply(rest)
    U = fit.mesh.points - X_sim
    node = int(np.argmax(np.linalg.norm(U, axis=1)))
    tried = []

    def run_pilot(mesh):
        w = float(np.dot(mesh.points[node] - X_sim[node], U[node]) / np.dot(U[node], U[node]))
        tried.append(round(w, 6))
        if w > 0.3:
            raise DivergenceError("inverted element", step=3, time=0.2, node=node)
        return mesh, "pilot"

    mesh, pilot, weights, attempts = first_stable(fit, run_pilot, local_tries=6)
    assert tried == [1.0, 0.5, 0.25] and [a["backed_off_at"] for a in attempts] == [[], [node]]
    assert weights[node] == pytest.approx(0.25)
    d = np.linalg.norm(rest - rest[node], axis=1)
    assert np.all(weights[d >= LOCAL_RADIUS_MM] == 1.0) and np.all(weights[d < LOCAL_RADIUS_MM] < 1.0)
    assert np.all(np.diff(weights[np.argsort(d)][d[np.argsort(d)] < LOCAL_RADIUS_MM]) >= -1e-12)   # grows outward
    np.testing.assert_allclose(mesh.points, X_sim + weights[:, None] * U)
    w_back, off = fit.warp_of(mesh.points)                    # what `register --pilot` recovers
    assert off < 1e-9
    np.testing.assert_allclose(w_back[np.linalg.norm(U, axis=1) > 1e-6], weights[np.linalg.norm(U, axis=1) > 1e-6])


def _true_level(fit, truth, z_heart: float) -> float:
    """Frame level (h_z, mm) of the phantom's long-axis point at heart-frame height ``z_heart``."""
    origin, axes = np.array(truth["heart_origin"]), np.array(truth["heart_axes"])
    return float(fit.frame.to_frame(origin + axes @ np.array([0.0, 0.0, z_heart]))[2])


def test_base_is_held_at_the_frame_base_and_the_cavities_match_the_truth(phantom_name):
    """Short-axis slices do not see the base: the similarity holds the model's base plane at the
    frame's base level (half a slice spacing above the most basal complete ring), and the fitted
    end-diastolic cavities, closed at the mesh's own rim, are the true ones within 5 % (issue #20).
    Measured: base nodes 0.47 / 0.38 mm below the true base; LV -2.0 / -0.7 %, RV +2.6 / +0.4 %
    (phantom01 / phantom02). Left free, the base rose 14 mm and the cavities were 20-30 % too large."""
    import json

    from heartsteer.clinical import heart_parts
    from heartsteer.mesh import NodeLabel, cavity_volume

    from ._phantoms import SAMPLE

    fit = fitted(phantom_name)
    _, truth = load_phantom(phantom_name)
    base = np.asarray(fit.mesh.node_labels) == NodeLabel.BASE
    assert fit.iterations["base_held"] is True  # the phantoms have no long-axis views
    x_sim = fit.similarity.apply(generic_mesh().points)
    assert abs(float(fit.frame.to_frame(x_sim[base])[:, 2].mean())) < 1e-6
    an = truth["anatomy"]
    true_base = _true_level(fit, truth, an["lv_length"] * an["scale"])
    assert abs(float(fit.frame.to_frame(fit.mesh.points[base])[:, 2].mean()) - true_base) < 2.0
    indices = json.loads((SAMPLE / phantom_name / "truth" / "indices.json").read_text())
    parts = heart_parts(fit.mesh)
    for cavity, tri in (("lv", parts.lv_endo), ("rv", parts.rv_endo)):
        ml = cavity_volume(fit.mesh.points, tri) / 1000.0
        assert ml == pytest.approx(indices[cavity]["edv_ml"], rel=0.05), cavity


def test_a_free_base_rises_along_the_generic_taper():
    """The cause of issue #20's 20-30 % too large volumes, kept as a check of the diagnosis: with
    the base level only a prior (hold_base: never, as before), the basal slices' radii stretch the
    generic heart axially and lift its base well above the true base (14 mm on phantom01)."""
    from heartsteer.mesh import NodeLabel
    from heartsteer.registration import register_mesh, register_options

    contours, truth = load_phantom("phantom01")
    fit = register_mesh(generic_mesh(), contours, register_options({"hold_base": "never"}))
    assert fit.iterations["base_held"] is False
    base = np.asarray(fit.mesh.node_labels) == NodeLabel.BASE
    an = truth["anatomy"]
    rise = float(fit.frame.to_frame(fit.mesh.points[base])[:, 2].mean()) - _true_level(fit, truth, an["lv_length"])
    assert rise > 8.0 and fit.similarity.axial_scale > fit.similarity.radial_scale * 1.05


def test_lv_apex_below_the_stack_reaches_the_truth(phantom_name):
    """The phantoms' stacks end 6 mm above the LV cavity's apex. The nonrigid fit moves the LV's
    cap so that the endocardial tip reaches the apex extrapolated from the sections' taper
    (apex_from_taper), the epicardium moving with it. Measured, from the true endocardial apex:
    0.67 / 1.19 mm (phantom01 / phantom02), against 0.87 / 2.61 mm without; the epicardial tips
    moved by -0.17 / -2.12 mm with them."""
    from heartsteer.registration import contour_surfaces, register_mesh, register_options

    contours, truth = load_phantom(phantom_name)
    fits = {True: fitted(phantom_name), False: register_mesh(generic_mesh(), contours,
                                                             register_options(apex_from_taper=False))}
    assert fits[False].iterations["apex"] == {}
    surf = contour_surfaces(fits[True].mesh)
    tip = {on: {k: float(f.frame.to_frame(f.mesh.points[np.unique(surf[k])])[:, 2].min())
                for k in ("lv_endo", "lv_epi")}
           for on, f in fits.items()}
    apex = fits[True].iterations["apex"]
    for k in ("lv_endo", "lv_epi"):
        assert apex[k]["tip_mm"] == pytest.approx(tip[True][k], abs=1e-3)
    apex_wall = truth["anatomy"]["lv_apex_wall"] * truth["anatomy"]["scale"]
    error = {on: abs(t["lv_endo"] - _true_level(fits[True], truth, apex_wall)) for on, t in tip.items()}
    assert error[True] <= 2.0 and error[True] <= error[False] + 0.1, error
    moved = {k: tip[True][k] - tip[False][k] for k in ("lv_endo", "lv_epi")}
    assert moved["lv_epi"] == pytest.approx(moved["lv_endo"], abs=1.0), moved   # the cap moves as one


def _lv_wall_area(contours, sections) -> float:
    """Σ over the short-axis slices of (epicardial − endocardial section area), mm²: ``sections``
    maps (slice, type) to the arcs (``points``, ``closed``) of that section."""
    from heartsteer.clinical.discs import section_area

    total = 0.0
    for s in contours.slices("SAX", type="lv_endo"):
        normal = contours.planes[s].normal
        total += section_area(sections(s, "lv_epi"), normal) - section_area(sections(s, "lv_endo"), normal)
    return total


def test_the_fitted_wall_is_as_thick_as_the_contours(phantom_name):
    """The bending energy weighs an edge between two wall layers by ``transmural_coupling`` (0.1)
    and one within a layer by 1: the endo- and epicardium bend as smooth sheets, but their
    distance follows the contours. With one uniform Laplacian (coupling 1) the fit was held
    toward the template's thinner wall: the fitted LV wall's short-axis sections were 2.9 / 4.6 %
    smaller than the true contours' (phantom01 / phantom02), now 1.5 / 2.1 %."""
    from heartsteer.registration import contour_surfaces, cut_surface, register_mesh, register_options

    contours, _ = load_phantom(phantom_name)
    surf = contour_surfaces(generic_mesh())
    truth = _lv_wall_area(contours, lambda s, typ: contours.get(0, s, typ))
    fits = {"coupled": fitted(phantom_name),
            "uniform": register_mesh(generic_mesh(), contours, register_options(transmural_coupling=1.0))}
    bias = {k: _lv_wall_area(contours, lambda s, typ, f=f: cut_surface(f.mesh.points, surf[typ], contours.planes[s]))
            / truth - 1.0 for k, f in fits.items()}
    print(phantom_name, {k: round(100 * v, 2) for k, v in bias.items()})
    assert abs(bias["coupled"]) <= 0.025, bias
    assert bias["coupled"] >= bias["uniform"] + 0.01, bias
