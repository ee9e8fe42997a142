"""The patient's heart frame from the short-axis contours (ARCHITECTURE §9.1).

* **Long axis**: the least-squares line through the LV cavity centroids (area
  centroids of the closed LV endocardial loops) of the short-axis slices, pointing
  from the apex toward the base. Which end is the apex comes from the stack: the
  slices are ordered base → apex along :data:`heartsteer.imaging.stack.APEX_HINT_LPS`
  (the patient's left, anterior, inferior), as :func:`heartsteer.imaging.stack.order_base_to_apex`
  does; a stack nearly perpendicular to that hint falls back to the LV cavity area,
  which shrinks toward the apex.
* **RV direction** (the frame's +x): the mean LV → RV cavity centroid direction over
  the slices with an RV contour (weighted by RV cavity area), made perpendicular to
  the long axis.
* **Base**: the highest point along the axis of the most basal short-axis slice with a
  complete LV ring (a closed LV endocardium and an LV epicardium) lies ``base_margin``
  slice spacings (measured along the axis) below the base plane: on a stack tilted from
  the axis the ring rises on one side, and all of it lies below the base. When mitral
  valve points are given (biv-me's ``MITRAL_VALVE`` landmarks of the long-axis views)
  and ``use_valves`` is set, their mean level along the axis is the base instead.

Frame coordinates ``h = axesᵀ (p - origin)``: the origin is on the long axis at the
base level, ``h_z`` grows toward the base (so the heart lies at ``h_z < 0``), ``h_x``
toward the RV; this is the generic mesh's frame (ARCHITECTURE §3) moved to the base.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import APEX_HINT_LPS
from heartsteer.registration.contours import ContourSet, ImageContour

__all__ = ["PatientFrame", "patient_frame", "polygon_area_centroid"]

#: Short-axis slices whose normal is farther than this from the stack's mean normal
#: (degrees) make the geometry inconsistent (ARCHITECTURE §4 uses 30° to tell views apart).
MAX_NORMAL_SPREAD_DEG = 30.0
#: The centroid line may lean this far (degrees) from the stack normal.
MAX_AXIS_TILT_DEG = 45.0


@dataclass(frozen=True, eq=False)
class PatientFrame:
    """Position and orientation of the patient's heart.

    Attributes
    ----------
    origin : ndarray of shape (3,), mm
        Point of the long axis at the base level (patient LPS).
    axes : ndarray of shape (3, 3)
        Columns: ``x`` toward the RV, ``y = z × x``, ``z`` along the long axis toward the base.
    frame : int
        The image frame it was found from (end-diastole).
    slice_levels : dict of int to float, mm
        ``h_z`` where the long axis crosses each short-axis slice plane (≤ 0 below the base).
    lv_centroids, rv_centroids : dict of int to ndarray (3,)
        Cavity centroids per slice id (patient mm).
    lv_radius : dict of int to float, mm
        Radius of the circle of the same area as each slice's LV cavity.
    basal_slice, apical_slice : int
        The most basal and most apical short-axis slices with a closed LV endocardium.
    spacing : float, mm
        Median distance between neighbouring short-axis slices along their normal.
    base_from : str
        ``"valves"`` or ``"basal_slice"``.
    """

    origin: NDArray[np.float64]
    axes: NDArray[np.float64]
    frame: int
    slice_levels: dict[int, float] = field(default_factory=dict)
    lv_centroids: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    rv_centroids: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    lv_radius: dict[int, float] = field(default_factory=dict)
    basal_slice: int = -1
    apical_slice: int = -1
    spacing: float = float("nan")
    base_from: str = "basal_slice"

    @property
    def long_axis(self) -> NDArray[np.float64]:
        """Unit vector from apex toward base."""
        return self.axes[:, 2]

    @property
    def rv_direction(self) -> NDArray[np.float64]:
        return self.axes[:, 0]

    def to_frame(self, p: ArrayLike) -> NDArray[np.float64]:
        """Patient mm → frame coordinates, shape (..., 3)."""
        return (np.asarray(p, float) - self.origin) @ self.axes

    def to_patient(self, h: ArrayLike) -> NDArray[np.float64]:
        """Frame coordinates → patient mm, shape (..., 3)."""
        return np.asarray(h, float) @ self.axes.T + self.origin

    def summary(self) -> dict:
        """JSON-ready description."""
        return {
            "origin_mm": self.origin.tolist(),
            "long_axis": self.long_axis.tolist(),
            "rv_direction": self.rv_direction.tolist(),
            "frame": self.frame,
            "basal_slice": self.basal_slice,
            "apical_slice": self.apical_slice,
            "slice_spacing_mm": self.spacing,
            "base_from": self.base_from,
            "slice_levels_mm": {str(k): v for k, v in self.slice_levels.items()},
        }


def polygon_area_centroid(uv: ArrayLike) -> tuple[float, NDArray[np.float64]]:
    """Area (absolute) and centroid of a closed polygon given by (k, 2) vertices
    (not repeating the first); the vertex mean for a degenerate one."""
    p = np.asarray(uv, float)
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    a = 0.5 * cross.sum()
    if abs(a) < 1e-9:
        return 0.0, p.mean(axis=0)
    cx = ((x + xn) * cross).sum() / (6 * a)
    cy = ((y + yn) * cross).sum() / (6 * a)
    return abs(float(a)), np.array([cx, cy])


def _loop(arcs: list[ImageContour]) -> ImageContour | None:
    closed = [a for a in arcs if a.closed]
    return max(closed, key=lambda a: len(a.points)) if closed else None


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / np.linalg.norm(v)


def patient_frame(contours: ContourSet, *, frame: int = 0, base_margin: float = 0.5, use_valves: bool = True,
                  min_slices: int = 3) -> PatientFrame:
    """Find the patient frame from the short-axis contours of one frame.

    Parameters
    ----------
    contours : ContourSet
    frame : int, default 0
        The end-diastolic frame.
    base_margin : float, default 0.5
        Base plane above the most basal complete LV ring, in slice spacings.
    use_valves : bool, default True
        Take the base level from mitral valve landmarks when there are any.
    min_slices : int, default 3
        Fewest short-axis slices with a closed LV endocardium.

    Raises
    ------
    InputError
        No LV contours, fewer than ``min_slices`` slices with a closed LV
        endocardium, no RV contour, short-axis slices that are not nearly parallel,
        or LV centroids that do not line up with the stack.
    """
    sax = contours.slices("SAX", frame=frame)
    if not sax:
        raise InputError(f"no short-axis contours at frame {frame}")
    lv_loops = {s: _loop(contours.get(frame, s, "lv_endo")) for s in sax}
    lv_loops = {s: c for s, c in lv_loops.items() if c is not None}
    if not lv_loops:
        raise InputError(f"no LV: no short-axis slice has a closed LV endocardium at frame {frame}")
    if len(lv_loops) < min_slices:
        raise InputError(f"too few short-axis slices with LV contours at frame {frame}: {len(lv_loops)} "
                         f"(slices {sorted(lv_loops)}), need at least {min_slices}")
    planes = contours.planes
    all_sax = [s for s in contours.slices("SAX") if s in planes]
    normals = np.array([planes[s].normal for s in all_sax])
    normals *= np.where(normals @ normals[0] < 0, -1.0, 1.0)[:, None]
    n_mean = _unit(normals.sum(axis=0))
    spread = np.degrees(np.arccos(np.clip(np.abs(normals @ n_mean), -1, 1)))
    if spread.max() > MAX_NORMAL_SPREAD_DEG:
        bad = all_sax[int(np.argmax(spread))]
        raise InputError(f"inconsistent geometry: short-axis slice {bad} is tilted {spread.max():.0f}° from the "
                         f"stack (more than {MAX_NORMAL_SPREAD_DEG:.0f}°)")

    # LV cavity centroids and areas
    ids = sorted(lv_loops)
    cent, area = {}, {}
    for s in ids:
        pl = planes[s]
        a, c = polygon_area_centroid(pl.to_plane(lv_loops[s].points))
        cent[s], area[s] = pl.from_plane(c), a
    # base -> apex direction of the stack
    c_hint = float(n_mean @ APEX_HINT_LPS)
    if abs(c_hint) >= 0.1:
        apex_dir = n_mean if c_hint > 0 else -n_mean
    else:
        depth = np.array([cent[s] @ n_mean for s in ids])
        slope = np.polyfit(depth, np.array([area[s] for s in ids]), 1)[0]
        apex_dir = n_mean if slope < 0 else -n_mean
    pts = np.array([cent[s] for s in ids])
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean)
    z = vt[0] if vt[0] @ apex_dir < 0 else -vt[0]  # toward the base
    tilt = np.degrees(np.arccos(np.clip(abs(z @ n_mean), -1, 1)))
    if tilt > MAX_AXIS_TILT_DEG:
        raise InputError(f"inconsistent geometry: the LV centroids line up {tilt:.0f}° away from the short-axis "
                         f"stack normal (more than {MAX_AXIS_TILT_DEG:.0f}°)")
    resid = np.linalg.norm((pts - mean) - np.outer((pts - mean) @ z, z), axis=1)
    spacing_guess = _spacing([planes[s] for s in all_sax], n_mean)
    if not np.isfinite(spacing_guess):
        raise InputError("inconsistent geometry: the short-axis slices all lie at one level")
    if resid.max() > max(20.0, 1.5 * spacing_guess):
        raise InputError(f"inconsistent geometry: the LV centroid of slice {ids[int(np.argmax(resid))]} lies "
                         f"{resid.max():.0f} mm off the line through the others")

    # RV direction
    acc = np.zeros(3)
    rv_cent = {}
    for s in sax:
        arcs = contours.get(frame, s, "rv_endo")
        if not arcs or s not in cent:
            continue
        pl = planes[s]
        loop = _loop(arcs)
        if loop is not None:
            a, c = polygon_area_centroid(pl.to_plane(loop.points))
            c3 = pl.from_plane(c)
        else:
            p = np.vstack([x.points for x in arcs])
            c3, a = p.mean(axis=0), float(len(p))
        rv_cent[s] = c3
        d = c3 - cent[s]
        d -= (d @ z) * z
        if np.linalg.norm(d) > 1e-6:
            acc += max(a, 1e-3) * _unit(d)
    if np.linalg.norm(acc) < 1e-9:
        raise InputError(f"no RV contour on the short-axis slices with LV contours at frame {frame}: "
                         f"the septal direction cannot be found")
    x = _unit(acc - (acc @ z) * z)
    y = np.cross(z, x)
    axes = np.column_stack([x, y, z])

    # base level along z (measured from `mean`)
    def level(pl) -> float:  # where the axis crosses the plane
        return float(((pl.position - mean) @ pl.normal) / (z @ pl.normal))

    levels = {s: level(planes[s]) for s in all_sax}
    complete = [s for s in ids if contours.get(frame, s, "lv_epi")]
    basal = max(complete or ids, key=lambda s: levels[s])
    apical = min(ids, key=lambda s: levels[s])
    spacing = spacing_guess
    base_from = "basal_slice"
    # The ring's highest point, not where the axis crosses its plane: a stack tilted θ from
    # the axis lifts one side of the ring by about its radius · tan θ (many mm on a tilted stack),
    # all of it below the base. The margin is the slices' spacing along the axis.
    ring = [a.points for t in ("lv_endo", "lv_epi") for a in contours.get(frame, basal, t)]
    top = max(levels[basal], float(np.max((np.vstack(ring) - mean) @ z)))
    base = top + base_margin * spacing / abs(float(z @ n_mean))
    valves = contours.landmarks.get((frame, "MITRAL_VALVE"))
    if use_valves and valves is not None and len(valves):
        base = float(np.mean((valves - mean) @ z))
        base_from = "valves"
    origin = mean + base * z
    return PatientFrame(
        origin=origin, axes=axes, frame=int(frame),
        slice_levels={s: levels[s] - base for s in all_sax},
        lv_centroids=cent, rv_centroids=rv_cent,
        lv_radius={s: float(np.sqrt(area[s] / np.pi)) for s in ids},
        basal_slice=int(basal), apical_slice=int(apical), spacing=float(spacing), base_from=base_from,
    )


def _spacing(planes, n: NDArray[np.float64]) -> float:
    depth = np.sort(np.array([p.position @ n for p in planes]))
    if len(depth) < 2:
        return float("nan")
    gaps = np.diff(depth)
    gaps = gaps[gaps > 1e-3]
    return float(np.median(gaps)) if len(gaps) else float("nan")


#: The LV apex is extrapolated from the taper only when the most apical slice's section is at
#: most this fraction of the largest: above it the stack ends where the taper has not begun
#: (a stack missing the apex), and no shape of the cavity's tip is seen to extrapolate.
APEX_TAPER_MAX_AREA_FRACTION = 0.5
#: The epicardium's extrapolated apex counts only this far (mm) or more below the endocardium's:
#: the thinnest apical walls are 2-3 mm (the real study's long-axis views: thicker). Closer, one
#: of the two tapers misleads (an epicardium segmented short of its apex).
APEX_MIN_WALL_MM = 2.0


def apex_levels(contours: ContourSet, pframe: PatientFrame, *,
                types: tuple[str, ...] = ("lv_endo", "lv_epi")) -> dict[str, tuple[float, float]]:
    """Where the LV endocardium's and epicardium's apices lie below a short-axis stack.

    A short-axis stack rarely cuts the tip of the LV: its apex lies below the most apical
    slice, where no contour says how far. Near a tip a section's area falls as a concave
    function of height (an ellipsoidal cap: a quadratic, zero at the tip), so the area
    ``A(h)`` of the closed contours of the most apical slices (up to four), by least
    squares a quadratic in the height ``h`` along the long axis, is extrapolated to
    ``A = 0``. A concave ``A`` lies below its secant, so the secant of the two most apical
    slices reaches zero farther away than the cavity does: that root bounds the
    extrapolation, and is taken when the quadratic has no zero between it and the slice.

    On the sample phantoms' true contours (ellipsoids) it is exact; on the real study, from
    its short axis alone, it puts the LV endocardium's apex close to where its long-axis
    contours end (the secant: far beyond), and its epicardium's nearly as close. From segmented
    contours the epicardium's comes out short (its apical sections blur into lung and
    liver): :func:`heartsteer.registration.fit.apex_pulls` uses the endocardium's.

    Parameters
    ----------
    contours : ContourSet
    pframe : PatientFrame
        The frame (of ``pframe.frame``) the heights are measured in.
    types : tuple of str
        Contour types, each an LV surface.

    Returns
    -------
    dict
        ``type → (apex level, apical slice level)``, both mm along ``pframe.long_axis``
        from ``pframe.origin`` (negative: below the base), for each type whose apex can
        be extrapolated: at least two slices with a closed contour, the most apical
        section at most :data:`APEX_TAPER_MAX_AREA_FRACTION` of the largest, and areas
        falling toward the apex; the epicardium's only when it lies at least
        :data:`APEX_MIN_WALL_MM` below the endocardium's (when that is extrapolated too).
    """
    z = pframe.long_axis
    out: dict[str, tuple[float, float]] = {}
    for typ in types:
        rows = []
        for s in contours.slices("SAX", frame=pframe.frame):
            arcs = contours.get(pframe.frame, s, typ)
            loop, pl = _loop(arcs), contours.planes[s]
            if loop is not None:
                a, c = polygon_area_centroid(pl.to_plane(loop.points))
            elif arcs:   # an epicardium open along the septum: the circle through its arc
                fitted = _arc_circle(pl.to_plane(np.vstack([x.points for x in arcs])))
                if fitted is None:
                    continue
                a, c = fitted
            else:
                continue
            rows.append((float((pl.from_plane(c) - pframe.origin) @ z), a))
        if len(rows) < 2:
            continue
        rows.sort()
        h, area = np.array(rows).T
        if area[0] > APEX_TAPER_MAX_AREA_FRACTION * area.max() or area[1] <= area[0] or h[1] - h[0] < 1e-3:
            continue
        secant = float(h[0] - area[0] * (h[1] - h[0]) / (area[1] - area[0]))
        apex = secant
        k = min(4, len(h))
        if k >= 3:
            coef = np.polyfit(h[:k] - h[0], area[:k], 2)
            roots = np.roots(coef) + h[0]
            roots = roots[np.isreal(roots)].real
            inside = roots[(roots < h[0]) & (roots >= secant)]
            if len(inside):
                apex = float(inside.max())
        out[typ] = (apex, float(h[0]))
    if "lv_epi" in out and "lv_endo" in out and out["lv_epi"][0] > out["lv_endo"][0] - APEX_MIN_WALL_MM:
        del out["lv_epi"]
    return out


def _arc_circle(uv: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]] | None:
    """Area and centre of the least-squares circle through in-plane points (k, 2) (the
    algebraic fit: ``x² + y² + D x + E y + F = 0`` linear in ``D, E, F``); None when the
    points span less than half a turn about it."""
    if len(uv) < 5:
        return None
    M = np.column_stack([uv, np.ones(len(uv))])
    sol, *_ = np.linalg.lstsq(M, -(uv**2).sum(axis=1), rcond=None)
    c = -0.5 * sol[:2]
    r2 = float(c @ c - sol[2])
    if r2 <= 0:
        return None
    ang = np.sort(np.arctan2(uv[:, 1] - c[1], uv[:, 0] - c[0]))
    gap = float(np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])))
    if 2 * np.pi - gap < np.pi:
        return None
    return float(np.pi * r2), c
