"""Tetrahedron volumes and volume ratios: the one home of these numerics.

:func:`signed_volumes` (numpy, every tetrahedron at once) and the numba kernels
:func:`tet_signed_volume6`, :func:`first_inverted_tet` and :func:`min_volume_ratio`,
which the dynamics (the inversion check), the control's volume guard and the
registration's fit call from their own kernels.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


def signed_volumes(points: NDArray[np.float64], tets: NDArray[np.int64]) -> NDArray[np.float64]:
    """Signed volume of each tetrahedron, (m,) mm³: positive when ``(p1 - p0, p2 - p0, p3 - p0)``
    is right-handed."""
    p = points[tets]
    return np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0])) / 6.0


@njit(**_OPTS)
def tet_signed_volume6(q, tets, t):
    """Six times the signed volume of tetrahedron ``t`` at positions ``q``."""
    a = tets[t, 0]
    b0 = q[tets[t, 1], 0] - q[a, 0]
    b1 = q[tets[t, 1], 1] - q[a, 1]
    b2 = q[tets[t, 1], 2] - q[a, 2]
    c0 = q[tets[t, 2], 0] - q[a, 0]
    c1 = q[tets[t, 2], 1] - q[a, 1]
    c2 = q[tets[t, 2], 2] - q[a, 2]
    d0 = q[tets[t, 3], 0] - q[a, 0]
    d1 = q[tets[t, 3], 1] - q[a, 1]
    d2 = q[tets[t, 3], 2] - q[a, 2]
    return b0 * (c1 * d2 - c2 * d1) - b1 * (c0 * d2 - c2 * d0) + b2 * (c0 * d1 - c1 * d0)


@njit(**_OPTS)
def first_inverted_tet(q, tets, rest_sign):
    """Index of the first tetrahedron whose signed volume changed sign from ``rest_sign``, or -1."""
    for t in range(tets.shape[0]):
        if tet_signed_volume6(q, tets, t) * rest_sign[t] <= 0.0:
            return t
    return -1


@njit(**_OPTS)
def min_volume_ratio(q, ref, tets):
    """(smallest signed-volume ratio of ``q`` to ``ref`` over the tetrahedra, its index);
    tetrahedra degenerate or inverted in ``ref`` are skipped."""
    best, worst = np.inf, -1
    for t in range(tets.shape[0]):
        v0 = tet_signed_volume6(ref, tets, t)
        if v0 <= 0.0:
            continue
        r = tet_signed_volume6(q, tets, t) / v0
        if r < best:
            best, worst = r, t
    return best, worst
