"""Polylines: resampling by arc length."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["resample_closed", "resample_open"]


def resample_closed(points: ArrayLike, spacing: float = 1.0) -> NDArray[np.float64]:
    """Resample a closed polyline to points ``spacing`` apart along its arc (at least 3)."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return p
    q = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(q, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return p[:1]
    n = max(3, int(round(total / spacing)))
    t = np.arange(n) * (total / n)
    return np.stack([np.interp(t, s, q[:, k]) for k in range(p.shape[1])], axis=1)


def resample_open(points: ArrayLike, spacing: float = 1.0) -> NDArray[np.float64]:
    """Resample an open polyline to points about ``spacing`` apart, endpoints kept."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return p
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return p[:1]
    n = max(2, int(round(total / spacing)) + 1)
    t = np.linspace(0.0, total, n)
    return np.stack([np.interp(t, s, p[:, k]) for k in range(p.shape[1])], axis=1)
