"""Long-axis cine views, segmented with the short-axis result as their guide.

A long-axis plane crosses every short-axis slice along a line; there each
short-axis contour of a frame meets the view at two points (the septal and
lateral walls, or the RV's septum and free wall). Those *crossings* tell, in
the long-axis image of the same frame, where the LV cavity and its wall are on
several levels, how bright blood and myocardium are, and where the short-axis
stack ends. The view then adds what the short-axis stack cannot see: the apex
beyond the last short-axis slice and the walls between the slices.

Per frame (:func:`segment_lax_frame`):

1. *Cavity.* The bright region (``blood_level`` of the local blood-to-myocardium
   contrast) connected to the crossings' midpoints, on the apical side of the most
   basal short-axis ring and inside a corridor: the convex hull of the epicardial
   crossings, reaching ``lax_apex_reach_mm`` beyond the most apical one; above the
   ring, within ``lax_base_reach_mm``, only between the lines of the two walls (the
   cavity goes on to the valves there, the wider atrium beyond them is left out). Its
   convex hull is the cavity (papillary muscles and trabeculae count as cavity, as on
   the short axis); its boundary without the cut is an open curve from one wall round
   the apex to the other.
2. *Walls.* Along that curve's outward normals, the outer edge of the dark wall by
   dynamic programming (:func:`~heartsteer.imaging.segment.lv.epicardium_dp`, open),
   pulled toward the wall thickness the short-axis crossings measure, and refined onto
   the dark-to-bright rise; the endocardium is the compact wall's inner edge below it,
   as on the short axis. Above the basal ring each wall is followed while a
   myocardium-thick band outside the endocardium stays dark: where it turns bright (the
   atrial or aortic wall is too thin to fill it) is the annulus, and the curves end there.
3. *RV* (views the short-axis RV crosses on at least two levels): the region of
   ``rv_level`` brightness connected to the RV crossings' midpoints, outside the LV's
   wall and on the apical side of the most basal RV ring, and its convex hull with the
   crossings (the trabeculated, greyer apex included); its outline without the cut
   splits into the septum (where it runs along the LV epicardium) and the free wall.
4. *Checks.* Every short-axis crossing must lie within ``lax_agreement_mm`` (the RV's
   within ``lax_rv_agreement_mm``) of the curve found (a leak into the atrium or a wrong
   edge moves the curve away from them); otherwise the frame's contour is dropped with
   the reason.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from heartsteer.imaging.contours import resample_closed
from heartsteer.imaging.metrics import point_to_polyline
from heartsteer.imaging.segment.lv import endo_from_epi, epicardium_dp, refine_rising_edge
from heartsteer.imaging.segment.masks import mask_outline
from heartsteer.imaging.segment.polar import longest_run
from heartsteer.imaging.stack import Slice

__all__ = ["Crossings", "plane_crossings", "segment_lax_frame"]


def plane_crossings(points: NDArray[np.float64], view: Slice) -> NDArray[np.float64]:
    """Where a closed 3-D contour (patient mm) crosses the plane of ``view``: (k, 2) pixel (row, col)."""
    p = np.asarray(points, float)
    if len(p) < 3:
        return np.zeros((0, 2))
    d = view.distance_to_plane(p)
    q, dq = np.roll(p, -1, axis=0), np.roll(d, -1)
    hit = (d == 0) | (d * dq < 0)
    t = np.where(hit & (d != dq), d / np.where(d != dq, d - dq, 1.0), 0.0)[hit]
    xyz = p[hit] + t[:, None] * (q[hit] - p[hit])
    return view.patient_to_pixel(xyz)


def _pair(points: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The two crossings farthest apart (a ring meets a plane twice; a wiggle may add pairs)."""
    if len(points) < 2:
        return None
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return np.stack([points[i], points[j]])


@dataclass(frozen=True)
class Crossings:
    """The short-axis rings of one frame where they meet a long-axis view (pixel (row, col)).

    Each list holds one ``(2, 2)`` pair per short-axis level, base to apex, or
    None where that level's ring misses the view or is absent.
    """

    lv_endo: list[NDArray[np.float64] | None]
    lv_epi: list[NDArray[np.float64] | None]
    rv_endo: list[NDArray[np.float64] | None]

    @classmethod
    def from_rings(cls, view: Slice, rings: list[dict[str, NDArray[np.float64]]], *,
                   max_offset: float = 0.6) -> Crossings:
        """``rings``: per short-axis level (base to apex) kind -> closed 3-D contour (patient mm).

        An LV ring whose centre lies farther than ``max_offset`` of its radius from the view's
        plane is left out (the view grazes it).
        """
        out: dict[str, list] = {"lv_endo": [], "lv_epi": [], "rv_endo": []}
        names = {"lv_endo": "lv_endocardium", "lv_epi": "lv_epicardium", "rv_endo": "rv_endocardium"}
        for ring in rings:
            for key, kind in names.items():
                pts = ring.get(kind)
                out[key].append(None if pts is None else _pair(plane_crossings(pts, view)))
            endo = ring.get("lv_endocardium")
            if endo is not None and len(endo) >= 3:
                # a view that only grazes the LV ring (an RV outflow view) does not show its cavity
                radius = float(np.mean(np.linalg.norm(endo - endo.mean(axis=0), axis=1)))
                if abs(float(view.distance_to_plane(endo.mean(axis=0)))) > max_offset * radius:
                    out["lv_endo"][-1] = out["lv_epi"][-1] = None
        return cls(**out)


def _half_plane(shape, origin, normal) -> NDArray[np.bool_]:
    rr, cc = np.mgrid[: shape[0], : shape[1]]
    return (rr - origin[0]) * normal[0] + (cc - origin[1]) * normal[1] >= 0


def _hull_mask(shape, points) -> NDArray[np.uint8]:
    hull = cv2.convexHull(np.asarray(points)[:, ::-1].astype(np.float32)).reshape(-1, 2)
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(hull).astype(np.int32)], 1)
    return m


def _rings_axis(pairs):
    """The crossing pairs' midpoints (base to apex), the most basal pair's first point, and the
    unit normal of the basal ring's line that points apically (toward the other midpoints)."""
    mids = np.array([p.mean(axis=0) for p in pairs])
    p0, p1 = pairs[0]
    along = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
    normal = np.array([along[1], -along[0]])
    return mids, p0, (-normal if ((mids[1:] - p0) @ normal).sum() < 0 else normal)


def _seeded_region(bright, origin, normal, outer, apical_pair, seeds, reach, also=None):
    """The bright pixels connected to ``seeds``, on the apical side of the cut through ``origin``
    and inside the corridor: the hull of the ``outer`` crossings and of the most apical pair moved
    ``reach`` px apically (or in the mask ``also``). None when no seed lies in a bright region."""
    shape = bright.shape
    corridor = _hull_mask(shape, np.vstack([outer, apical_pair + reach * normal])).astype(bool)
    allowed = _half_plane(shape, origin, normal) & corridor
    region = bright & (allowed | also.astype(bool) if also is not None else allowed)
    region = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    _, lab = cv2.connectedComponents(region, connectivity=4)
    rc = np.clip(np.round(seeds).astype(int), 0, np.array(shape) - 1)
    keep = {int(v) for v in lab[rc[:, 0], rc[:, 1]] if v > 0}
    return np.isin(lab, sorted(keep)) if keep else None


def _basal_strip(shape, endo_pairs, normal, reach) -> NDArray[np.uint8]:
    """The band ``reach`` px above the most basal ring between the LV walls' lines (each wall's
    direction from the next ring's crossing to the basal one): where the cavity goes on to the
    valves, without the wider atrium beyond them."""
    (a0, b0), (a1, b1) = endo_pairs[0], endo_pairs[1]
    if np.linalg.norm(a1 - a0) + np.linalg.norm(b1 - b0) > np.linalg.norm(b1 - a0) + np.linalg.norm(a1 - b0):
        a1, b1 = b1, a1
    ends = []
    for p, q in ((a0, a1), (b0, b1)):
        d = p - q
        rise = -float(d @ normal)
        d = d / rise if rise > 1e-6 else -normal  # per px of height above the ring
        ends.append(p + reach * d)
    return _hull_mask(shape, np.vstack([a0, b0, ends[1], ends[0]]))


def _to_annulus(prof, offsets, t_endo, below, dark_level, band) -> NDArray[np.bool_]:
    """Which curve points to keep: every one below the basal ring, and from there up each wall
    while the band of ``band`` px a pixel outside the endocardium stays darker than ``dark_level``
    (two brighter points in a row end the wall: the mitral or aortic annulus, beyond which the
    atrial or aortic wall is too thin to fill the band)."""
    in_band = (offsets[None] > t_endo[:, None] + 1.0) & (offsets[None] <= t_endo[:, None] + 1.0 + band)
    n = in_band.sum(axis=1)
    dark = (n > 0) & ((prof * in_band).sum(axis=1) < dark_level * n)
    keep = below.copy()
    idx = np.nonzero(below)[0]
    if idx.size == 0:
        return keep
    for start, step in ((idx[0] - 1, -1), (idx[-1] + 1, 1)):
        bright_run, i = 0, start
        while 0 <= i < len(keep):
            bright_run = 0 if dark[i] else bright_run + 1
            if bright_run >= 2:
                keep[i - step] = False  # the first bright point of the pair was kept: drop it
                break
            keep[i] = True
            i += step
    return keep


def _sample(image, pts) -> NDArray[np.float64]:
    return ndimage.map_coordinates(image, [pts[:, 0], pts[:, 1]], order=1, mode="nearest")


def _open_boundary(polygon, origin, normal, *, cut_px: float, spacing: float = 0.5):
    """The part of a closed convex polygon off the cut line, as one open curve (or None)."""
    ring = resample_closed(polygon, spacing)
    off = (ring - origin) @ normal > cut_px
    if off.all() or not off.any():
        return None
    start = int(np.nonzero(~off[:-1] & off[1:])[0][0] + 1) if (~off[:-1] & off[1:]).any() else 0
    ring, off = np.roll(ring, -start, axis=0), np.roll(off, -start)
    n = int(np.argmin(off))  # the first point back on the cut
    return ring[:n] if n >= 4 else None


def _normals(curve: NDArray[np.float64], inside: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normals of an open curve, pointing away from the point ``inside``."""
    t = np.gradient(ndimage.gaussian_filter1d(curve, 2.0, axis=0, mode="nearest"), axis=0)
    n = np.stack([t[:, 1], -t[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    flip = np.sum((curve - inside) * n, axis=1) < 0
    return np.where(flip[:, None], -n, n)


def _disagreement(curve, pairs) -> float:
    """Largest distance (px) of the crossings from an open curve."""
    return float(point_to_polyline(np.vstack(pairs), curve, closed=False).max())


def segment_lax_frame(
    image: NDArray[np.float32], crossings: Crossings, *, px_mm: float, opts
) -> tuple[dict[str, NDArray[np.float64]], str]:
    """Contours of one long-axis frame guided by the short-axis crossings.

    Returns ``(contours, note)``: kind -> (n, 2) pixel (row, col) open curves
    (``lv_endocardium``, ``lv_epicardium``, ``lv_epicardium_free``, ``rv_endocardium``,
    ``rv_freewall``, ``rv_septum``), and why a part is missing ('' when none is).
    """
    lv = [(a, b) for a, b in zip(crossings.lv_endo, crossings.lv_epi) if a is not None and b is not None]
    if len(lv) < 2:
        return {}, "fewer than two short-axis LV rings cross this view"
    sm = cv2.GaussianBlur(image, (0, 0), opts.smoothing_px) if opts.smoothing_px > 0 else image
    endo_pairs = [a for a, _ in lv]
    mids, p0, normal = _rings_axis(endo_pairs)
    # blood at the rings' midpoints, myocardium half-way through each crossed wall
    blood = float(np.median(_sample(sm, mids)))
    walls, thickness = [], []
    for a, b in lv:
        for p in a:
            q = b[np.argmin(np.linalg.norm(b - p, axis=1))]
            walls.append(0.5 * (p + q))
            thickness.append(float(np.linalg.norm(q - p)))
    walls = np.array(walls)
    myo = float(np.median(_sample(sm, walls)))
    if blood - myo < 0.1 * max(abs(blood), 1e-6):
        return {}, "no blood-to-myocardium contrast at the short-axis crossings"
    thr = myo + opts.blood_level * (blood - myo)
    epi_pts = np.vstack([b for _, b in lv])
    reach_b = opts.lax_base_reach_mm / px_mm
    above = _basal_strip(sm.shape, endo_pairs, normal, reach_b) if reach_b > 0 else None
    pool = _seeded_region(sm > thr, p0, normal, epi_pts, lv[-1][1], mids,
                          opts.lax_apex_reach_mm / px_mm, also=above)
    if pool is None:
        return {}, "no LV blood at the short-axis rings' centres"
    ys, xs = np.nonzero(pool)
    cavity = np.vstack([np.stack([ys, xs], axis=1).astype(float), *endo_pairs])
    hull = cv2.convexHull(cavity[:, ::-1].astype(np.float32)).reshape(-1, 2)[:, ::-1].astype(float)
    hull_curve = _open_boundary(hull, p0 - (reach_b if above is not None else 0.0) * normal, normal, cut_px=1.0)
    if hull_curve is None:
        return {}, "the LV cavity does not reach beyond the basal short-axis ring"
    # along the hull's outward normals: the wall's outer edge, then its compact inner edge
    centre = mids.mean(axis=0)
    nrm = _normals(hull_curve, centre)
    mn, mx = opts.min_wall_mm / px_mm, opts.max_wall_mm / px_mm
    offsets = np.arange(-4.0, mx + 2.0, 0.5)
    rr = hull_curve[:, 0:1] + offsets[None] * nrm[:, 0:1]
    cc = hull_curve[:, 1:2] + offsets[None] * nrm[:, 1:2]
    prof = ndimage.map_coordinates(sm, [rr.ravel(), cc.ravel()], order=1, mode="nearest").reshape(rr.shape)
    prof = prof.astype(np.float32)
    zero = np.zeros(len(hull_curve))
    expected = np.full(len(hull_curve), np.clip(float(np.median(thickness)), mn, mx))
    kw = dict(blood=blood, myo=myo, threshold=thr, min_thickness=mn, max_thickness=mx,
              prior_weight=opts.epi_prior_weight, smooth_weight=opts.epi_smoothness,
              falling_edge_weight=opts.falling_edge_weight, passed_edge_weight=opts.passed_edge_weight, closed=False)
    t_epi, _ = epicardium_dp(prof, offsets, zero, expected, prior_scale=2 * opts.epi_prior_px, **kw)
    # the median width: these normals start only 4 px inside the hull curve, so the rays
    # where the blood reaches close to it are cut short and their widths come out narrow
    t_endo, myo, _ = endo_from_epi(prof, offsets, t_epi, zero, blood, myo, False, mn, opts, None, closed=False,
                                   width_quantile=0.5)
    kw["myo"] = myo
    expected = t_endo + ndimage.gaussian_filter1d(t_epi - t_endo, 6.0, mode="nearest")
    t_epi, _ = epicardium_dp(prof, offsets, t_endo, expected, prior_scale=2 * opts.epi_prior_px, **kw)
    t_epi = refine_rising_edge(prof, offsets, t_epi, level=opts.epi_level, min_rise=0.25 * (blood - myo),
                               window=opts.epi_refine_px)
    t_epi = ndimage.gaussian_filter1d(np.maximum(t_epi, t_endo + mn), opts.angular_smoothing, mode="nearest")
    if above is not None:
        # above the basal ring the walls go on to the valves' annulus, where the dark myocardium ends
        keep = _to_annulus(prof, offsets, t_endo, (hull_curve - p0) @ normal >= 0, myo + 0.25 * (blood - myo), mn)
        hull_curve, nrm, t_endo, t_epi = hull_curve[keep], nrm[keep], t_endo[keep], t_epi[keep]
    endo = hull_curve + t_endo[:, None] * nrm
    epi = hull_curve + t_epi[:, None] * nrm
    off = _disagreement(endo, endo_pairs) * px_mm
    if off > opts.lax_agreement_mm:
        return {}, f"the long-axis LV cavity lies {off:.1f} mm from the short-axis rings"
    out = {"lv_endocardium": endo}
    off = _disagreement(epi, [b for _, b in lv]) * px_mm
    if off > opts.lax_agreement_mm:
        return out, f"the long-axis LV epicardium lies {off:.1f} mm from the short-axis rings"
    out["lv_epicardium"] = epi
    out["lv_epicardium_free"] = epi
    note = ""
    rv = [p for p in crossings.rv_endo if p is not None]
    if len(rv) >= 2:
        parts, note = _rv(sm, rv, epi, endo, myo, px_mm, opts)
        out.update(parts)
        if "rv_septum" in parts:
            near = point_to_polyline(epi, parts["rv_septum"], closed=False) < opts.septum_contact_mm / px_mm
            free = _longest_run(~near)
            out["lv_epicardium_free"] = epi[free] if free is not None else epi
    return out, note


def _longest_run(flags: NDArray[np.bool_]) -> slice | None:
    run = longest_run(flags)
    return run if run is not None and run.stop - run.start >= 4 else None


def _rv(sm, pairs, epi, endo, myo, px_mm, opts):
    """RV septum and free wall of one long-axis frame from its RV crossings (pixel curves)."""
    mids, q0, normal = _rings_axis(pairs)
    # the RV's apical part is trabeculated and greyer: its blood level is that of its clear part
    blood = float(np.percentile(_sample(sm, mids), 75))
    if blood - myo < 0.1 * max(abs(blood), 1e-6):
        return {}, "no RV blood-to-wall contrast at the short-axis crossings"
    thr = myo + opts.rv_level * (blood - myo)
    lv_wall = np.zeros(sm.shape, np.uint8)
    cv2.fillPoly(lv_wall, [np.round(np.vstack([epi, endo[::-1]])[:, ::-1]).astype(np.int32)], 1)
    cv2.fillPoly(lv_wall, [np.round(endo[:, ::-1]).astype(np.int32)], 1)
    pool = _seeded_region((sm > thr) & ~lv_wall.astype(bool), q0, normal, np.vstack(pairs), pairs[-1], mids,
                          opts.lax_apex_reach_mm / px_mm)
    if pool is None:
        return {}, "no RV blood at the short-axis RV rings' centres"
    # the cavity reaches the crossings (its trabeculated apex included): the hull of both, off the LV
    ys, xs = np.nonzero(pool)
    pool = _hull_mask(sm.shape, np.vstack([np.stack([ys, xs], axis=1).astype(float), *pairs]))
    pool &= _half_plane(sm.shape, q0, normal).astype(np.uint8)
    pool[lv_wall.astype(bool)] = 0
    outline = mask_outline(pool)
    if outline is None or len(outline) < 8:
        return {}, "no RV cavity beyond the basal short-axis RV ring"
    outline = ndimage.gaussian_filter1d(outline, opts.rv_contour_smoothing_px, axis=0, mode="wrap")
    curve = _open_boundary(outline, q0, normal, cut_px=1.0)
    if curve is None:
        return {}, "no RV cavity beyond the basal short-axis RV ring"
    off = _disagreement(curve, pairs) * px_mm
    if off > opts.lax_rv_agreement_mm:
        return {}, f"the long-axis RV lies {off:.1f} mm from the short-axis RV rings"
    parts = {"rv_endocardium": curve}
    near = point_to_polyline(curve, epi, closed=False) < (opts.septum_contact_mm + 1.0) / px_mm
    sept = _longest_run(near)
    if sept is None:
        parts["rv_freewall"] = curve
        return parts, ""
    parts["rv_septum"] = curve[sept]
    # the free wall: the rest, one piece on either side of the septum (a record may have a gap)
    free = np.concatenate([curve[: sept.start], curve[sept.stop :]])
    if len(free) >= 4:
        parts["rv_freewall"] = free
    return parts, ""
