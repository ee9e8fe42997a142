"""Run an integrator over time and sample the trajectory."""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from heartsteer.dynamics.integrators import Integrator, SolverOptions, make_integrator
from heartsteer.dynamics.model import Control, Model, State
from heartsteer.errors import InputError


@dataclass(eq=False)
class Trajectory:
    """Sampled motion of a model.

    Attributes
    ----------
    time : ndarray of shape (T,), s
    positions, velocities : ndarray of shape (T, n, 3), mm and mm/s
    forces : ndarray of shape (T, n, 3) or None
        Control forces applied over the step that *ends* at each sample
        (zeros at the first sample); controlled runs only.
    dt : float
        Integration step, s.
    integrator : str
    wall_time_s : float
        Seconds spent stepping (excluding set-up and I/O).
    cg_iterations : ndarray of shape (steps,), int32
        CG iterations of every step (zeros for explicit schemes).
    """

    time: NDArray[np.float64]
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    dt: float
    integrator: str
    wall_time_s: float
    cg_iterations: NDArray[np.int32] = field(default_factory=lambda: np.zeros(0, np.int32))
    forces: NDArray[np.float64] | None = None


def n_steps_for(duration: float, dt: float) -> int:
    """Number of steps of size ``dt`` that cover ``duration`` (rounded, at least 1)."""
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be > 0 s, got {dt}")
    if not (np.isfinite(duration) and duration > 0):
        raise InputError(f"duration must be > 0 s, got {duration}")
    return max(1, int(round(duration / dt)))


def simulate(
    model: Model,
    *,
    dt: float,
    duration: float,
    integrator: str | Integrator = "bdf2",
    output_every: int = 1,
    state: State | None = None,
    solver: SolverOptions | None = None,
    control: Callable[[int, State], Control | None] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Trajectory:
    """Integrate ``model`` for ``duration`` seconds with step ``dt``.

    Parameters
    ----------
    model : Model
    dt, duration : float
        Step and total time, s.
    integrator : str or Integrator
        ``"bdf2"`` (default), ``"backward_euler"``, ``"symplectic_euler"``,
        or a ready integrator for this model.
    output_every : int
        Keep every ``output_every``-th step (the initial state is always kept,
        and so is the last step).
    state : State, optional
        Initial state; rest and zero velocity by default.
    control : callable, optional
        ``control(step_index, state) -> Control | None``, called before each step.
    progress : callable, optional
        ``progress(done, total)`` called after every step.

    Raises
    ------
    DivergenceError
        With the step, time and node, if the run blows up.
    """
    n_steps = n_steps_for(duration, dt)
    if output_every < 1:
        raise InputError(f"output_every must be >= 1, got {output_every}")
    integ = integrator if isinstance(integrator, Integrator) else make_integrator(integrator, model, solver)
    state = State.at_rest(model) if state is None else state.copy()
    keep = sorted(set(range(0, n_steps + 1, output_every)) | {n_steps})
    keep_set = set(keep)
    T = len(keep)
    n = model.n_nodes
    times = np.empty(T)
    pos = np.empty((T, n, 3))
    vel = np.empty((T, n, 3))
    forces = None
    times[0], pos[0], vel[0] = state.t, state.q, state.v
    iters = np.zeros(n_steps, np.int32)
    slot = 1
    elapsed = 0.0
    for k in range(n_steps):
        t0 = _time.perf_counter()
        ctl = control(k, state) if control is not None else None
        if ctl is not None:
            if forces is None:
                forces = np.zeros((T, n, 3))
        integ.step(model, state, state, dt, ctl)
        elapsed += _time.perf_counter() - t0
        iters[k] = integ.last_iterations
        if k + 1 in keep_set:
            times[slot], pos[slot], vel[slot] = state.t, state.q, state.v
            if forces is not None and ctl is not None:
                forces[slot] = ctl.forces
            slot += 1
        if progress is not None:
            progress(k + 1, n_steps)
    return Trajectory(time=times, positions=pos, velocities=vel, dt=float(dt),
                      integrator=integ.name, wall_time_s=elapsed, cg_iterations=iters,
                      forces=forces)


def output_stride(dt: float, output_dt: float | None) -> int:
    """Steps between kept samples for a requested output interval (None = every step)."""
    if output_dt is None:
        return 1
    if not (np.isfinite(output_dt) and output_dt > 0):
        raise InputError(f"output_dt must be > 0 s, got {output_dt}")
    return max(1, int(math.floor(output_dt / dt + 1e-9)))
