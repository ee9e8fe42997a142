"""RV blood pool and endocardium (free wall + septum) in one frame.

The RV cavity is the bright region outside the LV epicardium that touches
its septal side. Its outline splits into the part along the LV (the septum,
taken from the LV epicardium so that both contours agree) and the rest (the
free wall); the two junctions are the RV insertion points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from heartsteer.imaging.segment.masks import fill_polygon
from heartsteer.imaging.segment.polar import polar_sample, polar_to_points


@dataclass
class RvFrame:
    """The RV in one frame (pixel (row, col) coordinates)."""

    mask: NDArray[np.uint8]  # (rows, cols) RV cavity
    freewall: NDArray[np.float64]  # (n, 2) open, from insertion A to insertion B
    septum: NDArray[np.float64]  # (m, 2) open, from B back to A: the septum's RV side
    inserts: NDArray[np.float64]  # (2, 2) A then B
    free_arc: NDArray[np.int64]  # LV ray indices of the epicardium off the septum, from A to B
    centroid: NDArray[np.float64]  # (2,)
    septal_rays: NDArray[np.bool_] | None = None  # (A,) LV rays that meet the septum


def _disk(r: int) -> NDArray[np.uint8]:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def segment_rv_frame(
    image: NDArray[np.float32],
    lv_centre: NDArray[np.float64],
    lv_epi: NDArray[np.float64],
    angles: NDArray[np.float64],
    *,
    blood: float,
    myo: float,
    px_mm: float,
    prior: NDArray[np.uint8] | None,
    direction: NDArray[np.float64] | None,
    opts,
) -> NDArray[np.uint8] | None:
    """Find the RV cavity next to the LV: its mask (rows, cols), or None when there is none.

    Parameters
    ----------
    image : ndarray (rows, cols)
        Smoothed, normalized frame.
    lv_centre : (2,), lv_epi : (A,)
        The LV epicardium as radii about its centre, px.
    blood, myo : float
        Blood and myocardium intensity levels; the cavity is what is brighter
        than ``myo + opts.rv_level (blood - myo)``.
    prior : ndarray (rows, cols) or None
        A reference frame's RV cavity (end-diastole, the largest): the cavity stays inside it.
    direction : (2,) or None
        Expected unit direction from the LV centre to the RV (row, col), a soft prior.
    """
    shape = image.shape
    threshold = myo + opts.rv_level * (blood - myo)
    epi_pts = polar_to_points(lv_centre, angles, lv_epi)
    lv_mask = fill_polygon(shape, epi_pts)
    grown = cv2.dilate(lv_mask, _disk(1))
    bright = ((image > threshold) & (grown == 0)).astype(np.uint8)
    rr, cc = np.ogrid[0 : shape[0], 0 : shape[1]]
    reach = float(lv_epi.max()) + opts.max_rv_extent_mm / px_mm
    bright &= (((rr - lv_centre[0]) ** 2 + (cc - lv_centre[1]) ** 2) < reach**2).astype(np.uint8)
    if prior is not None:
        bright &= cv2.dilate(prior, _disk(max(1, int(round(opts.track_px)))))
    raw = bright
    # opening cuts thin bridges to other bright structures before choosing
    bright = cv2.morphologyEx(bright, cv2.MORPH_OPEN, _disk(1))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=4)
    if n <= 1:
        return None
    contact_px = max(2, int(round(opts.septum_contact_mm / px_mm)))
    # an RV meets the septum; our epicardium may lie a little inside the septum's RV side
    reach_px = max(contact_px + 1, int(round(opts.rv_gap_mm / px_mm)))
    band = (cv2.dilate(lv_mask, _disk(reach_px)) > 0) & (grown == 0)
    contact = np.bincount(lab[band], minlength=n)
    contact[0] = 0
    area = stats[:, cv2.CC_STAT_AREA].astype(float)
    min_area = opts.min_rv_area_mm2 / px_mm**2
    score = np.zeros(n)
    if prior is not None:
        prior_core = cv2.erode(prior, _disk(2))
        if not prior_core.any():
            prior_core = prior
    peak_level = myo + opts.rv_min_peak * (blood - myo)
    for k in range(1, n):
        # inside the end-diastolic envelope a touch is enough; at end-diastole ask for real contact
        if contact[k] < (1 if prior is not None else opts.min_septum_contact_px) or area[k] < min_area:
            continue
        if float(np.percentile(image[lab == k], 90)) < peak_level:
            continue
        if prior is not None:
            # it must hold some of the end-diastolic cavity's core, not just graze its rim
            held = prior_core[lab == k]
            score[k] = float((held > 0).sum()) + 1e-3 * contact[k] if held.any() else 0.0
            continue
        s = contact[k] * area[k] ** 0.25  # the region lying along the septum
        if direction is not None:
            ys, xs = np.nonzero(band & (lab == k))
            d = np.array([ys.mean(), xs.mean()]) - lv_centre
            cos = float(d @ direction) / (np.linalg.norm(d) + 1e-9)
            s *= max(0.05, 0.5 * (1 + cos)) ** 2
        score[k] = s
    k = int(np.argmax(score))
    if score[k] <= 0:
        return None
    cand = lab == k
    # the cavity proper: halfway between the walls and this cavity's own blood, so that a
    # thin free wall whose dip is shallow does not let the cavity run into the fat beyond
    blood_rv = float(np.percentile(image[cand], 90))
    thr2 = max(threshold, myo + 0.5 * (blood_rv - myo))
    raw2 = (raw > 0) & (image > thr2)
    n3, lab3 = cv2.connectedComponents(raw2.astype(np.uint8), connectivity=4)
    hits = np.bincount(lab3[cand & raw2], minlength=n3)
    hits[0] = 0
    if hits.max() == 0:
        return None
    mask = (lab3 == int(np.argmax(hits))).astype(np.uint8)
    # opening-free growth is kept near the chosen candidate only (its thin tips at the insertions)
    mask &= cv2.dilate(cand.astype(np.uint8), _disk(2))
    # along the septum keep the candidate as found: trabeculae and the septal band there
    # are cavity, and the cavity must meet the septum
    near = (cv2.dilate(lv_mask, _disk(contact_px + 1)) > 0) & (grown == 0)
    mask |= (cand & near).astype(np.uint8)
    mask = _fill_septal_gap(mask, image, lv_centre, lv_epi, angles, myo + opts.rv_gap_level * (blood - myo),
                            opts.rv_gap_mm / px_mm)
    close = max(1, int(round(opts.rv_closing_mm / px_mm)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _disk(close))
    mask = ndimage.binary_fill_holes(mask).astype(np.uint8)
    mask[grown > 0] = 0
    n2, lab2 = cv2.connectedComponents(mask, connectivity=4)
    if n2 > 2:  # closing may have joined bits across the LV edge: keep the largest
        sizes = np.bincount(lab2.ravel())
        sizes[0] = 0
        mask = (lab2 == int(np.argmax(sizes))).astype(np.uint8)
    if mask.sum() < min_area:
        return None
    return mask


def split_outline(
    mask, lv_centre, lv_epi, angles, epi_pts, reach_px, opts, *, image=None, level: float | None = None
) -> RvFrame | None:
    """Split the outline of an RV cavity mask into free wall and septum.

    The outline is traced along the mask's edge (boundary pixels pushed out
    half a pixel; with ``image`` and ``level`` moved along the normals onto
    the crossing of ``level``, the blood-to-wall edge) and smoothed. Outline
    points within ``reach_px`` of the LV epicardium (``epi_pts``, also radii
    ``lv_epi`` about ``lv_centre``) whose outward normal points toward the LV
    face the septum: the longest such run is the septum (the septum's RV
    side), the rest the free wall; their junctions are the insertion points.
    """
    cnts, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cnts:
        return None
    cnt = max(cnts, key=len).reshape(-1, 2)[:, ::-1].astype(float)  # (row, col)
    if len(cnt) < 6:
        return None
    cnt, normals = _push_out(cnt, mask, 0.5)
    if image is not None and level is not None:
        cnt = _refine_along_normals(image, cnt, normals, level, window=2.0)
    cnt = _smooth_closed(cnt, opts.rv_contour_smoothing_px)
    d_epi = np.abs(_polygon_distance(cnt, epi_pts))
    # septal points face the LV (outward normal toward its centre) and lie near its epicardium;
    # a thin crescent's free wall is near too, but faces away
    to_lv = lv_centre - cnt
    to_lv /= np.maximum(np.linalg.norm(to_lv, axis=1, keepdims=True), 1e-9)
    facing = (normals * to_lv).sum(axis=1) > 0.25
    near = (d_epi <= reach_px + 0.75) & facing
    near = ndimage.median_filter(near.astype(np.uint8), size=5, mode="wrap").astype(bool)
    if near.all() or not near.any():
        return None
    start = int(np.argmax(~near))  # a free-wall point to start from
    roll = np.roll(near, -start)
    best_len, best_i, i = 0, 0, 0
    while i < len(roll):
        if roll[i]:
            j = i
            while j < len(roll) and roll[j]:
                j += 1
            if j - i > best_len:
                best_len, best_i = j - i, i
            i = j
        else:
            i += 1
    if best_len < 2:
        return None
    cnt_r = np.roll(cnt, -start, axis=0)
    septum = cnt_r[best_i : best_i + best_len]  # in outline order: from beside B to beside A
    free = np.concatenate([cnt_r[best_i + best_len :], cnt_r[:best_i]])  # from A to B
    if len(free) < 3:
        return None
    a_pt, b_pt = free[0], free[-1]
    septum = np.vstack([b_pt, septum, a_pt])
    # the LV epicardium off the septum: rays outside the septum's angular extent about the LV
    n_a = len(angles)
    step = 2 * np.pi / n_a
    ts = np.mod(np.arctan2(septum[:, 0] - lv_centre[0], septum[:, 1] - lv_centre[1]), 2 * np.pi)
    covered = np.zeros(n_a, bool)
    idx = np.round(ts / step).astype(int) % n_a
    # mark every ray between consecutive septum points (the short way round)
    for i0, i1 in zip(idx[:-1], idx[1:]):
        d = (i1 - i0) % n_a
        if d <= n_a // 2:
            covered[[(i0 + k) % n_a for k in range(d + 1)]] = True
        else:
            covered[[(i1 + k) % n_a for k in range(n_a - d + 1)]] = True
    if covered.all() or not covered.any():
        return None
    # free arc: from the ray of A to the ray of B through uncovered rays
    ia, ib = idx[-1], idx[0]
    fwd = [(ia + k) % n_a for k in range((ib - ia) % n_a + 1)]
    bwd = [(ia - k) % n_a for k in range((ia - ib) % n_a + 1)]
    free_arc = fwd if covered[fwd].mean() <= covered[bwd].mean() else bwd
    centroid = np.array(np.nonzero(mask), float).mean(axis=1)
    return RvFrame(mask, free, septum, np.stack([a_pt, b_pt]), np.asarray(free_arc, np.int64), centroid,
                   septal_rays=covered)


def _smooth_closed(points, sigma):
    if sigma <= 0 or len(points) < 8:
        return points
    return ndimage.gaussian_filter1d(points, sigma, axis=0, mode="wrap")


def _fill_septal_gap(mask, image, lv_centre, lv_epi, angles, level, max_gap):
    """Extend the cavity radially down to the LV epicardium across a grey gap.

    Along the septum the RV holds trabeculae and the septal band: a band
    between the LV epicardium and the bright blood that is not as dark as
    myocardium (brighter than ``level``) belongs to the cavity.
    """
    radii = np.arange(0.0, float(lv_epi.max()) + max_gap + 2.0, 0.5)
    m = polar_sample(mask.astype(np.float32), lv_centre, angles, radii, order=0)
    p = polar_sample(image, lv_centre, angles, radii)
    out = mask.copy()
    rows, cols = mask.shape
    for a in range(len(angles)):
        k0 = int(np.searchsorted(radii, lv_epi[a] + 0.5))
        k1 = int(np.searchsorted(radii, lv_epi[a] + max_gap))
        hit = np.nonzero(m[a, k0 : k1 + 1] > 0.5)[0]
        if hit.size == 0 or hit[0] == 0:
            continue
        seg = p[a, k0 : k0 + hit[0]]
        if float(np.median(seg)) <= level:
            continue
        r = radii[k0 : k0 + hit[0]]
        rr = np.round(lv_centre[0] + np.sin(angles[a]) * r).astype(int)
        cc = np.round(lv_centre[1] + np.cos(angles[a]) * r).astype(int)
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        out[rr[ok], cc[ok]] = 1
    return out


def _polygon_distance(points, poly):
    """Unsigned distance from points (n, 2) to a closed polygon (m, 2)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    l2 = np.maximum((ab**2).sum(1), 1e-12)
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / l2, 0, 1)
    c = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - c) ** 2).sum(-1)).min(1)


def _push_out(points, mask, dist):
    """Move outline points ``dist`` px outward along the mask's outward normal (from its smoothed gradient)."""
    m = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 1.0)
    gr = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    gc = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    r = np.clip(np.round(points[:, 0]).astype(int), 0, mask.shape[0] - 1)
    c = np.clip(np.round(points[:, 1]).astype(int), 0, mask.shape[1] - 1)
    g = np.stack([gr[r, c], gc[r, c]], 1).astype(float)
    n = np.linalg.norm(g, axis=1, keepdims=True)
    normals = -g / np.maximum(n, 1e-9)
    return points + dist * normals, normals


def _refine_along_normals(image, points, normals, level, *, window: float, step: float = 0.25):
    """Move each point along its outward normal to the nearest bright-to-dark crossing of ``level``."""
    s = np.arange(-window, window + step / 2, step)
    rr = points[:, 0:1] + s[None, :] * normals[:, 0:1]
    cc = points[:, 1:2] + s[None, :] * normals[:, 1:2]
    prof = ndimage.map_coordinates(image, [rr.ravel(), cc.ravel()], order=1, mode="nearest").reshape(rr.shape)
    above = prof >= level
    fall = above[:, :-1] & ~above[:, 1:]
    out = points.copy()
    mid = len(s) // 2
    for i in range(len(points)):
        ks = np.nonzero(fall[i])[0]
        if ks.size == 0:
            continue
        k = int(ks[np.argmin(np.abs(ks + 0.5 - mid))])
        p0, p1 = prof[i, k], prof[i, k + 1]
        t = s[k] + step * float(np.clip((p0 - level) / max(p0 - p1, 1e-9), 0, 1))
        out[i] = points[i] + t * normals[i]
    return out
