"""Small numba kernels on batches of 3-vectors and 3×3 blocks, one per control path.

The controller's per-step arithmetic is on a few hundred paths; as numpy calls
(``einsum``, ``linalg.norm``, fancy indexing) each costs 10–90 µs of overhead, more
than the arithmetic. These do it in one pass each. Sums run in index order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(**_OPTS)
def matvec(m, x, out):
    """out[p] = m[p] @ x[p] for (P, 3, 3) and (P, 3) (out may be x); returns out."""
    for p in range(x.shape[0]):
        x0, x1, x2 = x[p, 0], x[p, 1], x[p, 2]
        for i in range(3):
            out[p, i] = m[p, i, 0] * x0 + m[p, i, 1] * x1 + m[p, i, 2] * x2
    return out


@njit(**_OPTS)
def matmul(a, b, out):
    """out[p] = a[p] @ b[p] for (P, 3, 3) blocks (out not one of them); returns out."""
    for p in range(a.shape[0]):
        for i in range(3):
            for k in range(3):
                out[p, i, k] = a[p, i, 0] * b[p, 0, k] + a[p, i, 1] * b[p, 1, k] + a[p, i, 2] * b[p, 2, k]
    return out


@njit(**_OPTS)
def row_norms(x, out):
    """out[p] = |x[p]| for (P, 3); returns out."""
    for p in range(x.shape[0]):
        out[p] = np.sqrt(x[p, 0] * x[p, 0] + x[p, 1] * x[p, 1] + x[p, 2] * x[p, 2])
    return out


@njit(**_OPTS)
def clamp(f, G, max_force, max_shift, out):
    """out[p] = f[p] scaled so that ``|f| <= max_force`` (NaN: no limit) and
    ``|G f| <= max_shift[p]`` (empty: no limit); returns out."""
    force_limit = not np.isnan(max_force)
    shift_limit = max_shift.shape[0] > 0
    for p in range(f.shape[0]):
        f0, f1, f2 = f[p, 0], f[p, 1], f[p, 2]
        scale = 1.0
        if force_limit:
            norm = np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            if norm > max_force:
                scale = min(scale, max_force / max(norm, 1e-300))
        if shift_limit:
            s0 = G[p, 0, 0] * f0 + G[p, 0, 1] * f1 + G[p, 0, 2] * f2
            s1 = G[p, 1, 0] * f0 + G[p, 1, 1] * f1 + G[p, 1, 2] * f2
            s2 = G[p, 2, 0] * f0 + G[p, 2, 1] * f1 + G[p, 2, 2] * f2
            shift = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            if shift > max_shift[p]:
                scale = min(scale, max_shift[p] / max(shift, 1e-300))
        out[p, 0] = f0 * scale
        out[p, 1] = f1 * scale
        out[p, 2] = f2 * scale
    return out


@njit(**_OPTS)
def node_model(block, dinv, nodes, own, a, base, base_inverse):
    """A control node's response model from the step's matrix, for each path p:
    ``base = a² w_p D⁻¹`` and ``base_inverse = D / (a² w_p)`` (zero if that is not
    positive), D the node's 3×3 diagonal block of A (``block`` packed as xx, xy, xz,
    yy, yz, zz), ``dinv`` its inverse, w_p = ``own[p]`` the path's own spread weight."""
    for p in range(nodes.shape[0]):
        i = nodes[p]
        scale = a * a * own[p]
        div = scale if scale > 0 else np.inf
        for r in range(3):
            for c in range(3):
                base[p, r, c] = dinv[i, r, c] * scale
        b = block[i]
        base_inverse[p, 0, 0] = b[0] / div
        base_inverse[p, 0, 1] = b[1] / div
        base_inverse[p, 0, 2] = b[2] / div
        base_inverse[p, 1, 0] = b[1] / div
        base_inverse[p, 1, 1] = b[3] / div
        base_inverse[p, 1, 2] = b[4] / div
        base_inverse[p, 2, 0] = b[2] / div
        base_inverse[p, 2, 1] = b[4] / div
        base_inverse[p, 2, 2] = b[5] / div


@njit(**_OPTS)
def squares_sum_max(x):
    """(Σ_p |x[p]|², max_p |x[p]|²) for (n, 3); (0, 0) if empty."""
    total = 0.0
    most = 0.0
    for p in range(x.shape[0]):
        s = x[p, 0] * x[p, 0] + x[p, 1] * x[p, 1] + x[p, 2] * x[p, 2]
        total += s
        most = max(most, s)
    return total, most


@njit(**_OPTS)
def free_step(q, q_prev, v, v_prev, nodes, active, dv_control, a, scheme, out):
    """The uncontrolled next position of ``nodes`` estimated from the last step (see
    :func:`heartsteer.control.locally_optimal._free_step`): Δv = v - v_prev -
    dv_control[active], then ``scheme`` 0: q + a v (first step), 1: BDF2
    (4 q - q_prev)/3 + a (v + Δv), 2: q + a (v + Δv). Returns out (A, 3)."""
    for k in range(nodes.shape[0]):
        i = nodes[k]
        p = active[k]
        for c in range(3):
            if scheme == 0:
                out[k, c] = q[i, c] + a * v[i, c]
            else:
                v1 = v[i, c] + (v[i, c] - v_prev[i, c] - dv_control[p, c])
                if scheme == 1:
                    out[k, c] = (4.0 * q[i, c] - q_prev[i, c]) / 3.0 + a * v1
                else:
                    out[k, c] = q[i, c] + a * v1
    return out


@njit(**_OPTS)
def warm_start(v, v_prev, v_prev2, nodes, active, dv_control, dv_control2, moved, a, history, out):
    """Predicted Δv of ``nodes`` (see :func:`heartsteer.control.locally_optimal._warm_start`):
    the free part f_j = Δv_j - dv_control_j of the last (``history`` ≥ 1) and the one
    before (``history`` 2) steps extrapolated, 2 f_1 - f_2, f_1 or 0, plus ``moved / a``.
    Returns out (A, 3)."""
    for k in range(nodes.shape[0]):
        i = nodes[k]
        p = active[k]
        for c in range(3):
            if history == 0:
                x = 0.0
            else:
                x = v[i, c] - v_prev[i, c] - dv_control[p, c]
                if history == 2:
                    x = 2.0 * x - (v_prev[i, c] - v_prev2[i, c] - dv_control2[p, c])
            out[k, c] = x + moved[k, c] / a
    return out


@njit(**_OPTS)
def spread(indptr, indices, data, f, out):
    """out = W f for W (n, P) in CSC form (``indptr``, ``indices``, ``data``) and f (P, 3),
    summed column by column as scipy's CSC product does; out (n, 3) is overwritten."""
    out[:] = 0.0
    for p in range(f.shape[0]):
        f0, f1, f2 = f[p, 0], f[p, 1], f[p, 2]
        for k in range(indptr[p], indptr[p + 1]):
            i = indices[k]
            w = data[k]
            out[i, 0] += w * f0
            out[i, 1] += w * f1
            out[i, 2] += w * f2
    return out
