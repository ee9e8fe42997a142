"""Phase mapping, pilot sampling, image targets on a phantom, and the register options."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from heartsteer.errors import ConfigError, InputError
from heartsteer.registration import (
    REGISTER_SCHEMA,
    PilotSampler,
    RegisterOptions,
    build_image_targets,
    compare_frame,
    contour_surfaces,
    register_options,
    simulation_times,
    summarize_distances,
)

from ._phantoms import fitted, load_phantom

TYPES = ("lv_endo", "lv_epi", "rv_endo")


# --------------------------------------------------------------------------- phase


def test_evenly_spaced_frames_map_by_fraction_of_the_cycle():
    t = simulation_times(20, period=0.8)
    assert np.allclose(t, np.arange(20) * 0.04)
    # 25 frames over a 0.9 s image cycle, simulated with a 0.8 s period
    ft = np.arange(25) * 0.036
    assert np.allclose(simulation_times(period=0.8, frame_times=ft), np.arange(25) / 25 * 0.8)
    # end-diastole at frame 5: it is time 0, the frames before it close the cycle
    t = simulation_times(20, period=0.8, ed_frame=5)
    assert t[5] == 0.0 and t[6] == pytest.approx(0.04) and t[4] == pytest.approx(0.76) and t[0] == pytest.approx(0.6)
    # an explicit image cycle
    assert np.allclose(simulation_times(period=1.0, frame_times=[0.0, 0.1, 0.2], image_period=0.5), [0, 0.2, 0.4])


def test_phantom_end_systole_maps_to_the_pilot_end_systole():
    _, truth = load_phantom("phantom02")
    an = truth["anatomy"]
    t = simulation_times(period=0.8, frame_times=truth["frame_times_s"])
    es = truth["es_frame"]
    n = len(truth["frame_times_s"])
    # the phantom's end-systole (a fraction of its own cycle, snapped to a frame) is the same
    # fraction of the simulated cycle
    assert t[es] / 0.8 == pytest.approx(round(an["systole_fraction"] * n) / n, abs=1e-9)
    assert np.all(np.diff(t) > 0) and t[-1] < 0.8


@pytest.mark.parametrize("kwargs, message", [
    ({"n_frames": 10, "period": 0.0}, "period"),
    ({"period": 0.8, "frame_times": [0.0, 0.2, 0.1]}, "increase"),
    ({"n_frames": 10, "period": 0.8, "ed_frame": 10}, "ed_frame"),
    ({"period": 0.8}, "n_frames"),
    ({"period": 0.8, "frame_times": [0.0, 0.5, 1.0], "image_period": 0.6}, "cycle"),
])
def test_phase_mapping_rejects_bad_input(kwargs, message):
    with pytest.raises(InputError, match=message):
        simulation_times(**kwargs)


def test_pilot_sampler_is_exact_on_cubics():
    t = np.linspace(0.0, 1.0, 6)
    a = np.array([1.0, -2.0, 0.5])
    q = lambda s: np.outer(s**3 - s, a)[:, None, :] * np.ones((1, 4, 1))  # noqa: E731  (T, 4 nodes, 3)
    v = lambda s: np.outer(3 * s**2 - 1, a)[:, None, :] * np.ones((1, 4, 1))  # noqa: E731
    hermite = PilotSampler(t, q(t), v(t))
    linear = PilotSampler(t, q(t))
    for s in (0.0, 0.13, 0.5, 0.77, 1.0):
        assert np.allclose(hermite(s), q(np.array([s]))[0], atol=1e-12)
    assert np.allclose(linear(0.1), 0.5 * (q(t)[0] + q(t)[1]))
    with pytest.raises(InputError, match="covers"):
        hermite(1.5)


# --------------------------------------------------------------------------- targets


@pytest.fixture(scope="module")
def phantom_targets():
    contours, truth = load_phantom("phantom01")
    mesh = fitted("phantom01").mesh
    surfaces = contour_surfaces(mesh)
    X = mesh.points
    pilot = PilotSampler(np.array([0.0, 0.8]), np.stack([X, X]))  # a pilot that stays at end-diastole
    targets = build_image_targets(pilot, surfaces, contours, period=0.8, frame_times=truth["frame_times_s"],
                            options=EVERY_NODE)
    return contours, truth, X, surfaces, targets


#: Targets on every surface node near a slice, however far (the derivation itself, not the
#: control's choice of a sparse, plausible subset).
EVERY_NODE = register_options({"target_spacing_mm": None, "max_shift_mm": 25.0})


def test_targets_move_the_model_contours_onto_the_image(phantom_targets):
    """Moving the targeted nodes to their targets puts the model's slice contours on the image
    contours: mean in-plane distance ≤ 0.5 mm per type and frame (before: up to ~6 mm at
    end-systole, the pilot standing still at end-diastole)."""
    contours, truth, X, surfaces, tg = phantom_targets
    worst_before = 0.0
    for f in np.unique(tg.frame):
        sel = tg.frame == f
        moved = X.copy()
        moved[tg.node[sel]] = tg.target[sel]
        before = summarize_distances(compare_frame(X, surfaces, contours, int(f), types=TYPES), types=TYPES)
        after = summarize_distances(compare_frame(moved, surfaces, contours, int(f), types=TYPES), types=TYPES)
        for typ in TYPES:
            assert after[typ]["missed"] == 0
            assert after[typ]["symmetric_mm"] <= 0.5, (f, typ, after[typ])
            assert after[typ]["max_mm"] <= 1.5, (f, typ, after[typ])
            worst_before = max(worst_before, before[typ]["symmetric_mm"])
    assert worst_before > 3.0  # the targets had real work to do


def test_target_rows_are_sane(phantom_targets):
    contours, truth, X, _, tg = phantom_targets
    frame_times = simulation_times(period=0.8, frame_times=truth["frame_times_s"])
    assert np.allclose(tg.frame_times, frame_times)
    assert np.allclose(tg.time, frame_times[tg.frame])
    assert 0 not in tg.frame  # end-diastole is the fitted mesh itself
    assert len(np.unique(tg.frame)) == contours.n_frames - 1
    # one row per node and frame
    assert len(np.unique(tg.node * 1000 + tg.frame)) == len(tg)
    # unit slice normals of the row's slice; targets move only in that plane
    normals = np.array([contours.planes[int(s)].normal for s in tg.slice])
    assert np.allclose(tg.normal, normals)
    assert np.abs(np.einsum("ij,ij->i", tg.target - X[tg.node], tg.normal)).max() < 1e-9
    assert np.allclose(tg.target - X[tg.node], tg.shift)
    # weights fall from 1 on the plane to the minimum at the band's edge
    opts = EVERY_NODE
    assert tg.weight.min() >= opts.min_weight - 1e-12 and tg.weight.max() <= 1.0
    d = np.abs(np.einsum("ij,ij->i", X[tg.node] - np.array([contours.planes[int(s)].position for s in tg.slice]),
                         tg.normal))
    band = tg.counts["band_mm"]
    near = d < 0.25 * band
    assert np.all(tg.weight[near] >= 1 - 0.25**2 - 1e-9) and np.all(tg.weight[d >= band] == opts.min_weight)
    # the table has the targets.h5 columns
    assert set(tg.table()) == {"node", "time", "target", "frame", "slice", "weight", "normal"}


def test_targets_follow_a_moving_pilot(phantom_targets):
    contours, truth, X, surfaces, _ = phantom_targets
    shift = np.array([1.5, -0.5, 0.8])
    pilot = PilotSampler(np.array([0.0, 0.8]), np.stack([X, X + shift]))
    tg = build_image_targets(pilot, surfaces, contours, period=0.8, frame_times=truth["frame_times_s"], measure=False,
                       options=EVERY_NODE)
    f = 7
    sel = tg.frame == f
    Xf = pilot(float(tg.frame_times[f]))
    assert np.allclose(tg.target[sel], Xf[tg.node[sel]] + tg.shift[sel])
    moved = Xf.copy()
    moved[tg.node[sel]] = tg.target[sel]
    after = summarize_distances(compare_frame(moved, surfaces, contours, f, types=TYPES), types=TYPES)
    assert all(after[t]["symmetric_mm"] <= 0.5 for t in TYPES)


# --------------------------------------------------------------------------- options


def test_options_schema_and_defaults_agree():
    props = REGISTER_SCHEMA["properties"]
    defaults = RegisterOptions()
    assert {f.name for f in fields(RegisterOptions)} == set(props)
    for name, spec in props.items():
        assert spec.get("description"), name
        value = getattr(defaults, name)
        assert (list(value) if isinstance(value, tuple) else value) == spec["default"], name
    assert register_options() == defaults
    assert register_options({"band": 0.3}).band == 0.3


def test_options_errors_name_the_key():
    with pytest.raises(ConfigError, match="register.bnad: unknown key"):
        register_options({"bnad": 1})
    with pytest.raises(ConfigError, match="register.band"):
        register_options({"band": -1})
    with pytest.raises(ConfigError, match="register.target_types"):
        register_options({"target_types": ["lv_endo", "septum"]})


def test_default_targets_are_sparse_plausible_and_consistent(phantom_targets):
    """The default subset: control nodes >= target_spacing_mm apart, shifts <= max_shift_mm, each
    within outlier_mm of its neighbours' median; and a planted outlier is dropped."""
    from scipy.spatial import cKDTree

    from heartsteer.registration.targets import consistent_shifts, spaced_nodes

    contours, truth, X, surfaces, every = phantom_targets
    pilot = PilotSampler(np.array([0.0, 0.8]), np.stack([X, X]))
    opts = register_options()
    tg = build_image_targets(pilot, surfaces, contours, period=0.8, frame_times=truth["frame_times_s"], measure=False)
    nodes = np.unique(tg.node)
    pairs = cKDTree(X[nodes]).query_pairs(opts.target_spacing_mm - 1e-6)
    assert not pairs and len(nodes) >= 100
    assert np.linalg.norm(tg.shift, axis=1).max() <= opts.max_shift_mm + 1e-9
    assert set(tg.node.tolist()) <= set(every.node.tolist())
    # spaced_nodes takes the heaviest node first
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [20.0, 0, 0]])
    assert spaced_nodes(pts, np.array([0, 1, 2, 1]), np.array([1.0, 0.8, 0.5, 0.8]), spacing=5.0).tolist() == [1, 2]
    # a shift 8 mm off its neighbours' is an outlier; a smooth field keeps every row
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 30, (40, 3))
    sh = 0.05 * p + rng.normal(0, 0.1, (40, 3))
    assert consistent_shifts(p, sh, np.zeros(40, int), limit=3.0).all()
    sh[7] += [8.0, 0, 0]
    keep = consistent_shifts(p, sh, np.zeros(40, int), limit=3.0)
    assert not keep[7] and keep.sum() == 39
