"""The per-step candidate search of the locally optimal controller, as one numba pass.

:meth:`heartsteer.control.locally_optimal.LocallyOptimal.choose` calls :func:`choose`
once per controlled step with every active path. Path by path it does what the
controller's docstring (steps 2-4) describes: the length ratio L and the radius
vector R_i from the pilot's step, the K seek-angle candidates (plus the exact angle
toward the target, clamped) in the plane of R_i and the target direction, their
forces ``u = G⁻¹ (q_θ - q̂)`` and ``J = β w |P (q_θ - q_d)|² + γ |u|²``, and the
argmin. As numpy over paths × candidates the same search took dozens of small array
operations a step, each mostly overhead; here it is one pass (``bench/control_overhead.py``
times it, ``parts_s.choose``). ``tests/unit/control/test_choose.py`` checks it against the
numpy formula.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_OPTS = dict(cache=True, nogil=True, boundscheck=False, error_model="numpy")


@njit(**_OPTS)
def _mv3(m, x0, x1, x2):
    return (m[0, 0] * x0 + m[0, 1] * x1 + m[0, 2] * x2,
            m[1, 0] * x0 + m[1, 1] * x1 + m[1, 2] * x2,
            m[2, 0] * x0 + m[2, 1] * x1 + m[2, 2] * x2)


@njit(**_OPTS)
def _unit_perpendicular(r0, r1, r2, n0, n1, n2, plane):
    """A unit vector ⟂ r (and ⟂ the normal n for plane targets), trying the axes x, y, z in
    turn; zero if none."""
    for axis in range(3):
        a0 = 1.0 if axis == 0 else 0.0
        a1 = 1.0 if axis == 1 else 0.0
        a2 = 1.0 if axis == 2 else 0.0
        if plane:
            o0, o1, o2 = n0, n1, n2
        else:
            o0, o1, o2 = a0, a1, a2
        c0 = o1 * r2 - o2 * r1
        c1 = o2 * r0 - o0 * r2
        c2 = o0 * r1 - o1 * r0
        if plane and np.sqrt(c0 * c0 + c1 * c1 + c2 * c2) < 1e-6:
            c0 = n1 * a2 - n2 * a1
            c1 = n2 * a0 - n0 * a2
            c2 = n0 * a1 - n1 * a0
        norm = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if norm > 1e-6:
            return c0 / norm, c1 / norm, c2 / norm
    return 0.0, 0.0, 0.0


@njit(**_OPTS)
def choose(k, active, node, q, qh, ginv, target, proj, plane, normal, rpar, ell, eff, static,
           window_mode, path_mode, L_window, delta, s_rem, pilot_end, pilot_k, loop_guard, L_cap,
           start, n_steps, seek_ramp, t0, theta_max, factor, turn0, base, beta, weight,
           gamma, gamma_relative, length_ramp, chosen, du_out):
    """Chosen candidate of each active path at local step ``k``.

    Per path p (arrays of length P, indexed by ``active``): ``rpar``, ``ell``, ``eff`` and
    ``s_rem`` are this step's in-plane pilot step, its length, the step profile and the
    remaining pilot path; ``pilot_k`` the pilot's position now. ``factor`` is empty when
    the seek range has no turn limit; ``gamma`` NaN for the relative γ; ``length_ramp``
    the fraction of a window over which L eases in from 1 (0: at once). Per active path a:
    ``qh[a]`` is the uncontrolled next position and ``ginv[a]`` the inverse of the node's
    own response block. Writes ``chosen[p]`` (q_θ) and ``du_out[a]`` (q_θ - q̂).
    """
    n_cand = base.shape[0] + 1
    cos_j = np.empty(n_cand)
    sin_j = np.empty(n_cand)
    cand = np.empty((3, n_cand))
    cost = np.empty(n_cand)
    has_factor = factor.shape[0] > 0
    floor_t0 = max(t0, 1e-5)
    for a in range(active.shape[0]):
        p = active[a]
        c = node[p]
        P = proj[p]
        qi0, qi1, qi2 = q[c, 0], q[c, 1], q[c, 2]
        e0, e1, e2 = _mv3(P, target[p, 0] - qi0, target[p, 1] - qi1, target[p, 2] - qi2)
        dist = np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        st = static[p]
        # the pilot's remaining displacement (in-plane)
        d0, d1, d2 = _mv3(P, pilot_end[p, 0] - pilot_k[p, 0], pilot_end[p, 1] - pilot_k[p, 1],
                          pilot_end[p, 2] - pilot_k[p, 2])
        disp = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if window_mode:
            L = L_window[p]
        else:
            rem = s_rem[p]
            if path_mode:
                den = rem
            elif st:
                den = rem
            else:
                den = max(disp, loop_guard * rem)
            if not den > 0.0:
                den = np.inf
            L = min(max(delta[p] * dist / den, 0.0), L_cap[p])
        if length_ramp > 0.0:
            # L eases in from 1 (the pilot's own step): the node leaves its pilot motion
            # without a jolt, as the seek angle eases in from start_deg
            L = 1.0 + (L - 1.0) * min(1.0, (k - start[p] + 1) / (length_ramp * n_steps[p]))
        R_len = L * eff[p]
        inv_dist = 1.0 / dist if dist > 0.0 else 1.0
        n0, n1, n2 = normal[p, 0], normal[p, 1], normal[p, 2]
        pl = plane[p]
        ell_p = ell[p]
        if ell_p > 1e-12 * max(eff[p], 1e-300) and not st:
            inv_ell = 1.0 / ell_p if ell_p > 0.0 else 1.0
            r0, r1, r2 = rpar[p, 0] * inv_ell, rpar[p, 1] * inv_ell, rpar[p, 2] * inv_ell
        else:
            r0, r1, r2 = e0 * inv_dist, e1 * inv_dist, e2 * inv_dist
        if np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) == 0.0:
            if pl:
                r0, r1, r2 = _unit_perpendicular(n0, n1, n2, n0, n1, n2, pl)
            else:
                r0, r1, r2 = 1.0, 0.0, 0.0
        ecomp = e0 * r0 + e1 * r1 + e2 * r2
        s0, s1, s2 = e0 - ecomp * r0, e1 - ecomp * r1, e2 - ecomp * r2
        pn = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        tiny = pn <= 1e-9 * max(dist, 1e-300)
        if tiny:
            s0, s1, s2 = _unit_perpendicular(r0, r1, r2, n0, n1, n2, pl)
            phi = np.arctan2(0.0, ecomp)
        else:
            s0, s1, s2 = s0 / pn, s1 / pn, s2 / pn
            phi = np.arctan2(pn, ecomp)
        # the seek-angle range, growing over the window
        frac = min(1.0, (k - start[p] + 1) / (seek_ramp * n_steps[p]))
        tmax = theta_max[p]
        if has_factor:
            norm = disp * dist
            if st or norm <= 0.0:
                turn = np.pi
            else:
                cosang = (d0 * e0 + d1 * e1 + d2 * e2) / max(norm, 1e-300)
                turn = np.arccos(min(max(cosang, -1.0), 1.0))
            turn = max(turn0[p], turn)
            tmax = min(tmax, max(factor[p] * turn, floor_t0))
        theta_i = t0 + (max(tmax, t0) - t0) * frac
        # out of the slice plane the node follows its free motion
        h0, h1, h2 = qh[a, 0], qh[a, 1], qh[a, 2]
        g0, g1, g2 = h0 - qi0, h1 - qi1, h2 - qi2
        pg0, pg1, pg2 = _mv3(P, g0, g1, g2)
        f0, f1, f2 = g0 - pg0, g1 - pg1, g2 - pg2
        G = ginv[a]
        if gamma == gamma:
            gam = gamma
        else:
            scale = (G[0, 0] + G[1, 1] + G[2, 2]) / 3.0
            gam = gamma_relative / max(scale, 1e-300) ** 2
        bw = beta * weight[p]
        # the samples are evenly spaced (base = linspace(-1, 1, K)): their cosines and sines
        # by rotation from the first, two trigonometric calls per path instead of 2K
        ct = np.cos(base[0] * theta_i)
        sn = np.sin(base[0] * theta_i)
        step = (base[1] - base[0]) * theta_i if n_cand > 2 else 0.0
        cd = np.cos(step)
        sd = np.sin(step)
        for j in range(n_cand):
            if j == n_cand - 1:
                theta = min(max(phi, -theta_i), theta_i)
                ct = np.cos(theta)
                sn = np.sin(theta)
            elif j > 0:
                ct, sn = ct * cd - sn * sd, sn * cd + ct * sd
            cos_j[j] = ct
            sin_j[j] = sn
        # the candidates and their J, with no dependence between them (vectorized)
        G00, G01, G02, G10, G11, G12, G20, G21, G22 = (G[0, 0], G[0, 1], G[0, 2], G[1, 0], G[1, 1], G[1, 2],
                                                       G[2, 0], G[2, 1], G[2, 2])
        P00, P01, P02, P10, P11, P12, P20, P21, P22 = (P[0, 0], P[0, 1], P[0, 2], P[1, 0], P[1, 1], P[1, 2],
                                                       P[2, 0], P[2, 1], P[2, 2])
        t0_, t1_, t2_ = target[p, 0], target[p, 1], target[p, 2]
        for j in range(n_cand):
            ct = cos_j[j]
            sn = sin_j[j]
            c0 = qi0 + R_len * (ct * r0 + sn * s0) + f0
            c1 = qi1 + R_len * (ct * r1 + sn * s1) + f1
            c2 = qi2 + R_len * (ct * r2 + sn * s2) + f2
            x0, x1, x2 = c0 - h0, c1 - h1, c2 - h2
            u0 = G00 * x0 + G01 * x1 + G02 * x2
            u1 = G10 * x0 + G11 * x1 + G12 * x2
            u2 = G20 * x0 + G21 * x1 + G22 * x2
            y0, y1, y2 = c0 - t0_, c1 - t1_, c2 - t2_
            m0 = P00 * y0 + P01 * y1 + P02 * y2
            m1 = P10 * y0 + P11 * y1 + P12 * y2
            m2 = P20 * y0 + P21 * y1 + P22 * y2
            cand[0, j] = c0
            cand[1, j] = c1
            cand[2, j] = c2
            cost[j] = bw * (m0 * m0 + m1 * m1 + m2 * m2) + gam * (u0 * u0 + u1 * u1 + u2 * u2)
        best = np.inf
        jb = 0
        for j in range(n_cand):
            if j == 0 or cost[j] < best:
                best = cost[j]
                jb = j
        b0, b1, b2 = cand[0, jb], cand[1, jb], cand[2, jb]
        chosen[p, 0] = b0
        chosen[p, 1] = b1
        chosen[p, 2] = b2
        du_out[a, 0] = b0 - h0
        du_out[a, 1] = b1 - h1
        du_out[a, 2] = b2 - h2
