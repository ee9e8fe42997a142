"""Conjugate gradients with a symmetric block Gauss–Seidel preconditioner (numba).

The implicit step's matrix ``A = D + L + U`` is kept as the spring list (see
:mod:`heartsteer.dynamics._kernels`): ``D`` holds each node's 3×3 diagonal
block (``block``, n × 6, and its inverse ``dinv``), and spring s = (i, j),
i < j, is the off-diagonal block ``U_ij = L_jiᵀ = -S_s`` with
``S_s = beta_s I + alpha_s n_s n_sᵀ``, packed as ``springs[s] = (beta_s,
alpha_s, n_s)`` (s, 5): one stream of memory per sweep, which with int32
column indices ``cols[s] = j`` makes a sweep faster than three
arrays and the (s, 2) int64 index. The springs must be sorted by i with i < j,
so that ``ptr[i]:ptr[i + 1]`` are the springs of row i of U.

The preconditioner is symmetric Gauss–Seidel, ``M = (D + L) D⁻¹ (D + U)``.
With Eisenstat's trick CG runs on the split system
``Â = (D + L)⁻¹ A (D + U)⁻¹`` (preconditioned by D), whose product needs one
forward and one backward block-triangular sweep, ``Â p̂ = t + (D + L)⁻¹(p̂ - D t)``
with ``t = (D + U)⁻¹ p̂``: the same number of passes over the springs as one
product with A. On the heart it takes far fewer iterations than block-Jacobi
CG, but an iteration costs more than one of block Jacobi (the sweeps run node
after node, each waiting for its predecessors) and a solve has a fixed cost of
a few iterations, so it only pays at steps of several ms (see
``SolverOptions.preconditioner``; ``bench/step.py`` times both on the heart).

The iterate is kept in the original unknowns (``x += α t``). The stopping
tests are those of block-Jacobi CG: ``|r|₂`` against the right-hand side, or
the per-node estimate ``M⁻¹ r`` of the error of x (which is what the backward
sweep computes). CG itself only sees the split residual r̂ = (D + L)⁻¹ r; its
norm ``(r̂ᵀ D r̂)^½ = (rᵀ M⁻¹ r)^½`` tracks |r|₂ closely, so it is used to tell
when to compute the true residual ``b - A x`` (one product with A), and only
that true residual ends the iteration. Carrying r itself along by recurrence
would cost another scattered update per spring in every forward sweep.

The module also has block-Jacobi CG on the same packed springs
(:func:`pcg_jacobi`, :func:`matvec_rows`), which the engine uses instead of
:func:`heartsteer.dynamics._kernels.pcg` (kept, with its unpacked arguments, for
the control code).

Everything runs on one thread, in a fixed order: the same inputs give
bit-identical results.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from heartsteer.dynamics._kernels import (
    _cg_start,
    _free_rows,
    _new_direction,
    _rhs_norm,
    _update,
    apply_block,
    apply_inverse,
    spring_block,
)
from heartsteer.dynamics._volume import add_volume_offdiagonal, add_volume_product

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(inline="always", **_OPTS)
def _send_forward(ptr, cols, springs, i, u0, u1, u2, acc):
    """``acc[j] += S_s u`` over node i's springs s = (i, j) to later nodes (``-L_ji u_i``)."""
    for ss in range(ptr[i], ptr[i + 1]):
        s = np.uint64(ss)
        j = np.uint64(cols[s])
        k0, k1, k2 = spring_block(springs, s, u0, u1, u2)
        acc[j, 0] += k0
        acc[j, 1] += k1
        acc[j, 2] += k2


@njit(**_OPTS)
def upper_rows(index, n):
    """Row pointer (n + 1,) of the springs as rows of U, or an empty array when the
    springs are not sorted by their first node with ``index[s, 0] < index[s, 1]``."""
    ptr = np.zeros(n + 1, np.int64)
    last = -1
    for s in range(index.shape[0]):
        i = index[s, 0]
        if i < last or index[s, 1] <= i or i < 0 or index[s, 1] >= n:
            return np.zeros(0, np.int64)
        last = i
        ptr[i + 1] += 1
    for i in range(n):
        ptr[i + 1] += ptr[i]
    return ptr


@njit(**_OPTS)
def forward_sweep(ptr, cols, springs, block, dinv, z, tz, cg_beta, p, t, acc, ap, extra):
    """The forward half of one Eisenstat iteration, in one pass over the springs.

    At each node i, in increasing order: ``p_i = z_i + cg_beta p_i`` and
    ``t_i = tz_i + cg_beta t_i`` (the new search direction, and ``(D + U)⁻¹``
    of it); then ``u = (D + L)⁻¹ (p - D t + extra)`` by forward substitution, writing
    ``ap = t + u`` (= Â p). ``acc`` (n, 3) must be zero on entry and is zero on exit.
    ``extra`` (n, 3) is the part of ``A t`` outside the springs and D (the volume term's
    coupling), or shape (0, 3) for none.

    Returns ``p · ap``.
    """
    pap = 0.0
    has_extra = extra.shape[0] > 0
    for i in range(p.shape[0]):
        p0 = z[i, 0] + cg_beta * p[i, 0]
        p1 = z[i, 1] + cg_beta * p[i, 1]
        p2 = z[i, 2] + cg_beta * p[i, 2]
        t0 = tz[i, 0] + cg_beta * t[i, 0]
        t1 = tz[i, 1] + cg_beta * t[i, 1]
        t2 = tz[i, 2] + cg_beta * t[i, 2]
        p[i, 0] = p0
        p[i, 1] = p1
        p[i, 2] = p2
        t[i, 0] = t0
        t[i, 1] = t1
        t[i, 2] = t2
        # w = p - D t + (what the earlier nodes sent), then u = D⁻¹ w
        d0, d1, d2 = apply_block(block, i, t0, t1, t2)
        w0 = p0 - d0 + acc[i, 0]
        w1 = p1 - d1 + acc[i, 1]
        w2 = p2 - d2 + acc[i, 2]
        if has_extra:
            w0 += extra[i, 0]
            w1 += extra[i, 1]
            w2 += extra[i, 2]
        acc[i, 0] = 0.0
        acc[i, 1] = 0.0
        acc[i, 2] = 0.0
        u0, u1, u2 = apply_inverse(dinv, i, w0, w1, w2)
        a0 = t0 + u0
        a1 = t1 + u1
        a2 = t2 + u2
        ap[i, 0] = a0
        ap[i, 1] = a1
        ap[i, 2] = a2
        pap += p0 * a0 + p1 * a1 + p2 * a2
        # Send -L_ji u_i = S_s u_i to the later nodes j.
        _send_forward(ptr, cols, springs, i, u0, u1, u2, acc)
    return pap


@njit(**_OPTS)
def backward_sweep(ptr, cols, springs, block, dinv, step, x, t, rhat, ap, z, tz):
    """The backward half: the CG update and ``tz = (D + U)⁻¹ z``, in one pass.

    At each node i, in decreasing order: ``x_i += step t_i``, ``r̂_i -= step ap_i``,
    ``z_i = D_i r̂_i``; then ``tz_i = D_i⁻¹ (z_i - Σ_j U_ij tz_j)`` by backward
    substitution. ``tz = M⁻¹ r``, the preconditioned residual.

    Returns ``(r̂·z, max_i |tz_i|)``.
    """
    rz = 0.0
    zmax = 0.0
    for i in range(x.shape[0] - 1, -1, -1):
        x[i, 0] += step * t[i, 0]
        x[i, 1] += step * t[i, 1]
        x[i, 2] += step * t[i, 2]
        h0 = rhat[i, 0] - step * ap[i, 0]
        h1 = rhat[i, 1] - step * ap[i, 1]
        h2 = rhat[i, 2] - step * ap[i, 2]
        rhat[i, 0] = h0
        rhat[i, 1] = h1
        rhat[i, 2] = h2
        z0, z1, z2 = apply_block(block, i, h0, h1, h2)
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rz += h0 * z0 + h1 * z1 + h2 * z2
        w0 = z0
        w1 = z1
        w2 = z2
        # Farthest node first: the nearest (j = i + 1, just computed) ends the sum, so
        # the other terms need not wait for it.
        for ss in range(ptr[i + 1] - 1, ptr[i] - 1, -1):
            s = np.uint64(ss)
            j = np.uint64(cols[s])
            e0 = tz[j, 0]
            e1 = tz[j, 1]
            e2 = tz[j, 2]
            k0, k1, k2 = spring_block(springs, s, e0, e1, e2)
            w0 += k0
            w1 += k1
            w2 += k2
        y0, y1, y2 = apply_inverse(dinv, i, w0, w1, w2)
        tz[i, 0] = y0
        tz[i, 1] = y1
        tz[i, 2] = y2
        yy = y0 * y0 + y1 * y1 + y2 * y2
        if yy > zmax:
            zmax = yy
    return rz, np.sqrt(zmax)


@njit(**_OPTS)
def _zero(a):
    for i in range(a.shape[0]):
        a[i, 0] = 0.0
        a[i, 1] = 0.0
        a[i, 2] = 0.0


@njit(**_OPTS)
def sgs_apply(ptr, cols, springs, block, dinv, r, out, work):
    """``out = M⁻¹ r`` for the symmetric block Gauss–Seidel preconditioner (for tests).

    Rows of fixed nodes (``dinv`` zero) come out zero. ``work`` is scratch of shape (6, n, 3).
    """
    for k in range(6):
        _zero(work[k])
    _zero(out)
    rhat, z, p, t, acc, x = work[0], work[1], work[2], work[3], work[4], work[5]
    # rhat = (D + L)⁻¹ r, from the forward sweep with p = r and t = 0.
    forward_sweep(ptr, cols, springs, block, dinv, r, out, 0.0, p, t, acc, rhat, np.zeros((0, 3)))
    backward_sweep(ptr, cols, springs, block, dinv, 0.0, x, t, rhat, acc, z, out)


@njit(**_OPTS)
def _residual(b, x, diag, ptr, cols, springs, free, xf, r, tets, tetg):
    """r = b - A x on the free nodes (x's fixed rows count as zero); returns |r|₂."""
    n = b.shape[0]
    for i in range(n):
        for c in range(3):
            xf[i, c] = x[i, c] if free[i] else 0.0
    matvec_rows(xf, diag, ptr, cols, springs, free, r, tets, tetg)
    rr = 0.0
    for i in range(n):
        for c in range(3):
            v = b[i, c] - r[i, c] if free[i] else 0.0
            r[i, c] = v
            rr += v * v
    return np.sqrt(rr)


@njit(**_OPTS)
def residual_forward(b, xf, diag, ptr, cols, springs, free, dinv, acc_r, acc_u, r, rhat):
    """``r = b - A xf`` and ``rhat = (D + L)⁻¹ r`` in one pass; returns ``r·r``.

    Node i's residual is complete once its own row is summed (the earlier rows have
    sent their part), so the forward substitution can follow at once. ``acc_r`` and
    ``acc_u`` (n, 3) must be zero on entry and are zero on exit; ``xf`` is x with
    the fixed rows zeroed.
    """
    rr = 0.0
    for i in range(b.shape[0]):
        x0 = xf[i, 0]
        x1 = xf[i, 1]
        x2 = xf[i, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for ss in range(ptr[i], ptr[i + 1]):
            s = np.uint64(ss)
            j = np.uint64(cols[s])
            ex = x0 - xf[j, 0]
            ey = x1 - xf[j, 1]
            ez = x2 - xf[j, 2]
            tx, ty, tz = spring_block(springs, s, ex, ey, ez)
            a0 += tx
            a1 += ty
            a2 += tz
            acc_r[j, 0] -= tx
            acc_r[j, 1] -= ty
            acc_r[j, 2] -= tz
        d = diag[i]
        if free[i]:
            r0 = b[i, 0] - (d * x0 + a0 + acc_r[i, 0])
            r1 = b[i, 1] - (d * x1 + a1 + acc_r[i, 1])
            r2 = b[i, 2] - (d * x2 + a2 + acc_r[i, 2])
        else:
            r0 = 0.0
            r1 = 0.0
            r2 = 0.0
        acc_r[i, 0] = 0.0
        acc_r[i, 1] = 0.0
        acc_r[i, 2] = 0.0
        r[i, 0] = r0
        r[i, 1] = r1
        r[i, 2] = r2
        rr += r0 * r0 + r1 * r1 + r2 * r2
        w0 = r0 + acc_u[i, 0]
        w1 = r1 + acc_u[i, 1]
        w2 = r2 + acc_u[i, 2]
        acc_u[i, 0] = 0.0
        acc_u[i, 1] = 0.0
        acc_u[i, 2] = 0.0
        u0, u1, u2 = apply_inverse(dinv, i, w0, w1, w2)
        rhat[i, 0] = u0
        rhat[i, 1] = u1
        rhat[i, 2] = u2
        _send_forward(ptr, cols, springs, i, u0, u1, u2, acc_u)
    return rr


@njit(**_OPTS)
def pcg_sgs(ptr, cols, springs, diag, block, dinv, free, b, x, rtol, atol, ztol, maxiter, work, tets, tetg):
    """Symmetric block Gauss–Seidel preconditioned CG for ``A x = b`` on the free nodes.

    The arguments and stopping tests are those of :func:`heartsteer.dynamics._kernels.pcg`
    with the springs packed (``ptr``, ``cols``, ``springs``: see the module docstring)
    and the diagonal blocks ``block`` (n, 6); ``ztol``
    bounds ``max_i |(M⁻¹ r)_i|``. ``work`` is scratch of shape (10, n, 3).

    A volume term (``tets`` (m, 4), ``tetg`` (m, 4, 3), m = 0 for none) adds its diagonal
    blocks to ``block`` and couples the nodes of each tetrahedron: the preconditioner
    ``M`` keeps the springs' L and U only, while Eisenstat's product takes the coupling
    ``T`` in, ``Â p̂ = t + (D + L)⁻¹(p̂ - D t + T t)``, so CG solves the whole system.

    Returns
    -------
    iterations : int
    residual : float
        Final ``|r|₂ / |b|₂`` (0 when b = 0): computed from b - A x when the residual
        test ended the iteration, else its estimate from r̂.
    """
    n = b.shape[0]
    r, rhat, z, tz, p, t, acc, ap = (work[0], work[1], work[2], work[3], work[4], work[5],
                                     work[6], work[7])
    bb = 0.0
    for i in range(n):
        bb += b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2]
    bnorm = np.sqrt(bb)
    if bnorm == 0.0:
        for i in range(n):
            if free[i]:
                x[i, 0] = 0.0
                x[i, 1] = 0.0
                x[i, 2] = 0.0
        return 0, 0.0
    tol = max(rtol * bnorm, atol)
    has_tets = tets.shape[0] > 0
    tn, extra = work[8], work[9]
    # r = b - A x and rhat = (D + L)⁻¹ r; x's fixed rows count as zero.
    for i in range(n):
        for c in range(3):
            ap[i, c] = x[i, c] if free[i] else 0.0
    bt = b
    if has_tets:   # b - T_full x, the tetrahedra's whole part of A x moved to the right
        _zero(extra)
        add_volume_product(ap, tets, tetg, extra)
        for i in range(n):
            for c in range(3):
                tn[i, c] = b[i, c] - extra[i, c]
        bt = tn
    _zero(z)
    _zero(acc)
    rnorm = np.sqrt(residual_forward(bt, ap, diag, ptr, cols, springs, free, dinv, z, acc, r,
                                     rhat))
    if rnorm <= tol:
        return 0, rnorm / bnorm
    for k in range(2, 10):
        _zero(work[k])
    coupling = extra if has_tets else np.zeros((0, 3))   # T t, before each forward sweep
    # z = D rhat, tz = M⁻¹ r.
    rz, zmax = backward_sweep(ptr, cols, springs, block, dinv, 0.0, x, t, rhat, ap, z, tz)
    if zmax <= ztol or rz <= 0.0:
        return 0, rnorm / bnorm
    # |r|₂ ≈ scale (r̂ᵀ D r̂)^½, recalibrated at every true residual.
    scale = rnorm / np.sqrt(rz)
    estimate = rnorm
    cg_beta = 0.0
    it = 0
    while it < maxiter:
        it += 1
        if has_tets:   # at the new t = tz + cg_beta t, which the sweep makes
            for i in range(n):
                for c in range(3):
                    tn[i, c] = tz[i, c] + cg_beta * t[i, c]
                    extra[i, c] = 0.0
            add_volume_offdiagonal(tn, tets, tetg, extra)
        pap = forward_sweep(ptr, cols, springs, block, dinv, z, tz, cg_beta, p, t, acc, ap, coupling)
        if pap <= 0.0:
            break
        rz_new, zmax = backward_sweep(ptr, cols, springs, block, dinv, rz / pap, x, t, rhat,
                                      ap, z, tz)
        if zmax <= ztol:
            estimate = scale * np.sqrt(max(rz_new, 0.0))
            break
        estimate = scale * np.sqrt(max(rz_new, 0.0))
        if estimate <= tol:
            rnorm = _residual(b, x, diag, ptr, cols, springs, free, ap, r, tets, tetg)
            estimate = rnorm
            if rnorm <= tol:
                break
            scale = rnorm / np.sqrt(rz_new)
        if rz_new <= 0.0:
            break
        cg_beta = rz_new / rz
        rz = rz_new
    return it, estimate / bnorm


@njit(**_OPTS)
def matvec_rows(x, diag, ptr, cols, springs, free, y, tets, tetg):
    """``y = A x`` on the free nodes, row by row over the packed springs; returns ``x·y``.
    ``tets`` (m, 4) and ``tetg`` (m, 4, 3) are the volume term's blocks
    (:mod:`heartsteer.dynamics._volume`; m = 0 for none), added before the rows.

    The same product as :func:`heartsteer.dynamics._kernels.matvec` (up to the order
    of the sums): node i's own row is summed in registers and written once, and
    its value is final once node i is done, so the dot product comes in the same pass.
    Unsigned indices in the spring loop spare numba's negative-index wrap-around.
    """
    n = x.shape[0]
    for i in range(n):
        d = diag[i]
        y[i, 0] = d * x[i, 0]
        y[i, 1] = d * x[i, 1]
        y[i, 2] = d * x[i, 2]
    add_volume_product(x, tets, tetg, y)
    xy = 0.0
    for i in range(n):
        x0 = x[i, 0]
        x1 = x[i, 1]
        x2 = x[i, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for ss in range(ptr[i], ptr[i + 1]):
            s = np.uint64(ss)
            j = np.uint64(cols[s])
            ex = x0 - x[j, 0]
            ey = x1 - x[j, 1]
            ez = x2 - x[j, 2]
            tx, ty, tz = spring_block(springs, s, ex, ey, ez)
            a0 += tx
            a1 += ty
            a2 += tz
            y[j, 0] -= tx
            y[j, 1] -= ty
            y[j, 2] -= tz
        if free[i]:
            y0 = y[i, 0] + a0
            y1 = y[i, 1] + a1
            y2 = y[i, 2] + a2
            xy += x0 * y0 + x1 * y1 + x2 * y2
        else:
            y0 = 0.0
            y1 = 0.0
            y2 = 0.0
        y[i, 0] = y0
        y[i, 1] = y1
        y[i, 2] = y2
    return xy


@njit(**_OPTS)
def pcg_jacobi(ptr, cols, springs, diag, free, dinv, b, x, rtol, atol, ztol, maxiter, work, ax, tets, tetg):
    """Block-Jacobi preconditioned CG for ``A x = b``: the algorithm and stopping tests of
    :func:`heartsteer.dynamics._kernels.pcg`, on the packed springs (row by row, the
    product's dot product fused into it). ``work`` is scratch of shape (4, n, 3).

    ``ax`` (n, 3) is the springs' part of ``A x`` at the warm start (x's fixed rows
    counting as zero), as :func:`heartsteer.dynamics._kernels.linearize` adds it, which
    spares the first product (it is overwritten); pass shape (0, 3) to have it computed.
    ``tets``, ``tetg``: the volume term's blocks, as for :func:`matvec_rows` (``ax`` then
    includes their part, as :func:`heartsteer.dynamics._volume.volume_terms` adds it).
    """
    r = work[0]
    z = work[1]
    p = work[2]
    ap = work[3]
    bnorm = _rhs_norm(b, free, x)
    if bnorm == 0.0:
        return 0, 0.0
    tol = max(rtol * bnorm, atol)
    if ax.shape[0] > 0:
        for i in range(x.shape[0]):
            if free[i]:
                d = diag[i]
                ax[i, 0] += d * x[i, 0]
                ax[i, 1] += d * x[i, 1]
                ax[i, 2] += d * x[i, 2]
        rr, rz, zmax = _cg_start(x, b, free, r, p, ax, z, dinv)
    else:
        xf = work[1]  # x with fixed rows zeroed, for the first residual
        _free_rows(x, free, xf)
        matvec_rows(xf, diag, ptr, cols, springs, free, ap, tets, tetg)
        rr, rz, zmax = _cg_start(x, b, free, r, p, ap, z, dinv)
    rnorm = np.sqrt(rr)
    if rnorm <= tol or zmax <= ztol:
        return 0, rnorm / bnorm
    it = 0
    while it < maxiter:
        it += 1
        pap = matvec_rows(p, diag, ptr, cols, springs, free, ap, tets, tetg)
        if pap <= 0.0:
            break
        rr, rz_new, zmax = _update(x, r, p, ap, z, dinv, rz / pap)
        rnorm = np.sqrt(rr)
        if rnorm <= tol or zmax <= ztol:
            break
        _new_direction(p, z, rz_new / rz)
        rz = rz_new
    return it, rnorm / bnorm
