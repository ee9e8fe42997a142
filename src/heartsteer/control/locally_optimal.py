"""The locally optimal controller of Jeon & Choi (ARCHITECTURE §8): the search of one
step (:class:`LocallyOptimal`) and one run of a window group with it (:func:`run_attempt`).

For a path (control node c, target q_d due at step T + N):

1. **Window.** From the edit (α rule or explicit) or the image frame time; windows
   that start inside an earlier one are merged (:func:`~heartsteer.control.targets.plan_windows`).
2. **Radius vectors** ``R_i = L (q^pilot_{i+1} - q^pilot_i)`` with the pilot's step of
   node c (in-plane part for slice targets). ``length_ratio.mode: window`` fixes the
   paper's ``L = δ |q_0 - q_d| / |q_0 - q^pilot_N|`` at the window start; ``step``
   (default) re-evaluates the same ratio every step, remaining distance over the
   pilot's remaining displacement, so the node arrives at the window end (feedback)
   and keeps the pilot's pattern when the pilot meanders; ``path`` uses the
   remaining path length instead. Guards: the displacement is at least
   ``loop_guard`` × the remaining path; L grows at most ``max_growth``-fold over the
   window; a pilot that barely moves (path < ``static_guard`` × distance) gets a
   uniform step profile.
3. **Candidates** ``q_θ = q_i + Rot(θ) R_i``, θ in ``[-Θ_i, Θ_i]`` (K samples plus
   the exact angle toward the target, clamped), rotating in the plane of R_i and
   ``q_d - q_i``. Θ_i grows linearly from ``start_deg`` over ``ramp`` of the window
   to Θ_max = min(``max_deg``, ``max_factor`` × the turn the drag needs), the turn
   being the angle between the pilot's remaining displacement and the direction to
   the target (at the start, or now if larger): the node turns at a steady rate,
   which keeps the sideways force even (close to the minimum effort).
4. **Force of a candidate** ``u_θ = G⁻¹ (q_θ - q̂_{i+1})`` with q̂ the uncontrolled
   step and G the response ``∂q_{i+1}/∂u``. Eq. 16 is ``G = c h² / m`` (``response:
   mass``; c = 4/9 for BDF2, 1 for its first, backward-Euler step). ``calibrated``
   (default) uses the step's own matrix: Γ = a² Pᵀ A⁻¹ W among all control nodes
   (:mod:`heartsteer.control._response`), probed at each window start (and again when
   the response drifts); θ minimizes ``J = β w |q_θ - q_d|² + γ |u_θ|²`` node by node
   with the node's own block of Γ, then the forces that move *all* active nodes onto
   their chosen candidates together are solved from Γ (neighbouring control nodes
   would otherwise fight each other); ``|u|`` is clamped to F_max.
5. **The step** (``step: exact``, default): the engine takes the uncontrolled step
   (q̂ exactly), the force's effect is added by a second solve on the same matrix
   (:mod:`heartsteer.control._stepper`), and a node that misses its candidate by more
   than ``correction_tolerance`` gets up to ``step_corrections`` re-solves (and
   ``landing_corrections`` at its last step). ``step: predict`` estimates q̂ from the
   last step and lets the engine take one step with the force (cheaper, no in-step
   correction; its CG starts the control nodes where the response model moves them).
6. **Target set D** (ball, or in-plane cylinder: slice targets only count and only
   steer the in-plane error; the through-plane motion is left to the dynamics): the
   retries of a path that misses it, and what a window that diverges runs instead, are
   the driver's (:mod:`heartsteer.control.driver`, :mod:`heartsteer.control.fallbacks`).
7. **Spread**: the force of node c is applied as ``W[:, c] f`` (§8.7), the radius
   limited to half the distance to the nearest other control node.
8. **Exactness**: the force stored is the force applied; in exact mode the step is
   the engine's step plus the exact linear response to the force (to the engine's
   solver tolerance), in predict mode it is the engine's step with the force.
9. **Feedforward** (``feedforward.enabled``, dragged targets): a second pass that
   re-times the push (:mod:`heartsteer.control.feedforward`); :func:`run_attempt` takes
   its force and steers off the motion it gives.

Everything is vectorized over the paths of a group (numpy arrays over paths ×
candidates; one sparse product spreads all forces; one sparse LU solve gives all
forces; one CG solve gives the response of the whole mesh to all of them).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from heartsteer.control import _blocks, _choose
from heartsteer.control._blocks import clamp_forces, mv, norms, spread_forces
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.guards import VolumeGuard
from heartsteer.control.options import ControlOptions
from heartsteer.control.records import Attempt, Effort, Recorder
from heartsteer.control.window import Group
from heartsteer.dynamics.model import Model, State

_F = NDArray[np.float64]
_EMPTY = np.zeros(0)


class LocallyOptimal:
    """The §8 controller for the paths of one window group, vectorized over paths.

    Built per attempt with that attempt's ``theta_max`` (rad), ``delta`` and seek-angle
    ``factor`` per path. Call :meth:`start_paths` when paths open and :meth:`choose`
    once per step: it returns each active node's wanted displacement off its free motion.
    """

    def __init__(self, model: Model, group: Group, options: ControlOptions,
                 theta_max: _F, delta: _F, factor: _F | None = None) -> None:
        self.model, self.g, self.o = model, group, options
        self.theta_max = theta_max.copy()
        self.delta = delta
        self.factor = factor
        P, S = group.n_paths, group.n_steps
        self.dp = np.diff(group.pilot, axis=0)                        # (S, P, 3)
        self.rpar = np.einsum("pij,spj->spi", group.proj, self.dp)    # in-plane pilot steps
        self.ell = np.linalg.norm(self.rpar, axis=2)                  # (S, P)
        k = np.arange(S)[:, None]
        self.mask = (k >= group.start[None]) & (k < group.end[None])
        self.N = np.maximum(group.end - group.start, 1)
        self.S_total = np.where(self.mask, self.ell, 0.0).sum(axis=0)
        self.pilot_end = group.pilot[group.end, np.arange(P)]
        # Per-path quantities fixed when the path starts (they need q_0).
        self.D0 = np.zeros(P)
        self.static = np.zeros(P, bool)
        self.L_window = np.ones(P)
        self.ell_eff = np.zeros((S, P))
        self.s_rem = np.zeros((S + 1, P))   # remaining pilot path Σ ℓ
        self.L_cap = np.full(P, np.inf)
        self.turn0 = np.full(P, np.pi)
        self.chosen = np.zeros((P, 3))
        K = options.seek_angle.candidates
        self._base = np.linspace(-1.0, 1.0, K) if K > 1 else np.zeros(1)

    def start_paths(self, new: NDArray[np.int64], q: _F) -> None:
        """Fix D0, the step profile and L for paths starting now (``q`` current positions)."""
        g, o = self.g, self.o
        q0 = q[g.node[new]]
        proj = g.proj[new]
        D0 = np.linalg.norm(mv(proj, g.target[new] - q0), axis=1)
        S_tot = self.S_total[new]
        N = self.N[new]
        static = S_tot < o.length_ratio.static_guard * D0
        floor = o.length_ratio.static_guard * np.maximum(S_tot, D0) / N
        ell = self.ell[:, new]
        eff = np.where(static[None], (D0 / N)[None], np.maximum(ell, floor[None]))
        eff = np.where(self.mask[:, new], eff, 0.0)
        self.ell_eff[:, new] = eff
        self.s_rem[:-1, new] = np.cumsum(eff[::-1], axis=0)[::-1]
        disp = np.linalg.norm(mv(proj, q0 - self.pilot_end[new]), axis=1)
        denom = np.where(static, eff.sum(axis=0), np.maximum(disp, o.length_ratio.loop_guard * S_tot))
        self.L_window[new] = np.where(denom > 0, self.delta[new] * D0 / np.where(denom > 0, denom, 1.0), 1.0)
        self.D0[new] = D0
        self.static[new] = static
        L0 = self.delta[new] * D0 / self._denominator(g.start[new], new)
        self.L_cap[new] = o.length_ratio.max_growth * np.maximum(L0, 1e-12)
        if self.factor is not None:
            self.turn0[new] = self._turn(g.start[new], new, q0)

    def _turn(self, k, sel, q_nodes) -> _F:
        """Angle between the pilot's remaining displacement and the direction to the target."""
        g = self.g
        proj = g.proj[sel]
        pilot_disp = mv(proj, self.pilot_end[sel] - g.pilot[k, sel])
        to_target = mv(proj, g.target[sel] - q_nodes)
        norm = np.linalg.norm(pilot_disp, axis=1) * np.linalg.norm(to_target, axis=1)
        cosang = np.einsum("pi,pi->p", pilot_disp, to_target) / np.maximum(norm, 1e-300)
        turn = np.arccos(np.clip(cosang, -1.0, 1.0))
        return np.where(self.static[sel] | (norm <= 0), np.pi, turn)

    def _denominator(self, k, sel) -> _F:
        """The pilot's remaining motion that L maps onto the remaining distance."""
        rem_path = self.s_rem[k, sel]
        if self.o.length_ratio.mode == "path":
            den = rem_path
        else:
            g = self.g
            disp = np.linalg.norm(mv(g.proj[sel], self.pilot_end[sel] - g.pilot[k, sel]), axis=1)
            den = np.where(self.static[sel], rem_path, np.maximum(disp, self.o.length_ratio.loop_guard * rem_path))
        return np.where(den > 0, den, np.inf)

    def choose(self, k: int, active: NDArray[np.int64], q: _F, qh: _F, Ginv: _F) -> _F:
        """Chosen candidates of the active paths at local step ``k``; returns the wanted
        displacements ``q_θ - q̂`` (len(active), 3).

        ``q`` holds every node's current position, ``qh`` (A, 3) the active nodes'
        uncontrolled next positions, ``Ginv`` (A, 3, 3) the inverse of each node's own
        response block (for u_θ in J). The search is :func:`heartsteer.control._choose.choose`."""
        g, o = self.g, self.o
        du = np.empty((len(active), 3))
        _choose.choose(
            k, np.ascontiguousarray(active, np.int64), g.node, np.ascontiguousarray(q),
            np.ascontiguousarray(qh, float), np.ascontiguousarray(Ginv, float), g.target, g.proj,
            g.plane, g.normal, self.rpar[k], self.ell[k], self.ell_eff[k], self.static,
            o.length_ratio.mode == "window", o.length_ratio.mode == "path", self.L_window, self.delta,
            self.s_rem[k], self.pilot_end, g.pilot[k], o.length_ratio.loop_guard, self.L_cap, g.start, self.N,
            o.seek_angle.ramp, np.deg2rad(o.seek_angle.start_deg), self.theta_max,
            self.factor if self.factor is not None else _EMPTY, self.turn0, self._base, o.beta,
            g.weight, np.nan if o.gamma is None else float(o.gamma), o.gamma_relative,
            o.length_ratio.ramp, self.chosen, du)
        return du

    def clamp(self, rows, f: _F, G: _F) -> _F:
        """``f`` and ``G`` of the paths ``rows`` (indices or a slice) clamped (:func:`clamp_forces`)."""
        o = self.o
        shift = None if o.max_deviation is None else o.max_deviation * self.g.edge[rows]
        return clamp_forces(f, G, max_force=o.max_force, max_shift=shift)


#: In predict mode a step's miss includes the error of the free-step estimate, so a
#: drifting response is re-probed at most this often.
PREDICT_REPROBE_STEPS = 20


def run_attempt(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions,
                    state0: State, records: Recorder, theta_max: _F, delta: _F, factor: _F | None,
                    h: float, end_margin: float = 0.0, guard_every_step: bool = False,
                    feedforward: _F | None = None) -> Attempt:
    """One run of the window steered by :class:`LocallyOptimal`. ``feedforward`` (S, P, 3):
    a force added to each path's at every local step (:func:`heartsteer.control.feedforward.refine`);
    the controller then steers off the free motion with it (``group.pilot`` should be that motion)."""
    ctl = LocallyOptimal(model, group, options, theta_max, delta, factor)
    response = group.response
    if not options.reuse_response:
        response.invalidate()  # probe at the window start (the structure is reused, not the values)
    state = state0.copy()
    P, n = group.n_paths, model.n_nodes
    end_q = np.zeros((P, 3))
    steering = group.weight > 0
    x = np.zeros((n, 3))
    effort = Effort()
    k0 = group.window.start
    due_now = np.flatnonzero(group.end == 0)
    end_q[due_now] = state.q[group.node[due_now]]
    iterations = []
    path_forces = np.zeros((group.n_steps, P, 3))
    exact = options.step == "exact"
    dv_control = np.zeros((P, 3))     # velocity the last step's control gave each path's node
    dv_control2 = np.zeros((P, 3))   # and the step before's
    fresh = False                     # does the workspace hold the previous step's matrix?
    x_prev = np.zeros((n, 3))
    extrapolate = False
    last_probe = 0
    guard = VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
    diagonal = response.mode == "diagonal"
    # The active paths change only where one starts or ends: they, their nodes and
    # (``rows``) how to take their rows of per-path arrays are kept in between.
    changes = np.zeros(group.n_steps + 2, bool)
    changes[0] = True
    changes[np.clip(group.start, 0, group.n_steps + 1)] = True
    changes[np.clip(group.end, 0, group.n_steps + 1)] = True
    for k in range(group.n_steps):
        if changes[k]:
            new = np.flatnonzero(group.start == k)
            if len(new):
                ctl.start_paths(new, state.q)
            active = np.flatnonzero((group.start <= k) & (k < group.end) & steering)
            rows = slice(None) if len(active) == P else active    # every path: views, not copies
            nodes, proj, radius = group.node[active], group.proj[rows], group.radius[rows]
        a = stepper.a_for(state, h)
        if exact or (len(active) and response.needs_probe and not fresh):
            pred = stepper.predict(state, h)        # q̂ and this step's matrix A
        else:
            pred = None
        if len(active) and response.needs_probe:
            response.probe(stepper)
        elif len(active) and diagonal:
            response.track(stepper, a)              # the last step's matrix, no solve
        if response.a is not None:
            response.rescale(a)
        forces = None
        if not len(active):
            new_state = pred if pred is not None else stepper.step(state, h, None, in_place=True)
            dv_control2[:] = dv_control
            dv_control[:] = 0.0
            if guard_every_step:
                guard.check(new_state)
        else:
            blocks = response.blocks[rows]
            if pred is not None:
                qh = pred.q[nodes]
            else:
                qh = free_step(state, active, nodes, dv_control, a, stepper)
            if feedforward is None:
                d = ctl.choose(k, active, state.q, qh, response.diag_inverse[rows])
            else:
                # the free motion with the feedforward force, by the response model
                pushed = response.apply(active, feedforward[k][rows])
                d = ctl.choose(k, active, state.q, qh + pushed, response.diag_inverse[rows]) + pushed
            f_all = np.zeros((P, 3))
            f_all[rows] = ctl.clamp(rows, response.solve(active, d), blocks)
            forces = spread_forces(group.spread, f_all)
            d_norm = norms(d)
            tol = options.correction_tolerance * d_norm + 1e-2 * radius
            if exact:
                # Warm start: δ extrapolated from the last two steps (forces change smoothly).
                x_last = x.copy()
                if extrapolate:
                    x *= 2.0
                    x -= x_prev
                x_prev = x_last
                extrapolate = True
                stepper.respond(forces, x)
                landing = group.end[rows] == k + 1
                rounds = options.step_corrections + (options.landing_corrections if landing.any() else 0)
                for r in range(rounds):
                    miss = mv(proj, d - a * x[nodes])
                    need = norms(miss) > tol
                    if r >= options.step_corrections:
                        need |= landing
                    if not need.any():
                        break
                    miss[~need] = 0.0
                    f_all[rows] = ctl.clamp(rows, f_all[rows] + response.solve(active, miss), blocks)
                    forces = spread_forces(group.spread, f_all)
                    stepper.respond(forces, x)
                miss = norms(mv(proj, d - a * x[nodes]))
                new_state = stepper.apply(pred, x)
                stepper.check(new_state)
                moved = response.apply(active, f_all[rows])
            else:
                # The CG starts the control nodes where the response model puts them.
                moved = response.apply(active, f_all[rows])
                warm_dv = warm_start(state, active, nodes, None if pred is None else pred.v[nodes] - state.v[nodes],
                                      dv_control, dv_control2, moved, a)
                new_state = stepper.step(state, h, forces, warm_nodes=nodes, warm_dv=warm_dv, in_place=True)
                miss = norms(mv(proj, ctl.chosen[rows] - new_state.q[nodes]))
            guard.check(new_state)
            dv_control2[:] = dv_control
            dv_control[:] = 0.0
            dv_control[rows] = moved / a
            if (exact or k - last_probe >= PREDICT_REPROBE_STEPS) and \
                    np.any(miss > options.reprobe_tolerance * d_norm + 1e-2 * radius):
                response.a = None
                last_probe = k + 1
            effort.add(forces, h)
            path_forces[k] = f_all
        iterations.append(stepper.integ.last_iterations)
        fresh = True
        state = new_state
        records.add(k0 + k + 1, state, forces, controlled=True, spread=group.spread,
                    path_forces=f_all if forces is not None else None)
        if changes[k + 1]:
            due = np.flatnonzero(group.end == k + 1)
            end_q[due] = state.q[group.node[due]]
    if steering.any() and end_margin:
        # This window must not hand the next one a wall that is still collapsing: at its
        # end every tetrahedron keeps a margin over the guard.
        guard.check(state, margin=end_margin)
    return Attempt(records=records, state=state, end_q=end_q, effort=effort, iterations=iterations,
                    path_forces=path_forces)


def warm_start(state: State, active: NDArray[np.int64], nodes: NDArray[np.int64], dv_free: _F | None,
                dv_control: _F, dv_control2: _F, moved: _F, a: float) -> _F:
    """The CG warm start of the controlled step at ``nodes`` (of the paths ``active``):
    their predicted Δv.

    The free part of a control node's velocity change (its Δv less what the control
    force gave it by the response model, ``dv_control`` and ``dv_control2`` (P, 3) for the
    last two steps) extrapolated linearly from the last two steps, or ``dv_free`` if known
    (the uncontrolled step was solved), plus ``moved / a``, what this step's force gives
    it. On the heart with hundreds of control nodes this is closer to the solution than
    the engine's extrapolation of the whole Δv (the force changes little from step to
    step), which saves the engine's CG iterations (``bench/control_overhead.py`` measures
    the warm start's error and the iterations). Only the CG's start depends on it.
    """
    if dv_free is not None:
        return dv_free + moved / a
    history = 2 if state.step >= 2 and state.v_prev2 is not None else min(state.step, 1)
    v_prev2 = state.v_prev if state.v_prev2 is None else state.v_prev2
    return _blocks.warm_start(state.v, state.v_prev, v_prev2, nodes, active, dv_control, dv_control2,
                              np.asarray(moved, float), float(a), history, np.empty((len(nodes), 3)))


def free_step(state: State, active: NDArray[np.int64], nodes: NDArray[np.int64], dv_control: _F, a: float,
               stepper: ResponseStepper) -> _F:
    """Estimate of the uncontrolled next position of ``nodes`` (of the paths ``active``)
    without solving the step.

    The velocity change of the last step, less the part the last control force gave
    (``dv_control``, (P, 3)), is taken to repeat (an error of O(h² × jerk)); then the
    scheme's own position update: BDF2 ``(4 q_n - q_{n-1})/3 + a v_{n+1}``, otherwise
    ``q_n + h v_{n+1}``.
    """
    if state.step == 0:
        scheme = 0
    else:
        scheme = 1 if stepper.implicit and not stepper.integ.first_order else 2
    return _blocks.free_step(state.q, state.q_prev, state.v, state.v_prev, nodes, active, dv_control, float(a),
                             scheme, np.empty((len(nodes), 3)))
