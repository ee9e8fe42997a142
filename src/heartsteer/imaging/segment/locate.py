"""Find the heart and the LV long axis in a short-axis cine stack.

The beating ventricles are what changes over the cardiac cycle: the first
temporal harmonic ``|FFT_t(I)[1]|`` of a cine is large at the moving
blood/myocardium borders and small in static tissue. The LV blood pool is a
bright, round blob inside that moving region; across the stack the LV centres
lie near a straight line (the long axis), which a RANSAC fit finds even when
the basal or apical slices give a wrong or no blob. A dilated RV can be rounder
and brighter than the LV: with the anatomical RV direction, a blob that has a
comparable one beside it on its LV side ranks below it (:func:`rv_side_factor`),
and the line's blobs must lie on one run of consecutive slices.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from heartsteer.imaging.stack import Slice, SliceStack


@dataclass(frozen=True)
class Candidate:
    """A bright round blob that may be the LV blood pool (pixel coordinates of its slice)."""

    centre: NDArray[np.float64]  # (row, col)
    radius: float  # equivalent-disc radius, px
    score: float


@dataclass(frozen=True)
class LongAxis:
    """LV centres per slice on a fitted line, and where the heart is.

    Attributes
    ----------
    centres : list of ndarray (2,)
        LV centre estimate (row, col) per slice, in stack order.
    radii : list of float
        Blood-pool radius estimate per slice, px (0 when no blob was found on the line).
    found : list of bool
        Whether a blob near the line was found in that slice (else the line point is used).
    heart_centre : list of ndarray (2,)
        Centre of the moving region per slice, (row, col).
    """

    centres: list[NDArray[np.float64]]
    radii: list[float]
    found: list[bool]
    heart_centre: list[NDArray[np.float64]]


def first_harmonic(images: NDArray[np.floating]) -> NDArray[np.float32]:
    """Magnitude of the first temporal Fourier harmonic of a cine, shape (rows, cols)."""
    f = images.shape[0]
    if f < 3:
        return np.std(images, axis=0).astype(np.float32)
    t = np.arange(f) * (2 * np.pi / f)
    re = np.tensordot(np.cos(t), images, axes=1)
    im = np.tensordot(np.sin(t), images, axes=1)
    return (np.hypot(re, im) * (2.0 / f)).astype(np.float32)


def robust_scale(images: NDArray[np.floating]) -> float:
    """A bright-tissue intensity level (99th percentile), for normalizing a slice."""
    v = float(np.percentile(images[:: max(1, images.shape[0] // 5)], 99.0))
    return v if v > 0 else 1.0


def slice_to_slice(sl: Slice, ref: Slice, rc: NDArray[np.float64]) -> NDArray[np.float64]:
    """Map pixel (row, col) of ``sl`` to pixel coordinates of ``ref`` (projection on its plane)."""
    return ref.patient_to_pixel(sl.pixel_to_patient(rc))


def _candidates(
    image: NDArray[np.float32],
    harmonic: NDArray[np.float32],
    heart_rc: NDArray[np.float64],
    *,
    px_mm: float,
    roi_mm: float,
    min_radius_mm: float,
    max_radius_mm: float,
) -> list[Candidate]:
    rows, cols = image.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    dist = np.hypot(rr - heart_rc[0], cc - heart_rc[1]) * px_mm
    roi = dist < roi_mm
    if roi.sum() < 50:
        return []
    sm = cv2.GaussianBlur(image, (0, 0), 1.0)
    vals = sm[roi]
    thr = _otsu(vals)
    mask = ((sm > thr) & roi).astype(np.uint8)
    k = max(1, int(round(1.5 / px_mm)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1)))
    n, lab, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=4)
    hmean = float(harmonic[roi].mean()) + 1e-9
    out: list[Candidate] = []
    amin = np.pi * (min_radius_mm / px_mm) ** 2
    amax = np.pi * (max_radius_mm / px_mm) ** 2
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA]
        if area < amin or area > amax:
            continue
        x0, y0, w, h = stats[i, :4]
        sub = (lab[max(0, y0 - 4) : y0 + h + 4, max(0, x0 - 4) : x0 + w + 4] == i).astype(np.uint8)
        sub = ndimage.binary_fill_holes(sub).astype(np.uint8)
        cnts, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        if not cnts:
            continue
        cnt = max(cnts, key=cv2.contourArea)
        a = cv2.contourArea(cnt)
        hull = cv2.convexHull(cnt)
        ha = cv2.contourArea(hull)
        per = cv2.arcLength(hull, True)
        if a <= 0 or per <= 0:
            continue
        circ = 4 * np.pi * ha / per**2
        solidity = a / max(ha, 1e-9)
        c_rc = np.array([cents[i][1], cents[i][0]])
        band = cv2.dilate(sub, np.ones((7, 7), np.uint8)) - cv2.erode(sub, np.ones((5, 5), np.uint8))
        hb = harmonic[max(0, y0 - 4) : y0 + h + 4, max(0, x0 - 4) : x0 + w + 4][band > 0]
        motion = float(hb.mean()) / hmean if hb.size else 0.0
        d = float(np.hypot(*(c_rc - heart_rc))) * px_mm
        score = circ**2 * solidity * motion * np.exp(-0.5 * (d / (0.5 * roi_mm)) ** 2)
        out.append(Candidate(c_rc, float(np.sqrt(a / np.pi)), float(score)))
    out.sort(key=lambda c: -c.score)
    return out[:4]


def in_plane_direction(sl: Slice, direction_lps) -> NDArray[np.float64] | None:
    """Unit (row, col) direction of a patient direction in a slice's plane; None when nearly normal to it."""
    d = np.asarray(direction_lps, float)
    d = d / np.linalg.norm(d)
    v = np.array([d @ sl.col_direction, d @ sl.row_direction])
    n = float(np.linalg.norm(v))
    return v / n if n > 0.2 else None


def rv_side_factor(cand: Candidate, others: list[Candidate], direction: NDArray[np.float64], px_mm: float) -> float:
    """How much ``cand`` looks like the LV rather than the RV of a neighbouring blob, in [0.1, 10].

    The RV lies beside the LV, across the septum, in the anatomical RV direction. A
    dilated RV is often rounder and brighter than the LV, so shape alone picks it; but
    it has the LV on its far side from that direction, and the LV has it on its near
    side. Each other blob that touches ``cand`` across about one wall counts by how
    squarely it lies toward (raising the factor) or away from (lowering it) the RV
    direction, how closely it touches, and how wide it is: fully from 0.6 to 2.5
    times the width of ``cand`` (a dilated RV's crescent may be twice as wide as
    the LV), not at all below 0.3 (vessels beside the LV) or above 4 (``cand`` is
    then a vessel or a papillary muscle's gap beside a ventricle); all smooth.
    """
    vote = 0.0
    for o in others:
        if o is cand:
            continue
        d = o.centre - cand.centre
        dist = float(np.linalg.norm(d))
        if dist <= 0:
            continue
        ratio = o.radius / cand.radius
        size = float(np.clip((ratio - 0.3) / 0.3, 0.0, 1.0) * np.clip((4.0 - ratio) / 1.5, 0.0, 1.0))
        gap_mm = (dist - cand.radius - o.radius) * px_mm
        touch = float(np.clip((30.0 - gap_mm) / 20.0, 0.0, 1.0))  # 1 within 10 mm, 0 beyond 30 mm
        vote += size * touch * float(d @ direction) / dist
    return float(np.clip(np.exp(2.5 * vote), 0.1, 10.0))


def _weigh_by_side(cands: list[Candidate], sl: Slice, rv_direction_lps) -> list[Candidate]:
    direction = in_plane_direction(sl, rv_direction_lps)
    if direction is None or len(cands) < 2:
        return cands
    px = float(np.mean(sl.pixel_spacing))
    # scaled so that the slice's best blob keeps the slice's best score: the weight ranks
    # the blobs of a slice, and does not make some slices outweigh others in the axis fit
    w = [c.score * rv_side_factor(c, cands, direction, px) for c in cands]
    scale = max(c.score for c in cands) / max(max(w), 1e-12)
    out = [Candidate(c.centre, c.radius, wc * scale) for c, wc in zip(cands, w)]
    out.sort(key=lambda c: -c.score)
    return out


def _contiguous(chosen: dict, max_gap: int = 1) -> dict:
    """The heaviest run of ``chosen`` (slice index to (weight, blob)) with at most ``max_gap``
    slices missing at a time: the LV blood pool spans consecutive slices, so blobs that a
    line meets at the base and beyond the apex but not between are not one ventricle."""
    idx = sorted(chosen)
    runs, run = [], []
    for i in idx:
        if run and i - run[-1] > max_gap + 1:
            runs.append(run)
            run = []
        run.append(i)
    if run:
        runs.append(run)
    if len(runs) <= 1:
        return chosen
    best = max(runs, key=lambda r: (sum(chosen[i][0] for i in r), -r[0]))
    return {i: chosen[i] for i in best}


def _otsu(values: NDArray[np.floating]) -> float:
    v = np.asarray(values, float)
    lo, hi = np.percentile(v, [1, 99.5])
    if hi <= lo:
        return float(hi)
    hist, edges = np.histogram(np.clip(v, lo, hi), bins=128, range=(lo, hi))
    p = hist / hist.sum()
    mids = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(p)
    m0 = np.cumsum(p * mids)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sb = (mt * w0 - m0) ** 2 / (w0 * (1 - w0))
    sb[~np.isfinite(sb)] = 0
    return float(mids[int(np.argmax(sb))])


def locate_long_axis(
    stack: SliceStack,
    normalized: list[NDArray[np.float32]],
    *,
    ed_frame: int,
    roi_mm: float,
    min_radius_mm: float,
    max_radius_mm: float,
    line_tolerance_mm: float,
    rv_direction_lps: tuple[float, float, float] | None = None,
) -> LongAxis:
    """Estimate the LV centre in every slice of ``stack``.

    Parameters
    ----------
    stack : SliceStack
    normalized : list of ndarray (F, rows, cols)
        The slices' images divided by :func:`robust_scale`.
    ed_frame : int
        Frame searched for the blood pools.
    roi_mm : float
        Radius of the region around the moving centre searched for the LV.
    min_radius_mm, max_radius_mm : float
        Plausible LV blood-pool radii.
    line_tolerance_mm : float
        Distance from the fitted long axis within which a blob counts as the LV.
    rv_direction_lps : tuple of 3 floats or None
        Expected LV-to-RV direction (patient coordinates); a blob with a comparable one
        beside it on its LV side is taken for the RV (:func:`rv_side_factor`). None: no prior.
    """
    ref = stack.slices[len(stack) // 2]
    px_ref = float(np.mean(ref.pixel_spacing))
    # Moving region, summed over the stack on the grid of the middle slice.
    harmonics = [first_harmonic(im) for im in normalized]
    acc = np.zeros(ref.shape, np.float64)
    for sl, h in zip(stack.slices, harmonics):
        hb = cv2.GaussianBlur(h, (0, 0), 4.0 / float(np.mean(sl.pixel_spacing)))
        hb = hb / (float(hb.max()) + 1e-9)
        if sl.shape == ref.shape and np.allclose(slice_to_slice(sl, ref, np.zeros(2)), 0, atol=0.5):
            acc += hb
        else:
            rr, cc = np.mgrid[0 : ref.shape[0], 0 : ref.shape[1]]
            src = sl.patient_to_pixel(ref.pixel_to_patient(np.stack([rr, cc], -1).astype(float)))
            acc += ndimage.map_coordinates(hb, [src[..., 0], src[..., 1]], order=1, mode="constant")
    big = ndimage.gaussian_filter(acc, 15.0 / px_ref)
    heart_ref = np.array(np.unravel_index(int(np.argmax(big)), big.shape), float)

    cands: list[list[Candidate]] = []
    heart_rc: list[NDArray[np.float64]] = []
    for sl, im, h in zip(stack.slices, normalized, harmonics):
        hc = sl.patient_to_pixel(ref.pixel_to_patient(heart_ref))
        heart_rc.append(hc)
        cands.append(
            _candidates(
                im[ed_frame], h, hc,
                px_mm=float(np.mean(sl.pixel_spacing)), roi_mm=roi_mm,
                min_radius_mm=min_radius_mm, max_radius_mm=max_radius_mm,
            )
        )
    if rv_direction_lps is not None:
        cands = [_weigh_by_side(cs, sl, rv_direction_lps) for cs, sl in zip(cands, stack.slices)]
    # Candidate centres in patient mm; RANSAC a line through one blob per slice.
    pts = [(i, c, stack.slices[i].pixel_to_patient(c.centre)) for i, cs in enumerate(cands) for c in cs]
    best = None
    for a in range(len(pts)):
        for b in range(a + 1, len(pts)):
            ia, ca, pa = pts[a]
            ib, cb, pb = pts[b]
            if ia == ib:
                continue
            d = pb - pa
            d /= np.linalg.norm(d) + 1e-12
            total, chosen = 0.0, {}
            for i, c, p in pts:
                off = p - pa
                dist = np.linalg.norm(off - (off @ d) * d)
                if dist < line_tolerance_mm:
                    w = c.score * (1 - dist / line_tolerance_mm)
                    if w > chosen.get(i, (0.0, None))[0]:
                        chosen[i] = (w, c)
            chosen = _contiguous(chosen)
            total = sum(w for w, _ in chosen.values())
            if best is None or total > best[0]:
                best = (total, chosen)
    if best is None:  # fewer than two slices with a blob: trust the best blobs, else the moving centre
        chosen = {i: (c.score, c) for i, cs in enumerate(cands) for c in cs[:1]}
    else:
        chosen = best[1]
    # Least-squares line through the chosen blobs (weighted), or a normal line through one point.
    if len(chosen) >= 2:
        idx = sorted(chosen)
        P = np.array([stack.slices[i].pixel_to_patient(chosen[i][1].centre) for i in idx])
        w = np.array([chosen[i][0] for i in idx]) + 1e-6
        m = (w[:, None] * P).sum(0) / w.sum()
        u, s, vt = np.linalg.svd((P - m) * np.sqrt(w)[:, None])
        d = vt[0]
    elif len(chosen) == 1:
        (i, (_, c)), = chosen.items()
        m = stack.slices[i].pixel_to_patient(c.centre)
        d = stack.slices[i].normal
    else:
        m = ref.pixel_to_patient(heart_ref)
        d = ref.normal
    centres, radii, found = [], [], []
    for i, sl in enumerate(stack.slices):
        # intersection of the line with the slice plane
        denom = float(d @ sl.normal)
        t = float((sl.position - m) @ sl.normal) / denom if abs(denom) > 1e-6 else 0.0
        on_line = sl.patient_to_pixel(m + t * d)
        if i in chosen:
            c = chosen[i][1]
            centres.append(np.asarray(c.centre, float))
            radii.append(c.radius)
            found.append(True)
        else:
            centres.append(on_line)
            radii.append(0.0)
            found.append(False)
    return LongAxis(centres, radii, found, heart_rc)
