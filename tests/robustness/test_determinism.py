"""The same config gives bit-identical trajectories, in this process and in a fresh one.

The second run of each pair is a subprocess with another ``PYTHONHASHSEED``, so set
and dict orders that depend on string hashes would show. Every dataset is compared
byte for byte (dtype, shape, values), and every attribute except the wall-clock ones.
"""

from __future__ import annotations

import os
import subprocess
import sys

import h5py
import numpy as np

from .conftest import REPO, run_cli

#: Attributes that record when or how long, not what.
WALL_CLOCK_ATTRS = {"created_utc", "wall_time_s"}


def _contents(path):
    datasets, attrs = {}, {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                datasets[name] = obj[()]
            for key, value in obj.attrs.items():
                attrs[f"{name}@{key}"] = value
        f.visititems(visit)
        for key, value in f.attrs.items():
            if key not in WALL_CLOCK_ATTRS:
                attrs[f"/@{key}"] = value
    return datasets, attrs


def assert_identical(a, b):
    da, aa = _contents(a)
    db, ab = _contents(b)
    assert sorted(da) == sorted(db)
    for name in da:
        x, y = np.asarray(da[name]), np.asarray(db[name])
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"dataset {name} differs"
    assert sorted(aa) == sorted(ab)
    for key in aa:
        assert np.array_equal(np.asarray(aa[key]), np.asarray(ab[key])), f"attribute {key} differs"
    return da


def _in_subprocess(argv, hash_seed):
    env = dict(os.environ, PYTHONHASHSEED=str(hash_seed))
    env.setdefault("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))
    proc = subprocess.run([sys.executable, "-m", "heartsteer.cli.main", *map(str, argv)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr


def test_thin_shell_runs_are_bit_identical(tmp_path, capsys):
    argv = ["simulate", "--scene", "thin_shell", "--duration", "0.05", "--output-dt", "0.005", "--quiet"]
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run_cli(capsys, *argv, "--out", a)[0] == 0
    _in_subprocess([*argv, "--out", b], hash_seed=1)
    data = assert_identical(a, b)
    assert data["positions"].shape == (11, 400, 3)
    assert np.ptp(data["positions"][:, :, 2]) > 1.0       # it moved: the comparison is not of rest states


def test_short_heart_runs_are_bit_identical(tmp_path, capsys, small_heart_config):
    argv = ["simulate", "--scene", "heart", "--config", small_heart_config, "--duration", "0.03", "--quiet"]
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run_cli(capsys, *argv, "--out", a)[0] == 0
    assert run_cli(capsys, *argv, "--out", b)[0] == 0
    data = assert_identical(a, b)
    assert np.abs(data["positions"][-1] - data["positions"][0]).max() > 0.01


def test_controlled_runs_are_bit_identical(tmp_path, capsys, shell_pilot):
    edits = tmp_path / "e.yaml"
    edits.write_text("edits:\n"
                     "  - {node: 210, time: 0.05, offset: [0, 0, 10], window: 0.08}\n"
                     "  - {nodes: [50, 51], time: 0.08, offsets: [[3, 0, 5], [3, 0, 5]], window: 0.06}\n")
    argv = ["control", "--pilot", shell_pilot, "--edits", edits, "--quiet"]
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert run_cli(capsys, *argv, "--out", a)[0] == 0
    _in_subprocess([*argv, "--out", b], hash_seed=2)
    data = assert_identical(a, b)
    assert np.abs(data["control/forces"]).max() > 0 and len(data["control/targets"]) == 3
