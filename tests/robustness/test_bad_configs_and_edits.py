"""Config errors of every stage, bad edits, command-line values and a diverging run.

Config errors name the key (``config key simulation.dt: ...``); edit errors name
the edit and the field; every refusal is one line with exit status 2 and leaves
no output (:func:`conftest.assert_refused`).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from heartsteer.io import hdf5

from .conftest import assert_refused, run_cli

# ----------------------------------------------------------------------------- simulate

SIMULATE_CONFIGS = {
    "wrong_type": ("simulation: {dt: fast}\n", ["config key simulation.dt", "'fast'"]),
    "unknown_key": ("simulation: {dtt: 0.001}\n", ["config key simulation", "'dtt'"]),
    "unknown_top_key": ("simulaton: {dt: 0.001}\n", ["config key simulaton", "unknown key"]),
    "out_of_range": ("simulation: {dt: -1.0}\n", ["config key simulation.dt", "-1"]),
    "zero_duration": ("simulation: {duration: 0}\n", ["config key simulation.duration"]),
    "bad_integrator": ("simulation: {integrator: rk4}\n", ["config key simulation.integrator", "'rk4'"]),
    "gravity_two_numbers": ("simulation: {gravity: [0, -9810]}\n", ["config key simulation.gravity"]),
    "nan_stiffness": ("material: {stiffness: {structural: .nan}}\n", ["config key material.stiffness.structural"]),
    "negative_density": ("material: {density: -1.0e-3}\n", ["config key material.density"]),
    "mesh_nx_float": ("mesh: {nx: 2.5}\n", ["config key mesh.nx", "2.5"]),
    "not_a_mapping": ("- just\n- a list\n", ["config must be a mapping"]),
    "invalid_yaml": ("simulation: {dt: [0.001\n", ["not valid YAML"]),
    "other_scene": ("scene: skirt\n", ["config key scene", "'skirt'"]),
    "section_not_mapping": ("solver: 3\n", ["config key solver"]),
}


@pytest.mark.parametrize("name", SIMULATE_CONFIGS)
def test_bad_simulate_config_is_refused(name, tmp_path, capsys):
    text, needles = SIMULATE_CONFIGS[name]
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    out = tmp_path / "run.h5"
    line = assert_refused(run_cli(capsys, "simulate", "--scene", "thin_shell", "--config", cfg, "--quiet",
                                  "--out", out), needles, out)
    if name in ("not_a_mapping", "invalid_yaml"):
        assert str(cfg) in line


@pytest.mark.parametrize("flag,value", [("--dt", "0"), ("--dt", "-0.001"), ("--dt", "nan"),
                                        ("--duration", "inf"), ("--output-dt", "-1")])
def test_bad_simulate_numbers_are_refused(flag, value, tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--scene", "thin_shell", flag, value, "--quiet", "--out", out),
                   [flag, value], out)


def test_missing_config_file_is_refused(tmp_path, capsys):
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--scene", "thin_shell", "--config", tmp_path / "nope.yaml",
                           "--quiet", "--out", out), "nope.yaml", out)


def test_a_failed_run_keeps_the_previous_output(tmp_path, capsys, tiny_shell_config):
    out = tmp_path / "run.h5"
    assert run_cli(capsys, "simulate", "--scene", "thin_shell", "--config", tiny_shell_config,
                   "--duration", "0.01", "--quiet", "--out", out)[0] == 0
    from .conftest import snapshot

    before = snapshot(out)
    assert_refused(run_cli(capsys, "simulate", "--scene", "thin_shell", "--config", tiny_shell_config,
                           "--dt", "-1", "--quiet", "--out", out), "--dt", out, before)


# ----------------------------------------------------------------------------- divergence


def test_a_heart_step_too_large_for_the_integrator_stops_with_step_time_and_node(
        tmp_path, capsys, small_heart_config):
    out = tmp_path / "heart.h5"
    line = assert_refused(
        run_cli(capsys, "simulate", "--scene", "heart", "--config", small_heart_config, "--integrator",
                "symplectic_euler", "--dt", "0.01", "--duration", "0.2", "--quiet", "--out", out),
        ["simulation diverged", "at step", "t = ", "node"], out)
    import re

    m = re.search(r"at step (\d+), t = ([0-9.e+-]+) s, node (\d+)", line)
    assert m, line
    step, t, node = int(m[1]), float(m[2]), int(m[3])
    assert 0 <= step < 20 and t == pytest.approx(0.01 * step, abs=1e-9) and node >= 0


def test_a_tiny_speed_limit_is_a_divergence_of_the_thin_shell(tmp_path, capsys, tiny_shell_config):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(tiny_shell_config.read_text() + "solver: {speed_limit: 1.0}\n")
    out = tmp_path / "run.h5"
    assert_refused(run_cli(capsys, "simulate", "--scene", "thin_shell", "--config", cfg, "--quiet",
                           "--out", out), ["simulation diverged", "speed"], out)


# ----------------------------------------------------------------------------- control


def _edits(tmp_path, edits, name="e.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"edits": edits}).replace("'.nan'", ".nan").replace("'.inf'", ".inf"))
    return path


GOOD_EDIT = {"node": 210, "time": 0.05, "offset": [0.0, 0.0, 5.0], "window": 0.1}

BAD_EDITS = {
    "unknown_node": ({**GOOD_EDIT, "node": 400}, ["unknown node id 400"]),
    "negative_node": ({**GOOD_EDIT, "node": -1}, ["node", "-1"]),
    "node_not_integer": ({**GOOD_EDIT, "node": "top"}, ["node must be an integer", "'top'"]),
    "nan_target": ({"node": 210, "time": 0.05, "target": [0.0, ".nan", 1.0]}, ["target", "non-finite"]),
    "inf_offset": ({**GOOD_EDIT, "offset": [".inf", 0, 0]}, ["offset", "non-finite"]),
    "window_after_pilot": ({**GOOD_EDIT, "time": 0.15, "window": 0.2}, ["outside the pilot's time span"]),
    "start_before_pilot": ({**GOOD_EDIT, "time": -0.5}, ["time"]),
    "negative_weight": ({**GOOD_EDIT, "weight": -2.0}, ["weight must be", "-2"]),
    "zero_window": ({**GOOD_EDIT, "window": 0.0}, ["window must be"]),
    "negative_radius": ({**GOOD_EDIT, "radius": -0.5}, ["radius must be"]),
    "unknown_field": ({**GOOD_EDIT, "colour": "red"}, ["unknown key 'colour'"]),
    "targets_count": ({"nodes": [1, 2, 3], "time": 0.05, "targets": [[0, 0, 0], [1, 1, 1]]}, ["targets"]),
    "fixed_node_target": ({"nearest_to": [0.0, 0.0], "time": 0.05, "offset": [0, 0, 1]}, ["nearest_to"]),
}


@pytest.mark.parametrize("name", BAD_EDITS)
def test_bad_edits_are_refused(name, tmp_path, capsys, shell_pilot):
    edit, needles = BAD_EDITS[name]
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", shell_pilot, "--edits", _edits(tmp_path, [edit]),
                           "--quiet", "--out", out), needles, out)


@pytest.mark.parametrize("text,needles", [
    ("", ["no edits"]),
    ("edits: [\n", ["not valid YAML"]),
    ("edits: 5\n", ["expected a list of edits"]),
    ("- 3\n", ["expected a mapping"]),
])
def test_bad_edits_files_are_refused(text, needles, tmp_path, capsys, shell_pilot):
    path = tmp_path / "e.yaml"
    path.write_text(text)
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", shell_pilot, "--edits", path, "--quiet", "--out", out),
                   needles, out)


CONTROL_CONFIGS = {
    "wrong_type": ("control: {window: {alpha: quick}}\n", ["config key control.window.alpha", "'quick'"]),
    "nan_value": ("control: {beta: .nan}\n", ["config key control.beta", "nan"]),
    "unknown_key": ("control: {speling: 1}\n", ["speling"]),
    "out_of_range": ("control: {beta: -1}\n", ["config key control.beta", "-1"]),
    "not_a_mapping": ("control: 7\n", ["config key control"]),
    "simulation_override": ("simulation: {dt: 0}\n", ["config key simulation.dt"]),
    "unknown_top_key": ("contrl: {beta: 1}\n", ["config key contrl", "unknown key"]),
}


@pytest.mark.parametrize("name", CONTROL_CONFIGS)
def test_bad_control_config_is_refused(name, tmp_path, capsys, shell_pilot):
    text, needles = CONTROL_CONFIGS[name]
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    out = tmp_path / "c.h5"
    assert_refused(run_cli(capsys, "control", "--pilot", shell_pilot, "--edits", _edits(tmp_path, [GOOD_EDIT]),
                           "--config", cfg, "--quiet", "--out", out), needles, out)


def test_an_unreachable_target_is_reported_not_an_error(tmp_path, capsys, shell_pilot):
    """A 2 m drag in 30 ms with a capped force: exit 0, reached = false and the best error in /control/targets."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text("control: {max_force: 1.0}\n")
    edits = _edits(tmp_path, [{"node": 210, "time": 0.05, "offset": [0.0, 0.0, 2000.0], "window": 0.03},
                              {"node": 100, "time": 0.05, "offset": [0.0, 0.0, 0.2], "window": 0.1}])
    out = tmp_path / "c.h5"
    code, stdout, err = run_cli(capsys, "control", "--pilot", shell_pilot, "--edits", edits, "--config", cfg,
                                "--quiet", "--out", out)
    assert code == 0, err
    t = hdf5.read(out).targets
    assert list(t["node"]) == [210, 100]
    assert not t["reached"][0] and t["error_mm"][0] > 1000.0
    assert np.isfinite(t["error_mm"]).all()
    assert "targets reached" in stdout


# ----------------------------------------------------------------------------- register

REGISTER_CONFIGS = {
    "wrong_type": ("register: {band: wide}\n", ["config key register.band", "'wide'"]),
    "unknown_key": ("register: {bnad: 0.4}\n", ["config key register.bnad", "unknown key"]),
    "out_of_range": ("register: {band: -1}\n", ["config key register.band", "-1"]),
    "not_a_mapping": ("register: [1, 2]\n", ["register must be a mapping"]),
    "heart_key": ("heartbeat: {period: -0.8}\n", ["config key heartbeat.period"]),
    "nan_value": ("register: {band: .nan}\n", ["config key register.band", "nan"]),
}


@pytest.mark.parametrize("name", REGISTER_CONFIGS)
def test_bad_register_config_is_refused(name, tmp_path, capsys, segmented):
    text, needles = REGISTER_CONFIGS[name]
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    out = tmp_path / "reg"
    assert_refused(run_cli(capsys, "register", "--contours", segmented / "guidepoints", "--config", cfg,
                           "--quiet", "--out", out), needles, out)


# ----------------------------------------------------------------------------- segment

SEGMENT_CONFIGS = {
    "wrong_type": ("segment: {roi_mm: big}\n", ["roi_mm", "'big'"]),
    "unknown_key": ("segment: {roi_nm: 70}\n", ["roi_nm"]),
    "out_of_range": ("segment: {blood_level: 2.0}\n", ["blood_level", "2.0"]),
    "vector_of_words": ("segment: {rv_direction_lps: left}\n", ["rv_direction_lps", "'left'"]),
    "vector_of_numbers": ("segment: {rv_direction_lps: 5}\n", ["rv_direction_lps", "5"]),
    "bool_as_word": ("segment: {periodic: sometimes}\n", ["periodic", "'sometimes'"]),
    "not_a_mapping": ("segment: [1, 2]\n", ["segment must be a mapping"]),
    "bad_method": ("segment: {method: magic}\n", ["method", "'magic'"]),
    "invalid_yaml": ("segment: {roi_mm: [\n", ["not valid YAML"]),
}


@pytest.mark.parametrize("name", SEGMENT_CONFIGS)
def test_bad_segment_config_is_refused(name, tmp_path, capsys, phantom_patient):
    text, needles = SEGMENT_CONFIGS[name]
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    out = tmp_path / "seg"
    assert_refused(run_cli(capsys, "segment", "--input", phantom_patient / "png", "--format", "png",
                           "--config", cfg, "--patient-id", "rb01", "--quiet", "--out", out), needles, out)


def test_segment_reads_exponents_like_the_other_stages(tmp_path, capsys, phantom_patient):
    """``2e1`` is a number in every heartsteer YAML (PyYAML alone reads it as a string)."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text("segment: {max_wall_mm: 2e1}\n")
    out = tmp_path / "seg"
    code, _, err = run_cli(capsys, "segment", "--input", phantom_patient / "png", "--format", "png", "--config",
                           cfg, "--patient-id", "rb01", "--quiet", "--no-overlays", "--out", out)
    assert code == 0, err
    import json

    assert json.loads((out / "segment.json").read_text())["options"]["max_wall_mm"] == 20.0


# ----------------------------------------------------------------------------- one loader for every stage

def _stage_argv(stage, tmp_path, phantom_patient, segmented, cfg):
    """argv of ``stage`` reading ``cfg``, and the output it must not leave."""
    if stage == "segment":
        out = tmp_path / "seg"
        return ["segment", "--input", phantom_patient / "png", "--format", "png", "--config", cfg,
                "--patient-id", "rb01", "--quiet", "--out", out], out
    if stage == "register":
        out = tmp_path / "reg"
        return ["register", "--contours", segmented / "guidepoints", "--config", cfg, "--quiet", "--out", out], out
    out = tmp_path / "report.html"
    results = tmp_path / "results"
    results.mkdir(exist_ok=True)
    return ["report", "--results", results, "--config", cfg, "--quiet", "--out", out], out


@pytest.mark.parametrize("stage", ["segment", "register", "report"])
@pytest.mark.parametrize("text,needles", [
    ("report: {n_nodse: 4}\n", ["config key report.n_nodse", "unknown key"]),
    ("control: {seek_angle: {max_deg: 270}}\n", ["config key control.seek_angle.max_deg", "270"]),
    ("segment: {roi_nm: 70}\n", ["config key segment.roi_nm", "unknown"]),
    ("register: {band: wide}\n", ["config key register.band", "'wide'"]),
    ("studdy: {}\n", ["config key studdy", "unknown key"]),
])
def test_every_stage_refuses_a_typo_in_any_section_before_it_runs(stage, text, needles, tmp_path, capsys,
                                                                   phantom_patient, segmented):
    """One loader reads the --config file for every stage and checks every section: a stage
    meets another stage's typo at once, with the message that stage would give."""
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    argv, out = _stage_argv(stage, tmp_path, phantom_patient, segmented, cfg)
    assert_refused(run_cli(capsys, *argv), needles, out)


def test_report_reads_exponents_like_the_other_stages(tmp_path):
    """The report stage reads its section with the same loader (it used PyYAML alone: ``1e3`` a string)."""
    from heartsteer.cli._config_file import read_stage_config, section
    from heartsteer.report.options import report_options

    cfg = tmp_path / "c.yaml"
    cfg.write_text("report: {overlay_width: 1e3}\n")
    assert report_options(section(read_stage_config(cfg), "report")).overlay_width == 1000
