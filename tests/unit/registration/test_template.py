"""Choosing the generic heart to register: the candidate whose similarity fit meets the RV best."""

from __future__ import annotations

import numpy as np

from heartsteer.mesh import generic_heart
from heartsteer.registration import ContourSet, ImageContour, contour_surfaces, rank_templates
from heartsteer.registration.slicing import cut_surface

from ._phantoms import fitted, load_phantom

CANDIDATES = (150.0, 100.0, 50.0)


def _contours_of(mesh, points, like: ContourSet) -> ContourSet:
    """The ED contours a heart at ``points`` would show on the slices of ``like``."""
    surfaces = contour_surfaces(mesh)
    arcs = {}
    for sid, plane in like.planes.items():
        view = like.views[sid]
        for typ in ("lv_endo", "lv_epi", "rv_endo", "rv_epi"):
            cuts = cut_surface(points, surfaces[typ], plane)
            if cuts:
                arcs[(0, sid, typ)] = [ImageContour(0, sid, typ, view, c.points, bool(c.closed)) for c in cuts]
    return ContourSet(arcs=arcs, planes=dict(like.planes), views=dict(like.views), n_frames=1)


def test_the_heart_whose_rv_narrows_like_the_patients_ranks_first():
    """Contours cut from a heart with RV insertion lines closing to 50 degrees, placed where
    phantom01's fit puts the generic heart (same LV: only the RV differs): the 50-degree
    candidate fits them to a fraction of a millimetre, the straight one does not."""
    contours, _ = load_phantom("phantom01")
    sim = fitted("phantom01").similarity
    truth = generic_heart(rv_arc_apex_deg=50.0)
    synthetic = _contours_of(truth, sim.apply(truth.points), contours)
    scores = rank_templates([generic_heart(rv_arc_apex_deg=a) for a in CANDIDATES], synthetic)
    rv = [s["rv_endo_mm"] for s in scores]
    assert int(np.argmin(rv)) == 2 and rv[2] < 0.3 and rv[0] > 3 * rv[2], scores
    assert all(s["missed"] == 0 for s in scores)


def test_a_patient_with_straight_insertion_lines_keeps_the_straight_heart():
    contours, _ = load_phantom("phantom01")
    scores = rank_templates([generic_heart(rv_arc_apex_deg=a) for a in CANDIDATES], contours)
    # phantom01's RV narrows from 156 to 74 degrees about the LV, less than the candidates
    # do below 150 at the same heights: the straight heart starts closest
    assert int(np.argmin([s["rv_endo_mm"] for s in scores])) == 0, scores
