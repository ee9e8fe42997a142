"""The locally optimal controller on the paper's scenes (ARCHITECTURE §8, issue 4 §3)."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control import run_control
from heartsteer.control.metrics import pattern_metrics
from heartsteer.control.spread import k_ring, laplacian_magnitude, structural_neighbours
from heartsteer.dynamics import Control, SolverOptions, State, make_integrator, simulate

from ._models import shell_slice_targets


@pytest.fixture(scope="module")
def fig3_run(fig3):
    ts = fig3.targets()
    return ts, run_control(fig3.model, fig3.pilot, ts, fig3.options(), solver=fig3.solver)


def test_fig3_two_overlapping_drags_end_inside_their_target_sets(fig3, fig3_run):
    ts, run = fig3_run
    # B (edit #1) starts inside A's window: its start moves to A's start, one group.
    assert run.targets.start[1] == run.targets.start[0] == ts.start[0]
    assert run.info["groups"] == 1
    assert run.targets.end[1] > run.targets.end[0]
    assert np.all(run.targets.radius == 0.5)
    # Both nodes are inside D (r_D = 0.5 mm) at the end of their own windows.
    for p in range(2):
        k = int(np.searchsorted(run.steps, run.targets.end[p]))
        assert run.steps[k] == run.targets.end[p]
        err = np.linalg.norm(run.positions[k, run.targets.node[p]] - run.targets.target[p])
        assert err == pytest.approx(run.error_mm[p], abs=1e-12)
        assert err <= 0.5
    assert run.reached.all()
    table = run.target_table(fig3.pilot.t0)
    np.testing.assert_allclose(table["time"], [0.25, 0.33], atol=1e-12)
    assert table["reached"].all()


def test_fig3_pattern_is_preserved(fig3, fig3_run):
    _, run = fig3_run
    steps = run.steps
    assert np.all(np.diff(steps) == 1)       # every step stored: the controlled run is dense
    pilot_q = fig3.pilot.at_steps(np.arange(fig3.model.n_nodes), steps)
    ts = run.targets
    m = pattern_metrics(run.positions, pilot_q, run.dt, ts.node, np.stack([ts.start, ts.end], 1))
    assert m["step_length_correlation"] >= 0.9, m
    # Reported, not asserted: RMS jerk over the minimum-jerk path with the same end states.
    print("Fig. 3 pattern:", {k: m[k] for k in ("step_length_correlation", "jerk_ratio",
                                               "jerk_ratio_min_jerk")})


@pytest.mark.xfail(strict=True, reason="the Fig. 3 pilot is a rigid free fall whose jerk is zero "
                   "(1e-4 mm/s^3 of round-off), so any drag has an unbounded jerk ratio to it; "
                   "see jerk_ratio_min_jerk for the smoothness figure that exists")
def test_fig3_rms_jerk_ratio_to_the_pilot_is_at_most_two(fig3, fig3_run):
    _, run = fig3_run
    pilot_q = fig3.pilot.at_steps(np.arange(fig3.model.n_nodes), run.steps)
    ts = run.targets
    m = pattern_metrics(run.positions, pilot_q, run.dt, ts.node, np.stack([ts.start, ts.end], 1))
    assert m["jerk_ratio"] <= 2.0, m


def _assert_steps_replay(fig, run, steps) -> None:
    """Step by step from the controlled states, the engine given the stored force lands on the
    controlled state to solver tolerance (rtol 1e-6 of the step's right-hand side)."""
    m, h = fig.model, run.dt
    forces = run.step_forces(fig.pilot.n_steps)
    integ = make_integrator("bdf2", m, fig.solver)
    worst, scale = 0.0, 0.0
    for k in steps:
        st = State(run.time[k], run.positions[k].copy(), run.velocities[k].copy(),
                   run.positions[k - 1].copy(), run.velocities[k - 1].copy(), k,
                   v_prev2=run.velocities[k - 2].copy())
        out = st.copy()
        integ.step(m, st, out, h, Control(forces[k]) if forces[k].any() else None)
        worst = max(worst, float(np.abs(out.q - run.positions[k + 1]).max()))
        scale = max(scale, float(np.abs(run.positions[k + 1] - run.positions[k]).max()))
    assert worst <= 1e-4 * scale          # step displacements are ~3 mm: errors < 0.3 µm


def test_replay_reproduces_the_controlled_run(fig3, fig3_run):
    """Pilot dynamics + the stored forces as external forces give the controlled positions back."""
    _, run = fig3_run
    m, h = fig3.model, run.dt
    n_steps = fig3.pilot.n_steps
    _assert_steps_replay(fig3, run, range(95, 335, 3))
    # With a tight solver, replaying the whole run from its start matches it to 1e-6 mm:
    # the difference is the solver's, and vanishes with its tolerance.
    tight = SolverOptions(rtol=1e-12, max_iterations=5000)
    ts = run.targets
    exact = run_control(m, fig3.pilot, ts, fig3.options(), solver=tight)
    f = exact.step_forces(n_steps)
    replay = simulate(m, dt=h, duration=n_steps * h, solver=tight,
                      control=lambda k, st: Control(f[k]) if f[k].any() else None)
    assert np.abs(replay.positions[exact.steps] - exact.positions).max() <= 1e-5
    assert exact.reached.all()


def test_fig4_spread_removes_the_spike(fig4):
    ts = fig4.targets()
    nb = structural_neighbours(fig4.model)
    node, end = int(ts.node[0]), int(ts.end[0])
    ring = k_ring(nb, node, 2)
    figures = {}
    for spread in (True, False):
        run = run_control(fig4.model, fig4.pilot, ts, fig4.options(spread={"enabled": spread}),
                          solver=fig4.solver)
        assert run.reached.all()
        q = run.positions[int(np.searchsorted(run.steps, end))]
        lap = laplacian_magnitude(q, nb, [node])[0]
        figures[spread] = lap / float(np.median(laplacian_magnitude(q, nb, ring)))
    print(f"Laplacian at the control node / median over its 2-ring: with spread {figures[True]:.2f}, "
          f"without {figures[False]:.2f}")
    assert figures[True] <= 2.0
    assert figures[False] > 2.0 * figures[True]     # without spread the pose has a spike


def test_unreachable_target_is_reported_not_raised(fig3):
    edits = [{"node": 210, "time": 0.1, "offset": [0.0, 0.0, 400.0], "window": 0.02}]
    ts = fig3.targets(edits)
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(), solver=fig3.solver)
    assert not run.reached[0]
    assert np.isfinite(run.error_mm[0]) and run.error_mm[0] > 0.5
    assert run.attempts == [4]                      # 1 + retries.max (3)
    assert np.all(np.isfinite(run.positions))


def test_hundreds_of_control_nodes_in_one_window(fig3):
    rng = np.random.default_rng(4)
    nodes = rng.choice(400, 200, replace=False)
    offsets = rng.normal(size=(200, 3)) * 0.5
    edits = [{"nodes": nodes.tolist(), "time": 0.1, "window": 0.1, "offsets": offsets.tolist()}]
    ts = fig3.targets(edits)
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(spread={"enabled": False}),
                      solver=fig3.solver)
    assert len(run.reached) == 200
    assert run.reached.mean() >= 0.95, np.sort(run.error_mm)[-10:]


@pytest.mark.parametrize("section", [{"step": "predict"}, {"response": "mass"},
                                     {"length_ratio": {"mode": "window"}}, {"method": "naive"},
                                     {"length_ratio": {"mode": "path"}}])
def test_variants_run_and_report(fig3, section):
    ts = fig3.targets([fig3.edits[0]])
    run = run_control(fig3.model, fig3.pilot, ts, fig3.options(**section), solver=fig3.solver)
    assert np.all(np.isfinite(run.positions)) and np.isfinite(run.error_mm).all()
    if section.get("method") != "naive":
        assert run.error_mm[0] < 5.0


def test_sampled_storage_keeps_the_run_the_forces_and_the_pattern(fig3):
    """``store: samples`` (the image default) changes what is kept, not the run: the samples and
    every due step are stored, the control nodes' positions at every step are tracked, and the
    forces of every step replay exactly (step_forces) as from a run that stores every step."""
    from heartsteer.control import PilotMotion, image_target_set
    from heartsteer.control.metrics import run_metrics

    model, sim = fig3.model, fig3.config["simulation"]
    pilot = PilotMotion.from_trajectory(simulate(model, dt=sim["dt"], duration=0.2, solver=fig3.solver,
                                                 output_every=10))     # stored every 10 ms, as the CLI does
    table = shell_slice_targets(pilot)
    nodes = table["node"]
    ts = image_target_set(table, pilot, fixed=model.fixed)
    base = fig3.options().for_image_targets()
    assert base.store == "samples"
    runs = {mode: run_control(model, pilot, ts, base.replace(store=mode), solver=fig3.solver)
            for mode in ("every_step", "samples")}
    dense, sampled = runs["every_step"], runs["samples"]
    assert len(sampled.steps) < len(dense.steps) / 2
    assert set(pilot.sample_steps()) | set(ts.end) == set(sampled.steps)
    common = np.searchsorted(dense.steps, sampled.steps)
    np.testing.assert_array_equal(dense.steps[common], sampled.steps)
    np.testing.assert_array_equal(dense.positions[common], sampled.positions)
    np.testing.assert_array_equal(dense.forces[common], sampled.forces)
    np.testing.assert_array_equal(dense.track_positions, sampled.track_positions)
    np.testing.assert_array_equal(sampled.track_nodes, np.unique(nodes))
    np.testing.assert_array_equal(sampled.track_steps, np.arange(pilot.n_steps + 1))
    cols = np.searchsorted(sampled.track_nodes, nodes)
    np.testing.assert_array_equal(sampled.track_positions[dense.steps][:, cols], dense.positions[:, nodes])
    n = pilot.n_steps
    np.testing.assert_array_equal(dense.step_forces(n), sampled.step_forces(n))
    assert np.abs(sampled.step_forces(n)).max() > 0
    # The dense run's stored forces are the compact ones, step for step.
    k = dense.steps[1:] - 1
    np.testing.assert_array_equal(dense.step_forces(n)[k], dense.forces[1:])
    assert run_metrics(sampled, pilot)["pattern"] == run_metrics(dense, pilot)["pattern"]


def test_length_ratio_eases_in_so_a_drag_starts_without_a_jolt(fig3):
    """With L stepping at once from 1 to its formula (ramp 0) the first steps of the Fig. 3
    single drag (along the pilot's fall) carry an impulse; easing L in over 5 % of the window
    (the default) cuts it several-fold and lowers the drag's effort, and both end inside D.
    (The steered pass alone: the feedforward second pass starts at its largest push by design.)"""
    ts = fig3.targets(edits=fig3.edits[:1])
    runs = {ramp: run_control(fig3.model, fig3.pilot, ts,
                              fig3.options(length_ratio={"ramp": ramp}, feedforward={"enabled": False}),
                              solver=fig3.solver) for ramp in (0.0, 0.05)}
    at_once, eased = runs[0.0], runs[0.05]
    assert fig3.options().length_ratio.ramp == 0.05
    n = fig3.pilot.n_steps
    first = slice(int(ts.start[0]), int(ts.start[0]) + 3)

    def first_force(run):
        return float(np.linalg.norm(run.step_forces(n)[first], axis=2).max())

    assert eased.reached.all() and at_once.reached.all()
    assert first_force(eased) <= 0.2 * first_force(at_once), (first_force(eased), first_force(at_once))
    assert eased.effort["sum_u2_h"] <= 0.85 * at_once.effort["sum_u2_h"], (eased.effort, at_once.effort)
    assert eased.effort["max_u"] < 0.5 * at_once.effort["max_u"]


@pytest.fixture(scope="module")
def fig3_single(fig3):
    """The Fig. 3 single drag (the bench's case) with and without the feedforward second pass."""
    ts = fig3.targets(edits=fig3.edits[:1])
    return ts, {ff: run_control(fig3.model, fig3.pilot, ts, fig3.options(feedforward={"enabled": ff}),
                                solver=fig3.solver) for ff in (False, True)}


def test_feedforward_pushes_early_and_cuts_the_single_drags_effort(fig3, fig3_single):
    """The steered pass follows the pilot's timing and pushes late (the lift grows with the
    fall); the second pass pushes the sheet early, with a force decreasing over the window,
    and steers off that motion: a third less effort, still inside D, and the stored forces
    still replay step by step."""
    ts, runs = fig3_single
    steered, pushed = runs[False], runs[True]
    assert steered.reached.all() and pushed.reached.all()
    assert steered.info["refined"] == [] and pushed.info["refined"] == [int(ts.start[0])]
    assert pushed.effort["sum_u2_h"] <= 0.7 * steered.effort["sum_u2_h"], (pushed.effort, steered.effort)
    assert pushed.effort["max_u"] < steered.effort["max_u"]
    a, b = int(ts.start[0]), int(ts.end[0])
    n = fig3.pilot.n_steps

    def halves(run):
        u2 = (run.step_forces(n)[a:b] ** 2).sum(axis=(1, 2))
        return u2[: (b - a) // 2].sum(), u2[(b - a) // 2:].sum()

    first, second = halves(pushed)
    assert first > 2.0 * second, (first, second)      # pushed early
    first, second = halves(steered)
    assert first < second, (first, second)           # the steered pass alone pushes late
    _assert_steps_replay(fig3, pushed, range(a - 2, b + 3, 3))


@pytest.mark.slow
def test_fig3_single_drag_effort_is_within_twice_the_adjoints(fig3, fig3_single):
    """Issue 4's goal, as bench/control.py measures it: the gradient-free controller's effort
    Σ|u|²h on the Fig. 3 single drag at most twice the adjoint baseline's (L-BFGS-B over every
    force of the window, same engine, same spread), both ending inside D."""
    ts, runs = fig3_single
    lo = runs[True]
    adjoint = run_control(fig3.model, fig3.pilot, ts, fig3.options(method="adjoint"), solver=fig3.solver)
    assert lo.reached.all() and adjoint.reached.all(), (lo.error_mm, adjoint.error_mm)
    ratio = lo.effort["sum_u2_h"] / adjoint.effort["sum_u2_h"]
    print(f"Fig. 3 single drag effort: locally optimal / adjoint = {ratio:.2f}")
    assert ratio <= 2.0
