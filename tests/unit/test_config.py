"""The stages' config schemas, and the scene files against the built-in scene defaults."""

from __future__ import annotations

from pathlib import Path

import jsonschema
import pytest

from heartsteer.config import SCHEMA, defaults, load_config, read_yaml
from heartsteer.control.options import CONTROL_SCHEMA, control_options
from heartsteer.imaging.segment import SEGMENT_SCHEMA
from heartsteer.registration import REGISTER_SCHEMA
from heartsteer.report.options import REPORT_SCHEMA

SCENES_DIR = Path(__file__).resolve().parents[2] / "configs" / "scenes"
STAGE_SCHEMAS = {"control": CONTROL_SCHEMA, "register": REGISTER_SCHEMA, "segment": SEGMENT_SCHEMA,
                 "report": REPORT_SCHEMA}


def _leaves(mapping: dict, path: tuple = ()):
    for key, value in mapping.items():
        if isinstance(value, dict):
            yield from _leaves(value, (*path, key))
        else:
            yield (*path, key), value


@pytest.mark.parametrize("scene", ["thin_shell", "skirt", "heart"])
def test_the_scene_file_agrees_with_the_built_in_defaults(scene):
    """configs/scenes/<scene>.yaml shows the defaults: every key it sets has the default's value."""
    data = read_yaml(SCENES_DIR / f"{scene}.yaml")  # as the stages read it (2.0e4 is a number)
    built_in = defaults(scene)
    checked = 0
    for path, value in _leaves(data):
        expected = built_in
        for p in path:
            assert isinstance(expected, dict) and p in expected, f"{scene}.yaml sets {'.'.join(path)}, not a default"
            expected = expected[p]
        assert value == expected, f"{scene}.yaml: {'.'.join(path)} is {value!r}, the default {expected!r}"
        checked += 1
    assert checked >= 8
    assert load_config(SCENES_DIR / f"{scene}.yaml") == load_config(scene=scene)


@pytest.mark.parametrize("path", sorted(p.name for p in SCENES_DIR.glob("*.yaml") if ".edits." not in p.name))
def test_every_scene_file_loads(path):
    data = read_yaml(SCENES_DIR / path)
    config = load_config(SCENES_DIR / path)
    assert config["scene"] == data["scene"]
    control_options(data.get("control"))


@pytest.mark.parametrize("name", ["scene", *STAGE_SCHEMAS])
def test_schemas_are_valid_and_describe_every_key(name):
    schema = SCHEMA if name == "scene" else STAGE_SCHEMAS[name]
    jsonschema.Draft202012Validator.check_schema(schema)

    def walk(s, path):
        for key, sub in s["properties"].items():
            assert sub.get("description"), f"{name}: {'.'.join((*path, key))} has no description"
            if sub.get("type") == "object" and "properties" in sub:
                walk(sub, (*path, key))

    walk(schema, ())


@pytest.mark.parametrize("name", STAGE_SCHEMAS)
def test_stage_schema_defaults_are_valid(name):
    schema = STAGE_SCHEMAS[name]
    default = {k: v["default"] for k, v in schema["properties"].items()}
    jsonschema.Draft202012Validator(schema).validate(default)


@pytest.mark.parametrize("scene", ["thin_shell", "skirt", "heart", "mesh"])
def test_each_scene_default_is_valid_and_is_the_schema_default_for_the_heart(scene):
    """The per-scene defaults the option classes hold pass the schema generated from the same classes; the
    schema shows the heart scene's (the default scene) and no default for a key the heart scene has not."""
    config = defaults(scene)
    jsonschema.Draft202012Validator(SCHEMA).validate(config)
    heart = defaults("heart")

    def walk(schema, values, path):
        for key, sub in schema["properties"].items():
            if key in values:
                assert sub["default"] == values[key], ".".join((*path, key))
            else:
                assert "default" not in sub, f"{'.'.join((*path, key))} shows a default the heart has not"
            if "properties" in sub:
                walk(sub, values.get(key, {}), (*path, key))

    walk(SCHEMA, heart, ())
    assert heart["scene"] == "heart" and SCHEMA["properties"]["scene"]["default"] == "heart"


def test_a_scene_keeps_out_the_keys_it_has_no_default_for():
    assert set(defaults("heart")["mesh"]) == {"resolution", "layers"}
    assert set(defaults("thin_shell")) == {"scene", "simulation", "solver", "mesh", "material"}
    assert defaults("skirt")["simulation"]["drag"] == 0.5 and defaults("thin_shell")["simulation"]["drag"] == 0.0
    assert defaults("heart")["solver"]["position_tol"] > 0 == defaults("mesh")["solver"]["position_tol"]
