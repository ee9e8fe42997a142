"""The locally optimal controller of Jeon & Choi (ARCHITECTURE §8), and the driver
that runs a controlled simulation with it (or with the adjoint or naive baselines).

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
   steer the in-plane error; the through-plane motion is left to the dynamics). If a
   path misses D, its Θ_max, max_factor and δ are widened and the group is re-run, at
   most ``retries.max`` times; the attempt with the fewest misses (then the smallest
   total error) is kept, and misses are reported with ``reached = false`` and their
   error (a window that diverges on a retry is dropped; one whose first try
   diverges is run again with max_deviation × 0.25, then × 0.05, then with its
   nodes steered back onto their pilot positions, then without control, then with every
   node pulled onto the pilot's motion; if even that diverges, the window before is run
   again so that it ends with every tetrahedron ``min_volume_margin`` above the guard;
   should the failing window still diverge, the window before that one is redone too,
   and so on, up to ``backtrack_windows`` windows back; then, as a last resort, the
   window runs pulled onto the pilot without the guard (``info["fallbacks"]`` says so),
   and only if that diverges too (an inverted element) is the DivergenceError raised).
7. **Spread**: the force of node c is applied as ``W[:, c] f`` (§8.7), the radius
   limited to half the distance to the nearest other control node.
8. **Exactness**: the force stored is the force applied; in exact mode the step is
   the engine's step plus the exact linear response to the force (to the engine's
   solver tolerance), in predict mode it is the engine's step with the force.
9. **Feedforward** (``feedforward.enabled``, dragged targets): steps 2-5 follow the
   pilot's timing, so a drag that grows with the pilot's motion is pushed late, while a
   body's inertia is moved most cheaply early (the minimum-effort force on a mass
   decreases linearly to zero at the due step). The steered run's force of each path is
   replaced by that profile with the same moment about the due step (the same
   displacement of a free mass); the window is run with this push alone, and steered
   again off the pushed motion (the pushed run is the pilot of steps 2-4, the push part
   of the free motion q̂), the push plus the steering force applied. Skipped if the push
   alone leaves a node farther from its target than the pilot; kept if it misses no
   target the first run reached and costs less effort. On the Fig. 3 single drag:
   2.2× the adjoint's effort without it, 1.36× with it.

Everything is vectorized over the paths of a group (numpy arrays over paths ×
candidates; one sparse product spreads all forces; one sparse LU solve gives all
forces; one CG solve gives the response of the whole mesh to all of them).
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from heartsteer.control import _blocks, _choose
from heartsteer.control._response import CoupledResponse
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.options import ControlOptions
from heartsteer.control.spread import median_edge_length, neighbour_limited_radii, spread_matrix
from heartsteer.control.targets import PilotMotion, TargetSet, WindowGroup, plan_windows
from heartsteer.dynamics.integrators import Integrator, SolverOptions
from heartsteer.dynamics.model import Model, State
from heartsteer.errors import DivergenceError, InputError
from heartsteer.io._tables import TARGET_DTYPE

_F = NDArray[np.float64]
_EMPTY = np.zeros(0)



@dataclass(eq=False)
class ControlledRun:
    """A controlled simulation.

    Attributes
    ----------
    time : ndarray of shape (T,), s
    steps : ndarray of shape (T,), int64
        Step index of each sample: the output samples, plus every step of every
        controlled window when ``control.store`` is ``every_step``.
    positions, velocities : ndarray of shape (T, n, 3), mm, mm/s
    forces : ndarray of shape (T, n, 3), µN
        The control force applied over the step that ends at each sample.
    targets : TargetSet
        The paths, with their (possibly merged) window starts.
    reached : ndarray of shape (P,), bool
    error_mm : ndarray of shape (P,), mm
        Distance to the target at its due step (in-plane for slice targets).
    final_positions : ndarray of shape (P, 3), mm
        Position of each control node at its due step.
    effort : dict
        ``sum_u2_h`` (Σ over steps and nodes of |u|² h, µN² s) and ``max_u`` (µN),
        over every step.
    dt : float
    integrator, method : str
    wall_time_s : float
        Seconds spent in the run (set-up of the controller included, I/O excluded).
    attempts : list of int
        Attempts (1 + retries) used by each window group.
    cg_iterations : ndarray of shape (steps,), int32
        Engine CG iterations of every step.
    response_iterations : int
        CG iterations of the response solves (probes, responses, corrections), summed.
    info : dict
        Method-specific figures (e.g. the adjoint's iterations).
    track_nodes : ndarray of shape (U,), int64
        The control nodes (sorted, unique).
    track_steps : ndarray of shape (S,), int64
        Every step 0..n_steps.
    track_positions : ndarray of shape (S, U, 3), mm
        The control nodes' positions at every step (for the pattern metrics).
    """

    time: _F
    steps: NDArray[np.int64]
    positions: _F
    velocities: _F
    forces: _F
    targets: TargetSet
    reached: NDArray[np.bool_]
    error_mm: _F
    final_positions: _F
    effort: dict
    dt: float
    integrator: str
    method: str
    wall_time_s: float
    attempts: list = field(default_factory=list)
    cg_iterations: NDArray[np.int32] = field(default_factory=lambda: np.zeros(0, np.int32))
    response_iterations: int = 0
    info: dict = field(default_factory=dict)
    track_nodes: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    track_steps: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    track_positions: _F = field(default_factory=lambda: np.zeros((0, 0, 3)))
    #: (step, spread or None, forces) of every step that had a control force
    applied: list = field(default_factory=list, repr=False)

    def target_table(self, t0: float = 0.0) -> NDArray:
        """The ``/control/targets`` table (:data:`TARGET_DTYPE`), one row per path."""
        ts = self.targets
        table = np.zeros(len(ts), TARGET_DTYPE)
        table["node"] = ts.node
        table["time"] = t0 + ts.end * self.dt
        table["target"] = ts.target
        table["frame"] = ts.frame
        table["slice"] = ts.slice
        table["weight"] = ts.weight
        table["reached"] = self.reached
        table["error_mm"] = self.error_mm
        return table

    def step_forces(self, n_steps: int) -> _F:
        """Force applied in every step 0..n_steps-1, (n_steps, n, 3), µN: exactly what the
        dynamics received (kept for every step whatever was stored)."""
        out = np.zeros((n_steps, self.positions.shape[1], 3))
        for step, spread, f in self.applied:
            k = step - 1
            if 0 <= k < n_steps:
                out[k] = f if spread is None else spread @ f
        return out


# -- recording --------------------------------------------------------------------

class _Recorder:
    """What a run keeps: the output samples (and, for ``store: every_step``, every step of
    the controlled windows), the control nodes' positions at every step, and the force
    of every controlled step in compact form (the per-path forces and their spread)."""

    def __init__(self, keep: NDArray[np.bool_], store_controlled: bool, track_nodes: NDArray[np.int64]) -> None:
        self.keep = keep
        self.store_controlled = store_controlled
        self.track_nodes = track_nodes
        self.steps: list[int] = []
        self.t: list[float] = []
        self.q: list[_F] = []
        self.v: list[_F] = []
        self.f: list[_F | None] = []
        self.track_steps: list[int] = []
        self.track_q: list[_F] = []
        self.applied: list = []

    def add(self, step: int, state: State, forces: _F | None, *, controlled: bool = False,
            spread=None, path_forces: _F | None = None) -> None:
        """Record the state after ``step``; ``forces`` (n, 3) is the force applied over it
        (None: none), ``controlled`` whether the step lies in a controlled window, and
        ``spread @ path_forces`` the same force in compact form, if known."""
        if self.keep[step] or (controlled and self.store_controlled):
            self.steps.append(step)
            self.t.append(state.t)
            self.q.append(state.q)
            self.v.append(state.v)
            self.f.append(forces)
        self.track_steps.append(step)
        self.track_q.append(state.q[self.track_nodes])
        if forces is not None:
            if path_forces is not None:
                self.applied.append((step, spread, path_forces.copy()))
            else:
                self.applied.append((step, None, forces))

    _LISTS = ("steps", "t", "q", "v", "f", "track_steps", "track_q", "applied")

    def extend(self, other: "_Recorder") -> None:
        for name in self._LISTS:
            getattr(self, name).extend(getattr(other, name))

    def lengths(self) -> tuple[int, ...]:
        return tuple(len(getattr(self, name)) for name in self._LISTS)

    def truncate(self, lengths: tuple[int, ...]) -> None:
        """Forget what was recorded after :meth:`lengths` returned ``lengths``."""
        for name, n in zip(self._LISTS, lengths):
            del getattr(self, name)[n:]

    def child(self) -> "_Recorder":
        return _Recorder(self.keep, self.store_controlled, self.track_nodes)


@dataclass
class _Effort:
    sum_u2_h: float = 0.0
    max_u: float = 0.0

    def add(self, forces: _F, h: float) -> None:
        total, most = _blocks.squares_sum_max(forces)
        self.sum_u2_h += float(total) * h
        self.max_u = max(self.max_u, float(np.sqrt(most)))


# -- group context ----------------------------------------------------------------

@dataclass(eq=False)
class _Group:
    """Everything about one window group that does not depend on the attempt."""

    window: WindowGroup
    paths: NDArray[np.int64]
    node: NDArray[np.int64]
    start: NDArray[np.int64]      # local step of each path's start (0 = group start)
    end: NDArray[np.int64]        # local step at which each path is due
    target: _F
    proj: _F                      # (P, 3, 3)
    normal: _F                    # (P, 3), zeros for ball targets
    plane: NDArray[np.bool_]
    radius: _F
    weight: _F
    spread: object                # sparse (n, P)
    pilot: _F                     # (S + 1, P, 3) pilot positions of the control nodes
    edge: _F                      # (P,) spring length scale at each control node, mm
    spread_radius: float          # mm (0: no spread)
    response: object = None       # CoupledResponse (probed lazily, kept for later groups on the same nodes)
    motion: object = None         # the PilotMotion (every node), for the volume guard

    @classmethod
    def without_paths(cls, window: WindowGroup, motion) -> _Group:
        """A stretch of the run with no targets (the tail after the last window)."""
        none = np.zeros(0, np.int64)
        return cls(window=window, paths=none, node=none, start=none, end=none, target=np.zeros((0, 3)),
                   proj=np.zeros((0, 3, 3)), normal=np.zeros((0, 3)), plane=np.zeros(0, bool),
                   radius=np.zeros(0), weight=np.zeros(0), spread=None,
                   pilot=np.zeros((window.end - window.start + 1, 0, 3)), edge=np.zeros(0), spread_radius=0.0,
                   motion=motion)

    @property
    def n_steps(self) -> int:
        return self.window.end - self.window.start

    @property
    def n_paths(self) -> int:
        return len(self.paths)


def _node_edge_lengths(model: Model) -> _F:
    """Mean rest length of the springs at each node, mm."""
    n = model.n_nodes
    idx = model.spring_index
    total = np.bincount(idx.ravel(), weights=np.repeat(model.rest_length, 2), minlength=n)
    count = np.bincount(idx.ravel(), minlength=n)
    return np.where(count > 0, total / np.maximum(count, 1), median_edge_length(model))


def _make_group(model, pilot: PilotMotion, targets: TargetSet, window: WindowGroup,
                options: ControlOptions, edge_lengths: _F, spread_radius: float | None,
                cache: dict | None = None) -> _Group:
    p = window.paths
    ts = targets.select(p)
    steps = np.arange(window.start, window.end + 1)
    key = ts.node.tobytes()
    if cache is not None and key in cache:
        group = cache[key]
        return _Group(
            window=window, paths=p, node=ts.node, start=ts.start - window.start,
            end=ts.end - window.start, target=ts.target, proj=ts.projectors(), normal=ts.normal,
            plane=ts.is_plane, radius=ts.radius, weight=ts.weight, spread=group.spread,
            pilot=pilot.at_steps(ts.node, steps), edge=group.edge, spread_radius=group.spread_radius,
            response=group.response, motion=pilot)
    radii = None
    if options.spread and spread_radius:
        radii = neighbour_limited_radii(model, ts.node, spread_radius, options.spread_neighbour_fraction)
    group = _Group(
        window=window, paths=p, node=ts.node, start=ts.start - window.start,
        end=ts.end - window.start, target=ts.target, proj=ts.projectors(), normal=ts.normal,
        plane=ts.is_plane,
        radius=ts.radius, weight=ts.weight,
        spread=spread_matrix(model, ts.node, radius=radii, falloff=options.spread_falloff,
                             enabled=options.spread),
        pilot=pilot.at_steps(ts.node, steps), edge=edge_lengths[ts.node],
        spread_radius=float(radii.max()) if radii is not None else 0.0, motion=pilot)
    group.response = coupled_response(model, group, options)
    if cache is not None:
        if len(cache) > 4:
            cache.clear()
        cache[key] = group
    return group


def _mv(mats: _F, vecs: _F) -> _F:
    """Batched 3×3 matrix-vector products, (P, 3, 3) @ (P, 3)."""
    return _blocks.matvec(mats, np.asarray(vecs, float), np.empty(np.shape(vecs)))


def _spread(W, f: _F) -> _F:
    """The forces ``W f`` (n, 3) of path forces ``f`` (P, 3) spread by ``W`` (sparse (n, P))."""
    if sp.issparse(W) and W.format == "csc":
        return _blocks.spread(W.indptr, W.indices, W.data, np.ascontiguousarray(f, float), np.empty((W.shape[0], 3)))
    return np.asarray(W @ f)


def _norms(vecs: _F) -> _F:
    """|v| of each row of (P, 3)."""
    return _blocks.row_norms(vecs, np.empty(len(vecs)))


#: ``response: diagonal`` measures each control node's own block by the Neumann series
#: when its remainder is below this (:meth:`CoupledResponse.probe`): the diagonal model
#: leaves out the coupling between control nodes, some per cent of their motion, so a
#: block to 1 % is as good as the solves' (0.05 %).
DIAGONAL_SERIES_TOL = 1e-2


def coupled_response(model: Model, group: _Group, options: ControlOptions) -> CoupledResponse:
    """The group's Γ (not yet probed). Each node's reach is its spread patch plus two of its
    spring lengths (a step's response decays within a few springs)."""
    series_tol = DIAGONAL_SERIES_TOL if options.response == "diagonal" else None
    if not group.n_paths:
        return CoupledResponse(model, group.node, group.spread, 0.0, mode=options.response, series_tol=series_tol)
    W = group.spread.tocsc()
    patch = np.zeros(group.n_paths)
    for p in range(group.n_paths):
        members = W.indices[W.indptr[p]:W.indptr[p + 1]]
        patch[p] = np.max(np.linalg.norm(model.rest_points[members] - model.rest_points[group.node[p]], axis=1)) \
            if len(members) else 0.0
    reach = patch + 2.0 * group.edge
    return CoupledResponse(model, group.node, group.spread, reach, mode=options.response, series_tol=series_tol)


def probe_response(stepper: ResponseStepper, model: Model, group: _Group,
                   options: ControlOptions) -> CoupledResponse:
    """Γ of the group probed on the stepper's last predicted step."""
    response = coupled_response(model, group, options)
    response.probe(stepper)
    return response


def clamp_forces(f: _F, G: _F, *, max_force: float | None, max_shift: _F | None) -> _F:
    """Scale each force so that ``|f| <= max_force`` and ``|G f| <= max_shift``."""
    if max_shift is None:
        shift = _EMPTY
    elif np.ndim(max_shift) == 0:
        shift = np.full(len(f), float(max_shift))
    else:
        shift = np.asarray(max_shift, float)
    return _blocks.clamp(np.asarray(f, float), np.asarray(G, float), np.nan if max_force is None else float(max_force),
                         shift, np.empty((len(f), 3)))


# -- the locally optimal controller over one group --------------------------------

@dataclass(eq=False)
class _Attempt:
    records: _Recorder
    state: State
    end_q: _F
    effort: _Effort
    iterations: list
    error: _F | None = None
    reached: NDArray[np.bool_] | None = None
    fallback: str = ""  # which of _gentler_attempt's runs this is ("" for the window as planned)
    #: (S, P, 3) each path's force at every local step (zero where it is not steering), µN
    path_forces: _F | None = None
    refined: bool = False  # the feedforward second pass (:func:`_refine`)

    def score(self):
        return (int(np.sum(~self.reached)), float(np.sum(self.error)))


class LocallyOptimal:
    """The §8 controller for the paths of one window group, vectorized over paths.

    Built per attempt with that attempt's ``theta_max`` (rad), ``delta`` and seek-angle
    ``factor`` per path. Call :meth:`start_paths` when paths open and :meth:`choose`
    once per step: it returns each active node's wanted displacement off its free motion.
    """

    def __init__(self, model: Model, group: _Group, options: ControlOptions,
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
        K = options.candidates
        self._base = np.linspace(-1.0, 1.0, K) if K > 1 else np.zeros(1)

    def start_paths(self, new: NDArray[np.int64], q: _F) -> None:
        """Fix D0, the step profile and L for paths starting now (``q`` current positions)."""
        g, o = self.g, self.o
        q0 = q[g.node[new]]
        proj = g.proj[new]
        D0 = np.linalg.norm(_mv(proj, g.target[new] - q0), axis=1)
        S_tot = self.S_total[new]
        N = self.N[new]
        static = S_tot < o.static_guard * D0
        floor = o.static_guard * np.maximum(S_tot, D0) / N
        ell = self.ell[:, new]
        eff = np.where(static[None], (D0 / N)[None], np.maximum(ell, floor[None]))
        eff = np.where(self.mask[:, new], eff, 0.0)
        self.ell_eff[:, new] = eff
        self.s_rem[:-1, new] = np.cumsum(eff[::-1], axis=0)[::-1]
        disp = np.linalg.norm(_mv(proj, q0 - self.pilot_end[new]), axis=1)
        denom = np.where(static, eff.sum(axis=0), np.maximum(disp, o.loop_guard * S_tot))
        self.L_window[new] = np.where(denom > 0, self.delta[new] * D0 / np.where(denom > 0, denom, 1.0), 1.0)
        self.D0[new] = D0
        self.static[new] = static
        L0 = self.delta[new] * D0 / self._denominator(g.start[new], new)
        self.L_cap[new] = o.max_growth * np.maximum(L0, 1e-12)
        if self.factor is not None:
            self.turn0[new] = self._turn(g.start[new], new, q0)

    def _turn(self, k, sel, q_nodes) -> _F:
        """Angle between the pilot's remaining displacement and the direction to the target."""
        g = self.g
        proj = g.proj[sel]
        pilot_disp = _mv(proj, self.pilot_end[sel] - g.pilot[k, sel])
        to_target = _mv(proj, g.target[sel] - q_nodes)
        norm = np.linalg.norm(pilot_disp, axis=1) * np.linalg.norm(to_target, axis=1)
        cosang = np.einsum("pi,pi->p", pilot_disp, to_target) / np.maximum(norm, 1e-300)
        turn = np.arccos(np.clip(cosang, -1.0, 1.0))
        return np.where(self.static[sel] | (norm <= 0), np.pi, turn)

    def _denominator(self, k, sel) -> _F:
        """The pilot's remaining motion that L maps onto the remaining distance."""
        rem_path = self.s_rem[k, sel]
        if self.o.length_mode == "path":
            den = rem_path
        else:
            g = self.g
            disp = np.linalg.norm(_mv(g.proj[sel], self.pilot_end[sel] - g.pilot[k, sel]), axis=1)
            den = np.where(self.static[sel], rem_path, np.maximum(disp, self.o.loop_guard * rem_path))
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
            o.length_mode == "window", o.length_mode == "path", self.L_window, self.delta,
            self.s_rem[k], self.pilot_end, g.pilot[k], o.loop_guard, self.L_cap, g.start, self.N,
            o.seek_ramp, np.deg2rad(o.seek_start_deg), self.theta_max,
            self.factor if self.factor is not None else _EMPTY, self.turn0, self._base, o.beta,
            g.weight, np.nan if o.gamma is None else float(o.gamma), o.gamma_relative,
            o.length_ramp, self.chosen, du)
        return du

    def clamp(self, rows, f: _F, G: _F) -> _F:
        """``f`` and ``G`` of the paths ``rows`` (indices or a slice) clamped (:func:`clamp_forces`)."""
        o = self.o
        shift = None if o.max_deviation is None else o.max_deviation * self.g.edge[rows]
        return clamp_forces(f, G, max_force=o.max_force, max_shift=shift)


class _VolumeGuard:
    """Stops a controlled window whose forces crush an element the pilot keeps intact, or
    that sets a part of the mesh running away from the pilot.

    The inversion check of the engine only catches a tetrahedron that has already
    turned inside out; many control nodes pushing in one slice plane can flatten a
    one-element-thick wall (the RV free wall) long before. A controlled step that
    leaves any tetrahedron below ``min_volume_ratio`` of its volume in the pilot at
    the same time raises a DivergenceError, so the window is run again more gently.
    So does one that leaves a node more than ``max_pilot_deviation`` mm from its pilot
    position: the free edge of a warped heart's base can be set flapping by a small
    deviation (on the real study from our own segmentation, 20-45 mm within a window,
    its tetrahedra intact), far beyond what any target asks."""

    def __init__(self, model: Model, pilot: PilotMotion, ratio: float | None,
                 max_deviation: float | None = None) -> None:
        cells = np.asarray(model.cells)
        tets = cells.ndim == 2 and cells.shape[1] == 4 and len(cells) > 0
        self.ratio = float(ratio) if ratio is not None and tets else None
        self.max_deviation = None if max_deviation is None else float(max_deviation)
        self.on = pilot is not None and (self.ratio is not None or self.max_deviation is not None)
        if self.on:
            self.cells, self.pilot = np.ascontiguousarray(cells, np.int64), pilot
            self.tets = self.cells if self.ratio is not None else np.zeros((0, 4), np.int64)
            self._ref = np.empty((model.n_nodes, 3))

    def check(self, state: State, margin: float = 0.0) -> None:
        """Raise if a tetrahedron is below ``min_volume_ratio + margin`` of its pilot volume, or a
        node farther than ``max_pilot_deviation`` from its pilot position (the pilot interpolated at
        the step as :meth:`PilotMotion.all_at_step` does it)."""
        if not self.on:
            return
        from heartsteer.dynamics._kernels import pilot_guard

        pilot = self.pilot
        i, weights = pilot.hermite_at(state.step)
        if weights is None:   # a sample itself: the same numbers as its positions
            p0 = pilot.positions[i]
            dev, far, ratio, worst = pilot_guard(np.ascontiguousarray(state.q), p0, p0, p0, p0, 1.0, 0.0, 0.0, 0.0,
                                                 self.tets, self._ref)
        else:
            dev, far, ratio, worst = pilot_guard(np.ascontiguousarray(state.q), pilot.positions[i],
                                                 pilot.velocities[i], pilot.positions[i + 1],
                                                 pilot.velocities[i + 1], *weights, self.tets, self._ref)
        if self.ratio is not None and ratio < self.ratio + margin:
            at_end = f" at the end of its window (below {self.ratio + margin:.2g})" if margin else ""
            raise DivergenceError(f"control crushed an element to {ratio:.2g} of its volume in the pilot{at_end}",
                                  step=state.step, time=state.t, node=int(self.cells[worst, 0]))
        if self.max_deviation is not None and dev > self.max_deviation**2:
            raise DivergenceError(f"control moved a node {np.sqrt(dev):.3g} mm off its pilot position "
                                  f"(more than {self.max_deviation:g})", step=state.step, time=state.t, node=int(far))


def _run_lo_attempt(stepper: ResponseStepper, model: Model, group: _Group, options: ControlOptions,
                    state0: State, records: _Recorder, theta_max: _F, delta: _F, factor: _F | None,
                    h: float, end_margin: float = 0.0, guard_every_step: bool = False,
                    feedforward: _F | None = None) -> _Attempt:
    """One run of the window steered by :class:`LocallyOptimal`. ``feedforward`` (S, P, 3):
    a force added to each path's at every local step (:func:`_refine`); the controller then
    steers off the free motion with it (``group.pilot`` should be that motion)."""
    ctl = LocallyOptimal(model, group, options, theta_max, delta, factor)
    response = group.response
    if not options.reuse_response:
        response.invalidate()  # probe at the window start (the structure is reused, not the values)
    state = state0.copy()
    P, n = group.n_paths, model.n_nodes
    end_q = np.zeros((P, 3))
    steering = group.weight > 0
    x = np.zeros((n, 3))
    effort = _Effort()
    k0 = group.window.start
    due_now = np.flatnonzero(group.end == 0)
    end_q[due_now] = state.q[group.node[due_now]]
    iterations = []
    path_forces = np.zeros((group.n_steps, P, 3))
    exact = options.step_mode == "exact"
    dv_control = np.zeros((P, 3))     # velocity the last step's control gave each path's node
    dv_control2 = np.zeros((P, 3))   # and the step before's
    fresh = False                     # does the workspace hold the previous step's matrix?
    x_prev = np.zeros((n, 3))
    extrapolate = False
    last_probe = 0
    guard = _VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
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
                qh = _free_step(state, active, nodes, dv_control, a, stepper)
            if feedforward is None:
                d = ctl.choose(k, active, state.q, qh, response.diag_inverse[rows])
            else:
                # the free motion with the feedforward force, by the response model
                pushed = response.apply(active, feedforward[k][rows])
                d = ctl.choose(k, active, state.q, qh + pushed, response.diag_inverse[rows]) + pushed
            f_all = np.zeros((P, 3))
            f_all[rows] = ctl.clamp(rows, response.solve(active, d), blocks)
            forces = _spread(group.spread, f_all)
            d_norm = _norms(d)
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
                    miss = _mv(proj, d - a * x[nodes])
                    need = _norms(miss) > tol
                    if r >= options.step_corrections:
                        need |= landing
                    if not need.any():
                        break
                    miss[~need] = 0.0
                    f_all[rows] = ctl.clamp(rows, f_all[rows] + response.solve(active, miss), blocks)
                    forces = _spread(group.spread, f_all)
                    stepper.respond(forces, x)
                miss = _norms(_mv(proj, d - a * x[nodes]))
                new_state = stepper.apply(pred, x)
                stepper.check(new_state)
                moved = response.apply(active, f_all[rows])
            else:
                # The CG starts the control nodes where the response model puts them.
                moved = response.apply(active, f_all[rows])
                warm_dv = _warm_start(state, active, nodes, None if pred is None else pred.v[nodes] - state.v[nodes],
                                      dv_control, dv_control2, moved, a)
                new_state = stepper.step(state, h, forces, warm_nodes=nodes, warm_dv=warm_dv, in_place=True)
                miss = _norms(_mv(proj, ctl.chosen[rows] - new_state.q[nodes]))
            guard.check(new_state)
            dv_control2[:] = dv_control
            dv_control[:] = 0.0
            dv_control[rows] = moved / a
            if (exact or k - last_probe >= _PREDICT_REPROBE_STEPS) and \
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
    return _Attempt(records=records, state=state, end_q=end_q, effort=effort, iterations=iterations,
                    path_forces=path_forces)


#: In predict mode a step's miss includes the error of the free-step estimate, so a
#: drifting response is re-probed at most this often.
_PREDICT_REPROBE_STEPS = 20


def _warm_start(state: State, active: NDArray[np.int64], nodes: NDArray[np.int64], dv_free: _F | None,
                dv_control: _F, dv_control2: _F, moved: _F, a: float) -> _F:
    """The CG warm start of the controlled step at ``nodes`` (of the paths ``active``):
    their predicted Δv.

    The free part of a control node's velocity change (its Δv less what the control
    force gave it by the response model, ``dv_control`` and ``dv_control2`` (P, 3) for the
    last two steps) extrapolated linearly from the last two steps, or ``dv_free`` if known
    (the uncontrolled step was solved), plus ``moved / a``, what this step's force gives
    it. On the heart with 300 control nodes this is about 4× closer to the solution than
    the engine's extrapolation of the whole Δv (the force changes by some per cent from
    step to step), which takes the engine's CG from 3.5 to 2.9 iterations a step. Only
    the CG's start depends on it.
    """
    if dv_free is not None:
        return dv_free + moved / a
    history = 2 if state.step >= 2 and state.v_prev2 is not None else min(state.step, 1)
    v_prev2 = state.v_prev if state.v_prev2 is None else state.v_prev2
    return _blocks.warm_start(state.v, state.v_prev, v_prev2, nodes, active, dv_control, dv_control2,
                              np.asarray(moved, float), float(a), history, np.empty((len(nodes), 3)))


def _free_step(state: State, active: NDArray[np.int64], nodes: NDArray[np.int64], dv_control: _F, a: float,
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


# -- the driver -------------------------------------------------------------------

def run_control(
    model: Model,
    pilot: PilotMotion,
    targets: TargetSet,
    options: ControlOptions | None = None,
    *,
    integrator: str | Integrator = "bdf2",
    solver: SolverOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ControlledRun:
    """Run the controlled simulation over the pilot's time span and step.

    Parameters
    ----------
    model : Model
        The pilot's model (rebuilt from its config).
    pilot : PilotMotion
        The pilot trajectory; its first sample is the initial state.
    targets : TargetSet
        From :func:`~heartsteer.control.targets.resolve_edits` or
        :func:`~heartsteer.control.targets.image_targets`.
    options : ControlOptions, optional
        ``options.method`` picks the controller: ``locally_optimal``, ``adjoint``
        (:mod:`heartsteer.control.adjoint`) or ``naive``
        (:func:`heartsteer.control.metrics.naive_forces`).
    integrator, solver
        As for :func:`heartsteer.dynamics.simulate`; the pilot's integrator.
    progress : callable, optional
        ``progress(done_steps, total_steps)``.

    Returns
    -------
    ControlledRun

    Raises
    ------
    InputError
        If the pilot and the model disagree, or a path is out of range.
    DivergenceError
        If the controlled run blows up (first attempt of a window).
    """
    from heartsteer.control.options import control_options

    options = control_options() if options is None else options
    wall0 = _time.perf_counter()
    if pilot.n_nodes != model.n_nodes:
        raise InputError(f"the pilot has {pilot.n_nodes} nodes but the model {model.n_nodes}")
    n_steps = pilot.n_steps
    if len(targets) and (targets.end.max() > n_steps or targets.start.min() < 0):
        raise InputError("a target window lies outside the pilot's time span")
    planned, groups = plan_windows(targets)
    stepper = ResponseStepper(model, integrator, solver)
    h = pilot.dt
    keep = np.zeros(n_steps + 1, bool)
    if options.output_dt is None:
        ks = pilot.sample_steps()
        keep[ks[(ks >= 0) & (ks <= n_steps)]] = True
    else:
        stride = max(1, int(np.floor(options.output_dt / h + 1e-9)))
        keep[::stride] = True
    keep[0] = keep[n_steps] = True
    if len(planned):
        keep[planned.end] = True        # every target's due step (image frames) is a sample
    records = _Recorder(keep, store_controlled=options.store == "every_step",
                        track_nodes=np.unique(planned.node))
    state = State.at_rest(model, t=pilot.t0, q=pilot.positions[0], v=pilot.velocities[0])
    records.add(0, state, None)
    edges = _node_edge_lengths(model)
    spread_radius = options.spread_radius
    if options.spread and spread_radius is None:
        spread_radius = options.spread_radius_edges * median_edge_length(model)
    P = len(planned)
    error = np.zeros(P)
    final = np.zeros((P, 3))
    effort = _Effort()
    attempts: list[int] = []
    iters = np.zeros(n_steps, np.int32)
    info: dict = {"groups": len(groups), "adjoint_iterations": 0, "adjoint_evaluations": 0}
    cache: dict = {}
    k = 0

    def advance(to: int) -> None:
        nonlocal k
        while k < to:
            stepper.integ.step(model, state, state, h)
            iters[k] = stepper.integ.last_iterations
            k += 1
            records.add(k, state, None)
            if progress is not None:
                progress(k, n_steps)

    info["group_s"] = []
    info["redone_with_margin"] = []
    info["fallbacks"] = {}  # first step of each kept window that fell back -> FALLBACK_LABELS entry
    info["refined"] = []    # first step of each window whose feedforward second pass was kept
    snapshots: dict[int, tuple] = {}
    with_margin: set[int] = set()
    lenient: set[int] = set()  # windows whose pull onto the pilot may pass the guard (last resort)

    def redo_before(gi: int) -> tuple[int, bool]:
        """The window to run again, ending with a margin over the volume guard, when what
        follows window ``gi - 1`` fails, and whether it can be (then the state is restored
        to before it); not if going back cannot mend it (no window before, all within
        ``backtrack_windows`` redone already, or no margin configured)."""
        nonlocal state, k
        back = gi - 1
        while back in with_margin:
            back -= 1
        if back < 0 or gi - back > options.backtrack_windows or not options.min_volume_margin:
            return back, False
        with_margin.add(back)
        info["redone_with_margin"].append(int(groups[back].start))
        state0, k, lengths, effort.sum_u2_h, effort.max_u, n_att, n_s = snapshots[back]
        state = state0.copy()
        records.truncate(lengths)
        del attempts[n_att:]
        del info["group_s"][n_s:]
        for start in [s for s in info["fallbacks"] if s >= groups[back].start]:
            del info["fallbacks"][start]
        info["refined"] = [s for s in info["refined"] if s < groups[back].start]
        return back, True

    def pull_tail(failure: DivergenceError) -> None:
        """After the last window the run goes on uncontrolled to the end; when that collapses
        and redoing the windows before did not mend it, every node is pulled onto the pilot
        over the tail instead (guarded, then not), recorded in ``info["tail"]``."""
        nonlocal state, k
        state0, k0, lengths = tail_snapshot
        tail = _Group.without_paths(WindowGroup(start=k0, end=n_steps), pilot)
        for guarded in (True, False):
            records.truncate(lengths)
            try:
                pulled = _run_pilot_pull(stepper, model, tail, options, state0, records.child(), h, guarded=guarded)
            except DivergenceError:
                continue
            records.extend(pulled.records)
            state, k = pulled.state, n_steps
            effort.sum_u2_h += pulled.effort.sum_u2_h
            effort.max_u = max(effort.max_u, pulled.effort.max_u)
            iters[k0:n_steps] = pulled.iterations
            info["tail"] = {"start": int(k0), "ran": FALLBACK_LABELS[4] if guarded else FALLBACK_LABELS[5]}
            return
        raise failure

    gi = 0
    tail_snapshot = None
    while gi <= len(groups):
        if gi == len(groups):
            tail_snapshot = (state.copy(), k, records.lengths())
        try:
            # uncontrolled up to the next window (or the end): a collapse there is the window
            # before's, left with a wall about to buckle, so that one is run again with a margin
            advance(groups[gi].start if gi < len(groups) else n_steps)
        except DivergenceError as failure:
            back, redo = redo_before(gi)
            if redo:
                gi = back
                continue
            if gi < len(groups):
                raise
            pull_tail(failure)
        if gi == len(groups):
            break
        window = groups[gi]
        snapshots[gi] = (state.copy(), k, records.lengths(), effort.sum_u2_h, effort.max_u, len(attempts),
                         len(info["group_s"]))
        g0 = _time.perf_counter()
        group = _make_group(model, pilot, planned, window, options, edges, spread_radius, cache)
        if options.method == "adjoint":
            from heartsteer.control.adjoint import run_adjoint_group

            best, extra = run_adjoint_group(stepper, model, group, options, state, records.child(), h)
            info["adjoint_iterations"] += extra["iterations"]
            info["adjoint_evaluations"] += extra["evaluations"]
            info.setdefault("adjoint_groups", []).append(extra)
            n_attempts = 1
        elif options.method == "naive":
            from heartsteer.control.metrics import run_naive_group

            best = run_naive_group(stepper, model, group, options, state, records.child(), h)
            n_attempts = 1
        else:
            margin = options.min_volume_margin if gi in with_margin else 0.0
            try:
                best, n_attempts = _run_lo_group(stepper, model, group, options, state, records, h, margin,
                                                 lenient=gi in lenient)
            except DivergenceError as failure:
                # Not even the window pulled onto the pilot runs: the window before left the wall
                # collapsing. Run that one again, ending every tetrahedron with a margin
                # over the guard, then this one; if that was done already, go back one
                # window further (at most backtrack_windows).
                back, redo = redo_before(gi)
                if not redo:
                    # Going back cannot mend it: as a last resort the window runs pulled onto
                    # the pilot even below the guard (recorded), unless that too diverges.
                    if gi in lenient or options.min_volume_ratio is None:
                        raise _unrecoverable(failure, window, h, pilot.t0, gi - back - 1) from None
                    lenient.add(gi)
                    continue
                gi = back
                continue
        records.extend(best.records)
        state = best.state
        error[window.paths] = best.error
        final[window.paths] = best.end_q
        effort.sum_u2_h += best.effort.sum_u2_h
        effort.max_u = max(effort.max_u, best.effort.max_u)
        iters[window.start:window.end] = best.iterations[:window.end - window.start]
        attempts.append(n_attempts)
        info["group_s"].append(_time.perf_counter() - g0)
        if best.fallback:
            info["fallbacks"][int(window.start)] = best.fallback
        if best.refined:
            info["refined"].append(int(window.start))
        k = window.end
        if progress is not None:
            progress(k, n_steps)
        gi += 1
    wall = _time.perf_counter() - wall0
    reached = error <= planned.radius
    f = [np.zeros((model.n_nodes, 3)) if x is None else x for x in records.f]
    return ControlledRun(
        time=np.asarray(records.t), steps=np.asarray(records.steps, np.int64),
        positions=np.asarray(records.q), velocities=np.asarray(records.v), forces=np.asarray(f),
        targets=planned, reached=reached, error_mm=error, final_positions=final,
        effort={"sum_u2_h": effort.sum_u2_h, "max_u": effort.max_u}, dt=h,
        integrator=stepper.name, method=options.method, wall_time_s=wall, attempts=attempts,
        cg_iterations=iters, response_iterations=stepper.response_iterations, info=info,
        track_nodes=records.track_nodes, track_steps=np.asarray(records.track_steps, np.int64),
        track_positions=np.asarray(records.track_q).reshape(-1, len(records.track_nodes), 3),
        applied=records.applied)


#: On a window whose first attempt diverges, max_deviation is scaled by these in turn
#: before the window is run without control (its targets then reported unreached).
GENTLER_DEVIATION = (0.25, 0.05)
#: What ``info["fallbacks"]`` (and the controlled file's ``control_fallbacks_json``) says a
#: window ran instead of its planned control, in the order they are tried.
FALLBACK_LABELS = tuple(f"max_deviation x{s:g}" for s in GENTLER_DEVIATION) + (
    "steered to the pilot", "uncontrolled", "pulled onto the pilot", "pulled onto the pilot, past the volume guard")


def _gentler_attempt(stepper, model, group: _Group, options: ControlOptions, state: State, records: _Recorder,
                     theta_max: _F, delta: _F, factor: _F | None, h: float, exc: DivergenceError,
                     end_margin: float = 0.0, lenient: bool = False) -> _Attempt:
    """The window again with smaller pushes, then steered back toward the pilot, then
    uncontrolled, and finally with every node pulled onto the pilot, after it diverged.

    Many control nodes pushing at once can crush a thin wall that the pilot keeps intact;
    a window is not worth the whole run. If even the pull onto the pilot diverges or
    crushes a tetrahedron below the volume guard (checked at every step of these two,
    unless ``lenient``: the last resort of :func:`run_control`, which skips the
    uncontrolled run), the state it starts from is already broken and the original error
    is raised."""
    from dataclasses import replace

    def labelled(attempt: _Attempt, label: str) -> _Attempt:
        attempt.fallback = label
        return attempt

    base = options.max_deviation if options.max_deviation is not None else 0.5
    for label, scale in zip(FALLBACK_LABELS, GENTLER_DEVIATION):
        try:
            return labelled(_run_lo_attempt(stepper, model, group, options.replace(max_deviation=base * scale),
                                            state, records.child(), theta_max, delta, factor, h, end_margin),
                            label)
        except DivergenceError:
            continue
    # Back toward the pilot: the same nodes steered onto their pilot positions at the due
    # steps (the pilot keeps the wall intact), which relieves a wall the earlier windows
    # left squeezed; the window's own targets are then reported missed.
    home = replace(group, target=group.pilot[group.end, np.arange(group.n_paths)])
    try:
        return labelled(_run_lo_attempt(stepper, model, home, options.replace(max_deviation=base * GENTLER_DEVIATION[0]),
                                        state, records.child(), theta_max, delta, factor, h, end_margin),
                        FALLBACK_LABELS[2])
    except DivergenceError:
        pass
    # Uncontrolled, guarded at every step; then every node pulled onto the pilot's motion,
    # which takes out what the earlier windows left (their deviation and its momentum),
    # guarded too. A window that passes neither has inherited a broken state, which the
    # window before must mend. ``lenient`` (when going back did not mend it): pulled onto
    # the pilot past the guard; only an inverted element then stops it.
    if not lenient:
        try:
            free = replace(group, weight=np.zeros_like(group.weight))
            return labelled(_run_lo_attempt(stepper, model, free, options, state, records.child(), theta_max, delta,
                                            factor, h, guard_every_step=True), FALLBACK_LABELS[3])
        except DivergenceError:
            pass
    try:
        return labelled(_run_pilot_pull(stepper, model, group, options, state, records.child(), h, guarded=not lenient),
                        FALLBACK_LABELS[5] if lenient else FALLBACK_LABELS[4])
    except DivergenceError as last:
        exc.last_resort_failure = last  # what stopped even the pull onto the pilot (for the message)
        raise exc from None


#: "Pulled onto the pilot": at every step of the window each free node gets the force that,
#: acting on its lumped mass alone, would take this fraction of the way from its free
#: motion to the pilot's position (the stiffer true response takes less, but the soft
#: modes in which a wall collapses move nearly so).
PILOT_PULL = 0.3


def _run_pilot_pull(stepper: ResponseStepper, model: Model, group: _Group, options: ControlOptions,
                    state0: State, records: _Recorder, h: float, *, guarded: bool) -> _Attempt:
    """The window with every free node pulled toward the pilot's motion (the fallback that
    undoes a deviation the earlier windows left collapsing the wall).

    The force on node ``i`` over step ``k`` is ``PILOT_PULL m_i / a² (p_i - q̂_i)``, with
    ``p`` the pilot's position and ``q̂`` the engine's own uncontrolled result at step
    ``k + 1`` (``a`` as in :mod:`heartsteer.control._stepper`); its exact response is then
    added on that step's matrix (:meth:`ResponseStepper.respond`, as ``step: exact`` does),
    so replaying the stored forces gives the step back to solver tolerance. ``guarded``:
    the volume guard at every step."""
    state = state0.copy()
    guard = _VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
    free = ~model.fixed
    mass = model.mass[free]
    k0 = group.window.start
    end_q = np.zeros((group.n_paths, 3))
    due = group.end == 0
    end_q[due] = state.q[group.node[due]]
    effort, iterations = _Effort(), []
    x = np.zeros((model.n_nodes, 3))  # the response δ, warm started from the step before
    for k in range(group.n_steps):
        pred = stepper.predict(state, h)
        forces = np.zeros((model.n_nodes, 3))
        pilot = group.motion.all_at_step(k0 + k + 1)
        forces[free] = (PILOT_PULL * mass / stepper.a**2)[:, None] * (pilot[free] - pred.q[free])
        stepper.respond(forces, x)
        state = stepper.apply(pred, x)
        stepper.check(state)
        if guarded:
            guard.check(state)
        effort.add(forces, h)
        iterations.append(stepper.integ.last_iterations)
        records.add(k0 + k + 1, state, forces, controlled=True)
        due = group.end == k + 1
        end_q[due] = state.q[group.node[due]]
    return _Attempt(records=records, state=state, end_q=end_q, effort=effort, iterations=iterations)


def feedforward_forces(group: _Group, forces: _F) -> _F:
    """The minimum-effort push with the same moment as ``forces`` (S, P, 3), path by path.

    For a dragged (ball) path steering over local steps ``start <= k < end`` the force
    ``f_k`` is replaced by ``w_k m / Σ w_k²``, with ``w_k = end - k - ½`` and the moment
    ``m = Σ w_k f_k``: of all forces giving a free mass the same displacement at the due
    step (that displacement is ``a``-independent, ``h² m / mass``), the one of least
    ``Σ |f_k|²``, decreasing linearly to zero at the due step. Slice targets and paths that
    do not steer get none."""
    out = np.zeros_like(forces)
    k = np.arange(group.n_steps)[:, None]
    w = np.where((k >= group.start[None]) & (k < group.end[None]), group.end[None] - k - 0.5, 0.0)
    w[:, group.plane | (group.weight <= 0)] = 0.0
    moment = np.einsum("kp,kpi->pi", w, forces)
    norm = np.einsum("kp,kp->p", w, w)
    scale = np.divide(1.0, norm, out=np.zeros_like(norm), where=norm > 0)
    np.multiply((w * scale[None])[:, :, None], moment[None], out=out)
    return out


def _feedforward_motion(stepper: ResponseStepper, model: Model, group: _Group, options: ControlOptions,
                        state0: State, forces: _F, h: float) -> _F:
    """The control nodes' positions (S + 1, P, 3) over the window run with ``forces``
    (S, P, 3, spread by the group's W) alone, the engine's steps (volume guard at each)."""
    state = state0.copy()
    guard = _VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
    out = np.empty((group.n_steps + 1, group.n_paths, 3))
    out[0] = state.q[group.node]
    for k in range(group.n_steps):
        f = forces[k]
        state = stepper.step(state, h, _spread(group.spread, f) if f.any() else None, in_place=True)
        stepper.check(state)
        guard.check(state)
        out[k + 1] = state.q[group.node]
    return out


def _refine(stepper: ResponseStepper, model: Model, group: _Group, options: ControlOptions, state: State,
            records: _Recorder, best: _Attempt, theta_max: _F, delta: _F, factor: _F | None, h: float,
            end_margin: float) -> _Attempt:
    """The feedforward second pass (``control.feedforward``) of a steered window.

    The locally optimal controller follows the pilot's timing, so it pushes when the node
    is due to move, late in the window for a drag that grows with the pilot's motion; a
    body's inertia is moved most cheaply early, with a force decreasing to zero at the due
    step (the minimum-effort control of a mass). The first pass says how much push each
    path needs (its moment, :func:`feedforward_forces`); the window is run with that
    push alone, which re-times the pilot, and steered again off the pushed motion, the
    locally optimal force added to the push. Kept if it misses no target the first pass
    reached and costs less effort (Σ|u|²h)."""
    pushed = ~group.plane & (group.weight > 0)      # the dragged paths that steer
    if best.fallback or best.path_forces is None or not pushed.any():
        return best
    push = feedforward_forces(group, best.path_forces)
    if not push.any():
        return best
    from dataclasses import replace

    try:
        motion = _feedforward_motion(stepper, model, group, options, state, push, h)
        # The push models each node as a free mass; where the structure holds it (springs,
        # anchors) or the nodes pull at each other, a node may end farther from its target
        # than with no push at all, and steering off that motion costs more: not tried.
        ends = np.arange(group.n_paths)
        miss = np.linalg.norm(_mv(group.proj, motion[group.end, ends] - group.target), axis=1)
        dist = np.linalg.norm(_mv(group.proj, group.pilot[group.end, ends] - group.target), axis=1)
        if np.any(miss[pushed] >= dist[pushed]):
            return best
        second = _run_lo_attempt(stepper, model, replace(group, pilot=motion), options, state, records.child(),
                                 theta_max, delta, factor, h, end_margin, feedforward=push)
    except DivergenceError:
        return best
    finish_attempt(second, group)
    if np.any(second.reached < best.reached) or second.effort.sum_u2_h >= best.effort.sum_u2_h:
        return best
    second.refined = True
    return second


def _unrecoverable(failure: DivergenceError, window, h: float, t0: float, went_back: int) -> DivergenceError:
    """The error that ends a controlled run: which window, what stopped even its pull onto the pilot,
    how far back the run went, and what its controlled attempts ran into first."""
    last = getattr(failure, "last_resort_failure", failure)
    span = f"{t0 + window.start * h:.3f}-{t0 + window.end * h:.3f} s"
    first = "" if last is failure else f"; its controlled attempts failed first: {failure.reason} at t = {failure.time:.4g} s"
    return DivergenceError(
        f"control cannot run the window {span}, not even pulled onto the pilot ({last.reason}), "
        f"after redoing {went_back} window(s) before it{first}",
        step=last.step, time=last.time, node=last.node)


def finish_attempt(attempt: _Attempt, group: _Group) -> _Attempt:
    attempt.error = np.linalg.norm(_mv(group.proj, attempt.end_q - group.target), axis=1)
    attempt.reached = attempt.error <= group.radius
    return attempt


def _run_lo_group(stepper, model, group: _Group, options: ControlOptions, state: State,
                  records: _Recorder, h: float, end_margin: float = 0.0,
                  lenient: bool = False) -> tuple[_Attempt, int]:
    theta_max = np.full(group.n_paths, np.deg2rad(options.seek_max_deg))
    delta = np.full(group.n_paths, options.delta)
    factor = None if options.seek_max_factor is None else np.full(group.n_paths, options.seek_max_factor)
    best = None
    best_settings = None
    n = 0
    for attempt in range(options.max_retries + 1):
        try:
            result = _run_lo_attempt(stepper, model, group, options, state, records.child(), theta_max, delta,
                                     factor, h, end_margin)
        except DivergenceError as exc:
            if best is None:
                result = _gentler_attempt(stepper, model, group, options, state, records, theta_max, delta,
                                          factor, h, exc, end_margin, lenient=lenient)
                finish_attempt(result, group)
                return result, n + 1
            break
        n += 1
        finish_attempt(result, group)
        if best is None or result.score() < best.score():
            best, best_settings = result, (theta_max, delta, factor)
        miss = ~result.reached & (group.weight > 0)
        if not miss.any():
            break
        theta_max = np.where(miss, np.minimum(np.pi, theta_max + np.deg2rad(options.retry_angle_deg)), theta_max)
        delta = np.where(miss, delta * options.retry_length_factor, delta)
        if factor is not None:
            factor = np.where(miss, factor * options.retry_factor_increase, factor)
    if options.feedforward:
        best = _refine(stepper, model, group, options, state, records, best, *best_settings, h, end_margin)
    return best, n
