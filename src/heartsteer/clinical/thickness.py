"""LV wall thickness: from each LV endocardial node to the nearest point of the LV epicardium.

The epicardium (septum included) is sampled densely (every triangle split into
``subdivisions²`` parts) and searched with a k-d tree; with triangles of 5 mm and 8
subdivisions the nearest sample is within about 0.4 mm of the nearest point laterally,
so the distance of a 10 mm wall is over-estimated by under 0.01 mm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

__all__ = ["surface_samples", "wall_thickness"]


def _barycentric(n: int) -> NDArray[np.float64]:
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    a, b = i[keep] / n, j[keep] / n
    return np.column_stack([1 - a - b, a, b])


def surface_samples(points: ArrayLike, triangles: ArrayLike, *, subdivisions: int = 8) -> NDArray[np.float64]:
    """Points on the triangles (k, 3) at barycentric steps of 1/subdivisions: shape (..., s, 3)."""
    q = np.asarray(points, float)
    tri = np.asarray(triangles, np.int64)
    w = _barycentric(subdivisions)
    p = q[..., tri, :]  # (..., k, 3 vertices, 3)
    return np.einsum("bv,...kvc->...kbc", w, p).reshape(q.shape[:-2] + (-1, 3))


def wall_thickness(positions: ArrayLike, endo_nodes: ArrayLike, epi_triangles: ArrayLike, *,
                   subdivisions: int = 8) -> NDArray[np.float64]:
    """Distance (mm) from each of ``endo_nodes`` to the epicardium, at each pose.

    Parameters
    ----------
    positions : array_like of shape (T, n, 3) or (n, 3), mm
    endo_nodes : array_like of shape (e,), int
    epi_triangles : array_like of shape (k, 3), int

    Returns
    -------
    ndarray of shape (T, e) (or (e,))
    """
    q = np.asarray(positions, float)
    single = q.ndim == 2
    if single:
        q = q[None]
    nodes = np.asarray(endo_nodes, np.int64)
    out = np.empty((len(q), len(nodes)))
    for k, p in enumerate(q):
        tree = cKDTree(surface_samples(p, epi_triangles, subdivisions=subdivisions))
        out[k] = tree.query(p[nodes])[0]
    return out[0] if single else out
