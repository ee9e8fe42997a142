"""Edits YAML and image-targets HDF5: round trips and malformed files."""

from __future__ import annotations

import numpy as np
import pytest

from heartsteer.errors import InputError
from heartsteer.io import edits as edits_io

EDITS = [
    {"node": 210, "time": 0.2, "target": [12.0, 3.5, -40.0], "window": 0.15, "radius": 0.5},
    {"nodes": [5, 6, 7], "time": 0.3, "targets": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]},
    {"nearest_to": [1.0, 2.0, 3.0], "nearest_in": "rest", "time": 0.1, "offset": [0.0, 0.0, 1.0],
     "weight": 2.0, "normal": [0.0, 0.0, 1.0]},
]


def test_edits_round_trip(tmp_path):
    path = edits_io.write(tmp_path / "e.yaml", EDITS)
    assert edits_io.read(path) == EDITS


def test_a_plain_list_and_an_edits_key_are_both_read(tmp_path):
    p = tmp_path / "list.yaml"
    p.write_text("- node: 3\n  time: 0.1\n  offset: [0, 0, 1]\n")
    assert edits_io.read(p) == [{"node": 3, "time": 0.1, "offset": [0, 0, 1]}]


@pytest.mark.parametrize("text,needle", [
    ("edits:\n  - node: 3\n    time: 0.1\n", "give exactly one of target"),
    ("edits:\n  - node: 3\n    nodes: [4]\n    time: 0.1\n    offset: [0, 0, 1]\n", "exactly one of node"),
    ("edits:\n  - node: 3\n    time: 0.1\n    target: [0, .nan, 1]\n", "non-finite"),
    ("edits:\n  - node: 3\n    time: .inf\n    target: [0, 0, 1]\n", "time must be"),
    ("edits:\n  - node: 3.5\n    time: 0.1\n    target: [0, 0, 1]\n", "integer"),
    ("edits:\n  - node: 3\n    time: 0.1\n    target: [0, 0]\n", "[x, y, z]"),
    ("edits:\n  - node: 3\n    time: 0.1\n    target: [0, 0, 1]\n    weight: -1\n", "weight"),
    ("edits:\n  - node: 3\n    time: 0.1\n    target: [0, 0, 1]\n    window: 0\n", "window"),
    ("edits:\n  - node: 3\n    time: 0.1\n    target: [0, 0, 1]\n    normal: [0, 0, 0]\n", "normal"),
    ("a: [\n", "not valid YAML"),
    ("", "no edits"),
])
def test_malformed_edits_are_named(tmp_path, text, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(InputError, match=None) as exc:
        edits_io.read(p)
    assert needle in str(exc.value) and "bad.yaml" in str(exc.value)


def test_image_targets_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    cols = {"node": np.array([3, 8, 8]), "time": np.array([0.1, 0.1, 0.2]), "target": rng.normal(size=(3, 3)),
            "frame": np.array([1, 1, 2]), "slice": np.array([0, 2, 0]), "weight": np.array([1.0, 0.5, 1.0]),
            "normal": np.tile([0.0, 0.0, 1.0], (3, 1)), "radius": np.array([0.5, 1.0, 0.5])}
    path = edits_io.write_target_table(tmp_path / "t.h5", **cols)
    back = edits_io.read_target_table(path)
    assert set(back) == set(cols)
    for key, value in cols.items():
        np.testing.assert_array_equal(back[key], value)
    minimal = edits_io.read_target_table(edits_io.write_target_table(tmp_path / "m.h5", node=[1], time=[0.0],
                                                           target=[[0.0, 0.0, 0.0]]))
    assert minimal["weight"][0] == 1.0 and np.all(minimal["normal"] == 0) and "radius" not in minimal


def test_incomplete_targets_file_is_refused(tmp_path):
    import h5py

    with h5py.File(tmp_path / "t.h5", "w") as f:
        f.create_group("targets").create_dataset("node", data=[1])
    with pytest.raises(InputError, match="incomplete"):
        edits_io.read_target_table(tmp_path / "t.h5")


def test_edits_read_exponent_floats_like_configs(tmp_path):
    """``2.0e1``-style numbers are floats in edits, as in configs (PyYAML alone reads strings)."""
    from heartsteer.io import edits as edits_io

    path = tmp_path / "e.yaml"
    path.write_text("- node: 3\n  time: 1e-1\n  offset: [0, 0, 2.0e1]\n")
    (edit,) = edits_io.read(path)
    assert edit["time"] == 0.1 and edit["offset"] == [0, 0, 20.0]
