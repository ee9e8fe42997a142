"""Round trip of the HDF5 trajectory contract."""

import h5py
import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.io import hdf5


def _arrays(n=5, s=4, T=3):
    rng = np.random.default_rng(0)
    mesh = {"points": rng.normal(size=(n, 3)), "cells": np.array([[0, 1, 2, 3]]),
            "node_labels": np.arange(n, dtype=np.int8) % 5, "mass": rng.uniform(1, 2, n),
            "fixed": np.arange(n) % 2 == 0}
    springs = {"index": np.array([[0, 1], [1, 2], [2, 3], [3, 4]]), "rest_length": rng.uniform(1, 2, s),
               "stiffness": rng.uniform(1, 2, s), "damping": rng.uniform(0, 1, s),
               "kind": np.array([0, 1, 2, 3], np.int8)}
    return mesh, springs, np.linspace(0, 1, T), rng.normal(size=(T, n, 3)), rng.normal(size=(T, n, 3))


def test_round_trip(tmp_path):
    mesh, springs, t, q, v = _arrays()
    targets = np.zeros(2, hdf5.TARGET_DTYPE)
    targets["node"] = [1, 3]
    targets["target"] = [[1, 2, 3], [4, 5, 6]]
    targets["reached"] = [True, False]
    forces = np.ones_like(q)
    path = hdf5.write(tmp_path / "t.h5", mesh=mesh, springs=springs, time=t, positions=q,
                      velocities=v, dt=0.01, integrator="bdf2", wall_time_s=1.5,
                      config={"a": 1}, control_forces=forces, targets=targets,
                      extra={"frames/time": np.array([0.0, 0.5])})
    back = hdf5.read(path)
    for key in mesh:
        np.testing.assert_array_equal(back.mesh[key], mesh[key])
    for key in springs:
        np.testing.assert_array_equal(back.springs[key], springs[key])
    np.testing.assert_array_equal(back.positions, q)
    np.testing.assert_array_equal(back.velocities, v)
    np.testing.assert_array_equal(back.control_forces, forces)
    np.testing.assert_array_equal(back.targets["node"], [1, 3])
    np.testing.assert_array_equal(back.targets["reached"], [True, False])
    np.testing.assert_array_equal(back.extra["frames/time"], [0.0, 0.5])
    assert back.config == {"a": 1}
    for key in ("units", "dt", "integrator", "heartsteer_version", "config_sha256", "created_utc",
                "wall_time_s"):
        assert key in back.attrs
    assert back.attrs["wall_time_s"] == 1.5
    with h5py.File(path) as f:  # the contract's dtypes
        assert f["mesh/node_labels"].dtype == np.int8
        assert f["springs/kind"].dtype == np.int8
        assert f["mesh/cells"].dtype == np.int64
        assert f["mesh/fixed"].dtype == np.bool_


def test_incomplete_file_is_refused(tmp_path):
    mesh, springs, t, q, v = _arrays()
    path = hdf5.write(tmp_path / "t.h5", mesh=mesh, springs=springs, time=t, positions=q,
                      velocities=v, dt=0.01, integrator="bdf2", wall_time_s=0.0)
    with h5py.File(path, "a") as f:
        del f.attrs["complete"]
    with pytest.raises(InputError, match="incomplete"):
        hdf5.read(path)
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="junk.h5"):
        hdf5.read(tmp_path / "junk.h5")


def test_failed_write_leaves_nothing(tmp_path):
    mesh, springs, t, q, v = _arrays()
    with pytest.raises(InputError):
        hdf5.write(tmp_path / "t.h5", mesh=mesh, springs=springs, time=t, positions=q[:, :2],
                   velocities=v, dt=0.01, integrator="bdf2", wall_time_s=0.0)
    assert list(tmp_path.iterdir()) == []


def test_atomic_outputs_get_the_umask_permissions(tmp_path):
    """Outputs are as readable as a plain open() would make them (mkstemp makes them private)."""
    import os

    from heartsteer.io.atomic import atomic_dir, atomic_path

    old = os.umask(0o022)
    try:
        with atomic_path(tmp_path / "a.txt") as tmp:
            tmp.write_text("x")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "f").write_text("y")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


def _big_arrays(n=3000, T=6):
    """Arrays large enough that every motion dataset is compressed, with values that a lossy
    or a float32 store would change: subnormals, -0.0, huge and tiny magnitudes."""
    rng = np.random.default_rng(7)
    mesh, springs, _, _, _ = _arrays(n=n, s=4, T=1)
    q = rng.normal(scale=30.0, size=(T, n, 3))
    q[0, :4, 0] = [5e-324, -0.0, 1e300, np.nextafter(1.0, 2.0)]
    v = rng.normal(size=(T, n, 3))
    forces = np.zeros((T, n, 3))
    forces[2:4, 100:140] = rng.normal(size=(2, 40, 3))
    return mesh, springs, np.linspace(0, 0.5, T), q, v, forces


def test_large_datasets_are_chunked_shuffled_gzip_and_bit_exact(tmp_path):
    """Issue #19: lossless compression with HDF5's own filters, contract dtypes and shapes kept,
    one sample per chunk of the (T, n, 3) motion, and the values read back bit for bit."""
    mesh, springs, t, q, v, forces = _big_arrays()
    T, n, _ = q.shape
    path = hdf5.write(tmp_path / "big.h5", mesh=mesh, springs=springs, time=t, positions=q, velocities=v,
                      dt=0.01, integrator="bdf2", wall_time_s=0.0, control_forces=forces,
                      extra={"control_track/positions": q[:, :50]})
    with h5py.File(path, "r") as f:
        for name in ("positions", "velocities", "control/forces"):
            d = f[name]
            assert d.shape == (T, n, 3) and d.dtype == np.float64
            assert d.chunks == (1, n, 3)
            assert d.compression == "gzip" and d.shuffle
        assert f["control_track/positions"].compression == "gzip"
        assert f["mesh/points"].dtype == np.float64 and f["mesh/points"].shape == (n, 3)
        assert f["mesh/points"].compression == "gzip"
        # the mostly-zero forces take a fraction of their raw size
        assert f["control/forces"].id.get_storage_size() < 0.1 * forces.nbytes
        # even random doubles shrink a little (shuffle groups their sign and exponent bytes)
        assert f["positions"].id.get_storage_size() < q.nbytes
        # plain h5py reads one frame without the package
        np.testing.assert_array_equal(f["positions"][3], q[3])
    back = hdf5.read(path)
    for got, want in ((back.positions, q), (back.velocities, v), (back.control_forces, forces)):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))
    np.testing.assert_array_equal(back.extra["control_track/positions"], q[:, :50])


def test_small_datasets_stay_contiguous(tmp_path):
    mesh, springs, t, q, v = _arrays()
    path = hdf5.write(tmp_path / "s.h5", mesh=mesh, springs=springs, time=t, positions=q, velocities=v,
                      dt=0.01, integrator="bdf2", wall_time_s=0.0)
    with h5py.File(path, "r") as f:
        assert f["positions"].chunks is None and f["positions"].compression is None


def test_chunk_shapes():
    from heartsteer.io.hdf5 import _chunks

    assert _chunks((81, 3355, 3), 8) == (1, 3355, 3)       # one sample per chunk
    assert _chunks((801, 239, 3), 8) == (11, 239, 3)        # small rows: several per chunk
    assert _chunks((10, 10**6, 3), 8) == (1, 43690, 3)      # a huge sample is split
    assert _chunks((29211,), 8) == (8192,)


def test_image_targets_are_compressed_and_exact(tmp_path):
    from heartsteer.io import edits

    rng = np.random.default_rng(3)
    P = 2000
    cols = {"node": rng.integers(0, 3000, P), "time": rng.uniform(0, 1, P), "target": rng.normal(size=(P, 3)),
            "frame": rng.integers(0, 20, P), "slice": rng.integers(0, 9, P), "weight": np.ones(P),
            "normal": np.tile([0.0, 0.0, 1.0], (P, 1))}
    path = edits.write_target_table(tmp_path / "targets.h5", **cols)
    with h5py.File(path, "r") as f:
        assert all(f["targets"][k].compression == "gzip" for k in cols)
    back = edits.read_target_table(path)
    for k, v in cols.items():
        np.testing.assert_array_equal(back[k], v)
