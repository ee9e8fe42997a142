"""A drag whose pushes crush elements beyond the guard is run again more gently, not fatally."""

from dataclasses import replace

import numpy as np
import pytest

from heartsteer.config import load_config
from heartsteer.control import PilotMotion, control_options, resolve_edits, run_control
from heartsteer.dynamics import simulate
from heartsteer.scenes import build_scene


def _worst_ratio(model, pilot, run) -> float:
    """Smallest tetrahedron volume of the stored controlled states over the pilot's at the same step."""
    def volumes(q):
        c = model.cells
        return np.linalg.det(np.stack([q[c[:, i]] - q[c[:, 0]] for i in (1, 2, 3)], axis=1))

    everyone = np.arange(model.n_nodes)
    return min(float(np.min(volumes(q) / volumes(pilot.at_steps(everyone, [k])[0])))
               for k, q in zip(run.steps, run.positions))


def _heart_drag(distance_mm: float):
    """A coarse beating heart, its pilot, and an LV endocardial node dragged outward in 20 ms."""
    config = load_config(scene="heart", overrides={"mesh": {"resolution": 0.3, "layers": 2},
                                                     "simulation": {"duration": 0.06, "dt": 1e-3}})
    scene = build_scene(config)
    model = scene.model
    pilot = PilotMotion.from_trajectory(simulate(model, dt=1e-3, duration=0.06, solver=scene.solver))
    lv = np.flatnonzero(model.node_labels == 1)
    node = int(lv[len(lv) // 2])
    outward = model.rest_points[node] - model.rest_points[lv].mean(axis=0)
    outward[2] = 0.0
    edits = [{"node": node, "time": 0.02, "offset": (distance_mm * outward / np.linalg.norm(outward)).tolist(),
              "window": 0.02}]
    return scene, model, pilot, edits


def test_a_drag_past_the_volume_guard_is_retried_gently_and_reported():
    # An LV endocardial node dragged 25 mm outward in 20 ms: reachable, but only by squeezing
    # the wall around it well below 0.9 of its volume in the pilot.
    scene, model, pilot, edits = _heart_drag(25.0)

    def run(ratio):
        options = control_options({"max_deviation": None, "retries": {"max": 0}, "min_volume_ratio": ratio})
        targets = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                                radius=options.radius, alpha=options.window.alpha,
                                min_window_steps=options.window.min_steps)
        return run_control(model, pilot, targets, options, solver=scene.solver)

    free = run(None)
    assert free.reached[0] and _worst_ratio(model, pilot, free) < 0.9
    guarded = run(0.9)                                     # no DivergenceError: the window is redone
    assert not guarded.reached[0] and guarded.error_mm[0] > free.error_mm[0]
    assert _worst_ratio(model, pilot, guarded) >= 0.9 - 1e-9


def test_a_drag_past_the_deviation_guard_is_retried_gently_and_reported():
    """max_pilot_deviation: a step that leaves a node farther than that from its pilot position
    counts as a divergence (a flapping base edge, on the patients), so the window runs again more
    gently and every node keeps within the limit; image targets have it by default (15 mm), other
    targets (drags of 100 mm and more on the skirt) not."""
    scene, model, pilot, edits = _heart_drag(12.0)
    everyone = np.arange(model.n_nodes)

    def run(limit):
        options = control_options({"max_deviation": None, "retries": {"max": 0}, "min_volume_ratio": None,
                                   "max_pilot_deviation": limit})
        targets = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                                radius=options.radius, alpha=options.window.alpha,
                                min_window_steps=options.window.min_steps)
        out = run_control(model, pilot, targets, options, solver=scene.solver)
        worst = max(float(np.linalg.norm(q - pilot.at_steps(everyone, [k])[0], axis=1).max())
                    for k, q in zip(out.steps, out.positions))
        return out, worst

    free, free_worst = run(None)
    assert free.reached[0] and free_worst > 10.0
    guarded, guarded_worst = run(6.0)                      # no DivergenceError: the window is redone
    assert not guarded.reached[0] and guarded_worst <= 6.0 + 1e-9
    assert guarded.info["fallbacks"], guarded.info
    assert control_options({}).max_pilot_deviation is None
    assert control_options({}).for_image_targets().max_pilot_deviation == 15.0
    assert control_options({"image": {"max_pilot_deviation": None}}).for_image_targets().max_pilot_deviation is None


def test_the_fallback_ladder_in_its_order():
    """The ladder is data: a window whose planned control diverged is run again with
    max_deviation × 0.5, 0.25, 0.15, 0.1, then × 0.05, then its nodes steered onto their pilot
    positions (× 0.25), then uncontrolled, then pulled onto the pilot, all guarded; its
    last-resort walk skips the uncontrolled and the guarded pull and ends pulled onto the pilot
    past the guard. The tail after the last window is pulled, guarded and then not."""
    from heartsteer.control.fallbacks import FALLBACK_LABELS, LADDER, TAIL_RUNGS, rungs

    def settings(walk):
        return [(r.run, r.deviation_scale, r.guarded) for r in walk]

    gentler = [("steer", scale, True) for scale in (0.5, 0.25, 0.15, 0.1, 0.05)]
    assert settings(rungs("first")) == [*gentler, ("home", 0.25, True), ("free", None, True), ("pull", None, True)]
    assert settings(rungs("last resort")) == [*gentler, ("home", 0.25, True), ("pull", None, False)]
    assert [r.label for r in LADDER][:5] == ["max_deviation x0.5", "max_deviation x0.25", "max_deviation x0.15",
                                             "max_deviation x0.1", "max_deviation x0.05"]
    assert settings(TAIL_RUNGS) == [("pull", None, True), ("pull", None, False)]
    assert FALLBACK_LABELS == tuple(r.label for r in LADDER) and len(set(FALLBACK_LABELS)) == len(LADDER)
    assert [r.label for r in rungs("first")][-2:] == ["uncontrolled", "pulled onto the pilot"]


def _window_setup(distance_mm: float, **section):
    """The heart drag's window as the ladder's rungs get it: its group, the state at its start
    (the engine's own steps from the pilot's first sample) and the first attempt's settings."""
    from heartsteer.control import plan_windows
    from heartsteer.control._stepper import ResponseStepper
    from heartsteer.control.fallbacks import AttemptSetup
    from heartsteer.control.records import Recorder
    from heartsteer.control.window import make_group, node_edge_lengths
    from heartsteer.dynamics import State

    scene, model, pilot, edits = _heart_drag(distance_mm)
    options = control_options({"retries": {"max": 0}, **section})
    targets = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                            radius=options.radius, alpha=options.window.alpha,
                            min_window_steps=options.window.min_steps)
    planned, groups = plan_windows(targets)
    group = make_group(model, pilot, planned, groups[0], options, node_edge_lengths(model), None, {})
    stepper = ResponseStepper(model, "bdf2", scene.solver)
    h = pilot.dt
    state = State.at_rest(model, t=pilot.t0, q=pilot.positions[0], v=pilot.velocities[0])
    for _ in range(int(groups[0].start)):
        state = stepper.step(state, h, None)
    P = group.n_paths
    records = Recorder(np.ones(pilot.n_steps + 1, bool), False, np.unique(planned.node))
    theta_max = np.full(P, np.deg2rad(options.seek_angle.max_deg))
    return AttemptSetup(stepper, model, group, options, state, records, theta_max,
                        np.full(P, options.length_ratio.delta), None, h), pilot


def test_each_rung_runs_the_window_as_its_data_says():
    """Run directly, each rung does what its entry says: the gentler steering rungs push less
    the smaller their scale, the home rung ends the node at its pilot position (the drag's
    offset missed), the uncontrolled one applies no force, and the pulls keep the node on the
    pilot (what they take out of a state off the pilot is the test of the pull below)."""
    from heartsteer.control.fallbacks import LADDER
    from heartsteer.control.locally_optimal import run_attempt

    # max_deviation 0.06 spring lengths a step does not bind the planned push; each gentler
    # steering rung's scale (× 0.5 down to × 0.05) binds it more than the one before
    setup, pilot = _window_setup(12.0, min_volume_ratio=None, max_deviation=0.06)
    by_label = {r.label: r for r in LADDER}
    s = setup
    planned = run_attempt(s.stepper, s.model, s.group, s.options, s.state, s.records.child(), s.theta_max, s.delta,
                          s.factor, s.h).finish(s.group)
    steering = [r for r in LADDER if r.run == "steer"]
    runs = [r.attempt(setup).finish(s.group) for r in steering]
    print("max |u| µN, error mm: planned", f"{planned.effort.max_u:.4g}, {planned.error[0]:.2f};",
          "; ".join(f"x{r.deviation_scale:g} {a.effort.max_u:.4g}, {a.error[0]:.2f}" for r, a in zip(steering, runs)))
    assert planned.reached[0]
    assert [r.deviation_scale for r in steering] == sorted((r.deviation_scale for r in steering), reverse=True)
    pushes = [planned.effort.max_u] + [a.effort.max_u for a in runs]
    errors = [planned.error[0]] + [a.error[0] for a in runs]
    assert all(a > b for a, b in zip(pushes, pushes[1:])), pushes
    assert all(a < b for a, b in zip(errors, errors[1:])), errors
    node, due = int(s.group.node[0]), int(s.group.window.start + s.group.end[0])
    at_pilot = pilot.at_steps([node], [due])[0, 0]
    home = by_label["steered to the pilot"].attempt(setup).finish(s.group)
    assert np.linalg.norm(home.end_q[0] - at_pilot) < 0.5 and home.error[0] > 10.0
    free = by_label["uncontrolled"].attempt(setup).finish(s.group)
    assert free.effort.sum_u2_h == 0.0 and not free.records.applied
    for label in ("pulled onto the pilot", "pulled onto the pilot, past the volume guard"):
        pulled = by_label[label].attempt(setup).finish(s.group)
        assert np.linalg.norm(pulled.end_q[0] - at_pilot) < 0.5    # started on the pilot: stays on it


def test_the_guarded_rungs_are_guarded_at_every_step_and_the_walk_takes_the_first_that_runs():
    """With a volume guard no step can pass (1.5 of each element's pilot volume), every
    guarded rung diverges: the uncontrolled one too, although nothing steers (a wall
    collapsing on its own was handed over broken), while the same window uncontrolled without
    the guard at every step runs. The first walk then fails with what stopped its last rung;
    the last-resort walk ends with the unguarded pull."""
    from heartsteer.control.fallbacks import LADDER, run_ladder, rungs
    from heartsteer.control.locally_optimal import run_attempt
    from heartsteer.errors import DivergenceError

    setup, _ = _window_setup(12.0, min_volume_ratio=1.5)
    s = setup
    for rung in LADDER:
        if rung.guarded:
            with pytest.raises(DivergenceError, match="crushed an element"):
                rung.attempt(setup)
    idle = replace(s.group, weight=np.zeros_like(s.group.weight))
    run_attempt(s.stepper, s.model, idle, s.options, s.state, s.records.child(), s.theta_max, s.delta, s.factor, s.h)
    planned_failure = DivergenceError("planned", step=0, time=0.0, node=0)
    with pytest.raises(DivergenceError) as failed:
        run_ladder(setup, planned_failure)
    assert failed.value is planned_failure and "crushed an element" in failed.value.last_resort_failure.reason
    last = run_ladder(setup, DivergenceError("planned", step=0, time=0.0, node=0), last_resort=True)
    assert last.fallback == rungs("last resort")[-1].label == "pulled onto the pilot, past the volume guard"


def test_when_going_back_cannot_mend_a_window_it_runs_pulled_onto_the_pilot_past_the_guard():
    """The last resort: every guarded run of the window fails (the guard at 1.5 of the pilot's
    volumes lets no step pass) and there is no window to go back to, so it runs pulled onto
    the pilot without the guard, and the run says so."""
    scene, model, pilot, edits = _heart_drag(12.0)
    options = control_options({"retries": {"max": 0}, "min_volume_ratio": 1.5})
    targets = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                            radius=options.radius, alpha=options.window.alpha,
                            min_window_steps=options.window.min_steps)
    run = run_control(model, pilot, targets, options, solver=scene.solver)
    assert run.info["fallbacks"] == {int(run.targets.start[0]): "pulled onto the pilot, past the volume guard"}
    assert not run.reached[0] and run.info["redone_with_margin"] == [] and np.all(np.diff(run.steps) > 0)


def test_a_window_whose_last_resort_fails_too_ends_the_run_saying_why(monkeypatch):
    """If even the unguarded pull onto the pilot diverges (here made to invert an element), the
    error says which window, what stopped it even pulled onto the pilot, and what its
    controlled attempts ran into first."""
    from heartsteer.control import fallbacks
    from heartsteer.errors import DivergenceError

    scene, model, pilot, edits = _heart_drag(12.0)
    options = control_options({"retries": {"max": 0}, "min_volume_ratio": 1.5})
    targets = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points,
                            radius=options.radius, alpha=options.window.alpha,
                            min_window_steps=options.window.min_steps)

    def inverts(stepper, model, group, *args, **kwargs):
        raise DivergenceError("inverted element", step=int(group.window.start) + 5, time=0.6, node=9)

    monkeypatch.setattr(fallbacks, "run_pilot_pull", inverts)
    with pytest.raises(DivergenceError) as failed:
        run_control(model, pilot, targets, options, solver=scene.solver)
    h, t0 = pilot.dt, pilot.t0
    start, end = int(targets.start[0]), int(targets.end[0])
    span = f"{t0 + start * h:.3f}-{t0 + end * h:.3f} s"
    assert f"window {span}, not even pulled onto the pilot (inverted element)" in str(failed.value)
    assert "its controlled attempts failed first: control crushed an element" in str(failed.value)
    assert (failed.value.step, failed.value.node) == (start + 5, 9)


def test_a_window_that_cannot_run_at_all_has_the_window_before_it_redone_with_a_margin(fig3, monkeypatch):
    """When every fallback of a window diverges (the window before left the wall collapsing),
    the window before is run again ending every tetrahedron ``min_volume_margin`` above the
    guard, then the failing one; the record holds each step once. Without the margin the first
    failure raises."""
    from heartsteer.control import driver, image_target_set
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_target_set(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
    calls = []
    real = driver.steer_group

    def group_run(stepper, model, group, options, state, records, h, end_margin=0.0, **kwargs):
        calls.append((int(group.window.start), end_margin))
        first = [c for c in calls if c[0] == calls[0][0]]
        if len(calls) > 1 and group.window.start == sorted({c[0] for c in calls})[1] and first[-1][1] == 0.0:
            raise DivergenceError("test", step=int(group.window.start), time=0.0, node=0)
        return real(stepper, model, group, options, state, records, h, end_margin, **kwargs)

    monkeypatch.setattr(driver, "steer_group", group_run)
    options = fig3.options().for_image_targets()
    run = run_control(fig3.model, fig3.pilot, ts, options, solver=fig3.solver)
    starts = sorted({c[0] for c in calls})
    assert calls[:4] == [(starts[0], 0.0), (starts[1], 0.0), (starts[0], 0.1), (starts[1], 0.0)]
    assert run.info["redone_with_margin"] == [starts[0]]
    assert len(run.attempts) == run.info["groups"] == len(run.info["group_s"])
    assert np.all(np.diff(run.steps) > 0)
    np.testing.assert_array_equal(run.track_steps, np.arange(fig3.pilot.n_steps + 1))
    # without the margin option the first failure is final
    calls.clear()
    with pytest.raises(DivergenceError):
        run_control(fig3.model, fig3.pilot, ts, options.replace(min_volume_margin=0.0), solver=fig3.solver)


def test_a_window_still_failing_after_the_one_before_was_redone_reaches_one_window_further_back(fig3, monkeypatch):
    """The third window diverges until the first one has been redone with the margin: the
    second is redone, then (the third failing again) the first and the second, then the
    third runs. With ``backtrack_windows`` 1 the second failure is final."""
    from heartsteer.control import driver, image_target_set
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_target_set(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
    calls = []
    real = driver.steer_group

    def group_run(stepper, model, group, options, state, records, h, end_margin=0.0, **kwargs):
        start = int(group.window.start)
        calls.append((start, end_margin))
        starts = sorted({c[0] for c in calls})
        if len(starts) == 3 and start == starts[2] and (starts[0], 0.1) not in calls:
            raise DivergenceError("test", step=start, time=0.0, node=0)
        return real(stepper, model, group, options, state, records, h, end_margin, **kwargs)

    monkeypatch.setattr(driver, "steer_group", group_run)
    options = fig3.options().for_image_targets()
    assert options.backtrack_windows == 3
    run = run_control(fig3.model, fig3.pilot, ts, options, solver=fig3.solver)
    s0, s1, s2 = sorted({c[0] for c in calls})
    assert calls == [(s0, 0.0), (s1, 0.0), (s2, 0.0), (s1, 0.1), (s2, 0.0), (s0, 0.1), (s1, 0.1), (s2, 0.0)]
    assert run.info["redone_with_margin"] == [s1, s0]
    assert len(run.attempts) == run.info["groups"] == len(run.info["group_s"]) == 3
    assert np.all(np.diff(run.steps) > 0)
    np.testing.assert_array_equal(run.track_steps, np.arange(fig3.pilot.n_steps + 1))
    calls.clear()
    with pytest.raises(DivergenceError):
        run_control(fig3.model, fig3.pilot, ts, options.replace(backtrack_windows=1), solver=fig3.solver)
    assert calls[-1] == (s2, 0.0) and (s0, 0.1) not in calls


def test_the_pull_onto_the_pilot_takes_out_a_deviation_and_its_momentum(fig3):
    """A window started off the pilot (a push a few steps before it left the shell bent and
    moving away): pulled onto the pilot, the deviation falls to a small part of itself by
    the window's end while, left alone, it does not; the forces the recorder keeps are the
    ones the engine was given."""
    from heartsteer.control import plan_windows
    from heartsteer.control._stepper import ResponseStepper
    from heartsteer.control.fallbacks import run_pilot_pull
    from heartsteer.control.records import Recorder
    from heartsteer.control.window import make_group, node_edge_lengths
    from heartsteer.dynamics import State

    model, pilot, h = fig3.model, fig3.pilot, fig3.pilot.dt
    ts = fig3.targets(edits=fig3.edits[:1])
    options = fig3.options()
    planned, groups = plan_windows(ts)
    group = make_group(model, pilot, planned, groups[0], options, node_edge_lengths(model), None, {})
    k0, k1 = int(groups[0].start), int(groups[0].end)
    stepper = ResponseStepper(model, "bdf2", fig3.solver)
    state = State.at_rest(model, t=pilot.t0, q=pilot.positions[0], v=pilot.velocities[0])
    push = np.zeros((model.n_nodes, 3))
    push[np.flatnonzero(~model.fixed)[:40], 2] = 200.0 * model.mass[np.flatnonzero(~model.fixed)[:40]] * 1e3
    for k in range(k0):
        state = stepper.step(state, h, push if k0 - 6 <= k < k0 - 2 else None)
    everyone = np.arange(model.n_nodes)

    def deviation(s):
        return float(np.abs(s.q - pilot.at_steps(everyone, [s.step])[0]).max())

    alone = state
    for _ in range(k1 - k0):
        alone = stepper.step(alone, h, None)
    given = []
    real_respond = stepper.respond

    def respond(forces, x, **kwargs):                               # the force of each pulled step
        given.append(forces.copy())
        return real_respond(forces, x, **kwargs)

    stepper.respond = respond
    records = Recorder(np.ones(pilot.n_steps + 1, bool), False, np.unique(ts.node))
    pulled = run_pilot_pull(stepper, model, group, options, state, records, h, guarded=True)
    assert deviation(state) > 1.0                                   # mm, at the window start
    print(f"deviation from the pilot: {deviation(state):.2f} mm at the start, {deviation(pulled.state):.3f} mm "
          f"pulled, {deviation(alone):.2f} mm left alone")
    assert deviation(pulled.state) < 0.2 * deviation(state) < 0.2 * deviation(alone)
    stored = [f for _, _, f in records.applied]
    applied = [f for f in given if f is not None]
    assert len(stored) == len(applied) == k1 - k0
    assert all(np.array_equal(a, b) for a, b in zip(stored, applied))
    assert pulled.effort.sum_u2_h > 0 and pulled.state.step == k1
    # the engine given the stored forces takes the window the same way (to solver tolerance)
    replay = state
    for f in stored:
        replay = stepper.step(replay, h, f)
    print(f"replay off by {np.abs(replay.q - pulled.state.q).max():.2e} mm")
    assert np.abs(replay.q - pulled.state.q).max() < 1e-3


def test_a_collapse_after_the_last_window_redoes_the_windows_before_then_pulls_the_tail_onto_the_pilot(
        fig3, monkeypatch):
    """The run goes on uncontrolled from the last window to the end; a collapse there is the
    last windows' doing, so they are run again with the margin (as for a failing window), and
    when that does not mend it the tail runs with every node pulled onto the pilot, recorded in
    ``info["tail"]``, instead of the whole run failing (the real study's own segmentation drawn
    as biv-me's annotators do once inverted an element shortly before the end)."""
    from heartsteer.control import image_target_set
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_target_set(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
    options = fig3.options().for_image_targets()
    plain = run_control(fig3.model, fig3.pilot, ts, options, solver=fig3.solver)
    assert "tail" not in plain.info
    tail_start = int(max(plain.targets.end))
    n_steps = fig3.pilot.n_steps
    assert tail_start + 5 < n_steps

    from heartsteer.dynamics import integrators

    real_step = integrators.BDF2.step

    def collapsing(self, model, state, out, dt, control=None):
        # the uncontrolled stretch (no control, in place) collapses 5 steps past the last window
        if control is None and out is state and state.step >= tail_start + 5:
            raise DivergenceError("inverted element", step=state.step, time=state.t, node=0)
        return real_step(self, model, state, out, dt, control)

    monkeypatch.setattr(integrators.BDF2, "step", collapsing)
    run = run_control(fig3.model, fig3.pilot, ts, options, solver=fig3.solver)
    assert run.info["tail"] == {"start": tail_start, "ran": "pulled onto the pilot"}
    # each of the three windows was run again with the margin first, the last one first
    assert run.info["groups"] == 3 and options.backtrack_windows >= 3
    assert run.info["redone_with_margin"] == sorted(run.info["redone_with_margin"], reverse=True)
    assert len(run.info["redone_with_margin"]) == 3
    assert run.steps[-1] == n_steps and np.all(np.diff(run.steps) > 0)
    np.testing.assert_array_equal(run.track_steps, np.arange(n_steps + 1))
    # the pull brings the tail back toward the pilot's motion
    everyone = np.arange(fig3.model.n_nodes)
    end_pilot = fig3.pilot.at_steps(everyone, [n_steps])[0]
    assert np.abs(run.positions[-1] - end_pilot).max() < np.abs(plain.positions[-1] - end_pilot).max() + 1e-9
