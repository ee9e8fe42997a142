"""Polar resampling and circular dynamic programming for ring-shaped boundaries.

A boundary that every ray from a centre crosses once is a radius function
``r(θ)``; finding it in a cost image ``C[θ, r]`` with a smoothness prior is a
shortest path over angles (Viterbi), closed around the circle.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage


def polar_sample(
    image: NDArray[np.floating],
    centre: NDArray[np.floating],
    angles: NDArray[np.floating],
    radii: NDArray[np.floating],
    *,
    order: int = 1,
) -> NDArray[np.float32]:
    """Sample ``image`` on rays from ``centre``.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
    centre : (row, col), pixels
    angles : ndarray of shape (A,), radians; direction ``(sin θ, cos θ)`` in (row, col)
    radii : ndarray of shape (R,), pixels

    Returns
    -------
    ndarray of shape (A, R), float32; points outside the image take the nearest edge value.
    """
    rr = centre[0] + np.sin(angles)[:, None] * radii[None, :]
    cc = centre[1] + np.cos(angles)[:, None] * radii[None, :]
    out = ndimage.map_coordinates(image, [rr.ravel(), cc.ravel()], order=order, mode="nearest")
    return out.reshape(len(angles), len(radii)).astype(np.float32)


def polar_to_points(
    centre: NDArray[np.floating], angles: NDArray[np.floating], radius: NDArray[np.floating]
) -> NDArray[np.float64]:
    """(row, col) points of ``r(θ)``: shape (A, 2)."""
    return np.stack(
        [centre[0] + np.sin(angles) * radius, centre[1] + np.cos(angles) * radius], axis=1
    )


def polar_centroid(
    centre: NDArray[np.floating], angles: NDArray[np.floating], radius: NDArray[np.floating]
) -> NDArray[np.float64]:
    """(row, col) area centroid of the region ``r ≤ radius(θ)`` about ``centre``, for evenly
    spaced ``angles``: ``(2/3) Σ r³ u(θ) / Σ r²``.

    Not the mean of the boundary points: rays evenly spaced in angle from a point off the
    region's centre crowd its near side, so that mean moves only part of the way.
    """
    r = np.asarray(radius, float)
    u = np.stack([np.sin(angles), np.cos(angles)], axis=1)
    return np.asarray(centre, float) + (2.0 / 3.0) * (r**3) @ u / max(float(np.sum(r**2)), 1e-12)


def points_to_polar(
    points: NDArray[np.floating], centre: NDArray[np.floating], angles: NDArray[np.floating]
) -> NDArray[np.float64]:
    """Radius of a closed, star-shaped polygon ``points`` (n, 2) along each angle (A,).

    The polygon is intersected with each ray; the outermost crossing is kept.
    """
    d = np.asarray(points, float) - np.asarray(centre, float)
    th = np.arctan2(d[:, 0], d[:, 1])
    r = np.hypot(d[:, 0], d[:, 1])
    order = np.argsort(th)
    th, r = th[order], r[order]
    th = np.concatenate([th - 2 * np.pi, th, th + 2 * np.pi])
    r = np.concatenate([r, r, r])
    a = np.mod(np.asarray(angles, float) + np.pi, 2 * np.pi) - np.pi
    return np.interp(a, th, r)


def circular_dp(
    cost: NDArray[np.floating],
    *,
    max_step: int,
    step_penalty: float,
    closed: bool = True,
) -> NDArray[np.int64]:
    """Minimum-cost path ``k(θ)`` through ``cost[θ, k]`` with bounded steps.

    Parameters
    ----------
    cost : ndarray of shape (A, K)
        Node cost; ``inf`` forbids a node.
    max_step : int
        Largest allowed ``|k(θ_{i+1}) - k(θ_i)|``.
    step_penalty : float
        Cost per squared index step, the smoothness prior.
    closed : bool
        If True the path wraps around (the angles form a circle): the problem
        is solved on three copies of the angles and the middle copy is kept,
        which makes the seam cost the same as any other step.

    Returns
    -------
    ndarray of shape (A,), int: the chosen index per angle.
    """
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if cost.ndim != 2 or cost.shape[0] < 1 or cost.shape[1] < 1:
        raise ValueError(f"cost must be a non-empty 2-D array, got shape {cost.shape}")
    if max_step < 0:
        raise ValueError(f"max_step must be >= 0, got {max_step}")
    n_a = cost.shape[0]
    big = np.tile(cost, (3, 1)) if closed else cost
    path = _viterbi(big, int(max_step), float(step_penalty))
    return path[n_a : 2 * n_a] if closed else path


@numba.njit(cache=True)
def _viterbi(cost, max_step, step_penalty):  # pragma: no cover - compiled
    n, k = cost.shape
    acc = cost[0].copy()
    back = np.empty((n, k), dtype=np.int64)
    new = np.empty(k)
    for i in range(1, n):
        for j in range(k):
            best = np.inf
            arg = j
            lo = max(0, j - max_step)
            hi = min(k - 1, j + max_step)
            for src in range(lo, hi + 1):
                d = j - src
                c = acc[src] + step_penalty * d * d
                if c < best:
                    best = c
                    arg = src
            new[j] = best + cost[i, j]
            back[i, j] = arg
        acc[:] = new
    path = np.empty(n, dtype=np.int64)
    path[n - 1] = np.argmin(acc)
    for i in range(n - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return path


def smooth_periodic(values: NDArray[np.floating], sigma: float, axis: int = -1) -> NDArray[np.float64]:
    """Gaussian smoothing along a periodic axis (angles, or the frames of a cine)."""
    if sigma <= 0:
        return np.asarray(values, float)
    return ndimage.gaussian_filter1d(np.asarray(values, float), sigma, axis=axis, mode="wrap")


def longest_run(flags: NDArray[np.bool_]) -> slice | None:
    """The longest run of True in ``flags`` (the first of equal ones), read as an open
    sequence; None when there is none."""
    best, start, run = None, None, 0
    for i, f in enumerate(np.append(np.asarray(flags, bool), False)):
        if f and start is None:
            start = i
        elif not f and start is not None:
            if i - start > run:
                best, run = slice(start, i), i - start
            start = None
    return best
