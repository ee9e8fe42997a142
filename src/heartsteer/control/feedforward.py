"""The feedforward second pass of a steered window (``control.feedforward``, dragged targets).

The locally optimal controller (:mod:`heartsteer.control.locally_optimal`) follows the
pilot's timing, so a drag that grows with the pilot's motion is pushed late, while a
body's inertia is moved most cheaply early (the minimum-effort force on a mass decreases
linearly to zero at the due step). The steered run's force of each path is replaced by
that profile with the same moment about the due step (the same displacement of a free
mass, :func:`feedforward_forces`); the window is run with this push alone
(:func:`feedforward_motion`), and steered again off the pushed motion (the pushed run is
the pilot of the radius vectors, the push part of the free motion q̂), the push plus the
steering force applied (:func:`refine`). Skipped if the push alone leaves a node farther
from its target than the pilot; kept if it misses no target the first run reached and
costs less effort (``bench/control.py`` measures it on the Fig. 3 single drag).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from heartsteer.control._blocks import mv, spread_forces
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.guards import VolumeGuard
from heartsteer.control.locally_optimal import run_attempt
from heartsteer.control.options import ControlOptions
from heartsteer.control.records import Attempt, Recorder
from heartsteer.control.window import Group
from heartsteer.dynamics.model import Model, State
from heartsteer.errors import DivergenceError

_F = NDArray[np.float64]


def feedforward_forces(group: Group, forces: _F) -> _F:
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


def feedforward_motion(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions,
                       state0: State, forces: _F, h: float) -> _F:
    """The control nodes' positions (S + 1, P, 3) over the window run with ``forces``
    (S, P, 3, spread by the group's W) alone, the engine's steps (volume guard at each)."""
    state = state0.copy()
    guard = VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
    out = np.empty((group.n_steps + 1, group.n_paths, 3))
    out[0] = state.q[group.node]
    for k in range(group.n_steps):
        f = forces[k]
        state = stepper.step(state, h, spread_forces(group.spread, f) if f.any() else None, in_place=True)
        stepper.check(state)
        guard.check(state)
        out[k + 1] = state.q[group.node]
    return out


def refine(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions, state: State,
            records: Recorder, best: Attempt, theta_max: _F, delta: _F, factor: _F | None, h: float,
            end_margin: float) -> Attempt:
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
    try:
        motion = feedforward_motion(stepper, model, group, options, state, push, h)
        # The push models each node as a free mass; where the structure holds it (springs,
        # anchors) or the nodes pull at each other, a node may end farther from its target
        # than with no push at all, and steering off that motion costs more: not tried.
        ends = np.arange(group.n_paths)
        miss = np.linalg.norm(mv(group.proj, motion[group.end, ends] - group.target), axis=1)
        dist = np.linalg.norm(mv(group.proj, group.pilot[group.end, ends] - group.target), axis=1)
        if np.any(miss[pushed] >= dist[pushed]):
            return best
        second = run_attempt(stepper, model, replace(group, pilot=motion), options, state, records.child(),
                                 theta_max, delta, factor, h, end_margin, feedforward=push)
    except DivergenceError:
        return best
    second.finish(group)
    if np.any(second.reached < best.reached) or second.effort.sum_u2_h >= best.effort.sum_u2_h:
        return best
    second.refined = True
    return second
