"""The adjoint (gradient) baseline, ``control.method: adjoint`` (ARCHITECTURE §8).

Over each window group it minimizes, with scipy's L-BFGS-B, a cost of all the
control forces f_k (one 3-vector per path and step, spread by the same W as the
locally optimal controller):

* ``terminal`` (default): ``Σ_p target_weight |P(q_{N_p} - q_d)|² / r_D²`` plus
  ``effort_weight Σ_k h |W f_k|² / E_ref``, with ``E_ref = Σ_p 3 m_p² D_p² / N_p³ h³``
  the point-mass minimum effort of each drag (m_p the node's effective mass from the
  step's own matrix). This is the minimum-effort way into D, the honest reference for
  the locally optimal controller's effort.
* ``running``: the locally optimal J summed over the window,
  ``Σ_k Σ_p β w |P(q_{k+1} - q_d)|² + γ |f_k|²`` (same β, γ as the controller).

**Forward**: the engine's own integrator, step by step with the forces as external
forces, so the baseline optimizes exactly the dynamics of the controlled run (no
other integrator, no approximation); its final error is measured on the same
trajectory that would be written.

**Gradient**: the discrete adjoint of that linearized step. Each step solves
``G(Δv; z) = A(q) Δv - rhs(z) = 0`` (z = q_n, v_n, q_{n-1}, v_{n-1}, u_n); by the
implicit-function theorem ``dΔv/dz = -A⁻¹ ∂G/∂z``, so going backward

    g = a λ_q + λ_v,    A μ = g   (A symmetric: the engine's PCG on the stored matrix),
    ∂J/∂u_n = a μ,      λ_z += direct terms - μᵀ ∂G/∂z,

with ``μᵀ ∂G/∂z`` from :func:`heartsteer.control._adjoint_kernels.spring_vjp` (exact
derivatives of the spring terms, the buckling clamp and the second-order
correction) and the node terms (drag, anchors, inertia). A test checks it against
central finite differences. One evaluation is a forward run of the window plus a
backward sweep of one CG solve and one spring pass per step, so an L-BFGS-B
iteration costs about two to three forward runs: a fair baseline.
"""

from __future__ import annotations

import time as _time

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from heartsteer.control._adjoint_kernels import spring_vjp
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.options import ControlOptions
from heartsteer.control.records import Attempt, Effort, Recorder
from heartsteer.control.window import Group, probe_response
from heartsteer.dynamics.integrators import SolverOptions, make_integrator
from heartsteer.dynamics.model import Control, Model, State

_F = NDArray[np.float64]


class WindowProblem:
    """The adjoint baseline's cost over one window group, with its exact gradient.

    Parameters
    ----------
    model : Model
    group : the group (:class:`heartsteer.control.window.Group`)
    state0 : State
        State at the group's first step.
    h : float
        Step, s.
    options : ControlOptions
    response : ndarray of shape (P, 3, 3)
        The control nodes' response per unit force at the window start (for the
        effective masses that scale the cost and the variables).
    integrator : str
        The engine integrator (``bdf2`` or ``backward_euler``).
    solver : SolverOptions, optional
        CG settings of the forward steps and of the adjoint solves.
    """

    def __init__(self, model: Model, group, state0: State, h: float, options: ControlOptions,
                 response: _F, *, integrator: str = "bdf2", solver: SolverOptions | None = None) -> None:
        self.model, self.g, self.h, self.o = model, group, float(h), options
        self.integ = make_integrator(integrator, model, solver)
        if not hasattr(self.integ, "first_order"):
            raise ValueError("the adjoint baseline needs an implicit integrator (bdf2 or backward_euler)")
        self.state0 = state0.copy()
        S, P = group.n_steps, group.n_paths
        k = np.arange(S)[:, None]
        self.mask = (k >= group.start[None]) & (k < group.end[None]) & (group.weight[None] > 0)
        self.n_var = int(self.mask.sum()) * 3
        a_ref = (2.0 / 3.0) * self.h if state0.step > 0 else self.h
        g_scale = np.trace(response, axis1=1, axis2=2) / 3.0
        self.m_eff = a_ref ** 2 / np.maximum(g_scale, 1e-300)
        q0 = state0.q[group.node]
        self.D = np.maximum(np.linalg.norm(np.einsum("pij,pj->pi", group.proj, group.target - q0), axis=1),
                            group.radius)
        N = np.maximum(group.end - group.start, 1) * self.h
        self.f_ref = self.m_eff * self.D / N ** 2
        self.E_ref = float(np.sum(3.0 * self.m_eff ** 2 * self.D ** 2 / N ** 3))
        self.terminal = options.adjoint.objective == "terminal"
        if self.terminal:
            self.beta = options.adjoint.target_weight / group.radius ** 2
            self.gamma = options.adjoint.effort_weight / self.E_ref
        else:
            # The locally optimal J, per path and step: β w |e|² + γ |f|² (f the node's force).
            self.beta = options.beta * group.weight
            self.gamma = 0.0
            if options.gamma is not None:
                self.gamma_path = np.full(P, float(options.gamma))
            else:
                self.gamma_path = options.gamma_relative * g_scale ** 2
        self.evaluations = 0
        self.forward_time = 0.0
        self.backward_time = 0.0
        n = model.n_nodes
        self._mu = np.zeros((n, 3))
        self._work = np.zeros((4, n, 3))

    # -- variables ---------------------------------------------------------------
    def forces_from(self, x: _F) -> _F:
        """Per-step path forces (S, P, 3), µN, from scaled variables."""
        f = np.zeros(self.mask.shape + (3,))
        f[self.mask] = x.reshape(-1, 3) * np.broadcast_to(self.f_ref, self.mask.shape)[self.mask][:, None]
        return f

    def variables_from(self, f: _F) -> _F:
        return (f[self.mask] / np.broadcast_to(self.f_ref, self.mask.shape)[self.mask][:, None]).ravel()

    # -- forward -----------------------------------------------------------------
    def forward(self, f: _F, *, keep: bool = True):
        """Run the window with path forces ``f`` (S, P, 3). Returns (cost, states, nodal forces)."""
        t0 = _time.perf_counter()
        g, m, h = self.g, self.model, self.h
        S = g.n_steps
        st = self.state0.copy()
        states = [st]
        tape = []
        U = [np.asarray(g.spread @ f[k]) for k in range(S)]
        cost = 0.0
        for k in range(S):
            out = State(st.t, st.q, st.v, st.q, st.v, st.step)
            ctl = Control(U[k]) if np.any(self.mask[k]) else None
            self.integ.step(m, st, out, h, ctl)
            if keep:
                bdf2 = (not self.integ.first_order) and st.step > 0
                rest = self.integ.rest_lengths(st.t + h)
                tape.append({"bdf2": bdf2, "a": 2 * h / 3 if bdf2 else h,
                             "b": 4 * h * h / 9 if bdf2 else h * h, "c1": 1.0 / 3.0 if bdf2 else 0.0,
                             "dv": out.v - st.v, "rest": np.array(rest, copy=True),
                             "system": self.integ.system.copy()})
            states.append(out)
            st = out
            if self.terminal:
                cost += self.gamma * h * float(np.einsum("ij,ij->", U[k], U[k]))
            else:
                act = self.mask[k]
                if act.any():
                    e = self._miss(out.q, act)
                    cost += float(np.sum(self.beta[act] * np.einsum("pi,pi->p", e, e)))
                    cost += float(np.sum(self.gamma_path[act] * np.einsum("pi,pi->p", f[k, act], f[k, act])))
        if self.terminal:
            for p in range(g.n_paths):
                if g.weight[p] > 0:
                    e = self._miss(states[g.end[p]].q, np.array([p]))
                    cost += float(self.beta[p] * np.sum(e * e))
        self._tape, self._states, self._U, self._f = tape, states, U, f
        self.forward_time += _time.perf_counter() - t0
        return cost, states, U

    def _miss(self, q: _F, sel) -> _F:
        g = self.g
        sel = np.flatnonzero(sel) if np.asarray(sel).dtype == bool else np.asarray(sel)
        return np.einsum("pij,pj->pi", g.proj[sel], q[g.node[sel]] - g.target[sel])

    # -- backward ----------------------------------------------------------------
    def gradient(self) -> _F:
        """∂cost/∂f (S, P, 3) at the last forward run, by the discrete adjoint."""
        t0 = _time.perf_counter()
        g, m, h = self.g, self.model, self.h
        S, n = g.n_steps, m.n_nodes
        fixed = m.fixed
        lam_q = np.zeros((S + 1, n, 3))
        lam_v = np.zeros((S + 1, n, 3))
        states, tape = self._states, self._tape
        if self.terminal:
            for p in range(g.n_paths):
                if g.weight[p] > 0:
                    e = self._miss(states[g.end[p]].q, np.array([p]))[0]
                    lam_q[g.end[p], g.node[p]] += 2.0 * self.beta[p] * (g.proj[p] @ e)
        else:
            for k in range(S):
                act = np.flatnonzero(self.mask[k])
                if len(act):
                    e = self._miss(states[k + 1].q, act)
                    np.add.at(lam_q[k + 1], g.node[act],
                              2.0 * self.beta[act, None] * np.einsum("pij,pj->pi", g.proj[act], e))
        grad = np.zeros((S, g.n_paths, 3))
        mu = self._mu
        mu[:] = 0.0
        WT = g.spread.T.tocsr()
        opts = self.integ.options
        anchors = m.anchor_nodes
        for k in range(S - 1, -1, -1):
            tp = tape[k]
            a, b, c1, bdf2 = tp["a"], tp["b"], tp["c1"], tp["bdf2"]
            lq, lv = lam_q[k + 1], lam_v[k + 1]
            lq[fixed] = 0.0
            lv[fixed] = 0.0
            rhs = a * lq + lv
            mu[fixed] = 0.0
            tp["system"].solve(m, rhs, mu, opts.rtol, opts.atol, 0.0, opts.max_iterations, self._work)
            mu[fixed] = 0.0
            grad[k] = np.asarray(WT @ (a * mu))
            if self.terminal:
                grad[k] += 2.0 * self.gamma * h * np.asarray(WT @ self._U[k])
            else:
                grad[k] += 2.0 * self.gamma_path[:, None] * self._f[k] * self.mask[k][:, None]
            lam_q[k] += (4.0 / 3.0 if bdf2 else 1.0) * lq
            lam_v[k] += a * lq + lv
            if bdf2 and k >= 1:
                lam_q[k - 1] -= lq / 3.0
            st = states[k]
            gq = np.zeros((n, 3))
            gv = np.zeros((n, 3))
            gqp = np.zeros((n, 3))
            gvp = np.zeros((n, 3))
            spring_vjp(st.q, st.v, st.q_prev, st.v_prev, tp["dv"], mu, m.spring_index, tp["rest"],
                       m.stiffness, m.damping, a, b, bdf2, gq, gv, gqp, gvp)
            # Node terms: inertia (c1), drag, anchors.
            coef_v = a * m.drag * m.mass - c1 * m.mass
            gv += coef_v[:, None] * mu
            gvp += (c1 * m.mass)[:, None] * mu
            if len(anchors):
                ks, kda = m.anchor_stiffness, m.anchor_damping
                gq[anchors] += a * ks * (4.0 / 3.0 if bdf2 else 1.0) * mu[anchors]
                gv[anchors] += (a * kda + a * a * ks) * mu[anchors]
                if bdf2:
                    gqp[anchors] -= (a * ks / 3.0) * mu[anchors]
            lam_q[k] -= gq
            lam_v[k] -= gv
            if k >= 1:
                lam_q[k - 1] -= gqp
                lam_v[k - 1] -= gvp
        self.backward_time += _time.perf_counter() - t0
        return grad

    def evaluate(self, x: _F) -> tuple[float, _F]:
        """Cost and gradient in the scaled variables (for L-BFGS-B)."""
        f = self.forces_from(np.asarray(x, float))
        cost, _, _ = self.forward(f)
        grad_f = self.gradient()
        self.evaluations += 1
        scale = np.broadcast_to(self.f_ref, self.mask.shape)[self.mask][:, None]
        return cost, (grad_f[self.mask] * scale).ravel()

    def optimize(self, x0: _F | None = None):
        """L-BFGS-B from ``x0`` (default: no force). Returns scipy's OptimizeResult."""
        o = self.o
        x0 = np.zeros(self.n_var) if x0 is None else np.asarray(x0, float)
        bounds = None
        if o.max_force is not None:
            lim = (o.max_force / np.broadcast_to(self.f_ref, self.mask.shape)[self.mask])
            lim = np.repeat(lim, 3)
            bounds = list(zip(-lim, lim))
        return minimize(self.evaluate, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                        options={"maxiter": o.adjoint.max_iterations, "ftol": o.adjoint.ftol,
                                 "gtol": o.adjoint.gtol, "maxcor": o.adjoint.memory})


def run_adjoint_group(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions, state: State,
                      records: Recorder, h: float) -> tuple[Attempt, dict]:
    """Optimize one window group with the adjoint baseline and run it (for
    :func:`heartsteer.control.driver.run_control`); returns the attempt and the optimizer's figures."""
    pred = stepper.predict(state, h)
    G = probe_response(stepper, model, group, options).blocks
    del pred
    problem = WindowProblem(model, group, state, h, options, G, integrator=stepper.name,
                            solver=stepper.options)
    t0 = _time.perf_counter()
    res = problem.optimize()
    elapsed = _time.perf_counter() - t0
    f = problem.forces_from(res.x)
    t1 = _time.perf_counter()
    cost, states, U = problem.forward(f, keep=False)
    forward_run_s = _time.perf_counter() - t1
    effort = Effort()
    end_q = np.zeros((group.n_paths, 3))
    k0 = group.window.start
    iterations = []
    for k in range(group.n_steps):
        st = states[k + 1]
        active = bool(np.any(problem.mask[k]))
        records.add(k0 + k + 1, st, U[k] if active else None, controlled=True)
        if active:
            effort.add(U[k], h)
        iterations.append(st.cg_iterations)
    for p in range(group.n_paths):
        end_q[p] = states[group.end[p]].q[group.node[p]]
    attempt = Attempt(records=records, state=states[-1], end_q=end_q, effort=effort, iterations=iterations)
    attempt.finish(group)
    extra = {"iterations": int(res.nit), "evaluations": int(res.nfev), "cost": float(cost),
             "optimize_s": elapsed, "forward_s": problem.forward_time, "backward_s": problem.backward_time,
             "forward_run_s": forward_run_s,
             "message": str(res.message), "variables": problem.n_var}
    return attempt, extra
