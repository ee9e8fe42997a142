"""Target sets, edits resolution, window planning and pilot interpolation."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.control import PilotMotion, image_target_set, plan_windows, resolve_edits, target_error
from heartsteer.dynamics import simulate
from heartsteer.errors import InputError

from ._models import small_sheet


@pytest.fixture(scope="module")
def sheet():
    model = small_sheet(beat=False)
    traj = simulate(model, dt=1e-3, duration=0.05)
    return model, PilotMotion.from_trajectory(traj), traj


def _resolve(sheet, edits, **kw):
    model, pilot, _ = sheet
    return resolve_edits(edits, pilot, fixed=model.fixed, rest_points=model.rest_points, **kw)


def test_hermite_pilot_is_exact_at_samples_and_accurate_between(sheet):
    model, pilot, traj = sheet
    nodes = np.arange(model.n_nodes)
    np.testing.assert_array_equal(pilot.at_steps(nodes, [0, 7, 50]), traj.positions[[0, 7, 50]])
    coarse = PilotMotion(traj.time[::5], traj.positions[::5], traj.velocities[::5], 1e-3)
    err = np.abs(coarse.at_steps(nodes, np.arange(51)) - traj.positions).max()
    motion = np.abs(traj.positions[-1] - traj.positions[0]).max()
    assert err <= 1e-3 * motion
    # The whole-mesh fast path the volume guard uses is the same interpolation, to the bit.
    for step in (0, 1, 3, 5, 24, 50, 70):
        np.testing.assert_array_equal(coarse.all_at_step(step), coarse.at_steps(nodes, [step])[0])


def test_ball_and_in_plane_errors():
    q = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    t = np.zeros((2, 3))
    n = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(target_error(q, t, n), [np.sqrt(14.0), np.sqrt(5.0)])


def test_edits_nodes_nearest_offsets_and_poses(sheet):
    model, pilot, _ = sheet
    ts = _resolve(sheet, [
        {"node": 12, "time": 0.01, "target": [1.0, 2.0, 3.0], "window": 0.02, "radius": 0.3},
        {"nearest_to": [5.0, 0.0, 0.0], "nearest_in": "rest", "time": 0.0, "offset": [0, 0, 1.0]},
        {"nodes": [6, 7, 8], "time": 0.02, "offsets": [[0, 0, 1.0]], "window": 0.01, "weight": 2.0,
         "normal": [0, 0, 2.0]},
    ], alpha=0.01, min_window_steps=10)
    assert len(ts) == 5
    np.testing.assert_array_equal(ts.node, [12, 13, 6, 7, 8])     # (5, 0) is node 13 of the 5x5 sheet
    np.testing.assert_array_equal(ts.start, [10, 0, 20, 20, 20])
    np.testing.assert_array_equal(ts.end, [30, 10, 30, 30, 30])    # alpha * 1 mm = 10 ms = min steps
    np.testing.assert_allclose(ts.target[0], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(ts.target[2], pilot.at_steps([6], [30])[0, 0] + [0, 0, 1.0])
    np.testing.assert_allclose(ts.normal[2], [0, 0, 1.0])
    assert ts.radius[0] == 0.3 and ts.radius[1] == 0.5 and ts.weight[3] == 2.0
    assert list(ts.source) == [0, 1, 2, 2, 2]


@pytest.mark.parametrize("edit,needle", [
    ({"node": 99, "time": 0.0, "offset": [0, 0, 1]}, "unknown node id 99"),
    ({"node": -1, "time": 0.0, "offset": [0, 0, 1]}, "unknown node id -1"),
    ({"node": 0, "time": 0.0, "offset": [0, 0, 1]}, "node 0 is fixed"),
    ({"node": 3, "time": 0.0, "target": [0, float("nan"), 1]}, "finite"),
    ({"node": 3, "time": 0.04, "offset": [0, 0, 1], "window": 0.02}, "outside the pilot's time span"),
    ({"node": 3, "time": -0.01, "offset": [0, 0, 1]}, "before the pilot's start"),
    ({"node": 3, "time": 0.0, "offset": [0, 0, 1], "weight": -1}, "weight must be"),
    ({"node": 3, "time": 0.0, "offset": [0, 0, 1], "radius": 0}, "radius must be"),
    ({"nodes": [3, 4], "time": 0.0, "targets": [[0, 0, 1]] * 3}, "2 nodes but 3 targets"),
])
def test_bad_edits_are_named(sheet, edit, needle):
    with pytest.raises(InputError, match=needle):
        _resolve(sheet, [edit])


def test_window_merging_moves_a_start_inside_an_earlier_window(sheet):
    ts = _resolve(sheet, [{"node": 12, "time": 0.01, "offset": [0, 0, 1], "window": 0.02},
                          {"node": 6, "time": 0.02, "offset": [0, 0, 1], "window": 0.02},
                          {"node": 8, "time": 0.04, "offset": [0, 0, 1], "window": 0.01}])
    planned, groups = plan_windows(ts)
    np.testing.assert_array_equal(planned.start, [10, 10, 40])
    assert [(g.start, g.end) for g in groups] == [(10, 40), (40, 50)]
    # A node follows one target at a time, in the order they are due: a window inside
    # another of the same node goes first and the other waits for it; two due at once clash.
    planned, _ = plan_windows(_resolve(sheet, [
        {"node": 12, "time": 0.01, "offset": [0, 0, 1], "window": 0.03},
        {"node": 12, "time": 0.02, "offset": [0, 0, 1], "window": 0.01}]))
    np.testing.assert_array_equal(planned.start, [30, 10])
    with pytest.raises(InputError, match="lies inside"):
        plan_windows(_resolve(sheet, [{"node": 12, "time": 0.01, "offset": [0, 0, 1], "window": 0.02},
                                      {"node": 12, "time": 0.02, "offset": [0, 0, 1], "window": 0.01}]))
    planned, _ = plan_windows(_resolve(sheet, [
        {"node": 12, "time": 0.01, "offset": [0, 0, 1], "window": 0.02},
        {"node": 12, "time": 0.02, "offset": [0, 0, 2], "window": 0.02}]))
    np.testing.assert_array_equal(planned.start, [10, 30])


def test_image_targets_windows_follow_the_frames(sheet):
    model, pilot, _ = sheet
    table = {"node": np.array([12, 12, 6]), "time": np.array([0.02, 0.04, 0.03]),
             "target": np.zeros((3, 3)), "normal": np.tile([0, 0, 1.0], (3, 1)),
             "frame": np.array([1, 2, 1]), "slice": np.array([0, 0, 1]), "weight": np.ones(3)}
    ts = image_target_set(table, pilot, fixed=model.fixed)
    np.testing.assert_array_equal(ts.start, [0, 30, 20])  # each opens at the previous due time
    np.testing.assert_array_equal(ts.end, [20, 40, 30])
    ts = image_target_set(table, pilot, fixed=model.fixed, window=0.005)
    np.testing.assert_array_equal(ts.start, [15, 35, 25])
    bad = dict(table, weight=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(InputError, match="row 1: weight"):
        image_target_set(bad, pilot, fixed=model.fixed)
    bad = dict(table, target=np.array([[0, 0, 0], [0, np.nan, 0], [0, 0, 0.0]]))
    with pytest.raises(InputError, match="row 1: target is not finite"):
        image_target_set(bad, pilot, fixed=model.fixed)
    bad = dict(table, time=np.array([0.02, 0.5, 0.03]))
    with pytest.raises(InputError, match="outside the pilot's time span"):
        image_target_set(bad, pilot, fixed=model.fixed)


def test_volume_guard_between_samples_matches_the_interpolated_pilot():
    """The guard's fused kernel (Hermite pilot, node distances and volume ratios in one call)
    gives the ratio and element of min_volume_ratio against PilotMotion.all_at_step, to the
    bit, and raises exactly when that ratio is below the threshold; its deviation test
    names the node farthest from the interpolated pilot."""
    from types import SimpleNamespace

    from scipy.spatial import Delaunay

    from heartsteer.control.guards import VolumeGuard
    from heartsteer.dynamics import State
    from heartsteer.errors import DivergenceError
    from heartsteer.mesh.quality import min_volume_ratio

    rng = np.random.default_rng(11)
    points = rng.uniform(0.0, 10.0, size=(60, 3))
    tets = Delaunay(points).simplices.astype(np.int64)
    a = points[tets[:, 0]]
    vol = np.einsum("ij,ij->i", points[tets[:, 1]] - a, np.cross(points[tets[:, 2]] - a, points[tets[:, 3]] - a))
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]          # positively oriented
    T, dt = 6, 1e-3
    positions = points[None] + 0.05 * rng.normal(size=(T, len(points), 3))
    pilot = PilotMotion(np.arange(T) * 5 * dt, positions, rng.normal(size=positions.shape), dt)
    model = SimpleNamespace(cells=tets, n_nodes=len(points))
    for step in (0, 1, 2, 5, 7, 12, 24, 25):
        q = pilot.all_at_step(step) + 0.2 * rng.normal(size=points.shape)
        expected = min_volume_ratio(q, np.ascontiguousarray(pilot.all_at_step(step)), tets)
        state = State(step * dt, q, q, q, q, step)
        VolumeGuard(model, pilot, expected[0]).check(state)      # at the threshold: passes
        with pytest.raises(DivergenceError) as err:
            VolumeGuard(model, pilot, np.nextafter(expected[0], np.inf)).check(state)
        assert err.value.node == int(tets[expected[1], 0])
        dist = np.linalg.norm(q - pilot.all_at_step(step), axis=1)
        VolumeGuard(model, pilot, None, dist.max() * (1 + 1e-9)).check(state)
        with pytest.raises(DivergenceError, match="off its pilot position") as err:
            VolumeGuard(model, pilot, None, dist.max() * (1 - 1e-9)).check(state)
        assert err.value.node == int(np.argmax(dist))


def test_at_times_is_the_hermite_formula_to_the_bit():
    rng = np.random.default_rng(12)
    T, n, dt = 7, 15, 1e-3
    pilot = PilotMotion(np.arange(T) * 4 * dt, rng.normal(size=(T, n, 3)), rng.normal(size=(T, n, 3)), dt)
    nodes = np.array([3, 0, 14, 3])
    times = np.array([0.0, 1e-3, 4e-3, 5.5e-3, 0.0239, 0.024, 0.03, -1.0])
    t = pilot.time
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, T - 2)
    span = t[i + 1] - t[i]
    s = np.clip((times - t[i]) / span, 0.0, 1.0)
    s = np.where(s < 1e-9 * dt / span, 0.0, np.where(s > 1.0 - 1e-9 * dt / span, 1.0, s))
    p0, p1 = pilot.positions[i[:, None], nodes[None]], pilot.positions[i[:, None] + 1, nodes[None]]
    v0, v1 = pilot.velocities[i[:, None], nodes[None]], pilot.velocities[i[:, None] + 1, nodes[None]]
    s2, s3 = s * s, s * s * s
    w = [x[:, None, None] for x in (2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * span, -2 * s3 + 3 * s2, (s3 - s2) * span)]
    expected = w[0] * p0 + w[1] * v0 + w[2] * p1 + w[3] * v1
    expected[s == 0.0] = p0[s == 0.0]
    expected[s == 1.0] = p1[s == 1.0]
    np.testing.assert_array_equal(pilot.at_times(nodes, times), expected)
