"""numba kernels of the volume floor: a tetrahedron resists being squeezed below a floor.

A mass-spring tetrahedron can flatten at almost no cost: with its fourth node over the
middle of a wide opposite face, the three edges to that node change length only to
second order as it sinks into the face. The heart's walls, one or two tetrahedra thick,
flatten so, under the active contraction of their neighbours and under control, where
myocardium, nearly incompressible, would not. So each tetrahedron t gets the energy

    E_t = ½ c_t min(0, σ_t (V_t - F_t))²,   c_t = κ / |V⁰_t|,   F_t = φ V⁰_t,

κ the bulk modulus (Pa), φ the floor (a fraction of the rest volume V⁰, σ_t its sign):
nothing above the floor, ½ κ |V⁰| (J - φ)² below it (J = V / V⁰). It leaves the active
contraction free (the springs' active shapes change volume by a few per cent) and stops
a flattening. The force on node a is ``-c_t (V_t - F_t) g_a`` with ``g_a = ∂V_t/∂x_a``
while below the floor. The implicit step takes its Gauss–Newton stiffness ``-c_t g gᵀ``
(positive semi-definite, so CG applies) into the matrix, ``A += b c_t G_t G_tᵀ`` with
``G_t = (g_0, g_1, g_2, g_3)``; the rest of ``∂F/∂q``, ``-c_t (V - F) ∂²V/∂x²``, acts on
the predicted position change p, as the springs' clamped geometric stiffness does in
:func:`heartsteer.dynamics._kernels.linearize`, which keeps BDF2 second order. The
tetrahedra below their floor are listed with their blocks of A, ``tetg[k] = sqrt(b c_t) G_t``
(4, 3): ``A x`` then adds ``tetg[k] (tetg[k] · x)`` over the list, and costs nothing for
the (usually many) tetrahedra above the floor.

With edges e_k = x_k - x_0 (k = 1, 2, 3): ``V = e_1 · (e_2 × e_3) / 6``,
``g_1 = e_2 × e_3 / 6``, ``g_2 = e_3 × e_1 / 6``, ``g_3 = e_1 × e_2 / 6``,
``g_0 = -(g_1 + g_2 + g_3)``. ``floor`` below is F_t, signed as V⁰_t. Private: the
integrators call these.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(inline="always", **_OPTS)
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(inline="always", **_OPTS)
def _volume(x, tets, t):
    """Signed volume of tetrahedron t at positions ``x`` (n, ≥3): ``e_1 · (e_2 × e_3) / 6``."""
    n0, n1, n2, n3 = tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3]
    ax, ay, az = x[n1, 0] - x[n0, 0], x[n1, 1] - x[n0, 1], x[n1, 2] - x[n0, 2]
    bx, by, bz = x[n2, 0] - x[n0, 0], x[n2, 1] - x[n0, 1], x[n2, 2] - x[n0, 2]
    cx, cy, cz = x[n3, 0] - x[n0, 0], x[n3, 1] - x[n0, 1], x[n3, 2] - x[n0, 2]
    gx, gy, gz = _cross(bx, by, bz, cx, cy, cz)
    return (ax * gx + ay * gy + az * gz) / 6.0


@njit(**_OPTS)
def _gradient(x, tets, t, g):
    """Fill ``g`` (4, 3) with ∂V/∂x of tetrahedron t at positions ``x`` (n, ≥3); return V
    (to the bit :func:`_volume`'s)."""
    n0, n1, n2, n3 = tets[t, 0], tets[t, 1], tets[t, 2], tets[t, 3]
    ax, ay, az = x[n1, 0] - x[n0, 0], x[n1, 1] - x[n0, 1], x[n1, 2] - x[n0, 2]
    bx, by, bz = x[n2, 0] - x[n0, 0], x[n2, 1] - x[n0, 1], x[n2, 2] - x[n0, 2]
    cx, cy, cz = x[n3, 0] - x[n0, 0], x[n3, 1] - x[n0, 1], x[n3, 2] - x[n0, 2]
    g1 = _cross(bx, by, bz, cx, cy, cz)
    g2 = _cross(cx, cy, cz, ax, ay, az)
    g3 = _cross(ax, ay, az, bx, by, bz)
    s = 1.0 / 6.0
    for c in range(3):
        g[1, c] = s * g1[c]
        g[2, c] = s * g2[c]
        g[3, c] = s * g3[c]
        g[0, c] = -(g[1, c] + g[2, c] + g[3, c])
    return (ax * g1[0] + ay * g1[1] + az * g1[2]) / 6.0


@njit(**_OPTS)
def volumes(q, tets):
    """Signed volume of each tetrahedron, (m,), by the arithmetic of the force kernels."""
    out = np.empty(tets.shape[0])
    for t in range(tets.shape[0]):
        out[t] = _volume(q, tets, t)
    return out


@njit(inline="always", **_OPTS)
def _below(volume, floor):
    """``V - F`` when V is below the floor F (on F's side of zero), else 0."""
    dv = volume - floor
    if (dv < 0.0) == (floor > 0.0):
        return dv
    return 0.0


@njit(**_OPTS)
def volume_forces(q, tets, floor, coef, forces):
    """Add ``-c_t (V_t - F_t) ∂V_t/∂x`` of the tetrahedra below their floor to ``forces`` (n, 3)."""
    g = np.empty((4, 3))
    for t in range(tets.shape[0]):
        if _below(_volume(q, tets, t), floor[t]) == 0.0:
            continue
        dv = _below(_gradient(q, tets, t, g), floor[t])
        f = -coef[t] * dv
        for k in range(4):
            a = tets[t, k]
            for c in range(3):
                forces[a, c] += f * g[k, c]


@njit(**_OPTS)
def volume_energy(q, tets, floor, coef):
    """Σ_t ½ c_t min(0, σ_t (V_t - F_t))², g·mm²/s²."""
    acc = 0.0
    for t in range(tets.shape[0]):
        dv = _below(_volume(q, tets, t), floor[t])
        acc += 0.5 * coef[t] * dv * dv
    return acc


@njit(**_OPTS)
def volume_terms(packed, tets, floor, coef, b, free, g_out, block, ax, active, tetg):
    """The volume floor's part of an implicit step, in one pass over the tetrahedra.

    ``packed`` (n, 15) holds each node's (q, v, w, p, x0) as
    :func:`heartsteer.dynamics._kernels.predict` writes it (x0 zero on fixed rows).
    Adds ``F + K̃ w + (∂F/∂q - K̃) p`` of the tetrahedra to ``g_out`` (n, 3), with
    K̃ = -c G Gᵀ; adds ``b c g_a g_aᵀ`` to the diagonal blocks ``block`` (n, 6: xx, xy,
    xz, yy, yz, zz) and the tetrahedra's part of ``A x0`` to ``ax``. The tetrahedra below
    their floor go, in order, to ``active[k]`` (their nodes, (m, 4)) and ``tetg[k] =
    sqrt(b c_t) G_t`` (m, 4, 3), for :func:`add_volume_product` over the first rows;
    those above add nothing. Returns how many are below.
    """
    g = np.empty((4, 3))
    dg = np.empty((4, 3))
    f = np.empty((3, 3))
    s6 = 1.0 / 6.0
    e = np.empty((3, 3))
    n_active = 0
    for t in range(tets.shape[0]):
        if _below(_volume(packed, tets, t), floor[t]) == 0.0:
            continue
        dv = _below(_gradient(packed, tets, t, g), floor[t])
        row = n_active
        n_active += 1
        for k in range(4):
            active[row, k] = tets[t, k]
        c_t = coef[t]
        n0 = tets[t, 0]
        gw = 0.0
        gx = 0.0
        for k in range(4):
            a = tets[t, k]
            for c in range(3):
                gw += g[k, c] * packed[a, 6 + c]
                gx += g[k, c] * packed[a, 12 + c]
        # ∂g/∂x along p: the derivative of each cross product of edges.
        for k in range(3):
            nk = tets[t, k + 1]
            for c in range(3):
                f[k, c] = packed[nk, 9 + c] - packed[n0, 9 + c]
        for k in range(3):
            nk = tets[t, k + 1]
            for c in range(3):
                e[k, c] = packed[nk, c] - packed[n0, c]
        for k in range(3):
            i1 = (k + 1) % 3
            i2 = (k + 2) % 3
            a1 = _cross(f[i1, 0], f[i1, 1], f[i1, 2], e[i2, 0], e[i2, 1], e[i2, 2])
            a2 = _cross(e[i1, 0], e[i1, 1], e[i1, 2], f[i2, 0], f[i2, 1], f[i2, 2])
            for c in range(3):
                dg[k + 1, c] = s6 * (a1[c] + a2[c])
        for c in range(3):
            dg[0, c] = -(dg[1, c] + dg[2, c] + dg[3, c])
        lin = -c_t * (dv + gw)
        corr = -c_t * dv
        bc = b * c_t
        root = np.sqrt(bc)
        for k in range(4):
            a = tets[t, k]
            g0 = g[k, 0]
            g1 = g[k, 1]
            g2 = g[k, 2]
            g_out[a, 0] += lin * g0 + corr * dg[k, 0]
            g_out[a, 1] += lin * g1 + corr * dg[k, 1]
            g_out[a, 2] += lin * g2 + corr * dg[k, 2]
            tetg[row, k, 0] = root * g0
            tetg[row, k, 1] = root * g1
            tetg[row, k, 2] = root * g2
            if free[a]:
                block[a, 0] += bc * g0 * g0
                block[a, 1] += bc * g0 * g1
                block[a, 2] += bc * g0 * g2
                block[a, 3] += bc * g1 * g1
                block[a, 4] += bc * g1 * g2
                block[a, 5] += bc * g2 * g2
                ax[a, 0] += bc * gx * g0
                ax[a, 1] += bc * gx * g1
                ax[a, 2] += bc * gx * g2
    return n_active


@njit(**_OPTS)
def _product(x, tets, tetg, y, own):
    """``y += Σ_t tetg[t] (tetg[t] · x)``; without ``own``, less each node's own term
    ``tetg[t, k] (tetg[t, k] · x_k)`` (the coupling between nodes only)."""
    for t in range(tets.shape[0]):
        s = 0.0
        for k in range(4):
            a = tets[t, k]
            s += tetg[t, k, 0] * x[a, 0] + tetg[t, k, 1] * x[a, 1] + tetg[t, k, 2] * x[a, 2]
        for k in range(4):
            a = tets[t, k]
            r = s
            if not own:
                r -= tetg[t, k, 0] * x[a, 0] + tetg[t, k, 1] * x[a, 1] + tetg[t, k, 2] * x[a, 2]
            y[a, 0] += r * tetg[t, k, 0]
            y[a, 1] += r * tetg[t, k, 1]
            y[a, 2] += r * tetg[t, k, 2]


@njit(**_OPTS)
def add_volume_product(x, tets, tetg, y):
    """``y += Σ_t tetg[t] (tetg[t] · x)``: the tetrahedra's part of ``A x`` (every row;
    the callers zero the fixed ones)."""
    _product(x, tets, tetg, y, True)


@njit(**_OPTS)
def add_volume_offdiagonal(x, tets, tetg, y):
    """``y += (Σ_t tetg[t] tetg[t]ᵀ - its diagonal blocks) x``: the tetrahedra's part of
    ``A x`` that couples nodes, which Gauss–Seidel's sweeps add to the springs' (the
    diagonal blocks are in the sweeps' ``D`` already)."""
    _product(x, tets, tetg, y, False)

