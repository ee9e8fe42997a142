"""heartsteer.options: schema from a dataclass, bounds, unknown keys, round trip."""

from __future__ import annotations

from dataclasses import dataclass

import jsonschema
import pytest

from heartsteer.errors import ConfigError
from heartsteer.options import check, from_mapping, is_options, json_schema, opt, sub, to_mapping


@dataclass(frozen=True)
class Inner:
    """A subsection."""

    alpha: float = opt(0.01, "A positive number.", exclusive_minimum=0)
    steps: int = opt(10, "An integer >= 1.", minimum=1)
    limit: float | None = opt(None, "A fraction, or null.", minimum=0, maximum=1, nullable=True)


@dataclass(frozen=True)
class Toy:
    """A toy section.

    More about it."""

    method: str = opt("a", "One of a, b.", choices=("a", "b"))
    enabled: bool = opt(True, "A switch.")
    levels: tuple[float, ...] = opt((0.3, 0.6), "Levels in (0, 1).", items={"exclusive_minimum": 0,
                                                                           "exclusive_maximum": 1},
                                    min_items=1, unique=True)
    direction: tuple[float, float, float] | None = opt((-1.0, -1.0, 0.0), "Three numbers, or null.", nullable=True)
    kinds: tuple[str, ...] = opt(("x",), "Kinds.", items={"choices": ("x", "y")}, min_items=1)
    inner: Inner = sub(Inner, "The inner subsection.")


def test_schema_of_a_toy_dataclass():
    s = json_schema(Toy, title="toy")
    jsonschema.Draft202012Validator.check_schema(s)
    assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema" and s["title"] == "toy"
    assert s["description"] == "A toy section." and s["additionalProperties"] is False
    p = s["properties"]
    assert p["method"] == {"enum": ["a", "b"], "default": "a", "description": "One of a, b."}
    assert p["enabled"] == {"type": "boolean", "default": True, "description": "A switch."}
    assert p["levels"] == {"type": "array", "items": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1},
                           "minItems": 1, "uniqueItems": True, "default": [0.3, 0.6],
                           "description": "Levels in (0, 1)."}
    assert p["direction"]["type"] == ["array", "null"] and p["direction"]["minItems"] == 3
    assert p["direction"]["maxItems"] == 3 and p["direction"]["default"] == [-1.0, -1.0, 0.0]
    assert p["kinds"]["items"] == {"enum": ["x", "y"]}
    inner = p["inner"]
    assert inner["type"] == "object" and inner["additionalProperties"] is False
    assert inner["description"] == "The inner subsection."
    assert inner["default"] == {"alpha": 0.01, "steps": 10, "limit": None}
    assert inner["properties"]["alpha"] == {"type": "number", "exclusiveMinimum": 0, "default": 0.01,
                                            "description": "A positive number."}
    assert inner["properties"]["limit"]["type"] == ["number", "null"]
    # the defaults satisfy the schema
    jsonschema.Draft202012Validator(s).validate(to_mapping(Toy()))
    assert is_options(Toy) and not is_options(dict)


def test_defaults_and_round_trip():
    assert from_mapping(Toy, None, "toy") == Toy() == from_mapping(Toy, {}, "toy")
    m = {"method": "b", "levels": [0.5], "direction": None, "inner": {"alpha": 2, "limit": 0.5}}
    t = from_mapping(Toy, m, "toy")
    assert t.method == "b" and t.levels == (0.5,) and t.direction is None
    assert t.inner == Inner(alpha=2, steps=10, limit=0.5)
    back = to_mapping(t)
    assert back == {"method": "b", "enabled": True, "levels": [0.5], "direction": None, "kinds": ["x"],
                    "inner": {"alpha": 2, "steps": 10, "limit": 0.5}}
    assert from_mapping(Toy, back, "toy") == t
    # numbers in arrays are floats, integral floats of integer keys ints
    t = from_mapping(Toy, {"direction": [1, 0, 0], "inner": {"steps": 3.0}}, "toy")
    assert t.direction == (1.0, 0.0, 0.0) and all(isinstance(x, float) for x in t.direction)
    assert t.inner.steps == 3 and isinstance(t.inner.steps, int)


@pytest.mark.parametrize("mapping, message", [
    ({"bogus": 1}, "config key toy.bogus: unknown key"),
    ({"inner": {"alpah": 1}}, "config key toy.inner.alpah: unknown key"),
    ({"inner": {"alpha": 0}}, "config key toy.inner.alpha: 0 is less than or equal to the minimum of 0"),
    ({"inner": {"steps": 0}}, "config key toy.inner.steps: 0 is less than the minimum of 1"),
    ({"inner": {"limit": 1.5}}, "config key toy.inner.limit: 1.5 is greater than the maximum of 1"),
    ({"inner": {"steps": 2.5}}, "config key toy.inner.steps: 2.5 is not of type 'integer'"),
    ({"inner": {"alpha": "quick"}}, "config key toy.inner.alpha: 'quick' is not of type 'number'"),
    ({"inner": {"alpha": None}}, "config key toy.inner.alpha: None is not of type 'number'"),
    ({"inner": {"limit": "x"}}, "config key toy.inner.limit: 'x' is not of type 'number', 'null'"),
    ({"inner": {"alpha": True}}, "config key toy.inner.alpha: True is not of type 'number'"),
    ({"inner": {"alpha": float("nan")}}, "config key toy.inner.alpha: nan is not a finite number"),
    ({"inner": 7}, "config key toy.inner: 7 is not of type 'object'"),
    ({"method": "c"}, "config key toy.method: 'c' is not one of ['a', 'b']"),
    ({"enabled": 1}, "config key toy.enabled: 1 is not of type 'boolean'"),
    ({"levels": [0.5, 1.0]}, "config key toy.levels.1: 1.0 is greater than or equal to the maximum of 1"),
    ({"levels": []}, "config key toy.levels: [] should be non-empty"),
    ({"levels": [0.5, 0.5]}, "config key toy.levels: [0.5, 0.5] has non-unique elements"),
    ({"direction": [1, 2]}, "config key toy.direction: [1, 2] is too short"),
    ({"kinds": ["z"]}, "config key toy.kinds.0: 'z' is not one of ['x', 'y']"),
    ({"a b": 1}, "config key toy.'a b': unknown key"),
])
def test_bad_values_name_the_full_key(mapping, message):
    with pytest.raises(ConfigError) as err:
        from_mapping(Toy, mapping, "toy")
    assert str(err.value) == message


@pytest.mark.parametrize("mapping", [
    {"inner": {"alpha": 0}}, {"inner": {"steps": 0}}, {"inner": {"limit": 1.5}}, {"inner": {"steps": 2.5}},
    {"inner": {"alpha": "quick"}}, {"inner": {"limit": "x"}}, {"method": "c"}, {"enabled": 1},
    {"levels": [0.5, 1.0]}, {"levels": []}, {"levels": [0.5, 0.5]}, {"direction": [1, 2]}, {"kinds": ["z"]},
    {"inner": 7},
])
def test_messages_are_jsonschemas_for_the_generated_schema(mapping):
    err = next(jsonschema.Draft202012Validator(json_schema(Toy)).iter_errors(mapping))
    key = ".".join(["toy", *(str(p) for p in err.absolute_path)])
    with pytest.raises(ConfigError) as mine:
        from_mapping(Toy, mapping, "toy")
    assert str(mine.value) == f"config key {key}: {err.message}"


def test_a_mapping_is_expected():
    with pytest.raises(ConfigError, match="config key toy: a mapping is expected, got list"):
        from_mapping(Toy, [1], "toy")


def test_check_refuses_a_bad_object_built_directly():
    check(Toy(), "toy")
    with pytest.raises(ConfigError, match=r"config key toy\.inner\.steps: 0 is less than the minimum of 1"):
        check(Toy(inner=Inner(steps=0)), "toy")


def test_a_field_without_opt_is_refused():
    @dataclass(frozen=True)
    class Bad:
        x: int = 1

    with pytest.raises(TypeError, match="opt or sub"):
        json_schema(Bad)
