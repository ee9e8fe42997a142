"""Random edits never give NaN, and targets out of reach are reported (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from heartsteer.control import PilotMotion, control_options, resolve_edits, run_control
from heartsteer.dynamics import simulate

from ._models import small_sheet

MODEL = small_sheet(n=6, fixed=(), anchors=(), beat=False, drag=0.0)
PILOT = PilotMotion.from_trajectory(simulate(MODEL, dt=1e-3, duration=0.06))

edit = st.fixed_dictionaries({
    "node": st.integers(0, 35),
    "time": st.sampled_from([0.0, 0.005, 0.01, 0.02]),
    "offset": st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3),
    "window": st.sampled_from([0.003, 0.01, 0.02, 0.03]),
})


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(edit, min_size=1, max_size=4, unique_by=lambda e: e["node"]))
def test_random_edits_never_give_nan(edits):
    ts = resolve_edits(edits, PILOT, fixed=MODEL.fixed, rest_points=MODEL.rest_points)
    run = run_control(MODEL, PILOT, ts, control_options({"retries": {"max": 1}}))
    assert np.all(np.isfinite(run.positions)) and np.all(np.isfinite(run.forces))
    assert np.all(np.isfinite(run.error_mm))
    np.testing.assert_array_equal(run.reached, run.error_mm <= run.targets.radius)
    table = run.target_table(PILOT.t0)
    assert len(table) == len(edits) and np.all(table["error_mm"] == run.error_mm)
