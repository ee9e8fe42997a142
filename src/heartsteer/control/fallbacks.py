"""What a window runs when its planned control diverges: the fallback ladder.

Many control nodes pushing at once can crush a thin wall that the pilot keeps intact
(the volume guard, :mod:`heartsteer.control.guards`, counts that as a divergence); a
window is not worth the whole run. The ladder (:data:`LADDER`) is data, walked in its
order by :func:`run_ladder` until a rung runs:

1. the window steered again with ``max_deviation`` scaled down step by step
   (:data:`GENTLER_SCALES`);
2. the same nodes steered back onto their pilot positions at their due steps (the
   pilot keeps the wall intact, which relieves a wall the earlier windows left
   squeezed; the window's own targets are then reported missed);
3. the window uncontrolled, guarded at every step;
4. every node pulled onto the pilot's motion (:func:`run_pilot_pull`), which takes out
   what the earlier windows left (their deviation and its momentum), guarded too.

A window that passes none has inherited a broken state, which the window before must
mend (:func:`heartsteer.control.driver.run_control` runs that one again). When going
back cannot mend it, the ladder is walked as the *last resort*: rungs 1 and 2, then
the pull onto the pilot past the volume guard (only an inverted element stops it).
The rung that ran is the attempt's ``fallback``; ``info["fallbacks"]`` and the
controlled file's ``control_fallbacks_json`` give its label.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import NDArray

from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.guards import VolumeGuard
from heartsteer.control.locally_optimal import run_attempt
from heartsteer.control.options import ControlOptions
from heartsteer.control.records import Attempt, Effort, Recorder
from heartsteer.control.window import Group
from heartsteer.dynamics.model import Model, State
from heartsteer.errors import DivergenceError

_F = NDArray[np.float64]

#: ``max_deviation`` the gentler rungs scale when the options have none (switched off): the
#: option's default, spring lengths per step.
DEFAULT_DEVIATION: float = next(f.default for f in fields(ControlOptions) if f.name == "max_deviation")


@dataclass(frozen=True)
class Rung:
    """One rung of the fallback ladder.

    Attributes
    ----------
    label : str
        What ``info["fallbacks"]`` says the window ran.
    run : str
        ``"steer"``: the locally optimal controller on the window's targets; ``"home"``:
        the same controller steering the same nodes onto their pilot positions at the due
        steps; ``"free"``: no control; ``"pull"``: every free node pulled onto the pilot
        (:func:`run_pilot_pull`).
    deviation_scale : float or None
        ``"steer"`` and ``"home"``: ``max_deviation`` times this.
    guarded : bool
        The volume and deviation guard at every step, also those without a steering path
        (``"free"``, ``"pull"``; the steering rungs are guarded at each steered step).
    walks : tuple of str
        The walks the rung is part of: ``"first"`` (the window's own fallbacks) and
        ``"last resort"`` (after going back to the windows before did not mend it).
    """

    label: str
    run: str
    deviation_scale: float | None = None
    guarded: bool = True
    walks: tuple[str, ...] = ("first", "last resort")

    def attempt(self, setup: AttemptSetup) -> Attempt:
        """Run the window as this rung says, from ``setup``; raises DivergenceError if it diverges."""
        s = setup
        if self.run == "pull":
            return run_pilot_pull(s.stepper, s.model, s.group, s.options, s.state, s.records.child(), s.h,
                                  guarded=self.guarded)
        group, options = s.group, s.options
        if self.deviation_scale is not None:
            base = options.max_deviation if options.max_deviation is not None else DEFAULT_DEVIATION
            options = options.replace(max_deviation=base * self.deviation_scale)
        if self.run == "home":
            group = replace(group, target=group.pilot[group.end, np.arange(group.n_paths)])
        elif self.run == "free":
            group = replace(group, weight=np.zeros_like(group.weight))
        elif self.run != "steer":
            raise ValueError(f"unknown fallback run {self.run!r}")
        return run_attempt(s.stepper, s.model, group, options, s.state, s.records.child(), s.theta_max, s.delta,
                           s.factor, s.h, s.end_margin, guard_every_step=self.run == "free")


#: The ``max_deviation`` scales of the gentler steering rungs, tried from the strongest down:
#: steps of 1.5-2× keep the push that runs close to the strongest that would. A window that
#: diverges at × 0.25 often runs at × 0.15 or × 0.1, which matters most where one window is the
#: whole run (a study of end-diastole and end-systole only). The figures that chose the scales
#: are in the population record (docs/results.md) and the commit that set them.
GENTLER_SCALES: tuple[float, ...] = (0.5, 0.25, 0.15, 0.1, 0.05)
#: The fallbacks of a window whose planned control diverged, in the order they are tried.
LADDER: tuple[Rung, ...] = (
    *(Rung(f"max_deviation x{scale:g}", "steer", deviation_scale=scale) for scale in GENTLER_SCALES),
    Rung("steered to the pilot", "home", deviation_scale=0.25),
    Rung("uncontrolled", "free", walks=("first",)),
    Rung("pulled onto the pilot", "pull", walks=("first",)),
    Rung("pulled onto the pilot, past the volume guard", "pull", guarded=False, walks=("last resort",)),
)
#: Every label a window's fallback can have, in the ladder's order.
FALLBACK_LABELS = tuple(rung.label for rung in LADDER)
#: The rungs that end the run after the last window when the uncontrolled tail collapses.
TAIL_RUNGS = tuple(rung for rung in LADDER if rung.run == "pull")


def rungs(walk: str, ladder: tuple[Rung, ...] = LADDER) -> tuple[Rung, ...]:
    """The rungs of ``walk`` (``"first"`` or ``"last resort"``), in the order they are tried."""
    return tuple(rung for rung in ladder if walk in rung.walks)


@dataclass(frozen=True, eq=False)
class AttemptSetup:
    """What every rung runs from: the window group, the state at its start, the retries'
    settings of its last attempt (``theta_max``, ``delta``, ``factor``) and the margin the
    window must end with over the volume guard."""

    stepper: ResponseStepper
    model: Model
    group: Group
    options: ControlOptions
    state: State
    records: Recorder
    theta_max: _F
    delta: _F
    factor: _F | None
    h: float
    end_margin: float = 0.0


def run_ladder(setup: AttemptSetup, failure: DivergenceError, *, last_resort: bool = False) -> Attempt:
    """The first rung of the walk that runs (its attempt labelled with the rung), after the
    window's planned control failed with ``failure``. If none runs, ``failure`` is raised,
    with what stopped the walk's last rung as ``failure.last_resort_failure`` (for the
    message)."""
    last = failure
    for rung in rungs("last resort" if last_resort else "first"):
        try:
            attempt = rung.attempt(setup)
        except DivergenceError as exc:
            last = exc
            continue
        attempt.fallback = rung.label
        return attempt
    failure.last_resort_failure = last
    raise failure from None


#: "Pulled onto the pilot": at every step of the window each free node gets the force that,
#: acting on its lumped mass alone, would take this fraction of the way from its free
#: motion to the pilot's position (the stiffer true response takes less, but the soft
#: modes in which a wall collapses move nearly so).
PILOT_PULL = 0.3


def run_pilot_pull(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions,
                   state0: State, records: Recorder, h: float, *, guarded: bool) -> Attempt:
    """The window with every free node pulled toward the pilot's motion (the fallback that
    undoes a deviation the earlier windows left collapsing the wall).

    The force on node ``i`` over step ``k`` is ``PILOT_PULL m_i / a² (p_i - q̂_i)``, with
    ``p`` the pilot's position and ``q̂`` the engine's own uncontrolled result at step
    ``k + 1`` (``a`` as in :mod:`heartsteer.control._stepper`); its exact response is then
    added on that step's matrix (:meth:`ResponseStepper.respond`, as ``step: exact`` does),
    so replaying the stored forces gives the step back to solver tolerance. ``guarded``:
    the volume guard at every step."""
    state = state0.copy()
    guard = VolumeGuard(model, group.motion, options.min_volume_ratio, options.max_pilot_deviation)
    free = ~model.fixed
    mass = model.mass[free]
    k0 = group.window.start
    end_q = np.zeros((group.n_paths, 3))
    due = group.end == 0
    end_q[due] = state.q[group.node[due]]
    effort, iterations = Effort(), []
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
    return Attempt(records=records, state=state, end_q=end_q, effort=effort, iterations=iterations)
