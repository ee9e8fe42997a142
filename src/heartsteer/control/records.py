"""What a controlled run records: the run itself (:class:`ControlledRun`), the samples and
forces it keeps as it goes (:class:`Recorder`), the effort (:class:`Effort`) and one run of
a window group (:class:`Attempt`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from heartsteer.control._blocks import mv, squares_sum_max
from heartsteer.control.targets import TargetSet
from heartsteer.dynamics.model import State
from heartsteer.io.tables import TARGET_DTYPE

if TYPE_CHECKING:
    from heartsteer.control.window import Group

_F = NDArray[np.float64]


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


class Recorder:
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

    def extend(self, other: Recorder) -> None:
        for name in self._LISTS:
            getattr(self, name).extend(getattr(other, name))

    def lengths(self) -> tuple[int, ...]:
        return tuple(len(getattr(self, name)) for name in self._LISTS)

    def truncate(self, lengths: tuple[int, ...]) -> None:
        """Forget what was recorded after :meth:`lengths` returned ``lengths``."""
        for name, n in zip(self._LISTS, lengths):
            del getattr(self, name)[n:]

    def child(self) -> Recorder:
        return Recorder(self.keep, self.store_controlled, self.track_nodes)


@dataclass
class Effort:
    """Σ |u|² h (µN² s) and max |u| (µN) of the forces added so far."""

    sum_u2_h: float = 0.0
    max_u: float = 0.0

    def add(self, forces: _F, h: float) -> None:
        total, most = squares_sum_max(forces)
        self.sum_u2_h += float(total) * h
        self.max_u = max(self.max_u, float(np.sqrt(most)))


@dataclass(eq=False)
class Attempt:
    """One run of a window group: what it recorded, the state it ended in, each path's
    node at its due step (``end_q``, (P, 3) mm), the effort and the engine's CG iterations
    per step; :meth:`finish` adds each path's error (mm, in-plane for slice targets) and
    whether it reached its target set."""

    records: Recorder
    state: State
    end_q: _F
    effort: Effort
    iterations: list
    error: _F | None = None
    reached: NDArray[np.bool_] | None = None
    fallback: str = ""  # the fallback rung's label (:data:`heartsteer.control.fallbacks.LADDER`), "" as planned
    #: (S, P, 3) each path's force at every local step (zero where it is not steering), µN
    path_forces: _F | None = None
    refined: bool = False  # the feedforward second pass (:func:`refine`)

    def score(self) -> tuple[int, float]:
        """(targets missed, total error): the retries keep the attempt with the smallest."""
        return (int(np.sum(~self.reached)), float(np.sum(self.error)))

    def finish(self, group: Group) -> Attempt:
        """Set :attr:`error` and :attr:`reached` from ``end_q`` against the group's targets."""
        self.error = np.linalg.norm(mv(group.proj, self.end_q - group.target), axis=1)
        self.reached = self.error <= group.radius
        return self
