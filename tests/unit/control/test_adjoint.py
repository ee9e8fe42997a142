"""The adjoint baseline: exact discrete gradient of the engine's step (checked by central FD)."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control import PilotMotion, control_options, plan_windows, resolve_edits, run_control
from heartsteer.control._stepper import ResponseStepper
from heartsteer.control.adjoint import WindowProblem
from heartsteer.control.window import make_group, node_edge_lengths, probe_response
from heartsteer.dynamics import SolverOptions, State, make_integrator, simulate

from ._models import small_sheet

TIGHT = SolverOptions(rtol=1e-14, max_iterations=5000)


def _problem(start_step: int, objective: str):
    model = small_sheet()
    traj = simulate(model, dt=1e-3, duration=0.03, solver=TIGHT)
    pilot = PilotMotion.from_trajectory(traj)
    t = start_step * 1e-3
    edits = [{"node": 12, "time": t, "offset": [1.0, 0.5, 2.0], "window": 0.008},
             {"node": 6, "time": t + 0.002, "offset": [-0.5, 0.0, 1.0], "window": 0.01,
              "normal": [0, 0, 1]}]                   # a slice target: in-plane error only
    ts = resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points)
    planned, groups = plan_windows(ts)
    opts = control_options({"adjoint": {"objective": objective}, "spread": {"radius": 6.0}})
    group = make_group(model, pilot, planned, groups[0], opts, node_edge_lengths(model), 6.0)
    state = State.at_rest(model, q=pilot.positions[0], v=pilot.velocities[0])
    integ = make_integrator("bdf2", model, TIGHT)
    for _ in range(groups[0].start):
        integ.step(model, state, state, 1e-3)
    stepper = ResponseStepper(model, "bdf2", TIGHT)
    stepper.predict(state, 1e-3)
    G = probe_response(stepper, model, group, opts).blocks
    return model, WindowProblem(model, group, state, 1e-3, opts, G, solver=TIGHT)


@pytest.mark.parametrize("objective", ["terminal", "running"])
@pytest.mark.parametrize("start_step", [0, 3])       # 0: the window begins with backward Euler
def test_adjoint_gradient_matches_central_differences(objective, start_step):
    model, problem = _problem(start_step, objective)
    rng = np.random.default_rng(1)
    x = rng.normal(size=problem.n_var) * 3.0
    _, grad = problem.evaluate(x)
    # The state visits compressed springs, so the buckling clamp's branch is exercised.
    st = problem._states[len(problem._states) // 2]
    i, j = model.spring_index.T
    assert np.any(np.linalg.norm(st.q[i] - st.q[j], axis=1) < model.rest_length)
    for _ in range(3):
        d = rng.normal(size=problem.n_var)
        eps = 1e-5
        fd = (problem.evaluate(x + eps * d)[0] - problem.evaluate(x - eps * d)[0]) / (2 * eps)
        assert abs(fd - grad @ d) <= 1e-5 * abs(fd), (fd, grad @ d)


def test_adjoint_reaches_the_target_on_a_small_drag():
    model = small_sheet(beat=False)
    traj = simulate(model, dt=1e-3, duration=0.04)
    pilot = PilotMotion.from_trajectory(traj)
    ts = resolve_edits([{"node": 12, "time": 0.005, "offset": [0.0, 0.0, 3.0], "window": 0.02}],
                       pilot, fixed=model.fixed, rest_points=model.rest_points)
    run = run_control(model, pilot, ts, control_options({"method": "adjoint"}))
    assert run.reached.all(), run.error_mm
    extra = run.info["adjoint_groups"][0]
    assert extra["iterations"] >= 1
    # One evaluation = one forward run plus one backward sweep of the window.
    assert extra["evaluations"] >= extra["iterations"]
