"""Polylines by arc length: the one home of contour resampling (issue #22).

A contour is an ``(n, d)`` array of ordered points (pixel (row, col), in-plane mm or patient mm).
Two ways of saying that it is closed meet here:

- *points and a flag*: the segmentation's and the phantoms' closed contours do not repeat their
  first point, the last joins it implicitly (:func:`resample_closed`, ``arc_length(closed=True)``);
- *a polyline that repeats its first point at the end*: registration's cuts and contours
  (:func:`is_closed` tells; :func:`resample_polyline` keeps the convention).

The resamplers place points at equal steps of arc length along the given polyline (its
vertices joined by straight segments, ``L`` its length) and interpolate each coordinate
linearly there:

- :func:`resample_closed`: ``n = max(3, round(L / spacing))`` points ``L / n`` apart round a
  closed contour, from its first point;
- :func:`resample_open`: ``max(2, round(L / spacing) + 1)`` points, about ``spacing`` apart, the
  ends kept;
- :func:`resample_polyline`: points at most ``step`` apart (``ceil(L / step)`` steps), the ends
  kept; a closed polyline is resampled round and its repeated end left off.

Each returns a new array (a copy even for a polyline too short to resample: fewer than two
points are returned as they are, a polyline of zero length as its first point).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["arc_length", "is_closed", "resample_closed", "resample_open", "resample_polyline"]


def arc_length(points: ArrayLike, *, closed: bool = False) -> NDArray[np.float64]:
    """Cumulative arc length at each point of a polyline: ``s[0] = 0``, ``s[-1]`` its length.

    With ``closed`` the segment from the last point back to the first is included: ``n + 1``
    values, the last being the length round the loop.
    """
    p = np.asarray(points, float)
    q = np.vstack([p, p[:1]]) if closed else p
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def is_closed(polyline: ArrayLike) -> bool:
    """Whether a polyline repeats its first point at the end (registration's convention:
    at least 4 points, the last equal to the first)."""
    p = np.asarray(polyline)
    return len(p) >= 4 and bool(np.all(p[0] == p[-1]))


def _at(q: NDArray[np.float64], s: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """The points at arc lengths ``t`` along the polyline ``q`` whose cumulative arc length is ``s``."""
    return np.stack([np.interp(t, s, q[:, k]) for k in range(q.shape[1])], axis=1)


def resample_closed(points: ArrayLike, spacing: float = 1.0, *, product_first: bool = False) -> NDArray[np.float64]:
    """Resample a closed contour (its first point not repeated) to ``n = max(3, round(L / spacing))``
    points ``L / n`` apart along its arc, starting at its first point.

    Parameters
    ----------
    points : array_like of shape (m, d)
    spacing : float
        Wanted step of arc length (the step taken is ``L / n``, ``L`` the length round the loop).
    product_first : bool
        Place the ``k``-th point at ``(k L) / n`` rather than ``k (L / n)``: the same positions
        to the last bit or so. The phantoms' exact contours (:mod:`heartsteer.imaging.phantom`)
        are made this way, and kept so bit for bit.
    """
    p = np.asarray(points, float)
    if len(p) < 2:
        return p.copy()
    q = np.vstack([p, p[:1]])
    s = arc_length(p, closed=True)
    total = s[-1]
    if total <= 0:
        return p[:1].copy()
    n = max(3, int(round(total / spacing)))
    t = np.arange(n) * total / n if product_first else np.arange(n) * (total / n)
    return _at(q, s, t)


def resample_open(points: ArrayLike, spacing: float = 1.0) -> NDArray[np.float64]:
    """Resample an open polyline to ``max(2, round(L / spacing) + 1)`` points equally spaced along
    its arc (about ``spacing`` apart), its end points kept."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return p.copy()
    s = arc_length(p)
    total = s[-1]
    if total <= 0:
        return p[:1].copy()
    n = max(2, int(round(total / spacing)) + 1)
    t = np.linspace(0.0, total, n)
    return _at(p, s, t)


def resample_polyline(polyline: ArrayLike, step: float) -> NDArray[np.float64]:
    """Points at most ``step`` apart along a polyline, at ``ceil(L / step)`` equal steps of arc
    length, its ends included; a closed one (repeating its first point, :func:`is_closed`) is
    resampled around and its end, the first point again, left off."""
    p = np.asarray(polyline, float)
    if len(p) < 2:
        return p.copy()
    s = arc_length(p)
    if s[-1] <= 0:
        return p[:1].copy()
    m = max(2, int(np.ceil(s[-1] / step)) + 1)
    si = np.linspace(0.0, s[-1], m)
    if is_closed(p):
        si = si[:-1]
    return _at(p, s, si)
