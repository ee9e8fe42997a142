"""The §12 ``clinical`` block: a heart's indices from its motion at the image frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.clinical.aha import LVFrame, aha_segments, lv_frame
from heartsteer.clinical.discs import disc_volumes_ml, loop_area
from heartsteer.clinical.indices import choose_ed_es, volume_indices
from heartsteer.clinical.strain import (
    COMPONENTS,
    deformation_gradients,
    green_lagrange,
    local_directions,
    resolved_strain,
    segment_means,
    tets_to_nodes,
    twist_deg,
)
from heartsteer.clinical.thickness import wall_thickness
from heartsteer.clinical.volumes import (
    MYOCARDIAL_DENSITY_G_PER_ML,
    HeartParts,
    cavity_volumes_ml,
    tet_volumes,
    wall_mass_g,
)
from heartsteer.errors import InputError

__all__ = ["CONVENTIONS", "INDEX_KEYS", "StrainField", "clinical_indices", "image_indices", "indices_row",
           "model_indices", "strain_field"]

CONVENTIONS = {
    "cavity_closure": "each cavity is bounded by its endocardial surface and closed at the base by a fan of "
                      "triangles from the centroid of its basal rim to the rim's edges (divergence theorem); "
                      "the RV cavity is bounded by the free wall and the septal LV epicardium. The rim is the "
                      "mesh's base ring, which registration puts at the base level the images define (the "
                      "mitral valve landmarks of long-axis views, else half a slice spacing, along the axis, "
                      "above the highest point of the most basal short-axis slice with a complete LV ring, "
                      "held there when no long-axis contours "
                      "see the base) and which moves with the wall over the cycle, like a tracked valve plane",
    "papillary_muscles": "counted as cavity: the model has none (a smooth endocardium at the compact "
                         "myocardium), and the image contours run at the compact myocardium",
    "ed_es": "ED is the frame of the largest volume and ES of the smallest, per ventricle and per source, "
             "unless the images give them (ACDC Info.cfg), which then hold for every source",
    "images": "summation of discs: the area inside each short-axis contour (RV: free wall and septum) times "
              "the slice spacing; the apex (paraboloid cap) and base (cut or cylinder) bounded by long-axis "
              "contours where the frame has them",
    "mass": "wall volume at ED x 1.05 g/mL; LV: the LV wall with the septum; RV: the free wall and its junction "
            "band; images: LV epicardial minus endocardial discs (an open epicardium closed along the RV septum)",
    "strain": "Green-Lagrange E = (F^T F - I)/2 per tetrahedron against ED, on the wall's circumferential, radial "
              "(wall normal) and longitudinal directions; segment and global values are volume-weighted means "
              "over the LV wall (septum included); peak systolic = the most negative (circumferential, "
              "longitudinal) or most positive (radial) value from ED to ES, in percent",
    "thickness": "mean over each segment's LV endocardial nodes of the distance to the LV epicardium (septum "
                 "included), at the ED and ES frames; thickening = ES/ED - 1 in percent",
    "aha": "long axis from the LV endocardial apex to the basal rim's centroid; segment 17 below 10 % of that "
           "length, then apical/mid/basal thirds; 60 degree sectors from the anterior RV insertion (the most "
           "anterior mid-ventricular node where the RV endocardium lies on the septum), 90 degree apical "
           "sectors centred on the septum",
    "twist": "model-predicted: apical (13-16) minus basal (1-6) ring rotation about the ED long axis, "
             "counterclockwise seen from the apex positive, at its peak from ED to ES; torsion = twist over the "
             "rings' distance at ED",
}


@dataclass(frozen=True, eq=False)
class StrainField:
    """Strain of the LV wall over frames.

    Attributes
    ----------
    per_tet : ndarray of shape (T, m, 3)
        ``E`` on (c, r, l) per tetrahedron (NaN outside the LV wall).
    per_node : ndarray of shape (T, n, 3)
        Volume-weighted mean of the LV wall's tetrahedra around each node (NaN elsewhere).
    tet_segments, node_segments : ndarray, int8
        AHA segment (0 outside the LV wall).
    weights : ndarray of shape (m,)
        ED volumes of the LV wall's tetrahedra (0 elsewhere).
    frame : LVFrame
    """

    per_tet: NDArray[np.float64]
    per_node: NDArray[np.float64]
    tet_segments: NDArray[np.int8]
    node_segments: NDArray[np.int8]
    weights: NDArray[np.float64]
    frame: LVFrame


def strain_field(parts: HeartParts, reference: ArrayLike, positions: ArrayLike) -> StrainField:
    """Green-Lagrange strain of the LV wall against ``reference`` (ED, (n, 3)) at ``positions`` (T, n, 3)."""
    X = np.asarray(reference, float)
    q = np.asarray(positions, float)
    frame = lv_frame(X, parts.lv_endo, parts.rv_endo, parts.lv_epi)
    cells = parts.cells
    lv = parts.lv_tets
    dirs = local_directions(X, cells[lv], frame, layer=parts.layer)
    E = green_lagrange(deformation_gradients(X, q, cells[lv]))
    vals = resolved_strain(E, dirs)
    per_tet = np.full(q.shape[:1] + (len(cells), 3), np.nan)
    per_tet[:, lv] = vals
    w = np.zeros(len(cells))
    w[lv] = tet_volumes(X, cells[lv])
    tet_seg = np.zeros(len(cells), np.int8)
    tet_seg[lv] = aha_segments(X[cells[lv]].mean(axis=1), frame)
    node_seg = np.where(parts.lv_nodes, aha_segments(X, frame), 0).astype(np.int8)
    per_node = tets_to_nodes(vals, cells[lv], w[lv], len(X))
    return StrainField(per_tet, per_node, tet_seg, node_seg, w, frame)


def _systole(n: int, ed: int, es: int) -> NDArray[np.int64]:
    """Frames from ED to ES, going forward round the cycle."""
    return (ed + np.arange((es - ed) % n + 1)) % n


def _peak(curve: NDArray, frames: NDArray) -> dict:
    """Peak systolic values (percent) of a (T, 3) strain curve."""
    c = curve[frames] * 100.0
    return {"circumferential": float(np.nanmin(c[:, 0])), "radial": float(np.nanmax(c[:, 1])),
            "longitudinal": float(np.nanmin(c[:, 2]))}


def _round(x):
    if isinstance(x, dict):
        return {k: _round(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_round(v) for v in x]
    if isinstance(x, float):
        return None if not np.isfinite(x) else x
    return x


def model_indices(parts: HeartParts, positions: ArrayLike, frame_times: ArrayLike, *,
                  ed_frame: int | None = None, es_frame: int | None = None, regional: bool = True) -> dict:
    """Indices of a heart mesh moving through the image frames.

    Parameters
    ----------
    parts : HeartParts
        :func:`heartsteer.clinical.heart_parts` of the (ED) mesh.
    positions : array_like of shape (T, n, 3), mm
        The heart at each image frame.
    frame_times : array_like of shape (T,), s
    ed_frame, es_frame : int, optional
        Given by the images; default the largest and smallest volume.
    regional : bool, default True
        Add ``strain_percent``, ``thickness_mm``, ``twist_deg``, ``torsion_deg_per_cm``
        and the curves (``curves``) besides ``lv`` and ``rv``.
    """
    q = np.asarray(positions, float)
    if q.ndim != 3 or q.shape[1:] != (len(parts.lv_nodes), 3):
        raise InputError(f"positions of shape {q.shape} do not fit the {len(parts.lv_nodes)}-node heart")
    lv_v = cavity_volumes_ml(q, parts.lv_endo)
    rv_v = cavity_volumes_ml(q, parts.rv_endo)
    ed, es = choose_ed_es(lv_v, ed_frame=ed_frame, es_frame=es_frame)
    rv_ed, rv_es = (ed, es) if ed_frame is not None else choose_ed_es(rv_v)
    out = {"lv": volume_indices(lv_v, frame_times, ed_frame=ed, es_frame=es),
           "rv": volume_indices(rv_v, frame_times, ed_frame=rv_ed, es_frame=rv_es, rates=False)}
    out["lv"]["mass_g"] = wall_mass_g(q[ed], parts.cells, parts.lv_tets)
    out["rv"]["mass_g"] = wall_mass_g(q[rv_ed], parts.cells, parts.rv_tets)
    if not regional:
        return out
    field = strain_field(parts, q[ed], q)
    systole = _systole(len(q), ed, es)
    lv_w = field.weights
    global_curve = np.nansum(np.nan_to_num(field.per_tet) * lv_w[None, :, None], axis=1) / lv_w.sum()
    by_seg = segment_means(np.nan_to_num(field.per_tet), field.tet_segments, lv_w)
    out["strain_percent"] = {"global": _peak(global_curve, systole),
                             "aha": {str(s): _peak(by_seg[s], systole) for s in range(1, 18)}}
    endo = np.unique(parts.lv_endo)
    seg_endo = field.node_segments[endo]
    thick = wall_thickness(q[[ed, es]], endo, parts.lv_epi)
    tk = {}
    for s in range(1, 18):
        m = seg_endo == s
        t_ed, t_es = (float(thick[0, m].mean()), float(thick[1, m].mean())) if m.any() else (float("nan"),) * 2
        tk[str(s)] = {"ed": t_ed, "es": t_es, "thickening_percent": 100.0 * (t_es / t_ed - 1.0)}
    out["thickness_mm"] = {"aha": tk}
    twist, distance = twist_deg(q[ed], q, field.node_segments, field.frame)
    k = systole[int(np.argmax(np.abs(twist[systole])))]
    out["twist_deg"] = float(twist[k])
    out["torsion_deg_per_cm"] = float(twist[k] / (distance / 10.0))
    out["curves"] = {
        "strain_global_percent": {c: (global_curve[:, i] * 100).tolist() for i, c in enumerate(COMPONENTS)},
        "strain_aha_percent": {str(s): {c: (by_seg[s][:, i] * 100).tolist() for i, c in enumerate(COMPONENTS)}
                               for s in range(1, 18)},
        "twist_deg": twist.tolist(),
    }
    return out


def image_indices(contours, frame_times: ArrayLike | None, *, ed_frame: int | None = None,
                  es_frame: int | None = None, n_frames: int | None = None) -> dict:
    """``lv`` and ``rv`` indices from a patient's contours by the summation of discs (see
    :mod:`heartsteer.clinical.discs`); ``mass_g`` of the LV from its epicardial discs, the RV's None
    (the free wall's contours do not close). A ventricle without short-axis contours is left out."""
    out: dict = {}
    n = contours.n_frames if n_frames is None else int(n_frames)
    lv_v = None
    for name, typ in (("lv", "lv_endo"), ("rv", "rv_endo")):
        try:
            v, info = disc_volumes_ml(contours, type=typ, n_frames=n)
        except InputError:
            continue
        if not np.isfinite(v).any():
            continue
        if name == "lv":
            lv_v = v
            ed, es = choose_ed_es(v, ed_frame=ed_frame, es_frame=es_frame)
        else:
            ed, es = (out["lv"]["ed_frame"], out["lv"]["es_frame"]) if ed_frame is not None and "lv" in out \
                else choose_ed_es(v)
        rates = name == "lv" and frame_times is not None and np.isfinite(v).all()
        out[name] = volume_indices(v, frame_times, ed_frame=ed, es_frame=es, rates=rates)
        out[name]["mass_g"] = None
        out.setdefault("discs", {})[name] = info
    if lv_v is not None:
        myo = _lv_myocardium_ml(contours, out["lv"]["ed_frame"], out["discs"]["lv"]["slice_spacing_mm"])
        if myo is not None:
            out["lv"]["mass_g"] = myo * MYOCARDIAL_DENSITY_G_PER_ML
    return out


def _lv_myocardium_ml(contours, frame: int, spacing_mm: float | None = None) -> float | None:
    """LV epicardial minus endocardial disc volume (mL) at one frame, short-axis slices only;
    an open epicardium closed along the septal RV boundary (:func:`_septal_rv_boundary`).
    ``spacing_mm``: the discs' thickness, when the caller has it (else from the LV stack)."""
    from heartsteer.clinical.discs import close_arcs

    sax = contours.slices("SAX", type="lv_epi", frame=frame)
    if not sax:
        return None
    spacing = spacing_mm if spacing_mm is not None else \
        disc_volumes_ml(contours, type="lv_endo", long_axis=False)[1]["slice_spacing_mm"]
    total = 0.0
    for s in sax:
        normal = contours.planes[s].normal
        arcs = contours.get(frame, s, "lv_epi")
        closed = [a.points for a in arcs if a.closed]
        endo_loops = [a.points for a in contours.get(frame, s, "lv_endo") if a.closed]
        if closed:
            epi = sum(loop_area(p, normal) for p in closed)
        else:
            septum = _septal_rv_boundary(arcs, contours.get(frame, s, "rv_endo"), endo_loops, contours.planes[s])
            epi = loop_area(close_arcs([a.points for a in arcs] + ([septum] if septum is not None else [])), normal)
        endo = sum(loop_area(p, normal) for p in endo_loops)
        total += max(epi - endo, 0.0) * spacing
    return total / 1000.0


def _septal_rv_boundary(epi_arcs, rv_arcs, endo_loops, plane) -> NDArray[np.float64] | None:
    """Where an open LV epicardium (biv-me's leaves out the septum, which the RV septum
    contour gives) is closed: the RV endocardium's points in the epicardium's angular gap
    seen from the LV cavity's centre, the nearer branch only (within 1.25 epicardial radii;
    beyond lies the RV free wall), ordered by angle. None without them, and the arc is then
    closed by its chord."""
    from heartsteer.imaging.metrics import angular_extent_mask

    if not rv_arcs or not endo_loops:
        return None
    epi = np.vstack([a.points for a in epi_arcs])
    rv = np.vstack([a.points for a in rv_arcs])
    c3 = np.vstack(endo_loops).mean(axis=0)
    epi2, rv2, c2 = plane.to_plane(epi), plane.to_plane(rv), plane.to_plane(c3)
    radius = float(np.median(np.linalg.norm(epi2 - c2, axis=1)))
    gap = ~angular_extent_mask(rv2, epi2, c2) & (np.linalg.norm(rv2 - c2, axis=1) <= 1.25 * radius)
    if gap.sum() < 2:
        return None
    d = rv2[gap] - c2
    # order by angle, starting after the largest angular gap between them (so the run is contiguous)
    ang = np.arctan2(d[:, 1], d[:, 0])
    order = np.argsort(ang)
    a = ang[order]
    jumps = np.diff(np.r_[a, a[0] + 2 * np.pi])
    start = (int(np.argmax(jumps)) + 1) % len(a)
    return rv[gap][np.roll(order, -start)]


def clinical_indices(parts: HeartParts, controlled: ArrayLike, pilot: ArrayLike, frame_times: ArrayLike, *,
                     contours=None, ed_frame: int | None = None, es_frame: int | None = None) -> dict:
    """The §12 ``clinical`` block (JSON-ready: NaN becomes None).

    Parameters
    ----------
    parts : HeartParts
    controlled, pilot : array_like of shape (T, n, 3), mm
        The controlled and pilot hearts at the image frames.
    frame_times : array_like of shape (T,), s
    contours : ContourSet, optional
        The images' contours, for ``images``.
    ed_frame, es_frame : int, optional
        Given by the images (ACDC Info.cfg).
    """
    out = model_indices(parts, controlled, frame_times, ed_frame=ed_frame, es_frame=es_frame)
    pilot_out = model_indices(parts, pilot, frame_times, ed_frame=ed_frame, es_frame=es_frame)
    curves = out.pop("curves")
    pilot_curves = pilot_out.pop("curves")
    block = {"lv": out["lv"], "rv": out["rv"],
             "pilot": {k: pilot_out[k] for k in ("lv", "rv")},
             "images": image_indices(contours, frame_times, ed_frame=ed_frame, es_frame=es_frame,
                                     n_frames=len(frame_times)) if contours is not None else {},
             "strain_percent": out["strain_percent"], "thickness_mm": out["thickness_mm"],
             "twist_deg": out["twist_deg"], "torsion_deg_per_cm": out["torsion_deg_per_cm"],
             "conventions": dict(CONVENTIONS, ed_es_source="images (Info.cfg)" if ed_frame is not None
                                 else "largest and smallest volume"),
             "model_predicted": ["twist_deg", "torsion_deg_per_cm"],
             "curves": {**curves, "pilot": pilot_curves},
             "pilot_regional": {k: pilot_out[k] for k in ("strain_percent", "thickness_mm", "twist_deg",
                                                          "torsion_deg_per_cm")}}
    return _round(block)


#: The per-ventricle keys of §12 that are one number (``ml_per_frame`` is a curve).
INDEX_KEYS = {"lv": ("edv_ml", "esv_ml", "sv_ml", "ef_percent", "ed_frame", "es_frame", "mass_g",
                     "peak_ejection_ml_s", "peak_filling_ml_s"),
              "rv": ("edv_ml", "esv_ml", "sv_ml", "ef_percent", "ed_frame", "es_frame", "mass_g")}


def indices_row(clinical: dict) -> dict:
    """The §12 block as one flat row: key paths joined by ``_`` (``lv_ef_percent``,
    ``pilot_rv_edv_ml``, ``images_lv_mass_g``, ``strain_percent_aha_4_radial``,
    ``thickness_mm_aha_4_thickening_percent``, ``twist_deg``, ...), always the same columns in the
    same order; a value the block lacks is None. Curves and conventions are left out."""
    row: dict = {}
    for prefix, block in (("", clinical), ("pilot_", clinical.get("pilot", {})),
                          ("images_", clinical.get("images", {}))):
        for v, keys in INDEX_KEYS.items():
            for k in keys:
                row[f"{prefix}{v}_{k}"] = (block.get(v) or {}).get(k)
    strain = clinical.get("strain_percent", {})
    for c in COMPONENTS:
        row[f"strain_percent_global_{c}"] = strain.get("global", {}).get(c)
    for s in range(1, 18):
        for c in COMPONENTS:
            row[f"strain_percent_aha_{s}_{c}"] = strain.get("aha", {}).get(str(s), {}).get(c)
    thick = clinical.get("thickness_mm", {}).get("aha", {})
    for s in range(1, 18):
        for k in ("ed", "es", "thickening_percent"):
            row[f"thickness_mm_aha_{s}_{k}"] = thick.get(str(s), {}).get(k)
    row["twist_deg"] = clinical.get("twist_deg")
    row["torsion_deg_per_cm"] = clinical.get("torsion_deg_per_cm")
    return row
