"""Reading a results folder: interpolation in time, per-frame contour distances, node choice."""

import json

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.report.data import contour_distance_per_frame, control_nodes, load_metrics, load_results, positions_at


def test_positions_at_is_exact_at_samples_and_linear_between():
    t = np.array([0.0, 0.1, 0.3])
    q = np.zeros((3, 2, 3))
    q[:, 0, 0] = [0.0, 1.0, 5.0]          # x of node 0: piecewise linear
    q[:, 1, 2] = [2.0, 2.0, -2.0]
    out = positions_at(t, q, [0.0, 0.05, 0.1, 0.2, 0.3, 0.1 + 1e-12, 0.5, -1.0])
    np.testing.assert_allclose(out[:, 0, 0], [0.0, 0.5, 1.0, 3.0, 5.0, 1.0, 5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[:, 1, 2], [2.0, 2.0, 2.0, 0.0, -2.0, 2.0, -2.0, 2.0], atol=1e-12)
    assert out[2, 0, 0] == 1.0 and out[5, 0, 0] == 1.0   # a sample (or within 1e-9 s of one) is taken exactly
    with pytest.raises(InputError, match="do not match"):
        positions_at(t, q[:2], [0.0])


def test_load_results_reads_every_stage(results):
    root, facts = results
    res = load_results(root, images=root / "segment")
    assert res.patient_id == "phantom01" and res.notes == []
    assert res.image_kind == "label" and len(res.planes) == 8
    assert res.contours.n_frames == 20 and len(res.frame_times) == 20
    assert res.pilot.positions.shape[1] == res.mesh.n_nodes == res.controlled.positions.shape[1]
    # frame times are the simulation times of targets.h5 (20 frames over the 0.8 s period,
    # aligned with the pilot's beat)
    from heartsteer.io.targets import read_frame_times

    np.testing.assert_array_equal(res.frame_times, read_frame_times(root / "register" / "targets.h5"))
    assert res.frame_times[0] == 0.0 and np.all(np.diff(res.frame_times) > 0) and res.frame_times[-1] < 0.8
    # a controlled target node sits on its target at its time (by construction), the pilot does not
    qc = res.frame_positions("controlled")
    f = int(np.argmin(np.abs(res.frame_times - facts["times"][0])))
    assert res.frame_times[f] == pytest.approx(facts["times"][0], abs=1e-9)
    assert np.linalg.norm(qc[f, facts["nodes"][0]] - res.pilot.positions[0, facts["nodes"][0]]) > 0


def test_pilot_distance_at_end_diastole_matches_registration(results):
    """Frame 0 of the pilot is the adapted rest mesh, which registration.json measured."""
    root, _ = results
    res = load_results(root)
    np.testing.assert_array_equal(res.pilot.positions[0], res.mesh.points)
    per_frame = contour_distance_per_frame(res, "pilot")
    reg = json.loads((root / "register" / "registration.json").read_text())["ed_contour_distance_mm"]
    for typ in ("lv_endo", "lv_epi", "rv_endo"):
        for sid, mm in reg[typ]["per_slice_mm"].items():
            assert per_frame[typ][sid][0] == pytest.approx(mm, abs=1e-9)
    # every frame of a compared slice has a number or None, never garbage
    values = [v for t in per_frame.values() for row in t.values() for v in row if v is not None]
    assert len(values) > 8 * 3 * 10 and all(0 <= v < 50 for v in values)


def test_control_nodes_prefer_large_forces_one_per_slice(results):
    root, facts = results
    res = load_results(root)
    picked = control_nodes(res.controlled, count=3)
    table = res.controlled.targets
    slices = [int(table["slice"][np.flatnonzero(table["node"] == n)[0]]) for n in picked]
    assert len(set(slices)) == len(picked) == 3
    uniq = np.unique(table["node"])
    push = dict(zip(uniq.tolist(), facts["forces_sum"][uniq].tolist()))
    assert push[picked[0]] == pytest.approx(max(push.values()))
    assert control_nodes(res.controlled, chosen=[int(uniq[1])]) == [int(uniq[1])]
    with pytest.raises(InputError, match="not control nodes"):
        control_nodes(res.controlled, chosen=[10**6])


def test_missing_results_folder_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="results folder not found"):
        load_results(tmp_path / "nope")
    res = load_results(tmp_path)          # an empty folder: nothing to show, but no crash
    assert res.contours is None and res.pilot is None and res.metrics is None


def test_metrics_missing_are_computed_written_and_said_so(results):
    # as under snakemake, whose report rule makes metrics.json (it is removed before the rule runs)
    root, _ = results
    path = root / "metrics.json"
    kept = path.read_bytes() if path.exists() else None     # another test's report may have written it
    path.unlink(missing_ok=True)
    try:
        metrics, note = load_metrics(root)
        assert path.is_file() and json.loads(path.read_text())["targets"] == metrics["targets"]
        assert note == "computed by this report from the stages' outputs and written to metrics.json"
        assert load_metrics(root) == (metrics, "")          # read back as it is the next time
    finally:
        path.unlink(missing_ok=True)
        if kept is not None:
            path.write_bytes(kept)
