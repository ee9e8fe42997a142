"""The numba candidate search of the locally optimal controller against its numpy formula.

``reference_choose`` is the controller's search written over paths × candidates in
numpy (how it was first built); every step of real controlled runs, ball targets and
in-plane slice targets, is checked against it.
"""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control import image_target_set, run_control
from heartsteer.control import locally_optimal as lo
from heartsteer.control._blocks import mv

from ._models import shell_slice_targets


def unit_perpendicular(r_hat, normal, plane):
    """A unit vector ⟂ ``r_hat`` (and ⟂ ``normal`` for plane targets, i.e. in the slice plane).

    For a plane target whose ``r_hat`` is the normal itself (or zero), any in-plane unit vector."""
    out = np.zeros_like(r_hat)
    for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])):
        need = np.linalg.norm(out, axis=1) < 0.5
        if not need.any():
            break
        other = np.where(plane[:, None], normal, axis[None])
        cand = np.cross(other, r_hat)
        bad = np.linalg.norm(cand, axis=1) < 1e-6
        cand = np.where((plane & bad)[:, None], np.cross(normal, axis[None]), cand)
        norm = np.linalg.norm(cand, axis=1)
        ok = need & (norm > 1e-6)
        out[ok] = cand[ok] / norm[ok, None]
    return out



def reference_choose(self, k, active, q, qh, Ginv):
    """Chosen candidates of the active paths at local step ``k``; returns the wanted
    displacements ``q_θ - q̂`` (len(active), 3), every candidate's and their J.

    ``q`` holds every node's current position, ``qh`` (A, 3) the active nodes'
    uncontrolled next positions, ``Ginv`` (A, 3, 3) the inverse of each node's own
    response block (for u_θ in J)."""
    g, o = self.g, self.o
    c = g.node[active]
    qi, qd = q[c], g.target[active]
    proj, plane = g.proj[active], g.plane[active]
    e = mv(proj, qd - qi)
    dist = np.linalg.norm(e, axis=1)
    # Radius vector length and direction.
    rpar = self.rpar[k, active]
    ell = self.ell[k, active]
    eff = self.ell_eff[k, active]
    static = self.static[active]
    if o.length_ratio.mode == "window":
        L = self.L_window[active]
    else:
        L = np.clip(self.delta[active] * dist / self._denominator(k, active), 0.0, self.L_cap[active])
    if o.length_ratio.ramp > 0:
        L = 1.0 + (L - 1.0) * np.minimum(1.0, (k - g.start[active] + 1) / (o.length_ratio.ramp * self.N[active]))
    R_len = L * eff
    e_hat = e / np.where(dist > 0, dist, 1.0)[:, None]
    normal = g.normal[active]
    use_pilot = (ell > 1e-12 * np.maximum(eff, 1e-300)) & ~static
    r_hat = np.where(use_pilot[:, None], rpar / np.where(ell > 0, ell, 1.0)[:, None], e_hat)
    zero_dir = np.linalg.norm(r_hat, axis=1) == 0
    if zero_dir.any():
        fallback = unit_perpendicular(normal[zero_dir], normal[zero_dir], plane[zero_dir])
        fallback[~plane[zero_dir]] = (1.0, 0.0, 0.0)
        r_hat[zero_dir] = fallback
    ecomp = np.einsum("pi,pi->p", e, r_hat)
    perp = e - ecomp[:, None] * r_hat
    pn = np.linalg.norm(perp, axis=1)
    tiny = pn <= 1e-9 * np.maximum(dist, 1e-300)
    perp_hat = perp / np.where(tiny, 1.0, pn)[:, None]
    if tiny.any():
        perp_hat[tiny] = unit_perpendicular(r_hat[tiny], normal[tiny], plane[tiny])
    phi = np.arctan2(np.where(tiny, 0.0, pn), ecomp)
    # Seek-angle range growing over the window.
    i = k - g.start[active]
    frac = np.minimum(1.0, (i + 1) / (o.seek_angle.ramp * self.N[active]))
    t0 = np.deg2rad(o.seek_angle.start_deg)
    theta_max = self.theta_max[active]
    if self.factor is not None:
        # At most `factor` times the turn the drag needs (at the start or now, whichever
        # is larger: a pilot that curves away from the target widens it).
        turn = np.maximum(self.turn0[active], self._turn(k, active, qi))
        theta_max = np.minimum(theta_max, np.maximum(self.factor[active] * turn, max(t0, 1e-5)))
    theta_i = t0 + (np.maximum(theta_max, t0) - t0) * frac
    K = o.seek_angle.candidates
    base = np.linspace(-1.0, 1.0, K) if K > 1 else np.zeros(1)
    theta = np.concatenate([base[None] * theta_i[:, None],
                            np.clip(phi, -theta_i, theta_i)[:, None]], axis=1)   # (A, K+1)
    dirs = (np.cos(theta)[:, :, None] * r_hat[:, None, :]
            + np.sin(theta)[:, :, None] * perp_hat[:, None, :])
    # Out of the slice plane the node follows its free motion.
    free_part = (qh - qi) - mv(proj, qh - qi)
    cand = qi[:, None] + R_len[:, None, None] * dirs + free_part[:, None]
    du = cand - qh[:, None]
    u = np.einsum("pij,pkj->pki", Ginv, du)
    miss = np.einsum("pij,pkj->pki", proj, cand - qd[:, None])
    if o.gamma is not None:
        gamma = np.full(len(active), o.gamma)
    else:
        scale = np.trace(Ginv, axis1=1, axis2=2) / 3.0
        gamma = o.gamma_relative / np.maximum(scale, 1e-300) ** 2
    J = (o.beta * g.weight[active])[:, None] * np.einsum("pki,pki->pk", miss, miss) \
        + gamma[:, None] * np.einsum("pki,pki->pk", u, u)
    best = np.argmin(J, axis=1)
    rows = np.arange(len(active))
    self.chosen[active] = cand[rows, best]
    return du[rows, best], du, J


def _checked_runs(monkeypatch):
    """Patch ``LocallyOptimal.choose`` to compare the numba search with the reference."""
    calls = []
    fast = lo.LocallyOptimal.choose

    def both(self, k, active, q, qh, Ginv):
        du = fast(self, k, active, q, qh, Ginv)
        chosen = self.chosen[active].copy()
        _, du_all, J = reference_choose(self, k, active, q, qh, Ginv)
        # The numba pick is one of the candidates, with the least J up to round-off (two
        # candidates a µrad apart may swap).
        scale = max(1.0, float(np.abs(q).max()))
        gap = np.abs(du_all - du[:, None]).max(axis=2)
        pick = np.argmin(gap, axis=1)
        rows = np.arange(len(active))
        assert np.all(gap[rows, pick] <= 1e-9 * scale)
        assert np.all(J[rows, pick] <= J.min(axis=1) * (1 + 1e-9) + 1e-300)
        np.testing.assert_allclose(chosen - du, self.chosen[active] - du_all[rows, np.argmin(J, axis=1)],
                                   rtol=0, atol=1e-9 * scale)   # the same q̂
        self.chosen[active] = chosen
        calls.append(len(active))
        return du

    monkeypatch.setattr(lo.LocallyOptimal, "choose", both)
    return calls


@pytest.mark.parametrize("section", [{}, {"length_ratio": {"mode": "window", "ramp": 0.3}},
                                     {"length_ratio": {"ramp": 0.0}},
                                     {"length_ratio": {"mode": "path"}, "gamma": 1e-3},
                                     {"seek_angle": {"max_factor": None}}])
def test_search_matches_numpy_on_the_fig3_drags(fig3, monkeypatch, section):
    calls = _checked_runs(monkeypatch)
    run = run_control(fig3.model, fig3.pilot, fig3.targets(), fig3.options(**section), solver=fig3.solver)
    assert len(calls) > 20 and np.isfinite(run.error_mm).all()


def test_search_matches_numpy_on_slice_targets(fig3, monkeypatch):
    """In-plane targets (one with its pilot step along the normal: no in-plane radius vector)."""
    calls = _checked_runs(monkeypatch)
    model, pilot = fig3.model, fig3.pilot
    table = shell_slice_targets(pilot)
    ts = image_target_set(table, pilot, fixed=model.fixed)
    run = run_control(model, pilot, ts, fig3.options().for_image_targets(), solver=fig3.solver)
    assert len(calls) > 20 and np.isfinite(run.error_mm).all()
