"""The paper's Fig. 5 (skirt curl) and the heart drag locality, as scenes (issue 4 §3)."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control import run_control
from heartsteer.control.metrics import locality_metrics
from heartsteer.control.spread import median_edge_length

from .conftest import scene_pilot


@pytest.mark.slow
def test_fig5_skirt_hem_reaches_the_curl_pose():
    sk = scene_pilot("fig5_skirt_curl")
    assert sk.model.n_nodes == 1980
    ts = sk.targets()
    assert len(ts) == 12 and np.all(ts.end == ts.end[0])
    run = run_control(sk.model, sk.pilot, ts, sk.options(), solver=sk.solver)
    print("Fig. 5 errors (mm):", np.round(run.error_mm, 3), "attempts", run.attempts)
    assert run.reached.all(), run.error_mm
    assert np.all(run.error_mm <= 0.5)


@pytest.mark.slow
def test_heart_drag_reaches_D_and_stays_local():
    heart = scene_pilot("heart_drag")
    ts = heart.targets()
    opts = heart.options()
    run = run_control(heart.model, heart.pilot, ts, opts, solver=heart.solver)
    assert run.reached.all(), run.error_mm
    drag = 5.0
    radius = opts.spread.radius_edges * median_edge_length(heart.model)
    end = int(ts.end[0])
    k = int(np.searchsorted(run.steps, end))
    before = run.steps < ts.start[0]
    loc = locality_metrics(heart.model, run.positions[k], heart.pilot.at_steps(
        np.arange(heart.model.n_nodes), [end])[0], ts.node, radius,
        before_q=run.positions[before], before_pilot_q=heart.pilot.at_steps(
            np.arange(heart.model.n_nodes), run.steps[before]))
    far = loc["distance_radii"] > 3.0
    print("heart drag locality:", [(b["from_radii"], round(b["max_deviation_mm"] / drag, 4))
                                   for b in loc["bins"]])
    assert far.sum() > 0.5 * heart.model.n_nodes
    assert loc["deviation_mm"][far].max() < 0.05 * drag
    assert loc["outside_windows_max_mm"] == 0.0      # nothing moves before the drag starts
