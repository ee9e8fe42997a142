"""`heartsteer config`, the workflow's thin command that writes a run's stage config file:
merges --base and --set in order, checks every section as its stage would, exits 2 naming
the bad key, and writes all or nothing."""

from __future__ import annotations

import json

import pytest
import yaml

from heartsteer.cli.main import main


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_merges_base_and_overrides_in_order(tmp_path, capsys):
    base = tmp_path / "base.yaml"
    base.write_text("control:\n  gamma_relative: 0.05\n  seek_angle: {max_deg: 120.0}\nregister: {band: 0.4}\n")
    out = tmp_path / "run" / "config.yaml"
    code, err = _run(capsys, "config", "--base", base,
                     "--set", json.dumps({"control": {"gamma_relative": 0.01}, "segment": {}}),
                     "--set", json.dumps({"control": {"spread": {"radius": 3.0}}, "simulation": {"dt": 5e-4}}),
                     "--out", out)
    assert code == 0, err
    written = yaml.safe_load(out.read_text())
    assert written == {"control": {"gamma_relative": 0.01, "seek_angle": {"max_deg": 120.0},
                                   "spread": {"radius": 3.0}},
                       "register": {"band": 0.4}, "simulation": {"dt": 5e-4}}
    # the stages read it back as written (5e-4 stays a float, not a string)
    from heartsteer.config import load_config
    from heartsteer.control import control_options

    assert load_config(out, scene="heart")["simulation"]["dt"] == 5e-4
    options = control_options(written["control"])
    assert (options.gamma_relative, options.seek_angle.max_deg, options.spread.radius) == (0.01, 120.0, 3.0)


def test_no_settings_write_an_empty_config(tmp_path, capsys):
    out = tmp_path / "config.yaml"
    code, err = _run(capsys, "config", "--set", "{}", "--out", out)
    assert code == 0, err
    assert yaml.safe_load(out.read_text()) == {}


@pytest.mark.parametrize("settings, needle", [
    ({"control": {"gama": 1}}, "config key control"),
    ({"control": {"seek_angle": {"max_deg": 270}}}, "control.seek_angle.max_deg"),
    ({"register": {"band": -1}}, "register.band"),
    ({"segment": {"method": "magic"}}, "segment.method"),
    ({"segment": {"no_such_option": 1}}, "no_such_option"),
    ({"simulation": {"dt": -1}}, "simulation.dt"),
    ({"scene": "heart"}, "scene"),
    ({"setings": {}}, "setings"),
])
def test_bad_settings_exit_2_naming_the_key(tmp_path, capsys, settings, needle):
    out = tmp_path / "config.yaml"
    code, err = _run(capsys, "config", "--set", json.dumps(settings), "--out", out)
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bad_json_exits_2(tmp_path, capsys):
    code, err = _run(capsys, "config", "--set", "{control: 1", "--out", tmp_path / "c.yaml")
    assert code == 2 and "--set #1" in err
