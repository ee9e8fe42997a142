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

    from heartsteer.io._atomic import atomic_dir, atomic_path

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
