"""Small numba kernels on batches of 3-vectors and 3×3 blocks, one per control path.

The controller's per-step arithmetic is on a few hundred paths; as numpy calls
(``einsum``, ``linalg.norm``, fancy indexing) each costs more in overhead than the
arithmetic. These do it in one pass each. Sums run in index order. The
controller calls most through the numpy-facing wrappers at the end (:func:`mv`,
:func:`spread_forces`, :func:`norms`, :func:`clamp_forces`), which allocate the outputs.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import njit
from numpy.typing import NDArray

from heartsteer.mesh.quality import min_volume_ratio

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")
_F = NDArray[np.float64]
_EMPTY = np.zeros(0)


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
    :func:`heartsteer.control.locally_optimal.free_step`): Δv = v - v_prev -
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
    """Predicted Δv of ``nodes`` (see :func:`heartsteer.control.locally_optimal.warm_start`):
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


def node_springs(index, n):
    """Each node's springs as CSR arrays (ptr (n + 1,), spring, other end), for
    :func:`neumann_own_blocks`: node i's are ``spring[ptr[i]:ptr[i + 1]]``, in spring order."""
    ends = np.concatenate([index[:, 0], index[:, 1]])
    others = np.concatenate([index[:, 1], index[:, 0]])
    ids = np.concatenate([np.arange(len(index)), np.arange(len(index))])
    order = np.argsort(ends, kind="stable")
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(ends, minlength=n), out=ptr[1:])
    return ptr, ids[order].astype(np.int64), others[order].astype(np.int64)


@njit(**_OPTS)
def _mm_into(a, b, out):
    """out = a @ b for 3×3 blocks (out not a or b)."""
    for i in range(3):
        for k in range(3):
            out[i, k] = a[i, 0] * b[0, k] + a[i, 1] * b[1, k] + a[i, 2] * b[2, k]


@njit(**_OPTS)
def _add_tm(a, b, out):
    """out += aᵀ @ b for 3×3 blocks."""
    for i in range(3):
        for k in range(3):
            out[i, k] += a[0, i] * b[0, k] + a[1, i] * b[1, k] + a[2, i] * b[2, k]


@njit(**_OPTS)
def _spring_times(springs, s, m, out, j):
    """out[j] += S_s m for spring s's block ``S = beta I + alpha n nᵀ`` and a 3×3 m."""
    be, al = springs[s, 0], springs[s, 1]
    n0, n1, n2 = springs[s, 2], springs[s, 3], springs[s, 4]
    for c in range(3):
        t = al * (n0 * m[0, c] + n1 * m[1, c] + n2 * m[2, c])
        out[j, 0, c] += be * m[0, c] + t * n0
        out[j, 1, c] += be * m[1, c] + t * n1
        out[j, 2, c] += be * m[2, c] + t * n2


@njit(**_OPTS)
def _spread_once(ptr, spring, other, springs, free, src, src_nodes, n_src, dst, dst_nodes, mark, stamp):
    """dst = N src on the support ``src_nodes[:n_src]`` (N: the springs' blocks off the
    diagonal, with A = D - N); returns the size of dst's support, listed in dst_nodes."""
    n_dst = 0
    for k in range(n_src):
        i = src_nodes[k]
        for e in range(ptr[i], ptr[i + 1]):
            j = other[e]
            if not free[j]:
                continue
            if mark[j] != stamp:
                mark[j] = stamp
                dst_nodes[n_dst] = j
                n_dst += 1
                dst[j] = 0.0
            _spring_times(springs, spring[e], src[i], dst, j)
    return n_dst


@njit(**_OPTS)
def neumann_own_blocks(ptr, spring, other, springs, dinv, free, w_ptr, w_idx, w_val, nodes, m, a, out, tail):
    """Each path's own block of the step's response, ``a² [A⁻¹ W]_cc``, from the Neumann
    series ``A⁻¹ = Σ_k (D⁻¹N)^k D⁻¹`` of the block-Jacobi splitting ``A = D - N`` summed to
    k = 2m, without a solve.

    Per path p (node c = nodes[p], spread column ``w_idx/w_val[w_ptr[p]:w_ptr[p + 1]]``): the
    terms ``e_cᵀ (D⁻¹N)^k D⁻¹ W e_p`` for k ≤ m from ``Y_k = (D⁻¹N)^k D⁻¹ W e_p`` at c, and for
    k = m + t from ``Z_tᵀ Y_m`` with ``Z_t = (N D⁻¹)^t e_c`` (N and D are symmetric), so
    only the m-ring around the patch and around c is visited. ``ptr/spring/other``: each
    node's springs and their other ends; ``springs``, ``dinv``, ``free`` as the engine's
    workspace holds them. Writes out (P, 3, 3) and tail (P,): the size of the last two
    terms over the sum's (the series' remainder is of that order)."""
    n = free.shape[0]
    y0 = np.zeros((n, 3, 3))
    y1 = np.zeros((n, 3, 3))
    z0 = np.zeros((n, 3, 3))
    z1 = np.zeros((n, 3, 3))
    tmp = np.zeros((n, 3, 3))
    y_nodes = np.empty(n, np.int64)
    y1_nodes = np.empty(n, np.int64)
    z_nodes = np.empty(n, np.int64)
    z1_nodes = np.empty(n, np.int64)
    y_in = np.zeros(n, np.bool_)
    mark = np.zeros(n, np.int64)
    stamp = 0
    terms = np.zeros((2 * m + 1, 3, 3))
    for p in range(nodes.shape[0]):
        c = nodes[p]
        terms[:] = 0.0
        # Y_0 = D⁻¹ W e_p on the patch (a column lists each of its nodes once)
        ny = 0
        for e in range(w_ptr[p], w_ptr[p + 1]):
            j = w_idx[e]
            if free[j]:
                y_nodes[ny] = j
                ny += 1
                y0[j] = w_val[e] * dinv[j]
        for k in range(m + 1):
            if k > 0:
                stamp += 1
                nn = _spread_once(ptr, spring, other, springs, free, y0, y_nodes, ny, tmp, y1_nodes, mark, stamp)
                for q in range(nn):
                    j = y1_nodes[q]
                    _mm_into(dinv[j], tmp[j], y1[j])
                y0, y1 = y1, y0
                y_nodes, y1_nodes = y1_nodes, y_nodes
                ny = nn
            for q in range(ny):
                if y_nodes[q] == c:
                    terms[k] = y0[c]
        # Y_m's support, for the dot products with Z_t
        for q in range(ny):
            y_in[y_nodes[q]] = True
        nz = 1
        z_nodes[0] = c
        z0[c] = 0.0
        for r in range(3):
            z0[c, r, r] = 1.0
        for t in range(1, m + 1):
            for q in range(nz):
                j = z_nodes[q]
                _mm_into(dinv[j], z0[j], tmp[j])
            stamp += 1
            nn = _spread_once(ptr, spring, other, springs, free, tmp, z_nodes, nz, z1, z1_nodes, mark, stamp)
            z0, z1 = z1, z0
            z_nodes, z1_nodes = z1_nodes, z_nodes
            nz = nn
            for q in range(nz):
                j = z_nodes[q]
                if y_in[j]:
                    _add_tm(z0[j], y0[j], terms[m + t])
        for q in range(ny):
            y_in[y_nodes[q]] = False
        total = np.zeros((3, 3))
        for k in range(2 * m + 1):
            total += terms[k]
        last = terms[2 * m] + terms[2 * m - 1] if m > 0 else terms[0]
        tail[p] = np.sqrt(np.sum(last * last) / max(np.sum(total * total), 1e-300))
        out[p] = a * a * total
    return out


@njit(**_OPTS)
def pilot_guard(q, p0, v0, p1, v1, h00, h10, h01, h11, tets, ref):
    """How far ``q`` strays from a reference motion, in one pass over the nodes and one
    over ``tets``: the reference ``ref = h00 p0 + h10 v0 + h01 p1 + h11 v1`` (in that
    order, as :func:`heartsteer.dynamics.motion.combine`) is written into
    ``ref``; returns (the largest squared distance of a node from it, that node, the
    smallest signed-volume ratio of a tetrahedron to it and that tetrahedron, as
    :func:`heartsteer.mesh.quality.min_volume_ratio`)."""
    dev, far = -1.0, -1
    for i in range(q.shape[0]):
        d2 = 0.0
        for c in range(3):
            r = h00 * p0[i, c] + h10 * v0[i, c] + h01 * p1[i, c] + h11 * v1[i, c]
            ref[i, c] = r
            e = q[i, c] - r
            d2 += e * e
        if d2 > dev:
            dev, far = d2, i
    best, worst = min_volume_ratio(q, ref, tets)
    return dev, far, best, worst


# -- the kernels as the controller calls them (numpy in, numpy out) --------------

def mv(mats: _F, vecs: _F) -> _F:
    """Batched 3×3 matrix-vector products, (P, 3, 3) @ (P, 3)."""
    return matvec(mats, np.asarray(vecs, float), np.empty(np.shape(vecs)))


def spread_forces(W, f: _F) -> _F:
    """The forces ``W f`` (n, 3) of path forces ``f`` (P, 3) spread by ``W`` (sparse (n, P))."""
    if sp.issparse(W) and W.format == "csc":
        return spread(W.indptr, W.indices, W.data, np.ascontiguousarray(f, float), np.empty((W.shape[0], 3)))
    return np.asarray(W @ f)


def norms(vecs: _F) -> _F:
    """|v| of each row of (P, 3)."""
    return row_norms(vecs, np.empty(len(vecs)))


def clamp_forces(f: _F, G: _F, *, max_force: float | None, max_shift: _F | None) -> _F:
    """Scale each force so that ``|f| <= max_force`` and ``|G f| <= max_shift``."""
    if max_shift is None:
        shift = _EMPTY
    elif np.ndim(max_shift) == 0:
        shift = np.full(len(f), float(max_shift))
    else:
        shift = np.asarray(max_shift, float)
    return clamp(np.asarray(f, float), np.asarray(G, float), np.nan if max_force is None else float(max_force),
                 shift, np.empty((len(f), 3)))
