"""Cavity volumes from image contours by the summation of discs (modified Simpson).

Conventions:

* Each short-axis slice with a closed LV endocardial contour (RV: the free wall and
  the septum joined into one loop; arcs that do not join are closed in the order that
  makes the shortest joints) contributes its enclosed area times the slice spacing
  (the median distance between neighbouring short-axis planes along their mean
  normal). The contour is the compact-myocardium boundary, so papillary muscles and
  trabeculae count as cavity.
* A slice without the contour at a frame contributes nothing (the ventricle has
  left it: the base descends in systole, the apex is below the last slice).
* Long-axis bounds, where long-axis contours of the cavity exist at the frame: the
  apex is the long-axis contour point farthest toward the apex, the base the point
  farthest toward the base. The most apical disc is extended to the apex by a
  paraboloid cap (``½ A h``, A its area, h the distance from its lower face); the
  most basal disc is cut at the base, or extended to it as a cylinder. Without
  long-axis contours, the discs are the volume.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError

__all__ = ["disc_volumes_ml", "loop_area", "close_arcs", "section_area"]


def loop_area(points: ArrayLike, normal: ArrayLike) -> float:
    """Area (mm²) enclosed by a closed polygon (k, 3) on a plane of unit ``normal``."""
    p = np.asarray(points, float)
    if len(p) < 3:
        return 0.0
    c = p.mean(axis=0)
    d = p - c
    return float(abs(np.cross(d, np.roll(d, -1, axis=0)).sum(axis=0) @ np.asarray(normal, float)) / 2.0)


def close_arcs(arcs: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """One loop from open arcs: each next arc (either way round) chosen by the shortest joint."""
    if not arcs:
        return np.zeros((0, 3))
    left = [np.asarray(a, float) for a in sorted(arcs, key=len, reverse=True)]
    loop = left.pop(0)
    while left:
        best = None
        for i, a in enumerate(left):
            for flip in (False, True):
                b = a[::-1] if flip else a
                gap = float(np.linalg.norm(loop[-1] - b[0]))
                if best is None or gap < best[0]:
                    best = (gap, i, b)
        _, i, b = best
        loop = np.vstack([loop, b])
        left.pop(i)
    return loop


def section_area(arcs, normal: ArrayLike) -> float:
    """Area (mm²) of a cavity's section on a plane of unit ``normal`` from its ``arcs`` (each
    with ``points`` (k, 3) and ``closed``: image contours or a surface's cuts): its closed
    loops, else its open arcs joined into one loop (:func:`close_arcs`); 0 without either."""
    closed = [a.points for a in arcs if a.closed]
    open_arcs = [a.points for a in arcs if not a.closed]
    if closed:
        return float(sum(loop_area(p, normal) for p in closed))
    if open_arcs:
        return loop_area(close_arcs(open_arcs), normal)
    return 0.0


def disc_volumes_ml(contours, *, type: str = "lv_endo", n_frames: int | None = None,
                    long_axis: bool = True) -> tuple[NDArray[np.float64], dict]:
    """Cavity volume per frame by the summation of discs.

    Parameters
    ----------
    contours : ContourSet
        :func:`heartsteer.registration.contour_set` of the patient's contours.
    type : {"lv_endo", "rv_endo"}
    n_frames : int, optional
        Default ``contours.n_frames``.
    long_axis : bool, default True
        Bound the apex and base by long-axis contours where there are some.

    Returns
    -------
    volumes : ndarray of shape (n_frames,), mL
        NaN at a frame without any short-axis contour of the type.
    info : dict
        ``slice_spacing_mm``, ``sax_slices`` (ids, base to apex) and ``long_axis_frames``
        (how many frames the long-axis bounds were used at).
    """
    if type not in ("lv_endo", "rv_endo"):
        raise InputError(f"disc volumes are for lv_endo or rv_endo, got {type!r}")
    n = contours.n_frames if n_frames is None else int(n_frames)
    sax = [s for s in contours.slices("SAX", type=type)]
    if not sax:
        raise InputError(f"no short-axis {type} contours for the summation of discs")
    normals = np.array([contours.planes[s].normal for s in sax])
    normals *= np.sign(normals @ normals[0])[:, None]
    normal = normals.mean(axis=0)
    normal /= np.linalg.norm(normal)
    level = np.array([contours.planes[s].position @ normal for s in sax])
    order = np.argsort(level)
    sax, level = [sax[i] for i in order], level[order]
    spacing = float(np.median(np.diff(level))) if len(sax) > 1 else 10.0
    lax = [s for s in contours.slices("LAX", type=type)]
    volumes = np.full(n, np.nan)
    lax_used = 0
    apex_sign = None
    for f in range(n):
        areas = np.zeros(len(sax))
        for k, s in enumerate(sax):
            areas[k] = section_area(contours.get(f, s, type), normal)
        if not areas.any():
            continue
        vol = float(areas.sum() * spacing)
        pts = [a.points for s in lax for a in contours.get(f, s, type)] if long_axis else []
        if pts and areas.any():
            p = np.vstack(pts) @ normal
            present = np.flatnonzero(areas > 0)
            if apex_sign is None:
                # the apex lies on the side of the stack where the cavity's sections are smaller
                apex_sign = 1.0 if areas[present[-1]] <= areas[present[0]] else -1.0
            lo_k, hi_k = (present[-1], present[0]) if apex_sign > 0 else (present[0], present[-1])
            # distances measured along the apex direction
            apex = float((p * apex_sign).max())
            base = float((p * apex_sign).min())
            apex_face = level[lo_k] * apex_sign + spacing / 2
            base_face = level[hi_k] * apex_sign - spacing / 2
            if apex > apex_face:
                vol += 0.5 * areas[lo_k] * (apex - apex_face)
            vol += areas[hi_k] * (base_face - base)  # negative: the disc is cut at the base
            lax_used += 1
        volumes[f] = vol / 1000.0
    info = {"slice_spacing_mm": spacing, "sax_slices": [int(s) for s in sax], "long_axis_frames": lax_used}
    return volumes, info
