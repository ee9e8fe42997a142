"""Figures from small inputs built in code: sizes, content and refusals."""

import io

import numpy as np
import pytest

from heartsteer.io.imageplanes import ImagePlane
from heartsteer.report import figures
from heartsteer.report.viewer import decode, decode_array, viewer_payload
from tests.unit.report._results import fixture_metrics


def _rgb(pic):
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(pic.png)).convert("RGB"))


def test_distance_per_slice_has_a_panel_per_slice():
    per_frame = fixture_metrics("p", n_slices=5, n_frames=6)["contour_distance_mm_per_frame"]
    pic = figures.distance_per_slice(per_frame, frame_times=np.arange(6) * 0.1, columns=3)
    # 3 columns × 2 rows of 2.8 × 2.1 in (+0.5 in for the legend) at 100 dpi
    assert (pic.width, pic.height) == (840, 470)
    assert _rgb(pic).shape == (470, 840, 3)
    assert figures.distance_per_slice({}) is None


def test_contour_overlay_draws_the_model_where_it_is():
    """A red LV endocardium circle of radius 10 px round pixel (32, 32) on a flat image."""
    plane = ImagePlane(1, (0, 0, 0), (1, 0, 0, 0, 1, 0), (1, 1), np.full((1, 64, 64), 100.0), [0.0])
    a = np.linspace(0, 2 * np.pi, 200)
    circle = np.stack([32 + 10 * np.sin(a), 32 + 10 * np.cos(a)], axis=1)
    pic = figures.contour_overlays({1: plane}, {(0, 1): {}}, {"controlled": {(0, 1): {"lv_endo": [circle]}}},
                                   frames=[0], slice_ids=[1], title="t", margin=4.0, tile_inches=3.0)
    img = _rgb(pic).astype(int)
    red = (img[..., 0] > 180) & (img[..., 1] < 110) & (img[..., 2] < 110)
    ys, xs = np.nonzero(red)
    assert red.sum() > 200
    # the crop is the circle's box ± 4 px, square: the red ring is centred in its tile and spans 20/28 of it
    width = xs.max() - xs.min()
    height = ys.max() - ys.min()
    assert width == pytest.approx(height, rel=0.05)
    tile = 3.0 * 100
    assert width / tile == pytest.approx(20 / 28, rel=0.12)


def test_node_paths_and_error_effort_render():
    t = np.linspace(0, 0.8, 81)
    uv = np.stack([np.cos(2 * np.pi * t / 0.8), np.sin(2 * np.pi * t / 0.8)], axis=1)
    path = {"node": 3, "slice": 2, "pilot_uv": uv, "pilot_time": t, "controlled_uv": uv * 1.1,
            "controlled_time": t, "targets_uv": np.array([[1.1, 0.0]]), "target_times": np.array([0.4]),
            "radius": 0.5, "pilot_distance": np.abs(uv[:, 1]), "controlled_distance": 0.5 * np.abs(uv[:, 1])}
    pic = figures.node_paths([path, path])
    assert (pic.width, pic.height) == (600, 560)
    pic = figures.error_effort(target_time=np.array([0.16, 0.16, 0.32]), error_controlled=np.array([0.1, 0.3, 0.2]),
                               error_pilot=np.array([1.0, 2.0, 3.0]), radius=0.5, force_time=t,
                               force_sq_sum=t ** 2, force_max=t, deviation_time=t, deviation_max=t,
                               deviation_mean=t / 2)
    assert (pic.width, pic.height) == (1200, 340)
    assert figures.node_paths([]) is None


def test_study_bars_skip_empty_panels():
    pic = figures.study_bars(["a", "b"], [("x", "mm", {"s": [1.0, 2.0]}), ("empty", "", {"s": [None, None]})],
                             columns=3)
    # one panel left: one column of max(3.6, 0.55 * 2 * 1 + 1.2) = 3.6 in
    assert (pic.width, pic.height) == (360, 340)
    assert figures.study_bars(["a"], [("empty", "", {"s": [None]})]) is None


def test_study_bars_log_axis_where_a_panel_asks(monkeypatch):
    from matplotlib.axes import Axes

    scales = []
    original = Axes.set_yscale

    def record(ax, value, **kw):
        scales.append(value)
        return original(ax, value, **kw)

    monkeypatch.setattr(Axes, "set_yscale", record)
    pic = figures.study_bars(["a", "b"], [("linear", "", {"s": [0.5, 0.9]}),
                                          ("ratios", "", {"s": [180.0, 310.0], "t": [7.8, 33.0]}, True)])
    assert pic is not None and (pic.width, pic.height) == (720, 340)     # two panels side by side
    assert scales == ["log"]                                             # the second panel's only


def test_viewer_payload_round_trips_the_surface_nodes():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, 10, 3))
    tri = np.array([[2, 5, 7], [5, 7, 9]])
    dev = rng.random((3, 10))
    p = viewer_payload(tri, {"pilot": q, "controlled": q + 1}, times=[0, 0.1, 0.2], deviation=dev,
                       contours=[[np.zeros((5, 3))], [], [np.ones((2, 3))]], contour_step=2)
    assert p["n_nodes"] == 4 and p["run_names"] == ["pilot", "controlled"]
    assert p["triangles"]["dtype"] == "uint16"
    np.testing.assert_array_equal(decode_array(p["triangles"]).reshape(-1, 3), [[0, 1, 2], [1, 2, 3]])
    # uint16 steps over each coordinate's range: within half a step of the truth
    want = q[:, [2, 5, 7, 9]] + 1
    step = np.ptp(want.reshape(-1, 3), axis=0) / 65535
    got = decode_array(p["runs"]["controlled"]).reshape(3, 4, 3)
    assert np.all(np.abs(got - want) <= 0.5 * step + 1e-12)
    assert decode(p["runs"]["controlled"]["b64"], "uint16").size == want.size   # 2 bytes a coordinate
    want = dev[:, [2, 5, 7, 9]]
    np.testing.assert_allclose(decode_array(p["deviation"]).reshape(3, 4), want,
                               atol=0.5 * np.ptp(want) / 65535 + 1e-12)
    np.testing.assert_allclose(decode_array(p["contours"]["points"]).reshape(-1, 3)[-1], [1, 1, 1])
    assert p["contours"]["lengths"] == [[3], [], [2]]     # points 0, 2, 4 of five; both of two
    with pytest.raises(ValueError, match="do not fit"):
        viewer_payload(tri, {"pilot": q[:2]}, times=[0, 0.1, 0.2])
