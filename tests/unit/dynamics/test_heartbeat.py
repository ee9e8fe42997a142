"""The generic pilot beat looks like a heart, and the heart is stable at large steps."""

import numpy as np
import pytest

from heartsteer.config import load_config
from heartsteer.dynamics import Activation, simulate
from heartsteer.dynamics.physiology import beat_metrics
from heartsteer.scenes import build_scene

from ._models import hard_beat


@pytest.fixture(scope="module")
def heart():
    return build_scene(load_config(scene="heart"))


@pytest.fixture(scope="module")
def two_beats(heart):
    period = load_config(scene="heart")["heartbeat"]["period"]
    traj = simulate(heart.model, dt=2e-3, duration=2 * period, solver=heart.solver, output_every=5)
    return period, traj


def test_activation_shape():
    act = Activation(period=0.8, systole=0.35, relaxation=0.6)
    t = np.linspace(0, 1.6, 3201)
    a = np.array([act(x) for x in t])
    assert a.min() == 0.0 and a.max() == pytest.approx(1.0)
    assert t[np.argmax(a)] == pytest.approx(0.35 * 0.8, abs=1e-3)
    assert np.all(a[(t % 0.8) >= 0.6 * 0.8] <= 1e-12)  # diastasis (up to round-off at the edge)
    # C1: no jumps in the derivative larger than the sampling allows.
    da = np.diff(a) / np.diff(t)
    assert np.max(np.abs(np.diff(da))) < 0.05 * np.max(np.abs(da))
    np.testing.assert_allclose(a[:1600], a[1600:3200], atol=1e-12)  # periodic


def test_beat_is_physiological(heart, two_beats):
    period, traj = two_beats
    second = traj.time >= period - 1e-9
    m = beat_metrics(heart.mesh, traj.time[second], traj.positions[second])
    assert 0.50 <= m.ejection_fraction <= 0.65, m.ejection_fraction
    assert 0.10 <= m.longitudinal_shortening <= 0.20, m.longitudinal_shortening
    assert m.wall_thickening > 0.30, m.wall_thickening
    assert 100.0 <= m.edv_ml <= 180.0


def test_beat_has_the_configured_period(two_beats):
    period, traj = two_beats
    from heartsteer.mesh.surfaces import cavity_volume, heart_surfaces
    from heartsteer.scenes import build_mesh

    mesh = build_mesh(load_config(scene="heart"))
    tris = heart_surfaces(mesh)["lv_endo"]
    vol = np.array([abs(cavity_volume(q, tris)) for q in traj.positions])
    dt_out = traj.time[1] - traj.time[0]
    x = vol - vol.mean()
    lags = np.arange(int(0.5 * period / dt_out), int(1.5 * period / dt_out))
    corr = [np.dot(x[:-k], x[k:]) / np.sqrt(np.dot(x[:-k], x[:-k]) * np.dot(x[k:], x[k:])) for k in lags]
    best = lags[int(np.argmax(corr))] * dt_out
    assert best == pytest.approx(period, abs=1.01 * dt_out)
    # The second beat repeats the first to within 2 % of the stroke volume.
    n = int(round(period / dt_out))
    stroke = vol.max() - vol.min()
    assert np.max(np.abs(vol[n:2 * n] - vol[:n])) < 0.02 * stroke


def test_heart_stable_at_10_ms(heart):
    traj = simulate(heart.model, dt=1e-2, duration=1.6, solver=heart.solver)
    assert np.all(np.isfinite(traj.positions))
    disp = np.linalg.norm(traj.positions - heart.model.rest_points, axis=2)
    assert disp.max() < 30.0  # mm: a beat, not a blow-up


def test_regional_gains_scale_the_active_strain_by_region_and_height():
    from heartsteer.dynamics import active_strain, regional_gains
    from heartsteer.errors import InputError
    from heartsteer.mesh import generic_heart
    from heartsteer.mesh.regions import wall_regions

    mesh = generic_heart(resolution=0.6)
    region, height = wall_regions(mesh)
    g = regional_gains(region, height, lv_free_wall=0.5, septum=1.0, rv_free_wall=2.0, apex_to_base=1.0)
    np.testing.assert_allclose(g, np.array([0.5, 1.0, 2.0])[region] * (0.5 + height))
    base = active_strain(mesh.points, mesh.springs, mesh.fibres, mesh.transmural)
    ones = active_strain(mesh.points, mesh.springs, mesh.fibres, mesh.transmural, gains=np.ones(mesh.n_nodes))
    np.testing.assert_array_equal(base, ones)
    scaled = active_strain(mesh.points, mesh.springs, mesh.fibres, mesh.transmural, gains=g)
    i, j = mesh.springs.T
    np.testing.assert_allclose(scaled, base * 0.5 * (g[i] + g[j]))
    with pytest.raises(InputError, match="gains"):
        regional_gains(region, height, septum=-1.0)
    with pytest.raises(InputError, match="gains"):
        active_strain(mesh.points, mesh.springs, mesh.fibres, mesh.transmural, gains=np.ones(3))


def test_config_gains_reach_the_model():
    """heartbeat.gains in a config give the model's springs the regional active strain."""
    cfg = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6}})
    tuned = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6},
                                                 "heartbeat": {"gains": {"rv_free_wall": 0.0}}})
    a, b = build_scene(cfg), build_scene(tuned)
    from heartsteer.mesh.regions import WallRegion, wall_regions

    region, _ = wall_regions(a.mesh)
    i, j = a.mesh.springs.T
    rv_only = (region[i] == WallRegion.RV_FREE_WALL) & (region[j] == WallRegion.RV_FREE_WALL)
    assert np.all(b.model.activation_strain[rv_only] == 0.0)
    np.testing.assert_array_equal(b.model.activation_strain[~((region[i] == 2) | (region[j] == 2))],
                                  a.model.activation_strain[~((region[i] == 2) | (region[j] == 2))])


def test_transmural_gradient_scales_the_endocardium_up_and_the_epicardium_down():
    from heartsteer.dynamics import regional_gains
    from heartsteer.errors import InputError
    from heartsteer.mesh import generic_heart
    from heartsteer.mesh.regions import wall_regions

    mesh = generic_heart(resolution=0.6)
    region, height = wall_regions(mesh)
    depth = mesh.layer / mesh.layer.max()
    g = regional_gains(region, height, lv_free_wall=0.5, depth=depth, transmural=0.2)
    np.testing.assert_allclose(g, np.array([0.5, 1.0, 1.0])[region] * (1.2 - 0.4 * depth))
    assert set(np.round(g[mesh.layer == 0] / np.array([0.5, 1.0, 1.0])[region[mesh.layer == 0]], 12)) == {1.2}
    with pytest.raises(InputError, match="depth"):
        regional_gains(region, height, transmural=0.2)
    with pytest.raises(InputError, match="transmural"):
        regional_gains(region, height, depth=depth, transmural=1.0)
    # the scene's default gradient reaches the model: the endocardial springs shorten more
    cfg = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6}})
    flat = load_config(scene="heart", overrides={"mesh": {"resolution": 0.6}, "heartbeat": {"transmural": 0.0}})
    assert cfg["heartbeat"]["transmural"] == 0.2
    a, b = build_scene(cfg).model.activation_strain, build_scene(flat).model.activation_strain
    i, j = mesh.springs.T
    endo = (mesh.layer[i] == 0) & (mesh.layer[j] == 0)
    epi = (mesh.layer[i] == mesh.layer.max()) & (mesh.layer[j] == mesh.layer.max())
    np.testing.assert_allclose(a[endo], 1.2 * b[endo])
    np.testing.assert_allclose(a[epi], 0.8 * b[epi])


def _min_volume_ratio_and_ef(transmural: float, gain: float) -> tuple[float, float]:
    ratio, ef, _ = hard_beat(gain, heartbeat={"transmural": transmural})
    return ratio, ef


def test_the_transmural_gradient_keeps_a_strongly_ejecting_wall_intact():
    """An LV beating 1.3 times harder than the generic one ejects about 70 %. With the active
    strain even across the wall its endocardial elements are squeezed to 0.37 of their volume
    (register's pilot guard stops at 0.35); shortening the endocardium more, as hearts do,
    keeps them above 0.6."""
    flat, ef_flat = _min_volume_ratio_and_ef(0.0, 1.3)
    graded, ef = _min_volume_ratio_and_ef(0.2, 1.3)
    assert ef >= 0.65 and ef >= ef_flat
    assert flat < 0.45 and graded > 0.55, (flat, graded)
