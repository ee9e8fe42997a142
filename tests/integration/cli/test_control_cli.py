"""``heartsteer control`` and ``heartsteer edit`` as a user runs them, good input and bad."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.dynamics import Control, simulate
from heartsteer.io import edits as edits_io
from heartsteer.io import hdf5
from heartsteer.scenes import build_scene

SCENES = Path(__file__).resolve().parents[3] / "configs" / "scenes"


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def pilot_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("pilot") / "pilot.h5"
    assert main(["simulate", "--scene", "thin_shell", "--duration", "0.2", "--dt", "0.001",
                 "--output-dt", "0.01", "--quiet", "--out", str(out)]) == 0
    return out


def test_control_writes_the_controlled_trajectory(tmp_path, capsys, pilot_file):
    edits = tmp_path / "e.yaml"
    edits_io.write(edits, [{"node": 210, "time": 0.05, "offset": [0.0, 0.0, 10.0], "window": 0.1}])
    out = tmp_path / "c.h5"
    code, err = _run(capsys, "control", "--pilot", pilot_file, "--edits", edits, "--quiet", "--out", out)
    assert code == 0, err
    traj = hdf5.read(out)
    t = traj.targets
    assert len(t) == 1 and t["node"][0] == 210 and t["reached"][0] and t["error_mm"][0] <= 0.5
    assert t["time"][0] == pytest.approx(0.15)
    # Every controlled step is stored (dense over the window), plus the pilot's samples.
    steps = traj.extra["steps"]
    assert set(range(51, 151)) <= set(steps.tolist()) and 200 in steps and 10 in steps
    assert traj.control_forces.shape == traj.positions.shape
    assert np.abs(traj.control_forces[steps > 150]).max() == 0.0
    # Replay: the pilot's model with the stored forces as external forces.
    model = build_scene(traj.config).model
    forces = np.zeros((200, model.n_nodes, 3))
    forces[steps[1:] - 1] = traj.control_forces[1:]
    replay = simulate(model, dt=0.001, duration=0.2,
                      control=lambda k, st: Control(forces[k]) if forces[k].any() else None)
    assert np.abs(replay.positions[steps] - traj.positions).max() <= 1e-3
    assert traj.config["control"]["radius"] == 0.5


def test_control_reads_image_targets(tmp_path, capsys, pilot_file):
    pilot = hdf5.read(pilot_file)
    q = pilot.positions[10, [100, 300]]
    tfile = edits_io.write_target_table(tmp_path / "targets.h5", node=[100, 300], time=[0.1, 0.1],
                                   target=q + [[1.0, 0.5, 7.0], [-1.0, 0.0, -3.0]],
                                   normal=[[0, 0, 1.0], [0, 0, 1.0]], frame=[3, 3], slice=[0, 1])
    out = tmp_path / "c.h5"
    code, err = _run(capsys, "control", "--pilot", pilot_file, "--targets", tfile, "--quiet", "--out", out)
    assert code == 0, err
    t = hdf5.read(out).targets
    assert list(t["frame"]) == [3, 3] and list(t["slice"]) == [0, 1]
    assert t["reached"].all()          # the out-of-plane offsets (7, -3 mm) do not count


def test_edit_runs_pilot_and_controlled_for_a_scene_file(tmp_path, capsys):
    out, pilot = tmp_path / "fig3.h5", tmp_path / "fig3_pilot.h5"
    code, err = _run(capsys, "edit", "--scene", SCENES / "fig3_drag.yaml", "--edits",
                     SCENES / "fig3_drag.edits.yaml", "--quiet", "--out", out, "--pilot-out", pilot)
    assert code == 0, err
    t = hdf5.read(out).targets
    assert t["reached"].all() and len(t) == 2
    assert hdf5.read(pilot).positions.shape[0] == 41     # the pilot at its output_dt


def test_edit_without_edits_names_the_file_beside_the_scene_before_the_pilot_runs(tmp_path, capsys):
    out, pilot = tmp_path / "fig3.h5", tmp_path / "fig3_pilot.h5"
    code, err = _run(capsys, "edit", "--scene", SCENES / "fig3_drag.yaml", "--quiet", "--out", out,
                     "--pilot-out", pilot)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no edits" in err and str(SCENES / "fig3_drag.edits.yaml") in err
    assert not pilot.exists() and not out.exists()      # it stopped before simulating anything
    code, err = _run(capsys, "edit", "--scene", "thin_shell", "--quiet", "--out", out)
    assert code == 2 and "no edits: give --edits FILE," in err and "beside" not in err


@pytest.mark.parametrize("edit,needle", [
    ({"node": 5000, "time": 0.05, "offset": [0, 0, 1]}, "unknown node id 5000"),
    ({"node": 10, "time": 0.05, "target": [0, ".nan", 1]}, "non-finite"),
    ({"node": 10, "time": 0.15, "offset": [0, 0, 1], "window": 0.2}, "outside the pilot's time span"),
    ({"node": 10, "time": 0.05, "offset": [0, 0, 1], "weight": -2}, "weight must be"),
    ({"node": 10, "offset": [0, 0, 1]}, "time must be"),
    ({"node": 10, "time": 0.05}, "give exactly one of target"),
    ({"node": 10, "time": 0.05, "offset": [0, 0, 1], "colour": 1}, "unknown key 'colour'"),
])
def test_bad_edits_exit_2_with_the_reason(tmp_path, capsys, pilot_file, edit, needle):
    import yaml

    text = yaml.safe_dump({"edits": [edit]}).replace("'.nan'", ".nan")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "c.h5"
    code, err = _run(capsys, "control", "--pilot", pilot_file, "--edits", path, "--quiet", "--out", out)
    assert code == 2, err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("yaml_text,needle", [
    ("control:\n  beta: -1\n", "config key control.beta"),
    ("control:\n  seek_angle:\n    candidates: 0\n", "config key control.seek_angle.candidates"),
    ("control:\n  speling: 1\n", "speling"),
])
def test_bad_control_config_exits_2(tmp_path, capsys, pilot_file, yaml_text, needle):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml_text)
    edits = tmp_path / "e.yaml"
    edits_io.write(edits, [{"node": 210, "time": 0.05, "offset": [0.0, 0.0, 1.0]}])
    code, err = _run(capsys, "control", "--pilot", pilot_file, "--edits", edits, "--config", cfg,
                     "--quiet", "--out", tmp_path / "c.h5")
    assert code == 2 and needle in err, err


def test_missing_files_exit_2(tmp_path, capsys, pilot_file):
    code, err = _run(capsys, "control", "--pilot", tmp_path / "nope.h5", "--edits", tmp_path / "e.yaml",
                     "--quiet", "--out", tmp_path / "c.h5")
    assert code == 2 and "no such trajectory file" in err
    code, err = _run(capsys, "control", "--pilot", pilot_file, "--targets", tmp_path / "t.h5",
                     "--quiet", "--out", tmp_path / "c.h5")
    assert code == 2 and "no such targets file" in err
