"""Vector-Jacobian products of the engine's linearized BDF2 step (numba).

The step of :class:`heartsteer.dynamics.integrators.BDF2` solves ``G(Δv; z) = 0``,

    G = A(q) Δv - rhs(q, v, q_prev, v_prev, u),

whose spring part, for a spring (i, j) with relative vectors d = q_i - q_j,
v_r, q_pr, v_pr and x = Δv_i - Δv_j, adds ``r_s`` to row i and ``-r_s`` to row j:

    r_s = S(d) x - a [ f_s(d, v_r) + K̃(d) w + C(d, v_r, p) ],
    w = (d - q_pr)/3 + a v_r   (backward Euler: w = a v_r),   p = a (v_r - v_pr) + w,

with S = b k c I + (a k_d + b k (1 - c)) n nᵀ, c = max(1 - l0/|d|, 0) (the buckling
clamp), f_s = -(k (|d| - l0) + k_d v_r·n) n, K̃ w = -k (c w + (1 - c)(w·n) n), and C
the second-order correction of the engine's linearization (:mod:`heartsteer.dynamics.integrators`).
:func:`spring_vjp` adds ``μᵀ ∂G/∂z`` for z = q, v, q_prev, v_prev, computed by hand
(reverse mode) from these formulas; a test checks the resulting gradient against
central finite differences. If the engine's step changes, this file must follow.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(**_OPTS)
def spring_vjp(q, v, qp, vp, dv, mu, index, rest, stiffness, damping, a, b, bdf2,
               gq, gv, gqp, gvp):
    """Add μᵀ ∂G/∂(q, v, q_prev, v_prev) of the spring terms to gq, gv, gqp, gvp (n, 3)."""
    d = np.empty(3)
    vr = np.empty(3)
    w = np.empty(3)
    p = np.empty(3)
    x = np.empty(3)
    y = np.empty(3)
    nv = np.empty(3)
    Gn = np.empty(3)
    Gw = np.empty(3)
    Gp = np.empty(3)
    Gvr = np.empty(3)
    third = 1.0 / 3.0
    for s in range(index.shape[0]):
        i = index[s, 0]
        j = index[s, 1]
        for c3 in range(3):
            d[c3] = q[i, c3] - q[j, c3]
            vr[c3] = v[i, c3] - v[j, c3]
            x[c3] = dv[i, c3] - dv[j, c3]
            y[c3] = mu[i, c3] - mu[j, c3]
            if bdf2:
                w[c3] = (d[c3] - (qp[i, c3] - qp[j, c3])) * third + a * vr[c3]
            else:
                w[c3] = a * vr[c3]
            p[c3] = a * (vr[c3] - (vp[i, c3] - vp[j, c3])) + w[c3]
        length = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        inv = 1.0 / length
        for c3 in range(3):
            nv[c3] = d[c3] * inv
        k = stiffness[s]
        kd = damping[s]
        l0 = rest[s]
        c_true = 1.0 - l0 * inv
        if c_true > 0.0:
            c = c_true
            dc = l0 * inv * inv
            gc = 0.0
            dgc = 0.0
        else:
            c = 0.0
            dc = 0.0
            gc = k * c_true
            dgc = k * l0 * inv * inv
        yn = y[0] * nv[0] + y[1] * nv[1] + y[2] * nv[2]
        xn = x[0] * nv[0] + x[1] * nv[1] + x[2] * nv[2]
        wn = w[0] * nv[0] + w[1] * nv[1] + w[2] * nv[2]
        vn = vr[0] * nv[0] + vr[1] * nv[1] + vr[2] * nv[2]
        pn = p[0] * nv[0] + p[1] * nv[1] + p[2] * nv[2]
        yx = y[0] * x[0] + y[1] * x[1] + y[2] * x[2]
        yw = y[0] * w[0] + y[1] * w[1] + y[2] * w[2]
        A1 = y[0] * p[0] + y[1] * p[1] + y[2] * p[2]
        B1 = vr[0] * p[0] + vr[1] * p[1] + vr[2] * p[2]
        al = a * kd + b * k * (1.0 - c)
        mag = k * (length - l0) + kd * vn
        kdl = kd * inv
        # d/d len of every term at fixed n
        Glen = (b * k * dc * (yx - yn * xn)            # S(d) x
                + a * k * yn                           # -a f_s
                + a * k * dc * (yw - wn * yn)          # -a K̃ w
                + a * (dgc * (A1 - yn * pn)            # -a C
                       - kdl * inv * (vn * A1 + yn * B1 - 2.0 * vn * yn * pn)))
        for c3 in range(3):
            Gn[c3] = (al * (y[c3] * xn + x[c3] * yn)
                      + a * (kd * vr[c3] * yn + mag * y[c3])
                      + a * k * (1.0 - c) * (w[c3] * yn + y[c3] * wn)
                      + a * (gc * (-pn * y[c3] - yn * p[c3])
                             + kdl * (A1 * vr[c3] + B1 * y[c3]
                                      - 2.0 * (yn * pn * vr[c3] + vn * pn * y[c3] + vn * yn * p[c3]))))
            Gw[c3] = a * k * (c * y[c3] + (1.0 - c) * yn * nv[c3])
            Gp[c3] = a * (gc * (y[c3] - yn * nv[c3])
                          + kdl * (vn * y[c3] + yn * vr[c3] - 2.0 * vn * yn * nv[c3]))
            Gvr[c3] = (a * kd * yn * nv[c3]
                       + a * kdl * (A1 * nv[c3] + yn * p[c3] - 2.0 * yn * pn * nv[c3]))
        gnn = Gn[0] * nv[0] + Gn[1] * nv[1] + Gn[2] * nv[2]
        for c3 in range(3):
            gd = (Gn[c3] - gnn * nv[c3]) * inv + Glen * nv[c3]
            gwp = Gw[c3] + Gp[c3]
            if bdf2:
                gd += third * gwp
            g_vr = Gvr[c3] + a * gwp + a * Gp[c3]
            gq[i, c3] += gd
            gq[j, c3] -= gd
            gv[i, c3] += g_vr
            gv[j, c3] -= g_vr
            if bdf2:
                gqp[i, c3] -= third * gwp
                gqp[j, c3] += third * gwp
            g_vp = -a * Gp[c3]
            gvp[i, c3] += g_vp
            gvp[j, c3] -= g_vp
