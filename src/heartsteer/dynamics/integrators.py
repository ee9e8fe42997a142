"""Time integrators with one interface: ``step(model, state_in, state_out, dt, control=None)``.

``bdf2`` is the second-order backward differentiation formula of Choi & Ko
(2002), linearized once per step, started by one backward-Euler step.
With ``a``, ``b`` and ``w`` below, each step solves for Δv = v_{n+1} - v_n

    (M - a ∂F/∂v - b ∂F/∂q) Δv = c₁ M (v_n - v_{n-1}) + a (F_n + ∂F/∂q · w)

    BDF2:           a = 2h/3, b = 4h²/9, c₁ = 1/3, w = (q_n - q_{n-1})/3 + (2h/3) v_n
                    q_{n+1} = (4 q_n - q_{n-1})/3 + (2h/3) v_{n+1}
    backward Euler: a = h,    b = h²,    c₁ = 0,   w = h v_n
                    q_{n+1} = q_n + h v_{n+1}

by preconditioned CG on the fixed spring pattern, warm started with Δv
extrapolated from the last steps (or, at nodes whose Δv the caller predicts,
``Control.warm_nodes``/``warm_dv``, that prediction). The preconditioner is block Jacobi or
symmetric block Gauss–Seidel (:mod:`heartsteer.dynamics._sgs`), by default
chosen step by step from the last step's iteration count (see
:class:`SolverOptions`). Fixed nodes are eliminated: their Δv is prescribed
(held, or moved by the model's kinematics) and moved to the right-hand side.

``symplectic_euler`` is the explicit baseline:
``v_{n+1} = v_n + h M⁻¹ F(q_n, v_n)``, ``q_{n+1} = q_n + h v_{n+1}``.

The force composer adds, in this order: springs (with the heartbeat's rest
lengths at t_{n+1}), gravity, drag, anchors, the control forces, then the volume
floor of a model with a bulk modulus (:mod:`heartsteer.dynamics._volume`), whose
Gauss–Newton stiffness enters the matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from time import perf_counter as _perf

import numpy as np
from numpy.typing import NDArray

from heartsteer.dynamics import _kernels as K
from heartsteer.dynamics import _sgs
from heartsteer.dynamics import _volume as V
from heartsteer.dynamics.model import Control, Model, State
from heartsteer.errors import DivergenceError, InputError
from heartsteer.mesh.quality import first_inverted_tet, signed_volumes

INTEGRATORS = ("bdf2", "backward_euler", "symplectic_euler")
_NO_CONTROL = np.zeros((0, 3))
_NO_SKIP = np.zeros(0, np.bool_)
PRECONDITIONERS = ("auto", "sgs", "jacobi")
#: ``auto`` moves to Gauss–Seidel after a block-Jacobi solve of at least this many
#: iterations, and back after a Gauss–Seidel solve of at most ``_TO_JACOBI``.
_TO_SGS = 8
_TO_JACOBI = 2


@dataclass
class SolverOptions:
    """Linear solver and divergence settings.

    Attributes
    ----------
    rtol : float
        CG stops when ``|r|₂ <= rtol |b|₂``.
    atol : float
        Absolute floor on ``|r|₂`` (g·mm/s).
    position_tol : float
        Also stop once the estimated error of every node's next position is
        below this, mm (``a · max_i |(P r)_i|``, P the preconditioner in use:
        block Jacobi, or ``M⁻¹`` of Gauss–Seidel); 0 disables it.
    max_iterations : int
        CG iteration cap per step.
    speed_limit : float
        A node faster than this (mm/s) means the run has blown up.
    check_inversion_every : int
        Check tetrahedra for inversion every this many steps (0 = never).
    extrapolate : bool
        Warm-start CG with Δv extrapolated from the last steps (else the last Δv).
    extrapolation_order : int
        Highest degree of the polynomial through the last Δv's that gives the warm
        start (0…3). Each step uses the degree that would have predicted the previous
        step's Δv best (in the norm of the stopping test: the largest node error with
        ``position_tol``, else the 2-norm), up to this and to what the state's history
        holds: on the heart degree 3 wins at 1 ms (fewer CG iterations with block
        Jacobi) and degree 1 at steps of several ms, where the high degrees amplify the
        history's noise. Only the CG starting point depends on it, not the solution.
    preconditioner : {"auto", "sgs", "jacobi"}
        Block Jacobi, or symmetric block Gauss–Seidel: it needs far fewer iterations
        on the heart, but an iteration costs more than a block-Jacobi one and a solve
        has a fixed cost of a few iterations, so it pays only on steps that take many
        block-Jacobi iterations (steps of several ms; ``bench/step.py`` times both).
        ``auto`` (default) starts with block Jacobi and switches after a step of 8 or more iterations, and
        back after a Gauss–Seidel step of 2 or fewer. The solution is the same to
        the solver tolerance whichever is used. :func:`build_model` sorts the springs
        by node pair with ``index[s, 0] < index[s, 1]``, which Gauss–Seidel needs; a
        hand-made model whose springs are not so sorted always uses block Jacobi.
    """

    rtol: float = 1e-6
    atol: float = 0.0
    position_tol: float = 0.0
    max_iterations: int = 500
    speed_limit: float = 1e5
    check_inversion_every: int = 10
    extrapolate: bool = True
    preconditioner: str = "auto"
    extrapolation_order: int = 3

    def __post_init__(self) -> None:
        if self.extrapolation_order not in (0, 1, 2, 3):
            raise InputError(f"solver extrapolation_order must be 0, 1, 2 or 3, "
                             f"got {self.extrapolation_order}")
        if self.preconditioner not in PRECONDITIONERS:
            raise InputError(f"solver preconditioner must be one of {', '.join(PRECONDITIONERS)}, "
                             f"got {self.preconditioner!r}")
        if not (self.rtol > 0):
            raise InputError(f"solver rtol must be > 0, got {self.rtol}")
        if self.max_iterations < 1:
            raise InputError(f"solver max_iterations must be >= 1, got {self.max_iterations}")


@dataclass(eq=False)
class _Workspace:
    """Per-model scratch arrays, allocated once."""

    n: int
    s: int
    v: int = 0
    forces: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        n, s = self.n, self.s
        #: The tetrahedra below their volume floor this step (the first rows), and their
        #: blocks of A, sqrt(b c) ∂V/∂x (see ``_volume``).
        self.active_tets = np.zeros((self.v, 4), np.int64)
        self.tetg = np.zeros((self.v, 4, 3))
        self.forces = np.zeros((n, 3))
        self.w = np.zeros((n, 3))
        self.p = np.zeros((n, 3))
        self.rhs = np.zeros((n, 3))
        self.dv = np.zeros((n, 3))
        self.fixed_dv = np.zeros((n, 3))
        self.tmp = np.zeros((n, 3))
        #: The springs' part of A times the CG warm start (see ``_kernels.linearize``).
        self.ax = np.zeros((n, 3))
        #: Each node's (q, v, w, p, warm start) in one row, for the spring pass.
        self.packed = np.zeros((n, 15))
        #: Each spring's block of A packed as (beta, alpha, nx, ny, nz), for the Gauss–Seidel
        #: sweeps; ``alpha``, ``beta`` and ``normal`` are views of it.
        self.springs = np.zeros((s, 5))
        self.beta = self.springs[:, 0]
        self.alpha = self.springs[:, 1]
        self.normal = self.springs[:, 2:5]
        self.block = np.zeros((n, 6))
        self.dinv = np.zeros((n, 3, 3))
        self.diag = np.zeros(n)
        self.work = np.zeros((4, n, 3))
        self.sgs_work = np.zeros((10, n, 3))
        self.rest = np.zeros(s)
        self.hinted = np.zeros(n, np.bool_)


@dataclass(frozen=True, eq=False)
class StepSystem:
    """The matrix ``A = M - a ∂F/∂v - b ∂F/∂q`` of an implicit step, and its right-hand side.

    :attr:`Integrator.system` gives views of the integrator's workspace, valid until its
    next step; :meth:`copy` keeps them. Spring ``s`` (between ``spring_index[s]``) adds
    the block ``beta_s I + alpha_s n_s n_sᵀ`` (``normal`` n_s); ``diag`` is each node's
    scalar part (mass, drag, anchors), ``block`` its 3×3 diagonal block in packed form
    (xx, xy, xz, yy, yz, zz), ``dinv`` that block's inverse (the block-Jacobi
    preconditioner), ``rhs`` the step's right-hand side without a control force.
    ``springs`` packs (beta, alpha, nx, ny, nz) per spring, the layout of the
    Gauss–Seidel sweeps (``alpha``, ``beta`` and ``normal`` are views of it).
    ``tets`` (k, 4) are the tetrahedra below their volume floor and ``tetg`` (k, 4, 3) their
    blocks of A, ``tetg[t] tetg[t]ᵀ`` (:mod:`heartsteer.dynamics._volume`)."""

    springs: NDArray[np.float64]
    alpha: NDArray[np.float64]
    beta: NDArray[np.float64]
    normal: NDArray[np.float64]
    diag: NDArray[np.float64]
    block: NDArray[np.float64]
    dinv: NDArray[np.float64]
    rhs: NDArray[np.float64]
    tets: NDArray[np.int64]
    tetg: NDArray[np.float64]

    @classmethod
    def over(cls, springs, diag, block, dinv, rhs, tets, tetg) -> StepSystem:
        """The system over these arrays, ``alpha``, ``beta`` and ``normal`` as views of ``springs``."""
        return cls(springs=springs, alpha=springs[:, 1], beta=springs[:, 0], normal=springs[:, 2:5], diag=diag,
                   block=block, dinv=dinv, rhs=rhs, tets=tets, tetg=tetg)

    def copy(self) -> StepSystem:
        """A copy that keeps the matrix past the integrator's next step (the same layout)."""
        return StepSystem.over(self.springs.copy(), self.diag.copy(), self.block.copy(), self.dinv.copy(),
                               self.rhs.copy(), self.tets.copy(), self.tetg.copy())

    def solve(self, model: Model, b, x, rtol: float, atol: float, ztol: float, max_iterations: int,
              work) -> int:
        """Block-Jacobi CG for ``A x = b`` on this (kept) matrix: ``x`` holds the warm start on
        entry and the solution on exit, ``work`` (4, n, 3) is scratch; stops at
        ``|r| <= max(rtol |b|, atol)`` or, with ``ztol > 0``, when every node's
        preconditioned residual is below it. Returns the iterations."""
        it, _ = K.pcg(self.diag, model.spring_index, self.alpha, self.beta, self.normal, ~model.fixed, self.dinv,
                      b, x, rtol, atol, ztol, max_iterations, work, self.tets, self.tetg)
        return int(it)


class Integrator:
    """Base: the force composer and bookkeeping shared by every scheme."""

    name = "base"

    def __init__(self, model: Model, options: SolverOptions | None = None) -> None:
        self.model = model
        self.options = options or SolverOptions()
        self.ws = _Workspace(model.n_nodes, model.n_springs, len(model.volume_cells))
        self._system = self._over(0)
        self.free = ~model.fixed
        self._has_fixed = bool(model.fixed.any())
        self._anchors_unique = len(np.unique(model.anchor_nodes)) == len(model.anchor_nodes)
        self._tets = model.cells if model.cells.ndim == 2 and model.cells.shape[1] == 4 else None
        if self._tets is not None:
            self._tet_sign = np.sign(signed_volumes(model.rest_points, self._tets))
        #: Row pointer of the springs as the upper triangle (empty: Gauss–Seidel unavailable).
        self._rows = _sgs.upper_rows(model.spring_index, model.n_nodes)
        self._cols = np.ascontiguousarray(model.spring_index[:, 1], dtype=np.int32)
        #: The preconditioner of the next step ("sgs" or "jacobi").
        self.preconditioner = ("sgs" if self.options.preconditioner == "sgs" and len(self._rows)
                               else "jacobi")
        self.last_iterations = 0
        self.last_preconditioner = self.preconditioner
        #: Warm-start degree of the next step (see ``SolverOptions.extrapolation_order``).
        self.extrapolation_order = self.options.extrapolation_order
        self._extrapolation_errors = np.zeros(4)
        self.last_residual = 0.0
        #: Seconds spent assembling (forces, linearization) and solving, summed over steps.
        self.timings = {"assemble": 0.0, "solve": 0.0}

    def _over(self, n_active: int) -> StepSystem:
        """The workspace's system with the first ``n_active`` volume tetrahedra."""
        ws = self.ws
        return StepSystem.over(ws.springs, ws.diag, ws.block, ws.dinv, ws.rhs, ws.active_tets[:n_active],
                               ws.tetg[:n_active])

    # -- the force composer -------------------------------------------------
    def rest_lengths(self, t: float) -> NDArray[np.float64]:
        m = self.model
        a = m.activation_at(t)
        if a == 0.0:
            return m.rest_length
        np.multiply(m.activation_strain, a, out=self.ws.rest)
        self.ws.rest += 1.0
        self.ws.rest *= m.rest_length
        return self.ws.rest

    def node_forces(self, q, v, control: Control | None, out) -> None:
        """Gravity, drag, anchors and control forces into ``out`` (overwritten)."""
        m = self.model
        np.multiply(m.mass[:, None], m.gravity[None, :], out=out)
        if m.drag:
            out -= (m.drag * m.mass)[:, None] * v
        if len(m.anchor_nodes):
            idx = m.anchor_nodes
            out[idx] -= m.anchor_stiffness * (q[idx] - m.anchor_points) + m.anchor_damping * v[idx]
        if control is not None:
            out += control.forces

    def total_forces(self, q, v, t: float, control: Control | None = None) -> NDArray[np.float64]:
        """F(q, v, t) on every node, (n, 3) g·mm/s²."""
        m = self.model
        f = np.zeros((m.n_nodes, 3))
        self.node_forces(q, v, control, f)
        K.spring_forces(q, v, m.spring_index, self.rest_lengths(t), m.stiffness, m.damping, f)
        V.volume_forces(q, m.volume_cells, m.volume_floor, m.volume_stiffness, f)
        return f

    def check(self, state: State) -> None:
        """The divergence check every step ends with: a NaN or a speed above ``speed_limit``, and
        (every ``check_inversion_every`` steps) an inverted tetrahedron raise a DivergenceError."""
        speed, node = K.max_speed(state.v)
        if not np.isfinite(speed):
            raise DivergenceError("NaN", step=state.step, time=state.t, node=node)
        if speed > self.options.speed_limit:
            raise DivergenceError(
                f"energy blow-up: speed {speed:.3g} mm/s > {self.options.speed_limit:.3g}",
                step=state.step, time=state.t, node=node)
        every = self.options.check_inversion_every
        if self._tets is not None and every and state.step % every == 0:
            bad = first_inverted_tet(state.q, self._tets, self._tet_sign)
            if bad >= 0:
                raise DivergenceError("inverted element", step=state.step, time=state.t,
                                      node=int(self._tets[bad, 0]))

    @property
    def system(self) -> StepSystem:
        """The last implicit step's matrix and right-hand side (views, valid until the next step)."""
        return self._system

    def step(self, model: Model, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> None:
        raise NotImplementedError

    def _hinted(self, control: Control) -> NDArray[np.bool_]:
        """The nodes whose warm start ``control`` gives, as a mask (n,)."""
        mask = self.ws.hinted
        mask[:] = False
        mask[control.warm_nodes] = True
        return mask

    def solve_jacobi(self, b, x, rtol: float, atol: float, ztol: float, work,
                     ax=_NO_CONTROL) -> tuple[int, float]:
        """Block-Jacobi CG for ``A x = b`` with the last step's matrix (x: warm start in, solution
        out): on the packed springs when they are sorted, else on the spring list.
        ``ax`` is the springs' part of A x at the warm start, if known (see ``_sgs.pcg_jacobi``)."""
        ws, m, system = self.ws, self.model, self._system
        if len(self._rows):
            return _sgs.pcg_jacobi(self._rows, self._cols, ws.springs, ws.diag, self.free, ws.dinv,
                                   b, x, rtol, atol, ztol, self.options.max_iterations, work, ax,
                                   system.tets, system.tetg)
        return K.pcg(ws.diag, m.spring_index, ws.alpha, ws.beta, ws.normal, self.free, ws.dinv,
                     b, x, rtol, atol, ztol, self.options.max_iterations, work, system.tets, system.tetg)


class BDF2(Integrator):
    """Implicit BDF2 (backward Euler for the first step), see the module docstring."""

    name = "bdf2"
    first_order = False

    def step(self, model: Model, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> None:
        if model is not self.model:
            raise InputError("this integrator was built for another model")
        if not (dt > 0 and np.isfinite(dt)):
            raise InputError(f"dt must be > 0 s, got {dt}")
        ws, m, h = self.ws, model, float(dt)
        q, v = state_in.q, state_in.v
        t1 = state_in.t + h
        t_start = _perf()
        bdf2 = not self.first_order and state_in.step > 0
        if bdf2:
            a, b, c1 = 2.0 * h / 3.0, 4.0 * h * h / 9.0, 1.0 / 3.0
        else:
            a, b, c1 = h, h * h, 0.0
        # The warm start's degrees available from the state's history, and the one used.
        available = 0
        if self.options.extrapolate:
            for prev in (state_in.v_prev2, state_in.v_prev3, state_in.v_prev4):
                if prev is None or available >= min(self.options.extrapolation_order,
                                                    state_in.step - 1):
                    break
                available += 1
        order = min(available, self.extrapolation_order)
        # w, the predicted Δq = w + a Δv_{n-1} (for the Jacobian correction), the
        # warm start (Δv extrapolated from the last steps) and c1 M Δv_{n-1}.
        v2 = state_in.v_prev2 if order >= 1 else v
        v3 = state_in.v_prev3 if order >= 2 else v
        v4 = state_in.v_prev4 if order >= 3 else v
        K.predict(q, state_in.q_prev, v, state_in.v_prev, v2, v3, v4, m.mass, a, c1, bdf2,
                  order, self.free, ws.w, ws.p, ws.dv, ws.rhs, ws.packed)
        hinted = control is not None and control.warm_nodes is not None
        if hinted:
            K.set_warm_start(control.warm_nodes, control.warm_dv, self.free, ws.dv, ws.packed)

        # g = F + K̃ w + (∂F/∂q - K̃) p: node forces and anchors here, springs in the kernel.
        if self._anchors_unique:
            K.node_terms(q, v, ws.w, m.mass, m.gravity, m.drag, m.anchor_nodes, m.anchor_points,
                         m.anchor_stiffness, m.anchor_damping,
                         _NO_CONTROL if control is None else control.forces, a, b,
                         ws.forces, ws.diag, ws.block)
        else:
            self.node_forces(q, v, control, ws.forces)
            np.multiply(m.mass, 1.0 + a * m.drag, out=ws.diag)
            ws.forces[m.anchor_nodes] -= m.anchor_stiffness * ws.w[m.anchor_nodes]
            ws.diag[m.anchor_nodes] += a * m.anchor_damping + b * m.anchor_stiffness
            ws.block[:] = 0.0
            ws.block[:, 0] = ws.diag
            ws.block[:, 3] = ws.diag
            ws.block[:, 5] = ws.diag
        # The spring pass also gives block-Jacobi CG's first residual: A x0 at the warm start.
        ws.ax[:] = 0.0
        K.linearize(ws.packed, m.spring_index, m.rest_length, m.activation_strain,
                    m.activation_at(t1), m.stiffness, m.damping, a, b, ws.forces, ws.springs,
                    ws.block, ws.ax)
        if len(m.volume_cells):
            k = V.volume_terms(ws.packed, m.volume_cells, m.volume_floor, m.volume_stiffness, b, self.free,
                               ws.forces, ws.block, ws.ax, ws.active_tets, ws.tetg)
            if k != len(self._system.tets):
                self._system = self._over(k)
        system = self._system
        K.invert_blocks(ws.block, self.free, ws.dinv)
        # rhs = c1 M Δv_{n-1} + a g
        K.add_scaled(ws.rhs, ws.forces, a)

        if self._has_fixed:
            fixed = m.fixed
            q_fixed, _ = m.prescribed(t1)
            if bdf2:
                v_fixed = (q_fixed - (4.0 * q[fixed] - state_in.q_prev[fixed]) / 3.0) * (1.5 / h)
            else:
                v_fixed = (q_fixed - q[fixed]) / h
            ws.fixed_dv[:] = 0.0
            ws.fixed_dv[fixed] = v_fixed - v[fixed]
            K.matvec(ws.fixed_dv, ws.diag, m.spring_index, ws.alpha, ws.beta, ws.normal,
                     self.free, ws.tmp, system.tets, system.tetg)
            ws.rhs -= ws.tmp
            ws.rhs[fixed] = 0.0
            ws.dv[fixed] = ws.fixed_dv[fixed]
        t_solve = _perf()
        opts = self.options
        if self.preconditioner == "sgs":
            it, res = _sgs.pcg_sgs(self._rows, self._cols, ws.springs, ws.diag, ws.block,
                                   ws.dinv, self.free, ws.rhs, ws.dv, opts.rtol, opts.atol,
                                   opts.position_tol / a, opts.max_iterations, ws.sgs_work,
                                   system.tets, system.tetg)
        else:
            it, res = self.solve_jacobi(ws.rhs, ws.dv, opts.rtol, opts.atol, opts.position_tol / a,
                                        ws.work, ws.ax)
        self.last_iterations, self.last_residual = int(it), float(res)
        self.last_preconditioner = self.preconditioner
        if available >= 1:
            # The degree that would have predicted this step's Δv best is the next one's
            # (judged on the nodes whose warm start the caller did not give).
            errors = self._extrapolation_errors
            K.extrapolation_errors(v, state_in.v_prev, state_in.v_prev2,
                                   state_in.v_prev3 if available >= 2 else v,
                                   state_in.v_prev4 if available >= 3 else v, ws.dv, available,
                                   opts.position_tol > 0, errors, self._hinted(control) if hinted else _NO_SKIP)
            self.extrapolation_order = int(np.argmin(errors[:available + 1]))
        if opts.preconditioner == "auto" and len(self._rows):
            if self.preconditioner == "jacobi" and it >= _TO_SGS:
                self.preconditioner = "sgs"
            elif self.preconditioner == "sgs" and it <= _TO_JACOBI:
                self.preconditioner = "jacobi"
        t_end = _perf()
        self.timings["assemble"] += t_solve - t_start
        self.timings["solve"] += t_end - t_solve

        v1 = np.empty_like(v)
        q1 = np.empty_like(q)
        K.advance(q, state_in.q_prev, v, ws.dv, a, bdf2, q1, v1)
        if self._has_fixed:
            q1[m.fixed] = q_fixed
        _commit(state_in, state_out, q1, v1, t1, it)
        self.check(state_out)


class BackwardEuler(BDF2):
    """First-order implicit Euler every step (for convergence-order checks)."""

    name = "backward_euler"
    first_order = True


class SymplecticEuler(Integrator):
    """Explicit semi-implicit Euler: the baseline whose step must stay under the stability limit."""

    name = "symplectic_euler"

    def step(self, model: Model, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> None:
        if model is not self.model:
            raise InputError("this integrator was built for another model")
        ws, m, h = self.ws, model, float(dt)
        q, v = state_in.q, state_in.v
        self.node_forces(q, v, control, ws.forces)
        K.spring_forces(q, v, m.spring_index, self.rest_lengths(state_in.t), m.stiffness,
                        m.damping, ws.forces)
        V.volume_forces(q, m.volume_cells, m.volume_floor, m.volume_stiffness, ws.forces)
        v1 = v + (h / m.mass)[:, None] * ws.forces
        if self._has_fixed:
            q_fixed, v_fixed = m.prescribed(state_in.t + h)
            v1[m.fixed] = (q_fixed - q[m.fixed]) / h
        q1 = q + h * v1
        if self._has_fixed:
            q1[m.fixed] = q_fixed
        _commit(state_in, state_out, q1, v1, state_in.t + h, 0)
        self.check(state_out)


def _commit(state_in: State, state_out: State, q1, v1, t1: float, iterations: int) -> None:
    if state_out is state_in:
        state_out.v_prev4 = state_in.v_prev3
        state_out.v_prev3 = state_in.v_prev2
        state_out.v_prev2 = state_in.v_prev
        state_out.q_prev = state_in.q
        state_out.v_prev = state_in.v
    else:
        state_out.v_prev4 = None if state_in.v_prev3 is None else state_in.v_prev3.copy()
        state_out.v_prev3 = None if state_in.v_prev2 is None else state_in.v_prev2.copy()
        state_out.v_prev2 = state_in.v_prev.copy()
        state_out.q_prev = state_in.q.copy()
        state_out.v_prev = state_in.v.copy()
    state_out.q = q1
    state_out.v = v1
    state_out.t = t1
    state_out.step = state_in.step + 1
    state_out.cg_iterations = int(iterations)


def make_integrator(name: str, model: Model, options: SolverOptions | None = None) -> Integrator:
    """The integrator called ``name`` (one of :data:`INTEGRATORS`) for ``model``."""
    classes = {"bdf2": BDF2, "backward_euler": BackwardEuler, "symplectic_euler": SymplecticEuler}
    if name not in classes:
        raise InputError(f"unknown integrator {name!r}; expected one of {', '.join(INTEGRATORS)}")
    return classes[name](model, options)


def energy(model: Model, q: NDArray[np.float64], v: NDArray[np.float64], t: float = 0.0) -> dict:
    """Kinetic, spring (with the volume term's) and gravitational energy (g·mm²/s²) of a configuration."""
    kinetic = 0.5 * float(np.sum(model.mass * np.einsum("ij,ij->i", v, v)))
    i, j = model.spring_index[:, 0], model.spring_index[:, 1]
    a = model.activation_at(t)
    rest = model.rest_length * (1.0 + a * model.activation_strain)
    stretch = np.linalg.norm(q[i] - q[j], axis=1) - rest
    springs = 0.5 * float(np.sum(model.stiffness * stretch**2))
    if len(model.anchor_nodes):
        d = q[model.anchor_nodes] - model.anchor_points
        springs += 0.5 * model.anchor_stiffness * float(np.sum(d * d))
    springs += float(V.volume_energy(q, model.volume_cells, model.volume_floor, model.volume_stiffness))
    gravity = -float(np.sum(model.mass * (q @ model.gravity)))
    return {"kinetic": kinetic, "springs": springs, "gravity": gravity,
            "total": kinetic + springs + gravity}
