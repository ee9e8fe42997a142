"""``mesh_ed.vtu`` and ``targets.h5`` round trips, and the choices ``heartsteer register``
makes before it fits (its end-to-end runs are tests/integration/cli/test_register_cli.py's)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.io import edits, meshvtu
from heartsteer.io.targets import read_frame_times, write_image_targets
from heartsteer.mesh.springs import springs_from_cells

from ._phantoms import fitted


def test_mesh_vtu_round_trip(tmp_path):
    mesh = fitted("phantom01").mesh
    path = meshvtu.write(tmp_path / "mesh_ed.vtu", mesh)
    back = meshvtu.read(path)
    assert np.array_equal(back.points, mesh.points) and np.array_equal(back.cells, mesh.cells)
    for key in ("node_labels", "layer", "anchors", "fixed"):
        assert np.array_equal(getattr(back, key), getattr(mesh, key)), key
    assert np.array_equal(back.fibres, mesh.fibres) and np.array_equal(back.transmural, mesh.transmural)
    springs, kind = springs_from_cells(mesh.points, mesh.cells, layer=mesh.layer, normals=mesh.transmural)
    assert np.array_equal(back.springs, springs) and np.array_equal(back.spring_kind, kind)


def test_mesh_vtu_that_meshio_cannot_parse_is_read_by_vtk(tmp_path, monkeypatch):
    """meshio 5.3 fails on some of VTK's raw appended files ("buffer size must be a multiple of
    element size", a 617-node heart's): VTK's reader, which wrote it, reads it the same."""
    mesh = fitted("phantom01").mesh
    path = meshvtu.write(tmp_path / "mesh_ed.vtu", mesh)
    expected = meshvtu.read(path)

    def broken(*args, **kwargs):
        raise ValueError("buffer size must be a multiple of element size")

    monkeypatch.setattr(meshvtu.meshio, "read", broken)
    back = meshvtu.read(path)
    assert np.array_equal(back.points, expected.points) and np.array_equal(back.cells, expected.cells)
    for key in ("node_labels", "layer", "anchors", "fixed", "fibres", "transmural", "springs", "spring_kind"):
        assert np.array_equal(getattr(back, key), getattr(expected, key)), key
    assert meshvtu.is_heart_mesh(path)
    bad = tmp_path / "bad.vtu"
    bad.write_bytes(path.read_bytes()[:2000])  # cut short: neither reader can
    with pytest.raises(InputError, match="cannot read mesh"):
        meshvtu.read(bad)


def test_targets_h5_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    P = 7
    n = rng.normal(size=(P, 3))
    table = {"node": np.arange(P), "time": np.linspace(0.1, 0.7, P), "target": rng.normal(size=(P, 3)),
             "frame": np.arange(P) + 1, "slice": np.full(P, 3), "weight": np.linspace(0.1, 1, P),
             "normal": n / np.linalg.norm(n, axis=1, keepdims=True)}
    ft = np.arange(8) * 0.1
    path = write_image_targets(tmp_path / "targets.h5", table, frame_times=ft, period=0.8, ed_frame=0)
    back = edits.read_target_table(path)
    for key, value in table.items():
        assert np.allclose(back[key], value), key
    assert np.allclose(read_frame_times(path), ft)
    with h5py.File(path, "r") as f:
        assert f.attrs["complete"] and f.attrs["period_s"] == 0.8 and np.allclose(f.attrs["frames_time"], ft)


def test_a_configured_heart_shape_is_registered_as_it_is():
    from heartsteer.config import load_config
    from heartsteer.mesh import generic_heart
    from heartsteer.registration import register_options
    from heartsteer.registration.pipeline import template_heart

    from ._phantoms import load_phantom

    contours, _ = load_phantom("phantom01")
    config = load_config(None, scene="heart", overrides={"mesh": {"rv_arc_apex_deg": 80.0}})
    mesh, how = template_heart(config, contours, register_options())
    assert how == {"chosen_by": "config", "rv_arc_apex_deg": 80.0}
    assert np.array_equal(mesh.points, generic_heart(rv_arc_apex_deg=80.0).points)
    # an empty candidate list keeps the configured (default) heart too
    mesh, how = template_heart(load_config(None, scene="heart"), contours,
                                register_options({"template_rv_arc_apex_deg": []}))
    assert how["chosen_by"] == "config" and np.array_equal(mesh.points, generic_heart().points)


def test_rv_apex_heights_tried():
    from heartsteer.config import load_config
    from heartsteer.registration import register_options
    from heartsteer.registration.pipeline import rv_apex_heights

    heart = load_config(None, scene="heart")
    assert rv_apex_heights(heart, register_options(), False) == [0.2, 0.14]
    assert rv_apex_heights(heart, register_options(), True) == [0.2]          # --pilot fixes the mesh
    assert rv_apex_heights(heart, register_options({"template_rv_apex_fraction": []}), False) == [None]
    fixed = load_config(None, scene="heart", overrides={"mesh": {"rv_apex_fraction": 0.1}})
    assert rv_apex_heights(fixed, register_options(), False) == [None]         # configured: as it is
