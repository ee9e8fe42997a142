"""numba kernels of registration, behind the checked functions of :mod:`.slicing` and
:func:`heartsteer.registration.fit.tet_quality`."""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(**_OPTS)
def chain_segments(nxt, prv):
    """Order directed segments into chains.

    Parameters
    ----------
    nxt, prv : int64 arrays of shape (s,)
        The segment that follows / precedes each one (-1 for none).

    Returns
    -------
    order : int64 array of shape (s,)
        Segment indices, chain after chain.
    start : int64 array of shape (c + 1,)
        ``order[start[i]:start[i+1]]`` is chain ``i``.
    closed : bool array of shape (c,)
    """
    s = nxt.shape[0]
    seen = np.zeros(s, np.bool_)
    order = np.empty(s, np.int64)
    start = np.empty(s + 1, np.int64)
    closed = np.zeros(s, np.bool_)
    k = 0
    c = 0
    # open chains first: they start at a segment without a predecessor
    for first in range(s):
        if prv[first] >= 0 or seen[first]:
            continue
        start[c] = k
        j = first
        while j >= 0 and not seen[j]:
            seen[j] = True
            order[k] = j
            k += 1
            j = nxt[j]
        c += 1
    # what is left lies on loops
    for first in range(s):
        if seen[first]:
            continue
        start[c] = k
        j = first
        while j >= 0 and not seen[j]:
            seen[j] = True
            order[k] = j
            k += 1
            j = nxt[j]
        closed[c] = j == first
        c += 1
    start[c] = k
    return order, start[: c + 1], closed[:c]


# -- tetrahedron quality (the batched inverse and SVD of numpy were far slower per frame of
# the generic heart, most of a patient's metrics)

@njit(**_OPTS)
def _edges(x, tets, t, out):
    """The edge matrix [x1 - x0, x2 - x0, x3 - x0] (as columns) of tetrahedron ``t``."""
    a = tets[t, 0]
    for col in range(3):
        b = tets[t, col + 1]
        for row in range(3):
            out[row, col] = x[b, row] - x[a, row]


@njit(**_OPTS)
def _det(m):
    return (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
            - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
            + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))


@njit(**_OPTS)
def _two_largest_eigenvalues(c):
    """The two largest eigenvalues of the symmetric 3×3 ``c`` (the trigonometric closed form)."""
    p1 = c[0, 1] ** 2 + c[0, 2] ** 2 + c[1, 2] ** 2
    d0, d1, d2 = c[0, 0], c[1, 1], c[2, 2]
    if p1 == 0.0:
        lo = min(d0, d1, d2)
        hi = max(d0, d1, d2)
        return hi, d0 + d1 + d2 - hi - lo
    q = (d0 + d1 + d2) / 3.0
    p = np.sqrt(((d0 - q) ** 2 + (d1 - q) ** 2 + (d2 - q) ** 2 + 2.0 * p1) / 6.0)
    # det((c - q I) / p) / 2, clamped to the range acos takes
    b00, b11, b22 = (d0 - q) / p, (d1 - q) / p, (d2 - q) / p
    b01, b02, b12 = c[0, 1] / p, c[0, 2] / p, c[1, 2] / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, r))
    phi = np.arccos(r) / 3.0
    e1 = q + 2.0 * p * np.cos(phi)
    e3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return e1, 3.0 * q - e1 - e3


@njit(**_OPTS)
def tet_quality_stats(reference, points, tets):
    """(tetrahedra inverted or flattened, the smallest volume ratio, the largest stretch
    max(σ_max, 1/σ_min) of the deformation gradient, the smallest signed volume of
    ``points``) of the map ``reference → points``.

    σ_max is the square root of the largest eigenvalue of FᵀF, and σ_min = |det F| /
    (σ_max σ_mid), which keeps its relative accuracy when F is nearly singular."""
    d0 = np.empty((3, 3))
    d1 = np.empty((3, 3))
    inv = np.empty((3, 3))
    f = np.empty((3, 3))
    c = np.empty((3, 3))
    inverted = 0
    min_ratio = np.inf
    max_stretch = 0.0
    min_volume = np.inf
    for t in range(tets.shape[0]):
        _edges(reference, tets, t, d0)
        _edges(points, tets, t, d1)
        v0 = _det(d0)
        v1 = _det(d1)
        ratio = v1 / v0
        if ratio <= 0.0:
            inverted += 1
        min_ratio = min(min_ratio, ratio)
        min_volume = min(min_volume, v1 / 6.0)
        # F = D1 D0⁻¹ with D0⁻¹ = adj(D0) / det D0
        for i in range(3):
            for j in range(3):
                i1, i2 = (j + 1) % 3, (j + 2) % 3
                j1, j2 = (i + 1) % 3, (i + 2) % 3
                inv[i, j] = (d0[i1, j1] * d0[i2, j2] - d0[i1, j2] * d0[i2, j1]) / v0
        for i in range(3):
            for j in range(3):
                f[i, j] = d1[i, 0] * inv[0, j] + d1[i, 1] * inv[1, j] + d1[i, 2] * inv[2, j]
        for i in range(3):
            for j in range(i, 3):
                c[i, j] = f[0, i] * f[0, j] + f[1, i] * f[1, j] + f[2, i] * f[2, j]
                c[j, i] = c[i, j]
        e1, e2 = _two_largest_eigenvalues(c)
        s_max = np.sqrt(max(e1, 0.0))
        top = np.sqrt(max(e1, 0.0) * max(e2, 0.0))
        s_min = abs(ratio) / top if top > 0.0 else 0.0
        max_stretch = max(max_stretch, s_max, 1.0 / max(s_min, 1e-12))
    return inverted, min_ratio, max_stretch, min_volume


@njit(**_OPTS)
def tet_log_stretches(points, tets, inv_rest):
    """(m, 3): log J, log σ_max and log σ_min of each tetrahedron's deformation gradient
    ``F = D(points) · inv_rest[t]`` (``-inf`` where J ≤ 0): the measures of the nonrigid
    fit's barrier, without an SVD (as :func:`tet_quality_stats`)."""
    m = tets.shape[0]
    out = np.empty((m, 3))
    d1 = np.empty((3, 3))
    f = np.empty((3, 3))
    c = np.empty((3, 3))
    for t in range(m):
        _edges(points, tets, t, d1)
        for i in range(3):
            for j in range(3):
                f[i, j] = d1[i, 0] * inv_rest[t, 0, j] + d1[i, 1] * inv_rest[t, 1, j] + d1[i, 2] * inv_rest[t, 2, j]
        det = _det(f)
        if det <= 0.0:
            out[t, 0] = -np.inf
            out[t, 1] = -np.inf
            out[t, 2] = -np.inf
            continue
        for i in range(3):
            for j in range(i, 3):
                c[i, j] = f[0, i] * f[0, j] + f[1, i] * f[1, j] + f[2, i] * f[2, j]
                c[j, i] = c[i, j]
        e1, e2 = _two_largest_eigenvalues(c)
        log_j = np.log(det)
        log_max = 0.5 * np.log(max(e1, 1e-300))
        log_mid = 0.5 * np.log(max(e2, 1e-300))
        out[t, 0] = log_j
        out[t, 1] = log_max
        out[t, 2] = log_j - log_max - log_mid
    return out
