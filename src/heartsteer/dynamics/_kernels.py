"""numba kernels of the mass-spring dynamics.

All kernels work on a fixed sparsity pattern: the spring list. The system
matrix of the implicit step,

    A = M - a ∂F/∂v - b ∂F/∂q,

is never formed. Each spring s contributes the symmetric 3×3 block
``S_s = beta_s I + alpha_s n_s n_sᵀ`` at (i, i) and (j, j) and ``-S_s`` at
(i, j) and (j, i), so ``A x`` is a diagonal term plus one pass over the
springs. Node-local terms (mass, drag, anchors) are a scalar per node.

These are private: call them through :mod:`heartsteer.dynamics.integrators`,
which checks shapes and dtypes.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from heartsteer.dynamics._volume import add_volume_product

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


#: Springs per block of the spring kernels: their scratch (≤ 20 numbers a spring) stays in L1.
_CHUNK = 128


@njit(**_OPTS)
def spring_forces(q, v, index, rest, stiffness, damping, forces):
    """Add the spring forces ``f_i = -(k (|d| - l0) + k_d (Δv·d̂)) d̂`` to ``forces``.

    One loop: blocked like :func:`linearize` this kernel is slower on the heart, its
    ~30 instructions a spring being too few to pay for the extra pass.
    """
    for ss in range(index.shape[0]):
        s = np.uint64(ss)
        i = np.uint64(index[s, 0])
        j = np.uint64(index[s, 1])
        dx = q[i, 0] - q[j, 0]
        dy = q[i, 1] - q[j, 1]
        dz = q[i, 2] - q[j, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        inv = 1.0 / length
        nx = dx * inv
        ny = dy * inv
        nz = dz * inv
        dvn = (v[i, 0] - v[j, 0]) * nx + (v[i, 1] - v[j, 1]) * ny + (v[i, 2] - v[j, 2]) * nz
        mag = stiffness[s] * (length - rest[s]) + damping[s] * dvn
        forces[i, 0] -= mag * nx
        forces[i, 1] -= mag * ny
        forces[i, 2] -= mag * nz
        forces[j, 0] += mag * nx
        forces[j, 1] += mag * ny
        forces[j, 2] += mag * nz


@njit(**_OPTS)
def linearize(packed, index, rest0, strain, act, stiffness, damping, a, b, g, springs, block, ax):
    """One pass over the springs for an implicit step.

    ``packed`` (n, 15) holds each node's (q, v, w, p, x0), as :func:`predict` writes it.
    The rest lengths are the heartbeat's, ``rest0 (1 + act strain)`` (as
    :meth:`heartsteer.dynamics.integrators.Integrator.rest_lengths`, to the bit).

    Adds ``F + K̃ w + (∂F/∂q - K̃) p`` of the springs to ``g`` (n, 3). Here F
    is the spring force at (q, v); K̃ is ∂F/∂q with the compressive geometric
    part clamped (so -K̃ stays positive semi-definite and CG applies) and
    without the non-symmetric derivative of the damping force. The parts K̃
    leaves out act on a predicted position change ``p``: their error is then
    O(h²) per step instead of O(h), which keeps BDF2 second order (a single
    linearization with an inexact Jacobian is only first order).

    Stores each spring's block ``S_s = beta I + alpha n nᵀ`` of ``A`` packed as
    ``springs[s] = (beta, alpha, nx, ny, nz)`` (s, 5), adds it to the per-node
    diagonal blocks ``block`` (n, 6: xx, xy, xz, yy, yz, zz), and adds the springs'
    part of ``A x0``, ``S_s (x0_i - x0_j)`` at i and its negative at j, to ``ax``:
    block-Jacobi CG's first residual costs no pass of its own.

    The springs go in blocks of ``_CHUNK``: gather the node differences, compute
    (a loop with no indirect access, which the compiler vectorizes, sqrt and
    division included), scatter. Faster on the heart than one loop
    doing all three per spring, which is bound by its ~100 scalar instructions
    and not by memory; the arithmetic per spring is the same, so are the results.
    The scatter keeps the sums of the current first node in registers while the
    springs share it (they are sorted by it: :func:`heartsteer.dynamics.model.build_model`),
    which spares half its read-modify-writes. Node indices are unsigned in the
    loops, which spares numba's negative-index wrap-around on every access.
    """
    ns = index.shape[0]
    diff = np.empty((15, _CHUNK))
    out = np.empty((11, _CHUNK))
    cur = np.uint64(0)
    started = False
    g0 = g1 = g2 = 0.0
    c0 = c1 = c2 = c3 = c4 = c5 = 0.0
    y0 = y1 = y2 = 0.0
    for start in range(0, ns, _CHUNK):
        m = min(_CHUNK, ns - start)
        for kk in range(m):
            k = np.uint64(kk)
            i = np.uint64(index[start + kk, 0])
            j = np.uint64(index[start + kk, 1])
            for c in range(15):
                diff[c, k] = packed[i, c] - packed[j, c]
        for k in range(m):
            s = start + k
            dx = diff[0, k]
            dy = diff[1, k]
            dz = diff[2, k]
            length = np.sqrt(dx * dx + dy * dy + dz * dz)
            inv = 1.0 / length
            nx = dx * inv
            ny = dy * inv
            nz = dz * inv
            ux = diff[3, k]
            uy = diff[4, k]
            uz = diff[5, k]
            dvn = ux * nx + uy * ny + uz * nz
            ks = stiffness[s]
            kd = damping[s]
            rest = (strain[s] * act + 1.0) * rest0[s]
            mag = ks * (length - rest) + kd * dvn
            # Geometric stiffness (1 - l0/|d|) only in tension: the buckling clamp.
            c_true = 1.0 - rest * inv
            c = max(c_true, 0.0)
            # -K̃_s w = k (c e + (1 - c)(e·n) n), e = w_i - w_j
            ex = diff[6, k]
            ey = diff[7, k]
            ez = diff[8, k]
            en = (1.0 - c) * (ex * nx + ey * ny + ez * nz)
            # The explicit second-order correction with p, across the spring.
            px = diff[9, k]
            py = diff[10, k]
            pz = diff[11, k]
            pn = px * nx + py * ny + pz * nz
            qx = px - pn * nx
            qy = py - pn * ny
            qz = pz - pn * nz
            gc = ks * (c_true - c)
            kd_l = kd * inv
            gq = ux * qx + uy * qy + uz * qz  # relative velocity across the spring, dotted with q
            cq = gc + kd_l * dvn
            be = b * ks * c
            al = a * kd + b * ks * (1.0 - c)
            out[0, k] = mag * nx + ks * (c * ex + en * nx) + cq * qx + kd_l * gq * nx
            out[1, k] = mag * ny + ks * (c * ey + en * ny) + cq * qy + kd_l * gq * ny
            out[2, k] = mag * nz + ks * (c * ez + en * nz) + cq * qz + kd_l * gq * nz
            out[3, k] = be
            out[4, k] = al
            out[5, k] = nx
            out[6, k] = ny
            out[7, k] = nz
            # S_s (x0_i - x0_j)
            xx = diff[12, k]
            xy = diff[13, k]
            xz = diff[14, k]
            t = al * (xx * nx + xy * ny + xz * nz)
            out[8, k] = be * xx + t * nx
            out[9, k] = be * xy + t * ny
            out[10, k] = be * xz + t * nz
        for kk in range(m):
            k = np.uint64(kk)
            s = np.uint64(start + kk)
            i = np.uint64(index[s, 0])
            j = np.uint64(index[s, 1])
            if i != cur or not started:
                if started:
                    _flush(g, block, ax, cur, g0, g1, g2, c0, c1, c2, c3, c4, c5, y0, y1, y2)
                started = True
                cur = i
                g0 = g1 = g2 = 0.0
                c0 = c1 = c2 = c3 = c4 = c5 = 0.0
                y0 = y1 = y2 = 0.0
            tx = out[0, k]
            ty = out[1, k]
            tz = out[2, k]
            be = out[3, k]
            al = out[4, k]
            nx = out[5, k]
            ny = out[6, k]
            nz = out[7, k]
            sx = out[8, k]
            sy = out[9, k]
            sz = out[10, k]
            springs[s, 0] = be
            springs[s, 1] = al
            springs[s, 2] = nx
            springs[s, 3] = ny
            springs[s, 4] = nz
            b00 = be + al * nx * nx
            b01 = al * nx * ny
            b02 = al * nx * nz
            b11 = be + al * ny * ny
            b12 = al * ny * nz
            b22 = be + al * nz * nz
            g0 += tx
            g1 += ty
            g2 += tz
            c0 += b00
            c1 += b01
            c2 += b02
            c3 += b11
            c4 += b12
            c5 += b22
            y0 += sx
            y1 += sy
            y2 += sz
            g[j, 0] += tx
            g[j, 1] += ty
            g[j, 2] += tz
            block[j, 0] += b00
            block[j, 1] += b01
            block[j, 2] += b02
            block[j, 3] += b11
            block[j, 4] += b12
            block[j, 5] += b22
            ax[j, 0] -= sx
            ax[j, 1] -= sy
            ax[j, 2] -= sz
    if started:
        _flush(g, block, ax, cur, g0, g1, g2, c0, c1, c2, c3, c4, c5, y0, y1, y2)


@njit(**_OPTS)
def _flush(g, block, ax, i, g0, g1, g2, c0, c1, c2, c3, c4, c5, y0, y1, y2):
    """Add node i's sums from :func:`linearize` (its springs as first node)."""
    g[i, 0] -= g0
    g[i, 1] -= g1
    g[i, 2] -= g2
    block[i, 0] += c0
    block[i, 1] += c1
    block[i, 2] += c2
    block[i, 3] += c3
    block[i, 4] += c4
    block[i, 5] += c5
    ax[i, 0] += y0
    ax[i, 1] += y1
    ax[i, 2] += y2


@njit(**_OPTS)
def node_terms(q, v, w, mass, gravity, drag, anchors, anchor_points, k_anchor, c_anchor,
               control, a, b, forces, diag, block):
    """The node-local part of an implicit step, in one pass.

    ``forces`` = gravity, drag, anchor forces and ``control`` (n, 3; pass an
    array of shape (0, 3) for none), then ``-k_anchor w`` at the anchors;
    ``diag`` = ``m (1 + a drag)`` (+ ``a c_anchor + b k_anchor`` at the anchors);
    ``block`` = diag on its xx, yy, zz entries, zero elsewhere. The same
    arithmetic, in the same order, as :meth:`Integrator.node_forces` and the
    numpy lines it replaces. ``anchors`` must not repeat a node.
    """
    has_control = control.shape[0] > 0
    for i in range(q.shape[0]):
        mi = mass[i]
        dm = drag * mi
        for c in range(3):
            f = mi * gravity[c]
            if drag != 0.0:
                f = f - dm * v[i, c]
            forces[i, c] = f
        d = mi * (1.0 + a * drag)
        diag[i] = d
    for k in range(anchors.shape[0]):
        i = anchors[k]
        for c in range(3):
            forces[i, c] = forces[i, c] - (k_anchor * (q[i, c] - anchor_points[k, c])
                                           + c_anchor * v[i, c])
    if has_control:
        for i in range(q.shape[0]):
            for c in range(3):
                forces[i, c] = forces[i, c] + control[i, c]
    da = a * c_anchor + b * k_anchor
    for k in range(anchors.shape[0]):
        i = anchors[k]
        for c in range(3):
            forces[i, c] = forces[i, c] - k_anchor * w[i, c]
        diag[i] = diag[i] + da
    for i in range(q.shape[0]):
        d = diag[i]
        block[i, 0] = d
        block[i, 1] = 0.0
        block[i, 2] = 0.0
        block[i, 3] = d
        block[i, 4] = 0.0
        block[i, 5] = d


@njit(**_OPTS)
def invert_blocks(block, free, out):
    """Invert each symmetric 3×3 block, stored as (xx, xy, xz, yy, yz, zz) in ``block`` (n, 6),
    into ``out`` (n, 3, 3): the block-Jacobi preconditioner. Zero for fixed nodes."""
    for i in range(block.shape[0]):
        if not free[i]:
            for r in range(3):
                for c in range(3):
                    out[i, r, c] = 0.0
            continue
        a00 = block[i, 0]
        a01 = block[i, 1]
        a02 = block[i, 2]
        a11 = block[i, 3]
        a12 = block[i, 4]
        a22 = block[i, 5]
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        inv_det = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
        out[i, 0, 0] = c00 * inv_det
        out[i, 0, 1] = c01 * inv_det
        out[i, 0, 2] = c02 * inv_det
        out[i, 1, 0] = c01 * inv_det
        out[i, 1, 1] = c11 * inv_det
        out[i, 1, 2] = c12 * inv_det
        out[i, 2, 0] = c02 * inv_det
        out[i, 2, 1] = c12 * inv_det
        out[i, 2, 2] = c22 * inv_det


@njit(**_OPTS)
def matvec(x, diag, index, alpha, beta, normal, free, y, tets, tetg):
    """y = A x on the free nodes (fixed rows and columns filtered out); ``tets`` (m, 4) and
    ``tetg`` (m, 4, 3) are the volume term's blocks (:mod:`heartsteer.dynamics._volume`;
    m = 0 for none)."""
    n = x.shape[0]
    for i in range(n):
        if free[i]:
            y[i, 0] = diag[i] * x[i, 0]
            y[i, 1] = diag[i] * x[i, 1]
            y[i, 2] = diag[i] * x[i, 2]
        else:
            y[i, 0] = 0.0
            y[i, 1] = 0.0
            y[i, 2] = 0.0
    for ss in range(index.shape[0]):
        s = np.uint64(ss)
        i = np.uint64(index[s, 0])
        j = np.uint64(index[s, 1])
        ex = x[i, 0] - x[j, 0]
        ey = x[i, 1] - x[j, 1]
        ez = x[i, 2] - x[j, 2]
        nx = normal[s, 0]
        ny = normal[s, 1]
        nz = normal[s, 2]
        t = alpha[s] * (ex * nx + ey * ny + ez * nz)
        be = beta[s]
        tx = be * ex + t * nx
        ty = be * ey + t * ny
        tz = be * ez + t * nz
        y[i, 0] += tx
        y[i, 1] += ty
        y[i, 2] += tz
        y[j, 0] -= tx
        y[j, 1] -= ty
        y[j, 2] -= tz
    add_volume_product(x, tets, tetg, y)
    for i in range(n):
        if not free[i]:
            y[i, 0] = 0.0
            y[i, 1] = 0.0
            y[i, 2] = 0.0


@njit(**_OPTS)
def _dot(x, y):
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i, 0] * y[i, 0] + x[i, 1] * y[i, 1] + x[i, 2] * y[i, 2]
    return acc


@njit(inline="always", **_OPTS)
def spring_block(springs, s, x0, x1, x2):
    """``S_s x = beta x + alpha (x·n) n`` for spring s packed as ``springs[s] = (beta, alpha, n)``."""
    be = springs[s, 0]
    nx = springs[s, 2]
    ny = springs[s, 3]
    nz = springs[s, 4]
    c = springs[s, 1] * (x0 * nx + x1 * ny + x2 * nz)
    return be * x0 + c * nx, be * x1 + c * ny, be * x2 + c * nz


@njit(inline="always", **_OPTS)
def apply_inverse(dinv, i, x0, x1, x2):
    """``dinv[i] x``: node i's 3×3 block of the preconditioner (n, 3, 3) times x."""
    return (dinv[i, 0, 0] * x0 + dinv[i, 0, 1] * x1 + dinv[i, 0, 2] * x2,
            dinv[i, 1, 0] * x0 + dinv[i, 1, 1] * x1 + dinv[i, 1, 2] * x2,
            dinv[i, 2, 0] * x0 + dinv[i, 2, 1] * x1 + dinv[i, 2, 2] * x2)


@njit(inline="always", **_OPTS)
def apply_block(block, i, x0, x1, x2):
    """``D_i x`` for node i's symmetric diagonal block packed as (xx, xy, xz, yy, yz, zz)."""
    return (block[i, 0] * x0 + block[i, 1] * x1 + block[i, 2] * x2,
            block[i, 1] * x0 + block[i, 3] * x1 + block[i, 4] * x2,
            block[i, 2] * x0 + block[i, 4] * x1 + block[i, 5] * x2)


@njit(**_OPTS)
def _update(x, r, p, ap, z, dinv, step):
    """x += step p; r -= step Ap; z = P r. Returns (r·r, r·z, max |z_i|) in one pass."""
    rr = 0.0
    rz = 0.0
    zmax = 0.0
    for i in range(x.shape[0]):
        x[i, 0] += step * p[i, 0]
        x[i, 1] += step * p[i, 1]
        x[i, 2] += step * p[i, 2]
        r0 = r[i, 0] - step * ap[i, 0]
        r1 = r[i, 1] - step * ap[i, 1]
        r2 = r[i, 2] - step * ap[i, 2]
        r[i, 0] = r0
        r[i, 1] = r1
        r[i, 2] = r2
        z0, z1, z2 = apply_inverse(dinv, i, r0, r1, r2)
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2
        rr += r0 * r0 + r1 * r1 + r2 * r2
        rz += r0 * z0 + r1 * z1 + r2 * z2
        zz = z0 * z0 + z1 * z1 + z2 * z2
        if zz > zmax:
            zmax = zz
    return rr, rz, np.sqrt(zmax)


@njit(**_OPTS)
def pcg(diag, index, alpha, beta, normal, free, dinv, b, x, rtol, atol, ztol, maxiter, work, tets, tetg):
    """Block-Jacobi preconditioned CG for ``A x = b`` on the free nodes (``tets``, ``tetg``:
    the volume term's blocks, as for :func:`matvec`).

    ``x`` holds the warm start on entry and the solution on exit (its fixed
    rows are left alone). ``work`` is scratch of shape (4, n, 3).
    Stops when ``|r|₂ <= max(rtol |b|₂, atol)``, or when the preconditioned
    residual, an estimate of the error of x, is below ``ztol`` at every node
    (``max_i |(P r)_i| <= ztol``; 0 disables this test).

    Returns
    -------
    iterations : int
    residual : float
        Final ``|r|₂ / |b|₂`` (0 when b = 0).
    """
    r = work[0]
    z = work[1]
    p = work[2]
    ap = work[3]
    bnorm = _rhs_norm(b, free, x)
    if bnorm == 0.0:
        return 0, 0.0
    tol = max(rtol * bnorm, atol)
    xf = work[1]  # x with fixed rows zeroed, for the first residual
    _free_rows(x, free, xf)
    matvec(xf, diag, index, alpha, beta, normal, free, ap, tets, tetg)
    rr, rz, zmax = _cg_start(x, b, free, r, p, ap, z, dinv)
    rnorm = np.sqrt(rr)
    if rnorm <= tol or zmax <= ztol:
        return 0, rnorm / bnorm
    it = 0
    while it < maxiter:
        it += 1
        matvec(p, diag, index, alpha, beta, normal, free, ap, tets, tetg)
        pap = _dot(p, ap)
        if pap <= 0.0:
            break
        rr, rz_new, zmax = _update(x, r, p, ap, z, dinv, rz / pap)
        rnorm = np.sqrt(rr)
        if rnorm <= tol or zmax <= ztol:
            break
        _new_direction(p, z, rz_new / rz)
        rz = rz_new
    return it, rnorm / bnorm


@njit(**_OPTS)
def _rhs_norm(b, free, x):
    """|b|₂ of a CG solve; when it is 0 the free rows of x are set to the solution, 0."""
    bnorm = np.sqrt(_dot(b, b))
    if bnorm == 0.0:
        for i in range(b.shape[0]):
            if free[i]:
                x[i, 0] = 0.0
                x[i, 1] = 0.0
                x[i, 2] = 0.0
    return bnorm


@njit(**_OPTS)
def _free_rows(x, free, out):
    """out = x with the fixed rows zeroed."""
    for i in range(x.shape[0]):
        for c in range(3):
            out[i, c] = x[i, c] if free[i] else 0.0


@njit(**_OPTS)
def _cg_start(x, b, free, r, p, ap, z, dinv):
    """The first CG residual from ``ap = A x_free``: r = b - ap on the free rows, then
    z = P r and p = z (``ap`` is cleared). Returns (r·r, r·z, max |z_i|)."""
    for i in range(b.shape[0]):
        for c in range(3):
            r[i, c] = b[i, c] - ap[i, c] if free[i] else 0.0
            ap[i, c] = 0.0
    rr, rz, zmax = _update(x, r, p, ap, z, dinv, 0.0)   # a zero step computes z = P r with the norms
    for i in range(b.shape[0]):
        for c in range(3):
            p[i, c] = z[i, c]
    return rr, rz, zmax


@njit(**_OPTS)
def _new_direction(p, z, ratio):
    """p = z + ratio p."""
    for i in range(p.shape[0]):
        p[i, 0] = z[i, 0] + ratio * p[i, 0]
        p[i, 1] = z[i, 1] + ratio * p[i, 1]
        p[i, 2] = z[i, 2] + ratio * p[i, 2]


@njit(**_OPTS)
def predict(q, q_prev, v, v_prev, v_prev2, v_prev3, v_prev4, mass, a, c1, bdf2, order, free,
            w, p, dv, rhs, packed):
    """Per-node set-up of an implicit step (see :mod:`heartsteer.dynamics.integrators`).

    w = (q_n - q_{n-1})/3 + a v_n (BDF2) or a v_n (backward Euler);
    p = w + a Δv_{n-1}, the predicted position change;
    dv = the CG warm start: the polynomial of degree ``order`` (0…3) through the
    last ``order + 1`` values of Δv, at the next step. On the beating heart at
    h = 1 ms each higher degree is markedly closer; at 10 ms the higher degrees
    gain little;
    rhs = c1 M Δv_{n-1} (the force part is added after the spring pass);
    packed (n, 15) = (q, v, w, p, dv with the fixed rows zero) per node, what
    :func:`linearize` reads: one row per node instead of five arrays.
    Unused history arrays may be any array of the right shape.
    """
    third = 1.0 / 3.0
    for i in range(q.shape[0]):
        m = c1 * mass[i]
        for c in range(3):
            d1 = v[i, c] - v_prev[i, c]
            if bdf2:
                wi = third * (q[i, c] - q_prev[i, c]) + a * v[i, c]
            else:
                wi = a * v[i, c]
            w[i, c] = wi
            p[i, c] = wi + a * d1
            if order == 0:
                x = d1
            else:
                d2 = v_prev[i, c] - v_prev2[i, c]
                if order == 1:
                    x = 2.0 * d1 - d2
                else:
                    d3 = v_prev2[i, c] - v_prev3[i, c]
                    if order == 2:
                        x = 3.0 * d1 - 3.0 * d2 + d3
                    else:
                        d4 = v_prev3[i, c] - v_prev4[i, c]
                        x = 4.0 * d1 - 6.0 * d2 + 4.0 * d3 - d4
            dv[i, c] = x
            rhs[i, c] = m * d1
            packed[i, c] = q[i, c]
            packed[i, 3 + c] = v[i, c]
            packed[i, 6 + c] = wi
            packed[i, 9 + c] = wi + a * d1
            packed[i, 12 + c] = x if free[i] else 0.0


@njit(**_OPTS)
def set_warm_start(nodes, values, free, dv, packed):
    """The CG warm start of ``nodes`` set to ``values`` (len(nodes), 3) in ``dv`` and in
    ``packed``'s warm-start columns (as :func:`predict` writes them; fixed rows stay zero)."""
    for k in range(nodes.shape[0]):
        i = nodes[k]
        if free[i]:
            for c in range(3):
                dv[i, c] = values[k, c]
                packed[i, 12 + c] = values[k, c]


@njit(**_OPTS)
def extrapolation_errors(v, v_prev, v_prev2, v_prev3, v_prev4, dv, max_order, use_max, out, skip):
    """How well each warm start of :func:`predict` (degree 0…``max_order``) would have
    predicted ``dv``, this step's solution: ``out[k]`` is the largest node error
    (``use_max``) or the root sum of squares, over the nodes not flagged in ``skip``
    (bool (n,); empty: every node). Unused history arrays may be anything."""
    for k in range(4):
        out[k] = 0.0
    some = skip.shape[0] > 0
    for i in range(v.shape[0]):
        if some and skip[i]:
            continue
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        e3 = 0.0
        for c in range(3):
            d1 = v[i, c] - v_prev[i, c]
            x = dv[i, c]
            g0 = d1 - x
            e0 += g0 * g0
            if max_order >= 1:
                d2 = v_prev[i, c] - v_prev2[i, c]
                g1 = 2.0 * d1 - d2 - x
                e1 += g1 * g1
                if max_order >= 2:
                    d3 = v_prev2[i, c] - v_prev3[i, c]
                    g2 = 3.0 * d1 - 3.0 * d2 + d3 - x
                    e2 += g2 * g2
                    if max_order >= 3:
                        d4 = v_prev3[i, c] - v_prev4[i, c]
                        g3 = 4.0 * d1 - 6.0 * d2 + 4.0 * d3 - d4 - x
                        e3 += g3 * g3
        if use_max:
            out[0] = max(out[0], e0)
            out[1] = max(out[1], e1)
            out[2] = max(out[2], e2)
            out[3] = max(out[3], e3)
        else:
            out[0] += e0
            out[1] += e1
            out[2] += e2
            out[3] += e3
    for k in range(4):
        out[k] = np.sqrt(out[k])


@njit(**_OPTS)
def add_scaled(y, x, a):
    """y += a x."""
    for i in range(y.shape[0]):
        y[i, 0] += a * x[i, 0]
        y[i, 1] += a * x[i, 1]
        y[i, 2] += a * x[i, 2]


@njit(**_OPTS)
def advance(q, q_prev, v, dv, a, bdf2, q1, v1):
    """v1 = v + dv; q1 = (4 q - q_prev)/3 + a v1 (BDF2) or q + a v1 (backward Euler)."""
    third = 1.0 / 3.0
    for i in range(q.shape[0]):
        for c in range(3):
            vn = v[i, c] + dv[i, c]
            v1[i, c] = vn
            if bdf2:
                q1[i, c] = third * (4.0 * q[i, c] - q_prev[i, c]) + a * vn
            else:
                q1[i, c] = q[i, c] + a * vn


@njit(**_OPTS)
def max_speed(v):
    """Largest node speed and its node; NaN-aware (a NaN wins)."""
    best = -1.0
    node = 0
    for i in range(v.shape[0]):
        s = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if not (s == s):
            return np.nan, i
        if s > best:
            best = s
            node = i
    return np.sqrt(best), node


# -- a sampled trajectory between its samples (heartsteer.dynamics.motion) --------

@njit(**_OPTS)
def hermite(p0, v0, p1, v1, h00, h10, h01, h11, out):
    """out = h00 p0 + h10 v0 + h01 p1 + h11 v1 for every node, in that order (as
    :func:`hermite_rows`)."""
    for i in range(p0.shape[0]):
        for c in range(3):
            out[i, c] = h00 * p0[i, c] + h10 * v0[i, c] + h01 * p1[i, c] + h11 * v1[i, c]


@njit(**_OPTS)
def hermite_rows(positions, velocities, i, h00, h10, h01, h11, exact, nodes, out):
    """For each time t and node k: ``out[t, k] = h00 p0 + h10 v0 + h01 p1 + h11 v1`` of node
    ``nodes[k]`` between samples ``i[t]`` and ``i[t] + 1``, in that order, or the sample
    itself where ``exact[t]`` is 0 (p0) or 1 (p1) (:func:`heartsteer.dynamics.motion.interpolate`)."""
    for t in range(i.shape[0]):
        a = i[t]
        for k in range(nodes.shape[0]):
            c = nodes[k]
            for d in range(3):
                if exact[t] == 0:
                    out[t, k, d] = positions[a, c, d]
                elif exact[t] == 1:
                    out[t, k, d] = positions[a + 1, c, d]
                else:
                    out[t, k, d] = (h00[t] * positions[a, c, d] + h10[t] * velocities[a, c, d]
                                    + h01[t] * positions[a + 1, c, d] + h11[t] * velocities[a + 1, c, d])
