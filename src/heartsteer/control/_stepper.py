"""One integrator step split into the uncontrolled prediction and the exact response
to a control force.

Within a step the engine's implicit schemes are linear in the control force:
BDF2 (and its backward-Euler first step) linearizes once, so the step solves

    A Δv = rhs₀ + a u,        q_{n+1} = (4 q_n - q_{n-1})/3 + a v_{n+1}

with A = M - a ∂F/∂v - b ∂F/∂q independent of u (a = 2h/3, b = 4h²/9; backward
Euler a = h, b = h²). Hence, exactly,

    v_{n+1} = v̂_{n+1} + δ,   q_{n+1} = q̂_{n+1} + a δ,   A δ = a u,

where (q̂, v̂) is the uncontrolled step: u moves q_{n+1} by a² A⁻¹ u (eq. 16's
c h² M⁻¹ with c = 4/9, and the true A in place of M). :meth:`ResponseStepper.predict`
runs the engine's own step with no control (so q̂ is bit-for-bit the engine's), which
leaves A (its spring blocks, diagonal and block-Jacobi preconditioner) in the
integrator's workspace; :meth:`ResponseStepper.respond` then solves A δ = a u by the
engine's preconditioned CG on that same matrix, warm started. Its stopping
tolerance is the engine's ``rtol`` times |rhs₀| (absolute), so the combined
solution Δv̂ + δ has a residual within the engine's own tolerance of the system
``A Δv = rhs₀ + a u`` that the engine solves when it is given u directly: replaying
the stored forces reproduces the controlled run to solver tolerance. Because u is
small against the step's other forces and changes little from step to step, the
warm-started solve usually takes a few CG iterations.

The explicit baseline (symplectic Euler) is handled too: there δ = h M⁻¹ u and a = h.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from heartsteer.dynamics.integrators import BDF2, Integrator, SolverOptions, StepSystem, make_integrator
from heartsteer.dynamics.model import Control, Model, State

_F = NDArray[np.float64]
_NO_AX = np.zeros((0, 3))

class ResponseStepper:
    """The engine's integrator, with the control force's effect added exactly after the fact.

    Parameters
    ----------
    model : Model
    integrator : str or Integrator
        ``"bdf2"`` (default), ``"backward_euler"``, ``"symplectic_euler"`` or a ready one.
    solver : SolverOptions, optional
    """

    def __init__(self, model: Model, integrator: str | Integrator = "bdf2",
                 solver: SolverOptions | None = None) -> None:
        self.model = model
        self.integ = integrator if isinstance(integrator, Integrator) else make_integrator(integrator, model, solver)
        self.implicit = isinstance(self.integ, BDF2)
        self.options = self.integ.options
        n = model.n_nodes
        self.free = ~model.fixed
        self._has_fixed = bool(model.fixed.any())
        self._work = np.zeros((4, n, 3))
        self._b = np.zeros((n, 3))
        self._ax = np.zeros((n, 3))
        self._inv_mass = 1.0 / model.mass
        #: ``a`` of the last predicted step: q moves by ``a δ``.
        self.a = 0.0
        self.dt = 0.0
        self._rhs_norm: float | None = 0.0
        #: CG iterations of the engine's solves and of the response solves, summed.
        self.engine_iterations = 0
        self.response_iterations = 0
        self.response_solves = 0

    @property
    def name(self) -> str:
        return self.integ.name

    def a_for(self, state: State, dt: float) -> float:
        """``a`` of the step from ``state``: 2h/3 for BDF2, h for its first step and the others."""
        if self.implicit and not self.integ.first_order and state.step > 0:
            return 2.0 * dt / 3.0
        return float(dt)

    def predict(self, state: State, dt: float) -> State:
        """The uncontrolled step from ``state`` (left unchanged) as a new State."""
        return self.step(state, dt, None)

    def step(self, state: State, dt: float, forces: _F | None = None, *,
             warm_nodes: NDArray[np.int64] | None = None, warm_dv: _F | None = None,
             in_place: bool = False) -> State:
        """The engine's step from ``state`` with control ``forces``, as a new State (or
        ``state`` itself, advanced, with ``in_place``: no copies of its history).

        ``warm_nodes``/``warm_dv``: the predicted Δv of some nodes, the CG's start there
        (:class:`~heartsteer.dynamics.model.Control`). Afterwards the workspace holds the
        step's matrix A (for :meth:`respond`)."""
        bdf2 = self.implicit and not self.integ.first_order and state.step > 0
        out = state if in_place else State(state.t, state.q, state.v, state.q, state.v, state.step)
        control = None if forces is None else Control(forces, warm_nodes, warm_dv)
        self.integ.step(self.model, state, out, dt, control)
        self.engine_iterations += self.integ.last_iterations
        h = float(dt)
        self.dt = h
        self.a = 2.0 * h / 3.0 if bdf2 else h
        self._rhs_norm = None if self.implicit else 0.0
        return out

    @property
    def rhs_norm(self) -> float:
        """|rhs₀| of the last step (its right-hand side without the control force)."""
        if self._rhs_norm is None:
            rhs = self.integ.system.rhs
            self._rhs_norm = float(np.sqrt(np.einsum("ij,ij->", rhs, rhs)))
        return self._rhs_norm

    def respond(self, forces: _F, x: _F, *, rtol: float | None = None, atol: float | None = None,
                position_tol: float | None = None, zero_start: bool = False) -> int:
        """Solve ``A δ = a u`` for the last predicted step into ``x`` (warm start on entry).

        ``forces`` is u, (n, 3) µN; rows of fixed nodes are ignored. The default
        tolerance is the engine's: ``|r| <= max(rtol |a u|, rtol |rhs₀|, atol)``, or
        its position test (``a max_i |(P r)_i| <= position_tol``). ``zero_start``: x is
        zero on entry, so CG's first residual is b without a product. Returns the CG iterations.
        """
        if not self.implicit:
            np.multiply(forces, (self.dt * self._inv_mass)[:, None], out=x)
            if self._has_fixed:
                x[self.model.fixed] = 0.0
            return 0
        opts = self.options
        rtol = opts.rtol if rtol is None else rtol
        atol = max(opts.atol, opts.rtol * self.rhs_norm) if atol is None else atol
        ptol = getattr(opts, "position_tol", 0.0) if position_tol is None else position_tol
        b = self._b
        np.multiply(forces, self.a, out=b)
        if self._has_fixed:
            b[self.model.fixed] = 0.0
            x[self.model.fixed] = 0.0
        if zero_start:
            self._ax[:] = 0.0
        it, _ = self.integ.solve_jacobi(b, x, float(rtol), float(atol), float(ptol) / self.a, self._work,
                                        self._ax if zero_start else _NO_AX)
        self.response_iterations += int(it)
        self.response_solves += 1
        return int(it)

    def apply(self, predicted: State, x: _F) -> State:
        """Add the response ``x`` (δ of :meth:`respond`) to the predicted state, in place."""
        predicted.v += x
        predicted.q += self.a * x
        return predicted

    def check(self, state: State) -> None:
        """The engine's divergence check (NaN, speed, inverted elements) on a state."""
        self.integ.check(state)

    @property
    def system(self) -> StepSystem:
        """The last step's matrix A (views of the engine's workspace, valid until its next step)."""
        return self.integ.system
