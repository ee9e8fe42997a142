"""LV blood pool, endocardium and epicardium in one frame (polar, about the LV centre).

Radii are functions ``r(θ)`` sampled at fixed angles ``θ_a = 2πa/A`` about the
LV centre; a ray ``θ`` points along ``(sin θ, cos θ)`` in (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from heartsteer.imaging.segment.masks import fill_polygon
from heartsteer.imaging.segment.polar import (
    circular_dp,
    points_to_polar,
    polar_sample,
    polar_to_points,
    smooth_periodic,
)


@dataclass
class LvFrame:
    """The LV in one frame (pixel units)."""

    centre: NDArray[np.float64]  # (2,) row, col
    endo: NDArray[np.float64]  # (A,) radii, px
    epi: NDArray[np.float64]  # (A,) radii, px
    blood: float  # blood-pool intensity level (normalized units)
    myo: float  # myocardium intensity level
    wall_found: NDArray[np.bool_]  # (A,) rays where a dark wall separates the pool from outside
    pool_area: float  # px², area of the thresholded, hole-filled blood pool
    edge_width: float = 0.0  # px, blur width of the blood-to-myocardium edge (from end-diastole)


def _disc_mask(shape, centre, pts):
    return fill_polygon(shape, pts)


def blood_pool(
    image: NDArray[np.float32],
    centre: NDArray[np.float64],
    threshold: float,
    *,
    limit: NDArray[np.uint8] | None,
    open_px: int,
) -> NDArray[np.uint8] | None:
    """The bright connected region at ``centre`` (holes filled), or None.

    ``limit`` (a mask) bounds the region so that it cannot leak through a
    thin septum or the outflow tract into another chamber.
    """
    mask = (image > threshold).astype(np.uint8)
    if limit is not None:
        mask &= limit
    if open_px > 0:
        se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1, 2 * open_px + 1))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, se)
    n, lab = cv2.connectedComponents(mask, connectivity=4)
    if n <= 1:
        return None
    r, c = int(round(centre[0])), int(round(centre[1]))
    r = min(max(r, 0), image.shape[0] - 1)
    c = min(max(c, 0), image.shape[1] - 1)
    k = lab[r, c]
    if k == 0:
        # nearest labelled pixel within a few pixels of the centre
        win = 6
        sub = lab[max(0, r - win) : r + win + 1, max(0, c - win) : c + win + 1]
        ys, xs = np.nonzero(sub)
        if ys.size == 0:
            return None
        d = (ys - min(r, win)) ** 2 + (xs - min(c, win)) ** 2
        j = int(np.argmin(d))
        k = sub[ys[j], xs[j]]
    pool = (lab == k).astype(np.uint8)
    return ndimage.binary_fill_holes(pool).astype(np.uint8)


def hull_radii(pool: NDArray[np.uint8], centre, angles) -> NDArray[np.float64] | None:
    """Radii of the convex hull of a region about ``centre`` (pixel-centre coordinates)."""
    cnts, _ = cv2.findContours(pool, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cnts:
        return None
    pts = np.concatenate([c.reshape(-1, 2) for c in cnts]).astype(float)
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2)[:, ::-1].astype(float)  # (row, col)
    # the boundary pixels' centres lie half a pixel inside the region's edge
    d = hull - centre
    n = np.linalg.norm(d, axis=1, keepdims=True)
    hull = hull + 0.5 * d / np.maximum(n, 1e-9)
    if len(hull) < 3 or not _contains(hull, centre):
        return None
    return points_to_polar(hull, centre, angles)


def _contains(poly, pt) -> bool:
    contour = poly[:, ::-1].astype(np.float32).reshape(-1, 1, 2)
    return cv2.pointPolygonTest(contour, (float(pt[1]), float(pt[0])), False) > 0


#: Where the wall's dark foot begins beyond the blood pool (fraction of the blood-to-myocardium
#: contrast above the myocardium), for ``epicardium_dp(fall_past_foot=True)``.
WALL_FOOT_LEVEL = 0.15


def epicardium_dp(
    profile: NDArray[np.float32],
    radii: NDArray[np.float64],
    inner: NDArray[np.float64],
    expected: NDArray[np.float64],
    *,
    blood: float,
    myo: float,
    threshold: float,
    min_thickness: float,
    max_thickness: float,
    prior_weight: float,
    prior_scale: float,
    smooth_weight: float,
    falling_edge_weight: float,
    passed_edge_weight: float = 0.0,
    closed: bool = True,
    min_edge: float = 0.15,
    fall_past_foot: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Outer edge of the dark myocardial ring by circular dynamic programming.

    Parameters
    ----------
    profile : ndarray (A, R)
        Polar image.
    radii : ndarray (R,)
        Radius of each polar sample, px.
    inner : ndarray (A,)
        Inner edge of the ring (the blood pool), px.
    expected : ndarray (A,)
        Prior epicardial radius, px (from the wall thickness or the
        myocardial area of a neighbouring frame).

    Node cost = -(edge strength) + a quadratic pull toward ``expected``
    (scale ``prior_scale`` px) + a penalty for bright samples inside the
    ring. Returns the radii (A,) and, per ray, whether a real edge (not only
    the prior) was found there: a gradient of at least ``min_edge`` times the
    blood-to-myocardium contrast per pixel. ``closed=False`` treats the rays as an open
    sequence (normals along an open curve, whose ends are not neighbours).
    ``fall_past_foot``: a falling edge counts only a pixel past the wall's dark foot (the first
    sample beyond ``inner`` within :data:`WALL_FOOT_LEVEL` of the contrast above ``myo``), not
    on the blood's own blurred fall into the wall.
    """
    n_a, n_r = profile.shape
    dr = radii[1] - radii[0]
    contrast = max(blood - myo, 1e-6)
    g = np.gradient(ndimage.gaussian_filter1d(profile, 1.0, axis=1), dr, axis=1) / contrast
    t = radii[None, :] - inner[:, None]
    fall = np.clip(-g, 0, None)
    if fall_past_foot:
        # the blood's fall into the myocardium, blurred, reaches on beyond the pool's edge: a
        # falling edge counts only a pixel past the wall's dark foot, the first sample within
        # WALL_FOOT_LEVEL of the contrast above the myocardium
        low = (profile <= myo + WALL_FOOT_LEVEL * contrast) & (t > 0)
        foot = np.where(low.any(axis=1), radii[np.argmax(low, axis=1)], inner)
        fall = fall * (radii[None, :] >= foot[:, None] + 1.0)
    edge = np.clip(g, 0, None) + falling_edge_weight * fall
    prior = prior_weight * ((radii[None, :] - expected[:, None]) / prior_scale) ** 2
    bright = np.clip((profile - threshold) / contrast, 0, None) * (t > 1.0)
    inwall = np.cumsum(bright, axis=1) * dr
    # the epicardium is the first clear edge outside the ring: passing one costs its strength
    lag = max(1, int(round(1.0 / dr)))
    e_in = np.where(t >= min_thickness, edge, 0.0)
    passed = np.maximum.accumulate(e_in, axis=1)
    passed = np.concatenate([np.zeros((n_a, lag)), passed[:, :-lag]], axis=1)
    cost = -edge + prior + 2.0 * inwall + passed_edge_weight * passed
    cost[(t < min_thickness) | (t > max_thickness)] = np.inf
    bad = ~np.isfinite(cost).any(axis=1)
    if bad.any():
        k = np.clip(np.searchsorted(radii, inner[bad] + min_thickness), 0, n_r - 1)
        cost[np.nonzero(bad)[0], k] = 0.0
    step = max(1, int(round(1.0 / dr)))
    path = circular_dp(cost, max_step=step, step_penalty=smooth_weight, closed=closed)
    epi = radii[path]
    found = edge[np.arange(n_a), path] > min_edge
    return epi, found


#: Fewest rays (fraction) whose clear epicardial edge gives the wall thickness an image shows.
OWN_WALL_MIN_RAYS = 0.25
#: How much weaker the prior of that first look is than the epicardium's usual one.
OWN_WALL_PRIOR_FACTOR = 0.1
#: The gradient (times the blood-to-myocardium contrast, per pixel) that counts as an edge
#: there: a third of the usual, so that grey tissue outside the wall (a third of the
#: blood's contrast above the myocardium, blurred) counts, and noise does not.
OWN_WALL_MIN_EDGE = 0.05
#: How much darker than the myocardium (times the blood-to-myocardium contrast) a sample
#: between the wall's inner edge and that edge may be.
OWN_WALL_DARKER = 0.25


def own_wall_thickness(profile, radii, inner, default: float, prior_scale: float, kw: dict) -> float:
    """The wall thickness (px) the epicardium's first prior expects: the median, over the
    rays where a nearly flat prior meets a clear edge with no sample much darker than the
    myocardium before it, of how far that edge lies outside ``inner``, when that is more
    than half the prior's scale thicker than ``default``; else ``default`` (also when under
    :data:`OWN_WALL_MIN_RAYS` of the rays have an edge).

    The prior's pull grows with the square of the distance: within half its scale it costs
    at most a quarter of its weight, less than a clear edge gains, and an edge there wins
    against it. Walls range from 6 to 16 mm about a default of 8: a thin wall's edge lies
    that near, a thick wall's far, and there the prior won (a 16 mm wall's epicardium
    stopped well inside it, in the dark myocardium, on every ray). Near the default the
    prior stays as it is: on real images, whose rays toward the lung find no edge, a prior
    moved out carried the epicardium out with it. Its falling edges count only past
    the wall's dark foot (``fall_past_foot``): the blood's own fall, blurred, reaches on past the
    pool's edge, and taken for the lung's it held a thick apical wall at the default.
    """
    flat = dict(kw, prior_weight=OWN_WALL_PRIOR_FACTOR * kw["prior_weight"])
    epi, found = epicardium_dp(profile, radii, inner, inner + default, prior_scale=prior_scale,
                               min_edge=OWN_WALL_MIN_EDGE, fall_past_foot=True, **flat)
    # a wall is myocardium all through: an edge beyond a darker band (lung, between the heart
    # and a bright chest wall) is not the epicardium
    dark = kw["myo"] - OWN_WALL_DARKER * (kw["blood"] - kw["myo"])
    between = (radii[None, :] > inner[:, None] + kw["min_thickness"]) & (radii[None, :] < epi[:, None] - 1.0)
    found &= ~((profile < dark) & between).any(axis=1)
    if found.mean() < OWN_WALL_MIN_RAYS:
        return default
    own = float(np.median((epi - inner)[found]))
    return own if own > default + 0.5 * prior_scale else default


def outermost_bright(
    profile: NDArray[np.float32],
    radii: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    level: float,
) -> NDArray[np.float64]:
    """Outermost falling crossing of ``level`` in ``[lower, upper]`` per ray (``lower`` if none).

    Between papillary muscles and trabeculae the blood reaches out to the
    compact myocardium; the outermost bright sample of a ray marks how far.
    """
    dr = radii[1] - radii[0]
    above = profile > level
    fall = above[:, :-1] & ~above[:, 1:]
    out = np.asarray(lower, float).copy()
    for a in range(profile.shape[0]):
        ks = np.nonzero(fall[a] & (radii[:-1] >= lower[a] - dr) & (radii[:-1] <= upper[a]))[0]
        if ks.size == 0:
            continue
        k = int(ks[-1])
        p0, p1 = profile[a, k], profile[a, k + 1]
        out[a] = max(radii[k] + dr * float(np.clip((p0 - level) / max(p0 - p1, 1e-9), 0, 1)), lower[a])
    return out


#: Radial samples of :func:`envelope_dp`'s path per sample of the profile's radii.
ENVELOPE_SUBSTEPS = 8


def envelope_dp(
    target: NDArray[np.float64], radii: NDArray[np.float64], *, quantile: float, smoothness: float,
    max_step_px: float, lower: NDArray[np.float64] | None = None, upper: NDArray[np.float64] | None = None,
    closed: bool = True,
) -> NDArray[np.float64]:
    """A smooth closed ``r(θ)`` that follows ``target`` from above (quantile loss), by circular DP.

    Being inside the target costs ``quantile``, outside ``1 - quantile`` per px,
    so rays pulled in by papillary muscles count less than the envelope.
    ``closed=False``: the rays are an open sequence (normals along an open curve).

    The path is found on radii :data:`ENVELOPE_SUBSTEPS` times finer than ``radii``
    (the same span; bounds, steps and smoothness in px as before). On ``radii`` itself
    the asymmetric loss rounds a target lying between two samples up to the outer one
    nearly always, which put the envelope up to a whole radial step (half on average)
    outside the target.
    """
    dr = radii[1] - radii[0]
    fine = dr / ENVELOPE_SUBSTEPS
    grid = radii[0] + fine * np.arange((len(radii) - 1) * ENVELOPE_SUBSTEPS + 1)
    # only the span the bounds leave open (the rest costs inf): the DP's time goes with its size
    keep = np.ones(len(grid), bool)
    if lower is not None and np.all(np.isfinite(lower)):
        keep &= grid >= np.min(lower) - 2 * dr
    if upper is not None and np.all(np.isfinite(upper)):
        keep &= grid <= np.max(upper) + 2 * dr
    if keep.any():
        grid = grid[keep]
    diff = target[:, None] - grid[None, :]
    cost = np.where(diff > 0, quantile * diff, (quantile - 1.0) * diff)
    if lower is not None:
        cost[grid[None, :] < lower[:, None] - dr] = np.inf
    if upper is not None:
        cost[grid[None, :] > upper[:, None] + dr] = np.inf
    bad = ~np.isfinite(cost).any(axis=1)
    cost[bad] = np.abs(diff[bad])
    path = circular_dp(cost, max_step=max(1, int(round(max_step_px / fine))), step_penalty=smoothness * fine * fine,
                       closed=closed)
    return grid[path]


def refine_rising_edge(
    profile: NDArray[np.float32],
    radii: NDArray[np.float64],
    r0: NDArray[np.float64],
    *,
    level: float,
    min_rise: float,
    window: float,
    lower: NDArray[np.float64] | None = None,
    rays: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Move each ``r0`` to where a dark-to-bright edge near it crosses ``level`` of its rise.

    For each ray the dark floor (minimum in ``[r0 - window, r0]``, not below ``lower``
    (per ray, px) when given) and the bright top (maximum in ``[r0, r0 + window]``) are
    found; when the rise is at least ``min_rise`` the radius becomes the first crossing
    of ``floor + level * (top - floor)`` after the floor. Rays without such an edge (lung,
    where the outside is darker: :func:`refine_falling_edge`), and rays outside ``rays``
    (default all), keep ``r0``.
    """
    dr = radii[1] - radii[0]
    w = max(1, int(round(window / dr)))
    out = np.asarray(r0, float).copy()
    n_r = len(radii)
    for a in np.flatnonzero(np.ones(len(out), bool) if rays is None else rays):
        k0 = int(np.clip(np.searchsorted(radii, r0[a]), 0, n_r - 1))
        lo, hi = max(0, k0 - w), min(n_r, k0 + w + 1)
        if lower is not None:
            lo = max(lo, int(np.clip(np.searchsorted(radii, lower[a]), 0, k0)))
        seg = profile[a, lo:hi]
        kmin = int(np.argmin(seg[: k0 - lo + 1]))
        top = float(seg[kmin:].max())
        floor = float(seg[kmin])
        if top - floor < min_rise:
            continue
        lev = floor + level * (top - floor)
        ks = np.nonzero(seg[kmin:] >= lev)[0]
        if ks.size == 0:
            continue
        k = kmin + int(ks[0])
        if k == 0:
            continue
        p0, p1 = seg[k - 1], seg[k]
        out[a] = radii[lo + k - 1] + dr * float(np.clip((lev - p0) / max(p1 - p0, 1e-9), 0, 1))
    return out


def refine_falling_edge(
    profile: NDArray[np.float32],
    radii: NDArray[np.float64],
    r0: NDArray[np.float64],
    *,
    lower: NDArray[np.float64],
    level: float,
    min_drop: float,
    window: float,
    rays: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """:func:`refine_rising_edge` for a wall whose outside is darker (lung): each ``r0`` moves to
    where the wall's bright-to-dark outer edge crosses ``top - level * (top - floor)``.

    It is the rising edge of the negated profile: the wall's top is the maximum in
    ``[max(r0 - window, lower), r0]`` (``lower``, per ray, px: where the wall surely is,
    beyond the endocardium, so that the blood inside is never taken for it) and the floor
    the minimum beyond it up to ``r0 + window``. Rays whose fall is less than ``min_drop``,
    and rays outside ``rays`` (default all), keep ``r0``.
    """
    return refine_rising_edge(-profile, radii, r0, level=level, min_rise=min_drop, window=window, lower=lower,
                              rays=rays)


def segment_lv_frame(
    image: NDArray[np.float32],
    centre: NDArray[np.float64],
    angles: NDArray[np.float64],
    *,
    px_mm: float,
    prior: LvFrame | None,
    wall_area: NDArray[np.float64] | None,
    init_radius: float,
    opts,
) -> LvFrame | None:
    """Segment the LV in one frame; None when no blood pool is found at ``centre``.

    Parameters
    ----------
    image : ndarray (rows, cols), normalized intensities
    centre : (row, col) of the LV, px
    angles : ndarray (A,)
    px_mm : float
        Pixel size.
    prior : LvFrame or None
        The neighbouring frame's result (tracking), or None to initialize.
    wall_area : ndarray (A,) or None
        ``r_epi² - r_endo²`` per ray from the reference frame: the myocardium
        keeps its area over the cycle, which predicts the epicardium from the
        endocardium.
    init_radius : float
        Blood-pool radius guess when there is no prior, px.
    """
    radii = np.arange(0.0, opts.max_lv_radius_mm / px_mm + opts.max_wall_mm / px_mm, 0.5)
    sm = cv2.GaussianBlur(image, (0, 0), opts.smoothing_px) if opts.smoothing_px > 0 else image
    if prior is None:
        prof = polar_sample(sm, centre, angles, radii)
        r0 = max(init_radius, 3.0)
        blood = float(np.median(prof[:, radii < 0.6 * r0]))
        myo = float(np.percentile(prof[:, (radii > r0 + 1.5) & (radii < r0 + 4.0 / px_mm + 1.5)], 25))
        limit_pts = polar_to_points(centre, angles, np.full(len(angles), r0 * 1.6 + 3))
    else:
        blood, myo = prior.blood, prior.myo
        limit_pts = polar_to_points(prior.centre, angles, prior.epi + opts.track_px)
    if blood <= myo:
        return None
    thr = myo + opts.blood_level * (blood - myo)
    limit = _disc_mask(image.shape, centre, limit_pts)
    pool = blood_pool(sm, centre, thr, limit=limit, open_px=1)
    if pool is None or pool.sum() < 9:
        # a small (apical, end-systolic) cavity: no opening, and a threshold from its own peak
        r, c = (int(np.clip(round(v), 0, n - 1)) for v, n in zip(centre, image.shape))
        w = max(2, int(round(4.0 / px_mm)))
        peak = float(sm[max(0, r - w) : r + w + 1, max(0, c - w) : c + w + 1].max())
        if peak <= myo:
            return None
        thr_small = myo + opts.blood_level * (min(peak, blood) - myo)
        pool = blood_pool(sm, centre, thr_small, limit=limit, open_px=0)
        if pool is None or pool.sum() < 2:
            return None
    ys, xs = np.nonzero(pool)
    pool_centre = np.array([ys.mean(), xs.mean()])
    rh = hull_radii(pool, centre, angles)
    if rh is None or rh.min() < 0.5:
        centre = pool_centre
        rh = hull_radii(pool, centre, angles)
        if rh is None:
            return None
    prof = polar_sample(sm, centre, angles, radii)
    rh = smooth_periodic(rh, 1.0)
    inner = prof[radii[None, :] < 0.7 * rh[:, None]]
    if inner.size > 10:
        b_new = float(np.median(inner))
        blood = 0.5 * (blood + b_new) if prior is not None else b_new
    thr = myo + opts.blood_level * (blood - myo)
    # epicardium, then the compact wall's inner edge, twice: the second
    # epicardium uses the myocardial area kept from the reference frame
    mn, mx = opts.min_wall_mm / px_mm, opts.max_wall_mm / px_mm
    kw = dict(
        blood=blood, myo=myo, threshold=thr, min_thickness=mn, max_thickness=mx,
        prior_weight=opts.epi_prior_weight, smooth_weight=opts.epi_smoothness,
        falling_edge_weight=opts.falling_edge_weight, passed_edge_weight=opts.passed_edge_weight,
    )
    if prior is not None:
        expected = points_to_polar(polar_to_points(prior.centre, angles, prior.epi), centre, angles)
    else:
        expected = rh + own_wall_thickness(prof, radii, rh, opts.wall_mm / px_mm, 2 * opts.epi_prior_px, kw)
    epi, found = epicardium_dp(prof, radii, rh, expected, prior_scale=2 * opts.epi_prior_px, **kw)
    width = prior.edge_width if prior is not None else None
    endo, myo, width = endo_from_epi(prof, radii, epi, rh, blood, myo, prior is not None, mn, opts, width)
    if prior is not None and wall_area is not None:
        # the epicardium moves little, and the myocardium keeps its area: use both
        prior_epi = points_to_polar(polar_to_points(prior.centre, angles, prior.epi), centre, angles)
        expected = 0.5 * (prior_epi + np.sqrt(endo**2 + wall_area))
    else:
        expected = endo + smooth_periodic(epi - endo, 6.0)
    kw["myo"] = myo
    epi, found = epicardium_dp(prof, radii, endo, expected, prior_scale=opts.epi_prior_px, **kw)
    rising = refine_rising_edge(prof, radii, epi, level=opts.epi_level, min_rise=0.25 * (blood - myo),
                                window=opts.epi_refine_px)
    smooth_epi = smooth_periodic(np.maximum(rising, endo + mn), opts.angular_smoothing)
    endo, myo, width = endo_from_epi(prof, radii, smooth_epi, rh, blood, myo, prior is not None, mn, opts, width)
    # then the rays that met no rising edge, onto a falling one (lung); the endocardium stays
    # the one found below the epicardium of the edges that rise
    falling = refine_falling_edge(prof, radii, rising, lower=endo + 0.5 * mn, level=opts.epi_level,
                                  min_drop=0.15 * (blood - myo), window=opts.epi_refine_px, rays=rising == epi)
    epi = smooth_periodic(np.maximum(falling, endo + mn), opts.angular_smoothing)
    return LvFrame(centre, endo, epi, blood, myo, found, float(pool.sum()), width)


def endo_from_epi(prof, radii, epi, rh, blood, myo, tracking, mn, opts, width, closed=True, width_quantile=0.25):
    """The compact wall's inner edge below the epicardium ``epi``: the smooth upper envelope
    of how far blood reaches out, at the convention's level; returns (endo, myo, edge width).

    ``width_quantile``: which quantile of the rays' edge widths is the image's blur
    (:func:`edge_width`) when ``width`` is None."""
    # compact myocardium level: the outer part of the wall is compact for sure
    t = epi - rh
    band = (radii[None, :] > (epi - 0.45 * t)[:, None]) & (radii[None, :] < (epi - 1.0)[:, None])
    vals = prof[band]
    if vals.size > 10:
        m_new = float(np.median(vals))
        myo = 0.5 * (myo + m_new) if tracking else m_new
    level = myo + opts.endo_level * (blood - myo)
    cand = outermost_bright(prof, radii, rh - 1.0, epi - mn, level)
    endo = envelope_dp(cand, radii, quantile=opts.endo_quantile, smoothness=opts.endo_smoothness,
                       max_step_px=1.0, lower=rh - 1.0, upper=epi - mn, closed=closed)
    if width is None:
        # the image's blur, measured where the edges are clean (end-diastole)
        high = myo + (1.0 - opts.endo_level) * (blood - myo)
        width = edge_width(prof, radii, cand, high, quantile=width_quantile)
    if opts.endo_blur_correction > 0:
        # the low level sits on the edge's dark foot; a blurred step reaches its
        # half height half an edge width further in (width: low- to high-level crossing)
        endo = endo - opts.endo_blur_correction * 0.5 * width
    if closed:
        endo = smooth_periodic(endo, opts.angular_smoothing)
        return np.clip(endo, 1.0, epi - 1.0), myo, width
    endo = ndimage.gaussian_filter1d(endo, opts.angular_smoothing, mode="nearest")
    return np.minimum(endo, epi - 1.0), myo, width


def edge_width(profile, radii, foot, high, max_width: float = 4.0, quantile: float = 0.25) -> float:
    """A low quantile (default the lower quartile) of the distance (px) from the last sample
    above ``high`` inside ``foot`` to ``foot``, over the rays.

    Only rays with a clean step (width below ``max_width``) count, and of those the
    narrower: the estimate is the image's blur, which every edge has, not the depth of
    the trabeculae, which only widen an edge (a median over a trabeculated wall's rays
    takes in a good part of it, and the endocardium is then moved too far into the blood).
    """
    dr = radii[1] - radii[0]
    widths = []
    for a in range(profile.shape[0]):
        k = int(np.clip(np.searchsorted(radii, foot[a]), 1, len(radii) - 1))
        above = np.nonzero(profile[a, :k] >= high)[0]
        if above.size == 0:
            continue
        j = int(above[-1])
        if j + 1 >= len(radii):
            continue
        p0, p1 = profile[a, j], profile[a, j + 1]
        r_hi = radii[j] + dr * float(np.clip((p0 - high) / max(p0 - p1, 1e-9), 0, 1))
        w = foot[a] - r_hi
        if 0 <= w < max_width:
            widths.append(w)
    if len(widths) < max(3, profile.shape[0] // 8):
        return 0.0
    return float(np.quantile(widths, quantile))
