"""A drag whose pushes crush elements beyond the guard is run again more gently, not fatally."""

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
                                radius=options.radius, alpha=options.alpha,
                                min_window_steps=options.min_window_steps)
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
                                radius=options.radius, alpha=options.alpha,
                                min_window_steps=options.min_window_steps)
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


def test_a_window_that_keeps_diverging_is_steered_back_to_the_pilot_before_it_is_let_go(fig3, monkeypatch):
    """The fallbacks of a window whose first attempt diverges, in order: max_deviation × 0.25,
    × 0.05, then the same nodes steered onto their pilot positions (× 0.25), and only then
    no control; the first that runs is kept and the window's targets count as missed."""
    from heartsteer.control import locally_optimal as lo
    from heartsteer.errors import DivergenceError

    seen = []
    real = lo._run_lo_attempt

    def attempt(stepper, model, group, options, *args, **kwargs):
        home = np.allclose(group.target, group.pilot[group.end, np.arange(group.n_paths)])
        seen.append((options.max_deviation, bool(home), int((group.weight > 0).sum())))
        if not home:
            raise DivergenceError("test", step=0, time=0.0, node=0)
        return real(stepper, model, group, options, *args, **kwargs)

    monkeypatch.setattr(lo, "_run_lo_attempt", attempt)
    ts = fig3.targets(edits=fig3.edits[:1])
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(max_deviation=0.5), solver=fig3.solver)
    assert seen == [(0.5, False, 1), (0.125, False, 1), (0.025, False, 1), (0.125, True, 1)]
    assert not run.reached[0]
    # steered back home: the node ends at its pilot position, the drag's offset (20 mm) missed
    assert run.error_mm[0] > 19.0
    np.testing.assert_allclose(run.final_positions[0], fig3.pilot.at_steps([ts.node[0]], [ts.end[0]])[0, 0],
                               atol=0.5)
    assert run.info["fallbacks"] == {int(ts.start[0]): "steered to the pilot"}


def test_the_uncontrolled_fallback_is_guarded_too(fig3, monkeypatch):
    """The last fallback, the window without control, still checks every step against the
    volume guard (a wall collapsing on its own was handed over broken), so that the window
    before is redone; with a guard it keeps, it is kept and recorded as uncontrolled."""
    from heartsteer.control import locally_optimal as lo
    from heartsteer.errors import DivergenceError

    seen = []
    real = lo._run_lo_attempt

    def attempt(stepper, model, group, options, *args, guard_every_step=False, **kwargs):
        seen.append((int((group.weight > 0).sum()), guard_every_step))
        if group.weight.any():
            raise DivergenceError("test", step=0, time=0.0, node=0)
        return real(stepper, model, group, options, *args, guard_every_step=guard_every_step, **kwargs)

    monkeypatch.setattr(lo, "_run_lo_attempt", attempt)
    ts = fig3.targets(edits=fig3.edits[:1])
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(max_deviation=0.5), solver=fig3.solver)
    assert seen[-1] == (0, True) and len(seen) == 5
    assert run.info["fallbacks"] == {int(ts.start[0]): "uncontrolled"} and not run.reached[0]
    # and the guard was asked at every step of that uncontrolled window
    checks = []
    monkeypatch.setattr(lo._VolumeGuard, "check", lambda self, state, margin=0.0: checks.append(state.step))
    run_control(fig3.model, fig3.pilot, ts, fig3.options(max_deviation=0.5), solver=fig3.solver)
    assert checks == list(range(int(ts.start[0]) + 1, int(ts.end[0]) + 1))


def test_when_going_back_cannot_mend_a_window_it_runs_pulled_onto_the_pilot_past_the_guard(fig3, monkeypatch):
    """The last resort: every guarded run of the window fails (the pull onto the pilot
    too) and there is no window to go back to, so it runs pulled onto the pilot without
    the guard, and the run says so. If that diverges too, the error stands and says why."""
    from heartsteer.control import locally_optimal as lo
    from heartsteer.errors import DivergenceError

    seen = []
    real_pull = lo._run_pilot_pull

    def attempt(stepper, model, group, options, *args, guard_every_step=False, **kwargs):
        seen.append(("steered" if group.weight.any() else "uncontrolled", guard_every_step))
        raise DivergenceError("test", step=0, time=0.0, node=0)

    def pull(*args, guarded, **kwargs):
        seen.append(("pulled", guarded))
        if guarded:
            raise DivergenceError("test", step=0, time=0.0, node=0)
        return real_pull(*args, guarded=guarded, **kwargs)

    monkeypatch.setattr(lo, "_run_lo_attempt", attempt)
    monkeypatch.setattr(lo, "_run_pilot_pull", pull)
    ts = fig3.targets(edits=fig3.edits[:1])
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(max_deviation=0.5), solver=fig3.solver)
    guarded_chain = [("steered", False)] * 4 + [("uncontrolled", True), ("pulled", True)]
    assert seen == guarded_chain + [("steered", False)] * 4 + [("pulled", False)]
    assert run.info["fallbacks"] == {int(ts.start[0]): "pulled onto the pilot, past the volume guard"}
    assert not run.reached[0] and run.info["redone_with_margin"] == [] and np.all(np.diff(run.steps) > 0)

    def never(stepper, model, group, options, *args, **kwargs):
        # the controlled attempts crush; the pull onto the pilot inverts an element
        raise DivergenceError("crushed", step=int(group.window.start) + 2, time=0.5, node=7)

    def inverts(stepper, model, group, *args, **kwargs):
        raise DivergenceError("inverted element", step=int(group.window.start) + 5, time=0.6, node=9)

    monkeypatch.setattr(lo, "_run_lo_attempt", never)
    monkeypatch.setattr(lo, "_run_pilot_pull", inverts)
    with pytest.raises(DivergenceError) as failed:
        run_control(fig3.model, fig3.pilot, ts, fig3.options(max_deviation=0.5), solver=fig3.solver)
    # the error says which window, what stopped it even pulled onto the pilot, and what came first
    h, t0 = fig3.pilot.dt, fig3.pilot.t0
    span = f"{t0 + ts.start[0] * h:.3f}-{t0 + ts.end[0] * h:.3f} s"
    assert f"window {span}, not even pulled onto the pilot (inverted element)" in str(failed.value)
    assert "its controlled attempts failed first: crushed at t = 0.5 s" in str(failed.value)
    assert (failed.value.step, failed.value.node) == (int(ts.start[0]) + 5, 9)


def test_a_window_that_cannot_run_at_all_has_the_window_before_it_redone_with_a_margin(fig3, monkeypatch):
    """When every fallback of a window diverges (the window before left the wall collapsing),
    the window before is run again ending every tetrahedron ``min_volume_margin`` above the
    guard, then the failing one; the record holds each step once. Without the margin the first
    failure raises."""
    from heartsteer.control import image_targets
    from heartsteer.control import locally_optimal as lo
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_targets(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
    calls = []
    real = lo._run_lo_group

    def group_run(stepper, model, group, options, state, records, h, end_margin=0.0, **kwargs):
        calls.append((int(group.window.start), end_margin))
        first = [c for c in calls if c[0] == calls[0][0]]
        if len(calls) > 1 and group.window.start == sorted({c[0] for c in calls})[1] and first[-1][1] == 0.0:
            raise DivergenceError("test", step=int(group.window.start), time=0.0, node=0)
        return real(stepper, model, group, options, state, records, h, end_margin, **kwargs)

    monkeypatch.setattr(lo, "_run_lo_group", group_run)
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
    from heartsteer.control import image_targets
    from heartsteer.control import locally_optimal as lo
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_targets(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
    calls = []
    real = lo._run_lo_group

    def group_run(stepper, model, group, options, state, records, h, end_margin=0.0, **kwargs):
        start = int(group.window.start)
        calls.append((start, end_margin))
        starts = sorted({c[0] for c in calls})
        if len(starts) == 3 and start == starts[2] and (starts[0], 0.1) not in calls:
            raise DivergenceError("test", step=start, time=0.0, node=0)
        return real(stepper, model, group, options, state, records, h, end_margin, **kwargs)

    monkeypatch.setattr(lo, "_run_lo_group", group_run)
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
    from heartsteer.control import locally_optimal as lo
    from heartsteer.control._stepper import ResponseStepper
    from heartsteer.dynamics import State

    model, pilot, h = fig3.model, fig3.pilot, fig3.pilot.dt
    ts = fig3.targets(edits=fig3.edits[:1])
    options = fig3.options()
    planned, groups = lo.plan_windows(ts)
    group = lo._make_group(model, pilot, planned, groups[0], options, lo._node_edge_lengths(model), None, {})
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
    records = lo._Recorder(np.ones(pilot.n_steps + 1, bool), False, np.unique(ts.node))
    pulled = lo._run_pilot_pull(stepper, model, group, options, state, records, h, guarded=True)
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
    as biv-me's annotators do inverted an element 25 ms before the end)."""
    from heartsteer.control import image_targets
    from heartsteer.errors import DivergenceError

    from ._models import shell_slice_targets

    ts = image_targets(shell_slice_targets(fig3.pilot), fig3.pilot, fixed=fig3.model.fixed)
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
