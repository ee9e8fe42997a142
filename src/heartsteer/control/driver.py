"""The driver of a controlled simulation (:func:`run_control`): the pilot's time span
stepped uncontrolled between the windows, each window group run by the method
``options.method`` chooses (the locally optimal controller with its retries,
:func:`steer_group`, or the adjoint or naive baselines), and what a run does when a
window cannot run.

**Target set D** (ball, or in-plane cylinder: slice targets only count and only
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

The fallbacks are :data:`heartsteer.control.fallbacks.LADDER`.
"""

from __future__ import annotations

import time as _time
from collections.abc import Callable

import numpy as np

from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.adjoint import run_adjoint_group
from heartsteer.control.fallbacks import TAIL_RUNGS, AttemptSetup, run_ladder, run_pilot_pull
from heartsteer.control.feedforward import refine
from heartsteer.control.locally_optimal import run_attempt
from heartsteer.control.naive import run_naive_group
from heartsteer.control.options import ControlOptions, control_options
from heartsteer.control.records import Attempt, ControlledRun, Effort, Recorder
from heartsteer.control.spread import median_edge_length
from heartsteer.control.targets import PilotMotion, TargetSet, WindowGroup, plan_windows
from heartsteer.control.window import Group, make_group, node_edge_lengths
from heartsteer.dynamics.integrators import Integrator, SolverOptions
from heartsteer.dynamics.model import Model, State
from heartsteer.errors import DivergenceError, InputError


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
        :func:`~heartsteer.control.targets.image_target_set`.
    options : ControlOptions, optional
        ``options.method`` picks the controller: ``locally_optimal``, ``adjoint``
        (:mod:`heartsteer.control.adjoint`) or ``naive``
        (:func:`heartsteer.control.naive.run_naive_group`).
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
    records = Recorder(keep, store_controlled=options.store == "every_step",
                        track_nodes=np.unique(planned.node))
    state = State.at_rest(model, t=pilot.t0, q=pilot.positions[0], v=pilot.velocities[0])
    records.add(0, state, None)
    edges = node_edge_lengths(model)
    spread_radius = options.spread.radius
    if options.spread.enabled and spread_radius is None:
        spread_radius = options.spread.radius_edges * median_edge_length(model)
    P = len(planned)
    error = np.zeros(P)
    final = np.zeros((P, 3))
    effort = Effort()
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
    info["fallbacks"] = {}  # first step of each kept window that fell back -> its rung's label (LADDER)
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
        tail = Group.without_paths(WindowGroup(start=k0, end=n_steps), pilot)
        for rung in TAIL_RUNGS:
            records.truncate(lengths)
            try:
                pulled = run_pilot_pull(stepper, model, tail, options, state0, records.child(), h,
                                        guarded=rung.guarded)
            except DivergenceError:
                continue
            records.extend(pulled.records)
            state, k = pulled.state, n_steps
            effort.sum_u2_h += pulled.effort.sum_u2_h
            effort.max_u = max(effort.max_u, pulled.effort.max_u)
            iters[k0:n_steps] = pulled.iterations
            info["tail"] = {"start": int(k0), "ran": rung.label}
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
        group = make_group(model, pilot, planned, window, options, edges, spread_radius, cache)
        if options.method == "adjoint":
            best, extra = run_adjoint_group(stepper, model, group, options, state, records.child(), h)
            info["adjoint_iterations"] += extra["iterations"]
            info["adjoint_evaluations"] += extra["evaluations"]
            info.setdefault("adjoint_groups", []).append(extra)
            n_attempts = 1
        elif options.method == "naive":
            best = run_naive_group(stepper, model, group, options, state, records.child(), h)
            n_attempts = 1
        else:
            margin = options.min_volume_margin if gi in with_margin else 0.0
            try:
                best, n_attempts = steer_group(stepper, model, group, options, state, records, h, margin,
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
                        raise unrecoverable(failure, window, h, pilot.t0, gi - back - 1) from None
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


def steer_group(stepper: ResponseStepper, model: Model, group: Group, options: ControlOptions, state: State,
                records: Recorder, h: float, end_margin: float = 0.0,
                lenient: bool = False) -> tuple[Attempt, int]:
    """The locally optimal controller on one window group, with its retries: a path that
    misses its target set gets a wider Θ_max, δ and seek factor, and the group runs again
    (at most ``retries.max`` times), the attempt with the fewest misses (then the smallest
    total error) kept; then the feedforward second pass (``feedforward.enabled``). A first
    attempt that diverges walks the fallback ladder (:func:`heartsteer.control.fallbacks.run_ladder`,
    ``lenient``: its last-resort walk); a retry that diverges is dropped. Returns the
    attempt kept and the attempts run."""
    theta_max = np.full(group.n_paths, np.deg2rad(options.seek_angle.max_deg))
    delta = np.full(group.n_paths, options.length_ratio.delta)
    factor = None if options.seek_angle.max_factor is None else np.full(group.n_paths, options.seek_angle.max_factor)
    best = None
    best_settings = None
    n = 0
    for _ in range(options.retries.max + 1):
        try:
            result = run_attempt(stepper, model, group, options, state, records.child(), theta_max, delta,
                                 factor, h, end_margin)
        except DivergenceError as exc:
            if best is None:
                setup = AttemptSetup(stepper, model, group, options, state, records, theta_max, delta, factor, h,
                                     end_margin)
                result = run_ladder(setup, exc, last_resort=lenient)
                result.finish(group)
                return result, n + 1
            break
        n += 1
        result.finish(group)
        if best is None or result.score() < best.score():
            best, best_settings = result, (theta_max, delta, factor)
        miss = ~result.reached & (group.weight > 0)
        if not miss.any():
            break
        theta_max = np.where(miss, np.minimum(np.pi, theta_max + np.deg2rad(options.retries.angle_increase_deg)),
                             theta_max)
        delta = np.where(miss, delta * options.retries.length_factor, delta)
        if factor is not None:
            factor = np.where(miss, factor * options.retries.factor_increase, factor)
    if options.feedforward.enabled:
        best = refine(stepper, model, group, options, state, records, best, *best_settings, h, end_margin)
    return best, n


def unrecoverable(failure: DivergenceError, window, h: float, t0: float, went_back: int) -> DivergenceError:
    """The error that ends a controlled run: which window, what stopped even its pull onto the pilot,
    how far back the run went, and what its controlled attempts ran into first."""
    last = getattr(failure, "last_resort_failure", failure)
    span = f"{t0 + window.start * h:.3f}-{t0 + window.end * h:.3f} s"
    first = ("" if last is failure else
             f"; its controlled attempts failed first: {failure.reason} at t = {failure.time:.4g} s")
    return DivergenceError(
        f"control cannot run the window {span}, not even pulled onto the pilot ({last.reason}), "
        f"after redoing {went_back} window(s) before it{first}",
        step=last.step, time=last.time, node=last.node)
