"""One mechanism for every stage's options: dataclasses that mirror the YAML sections.

An options class is a frozen dataclass whose fields are made by :func:`opt` (a value:
its default, a description and its bounds, choices and nullability) or :func:`sub` (a
subsection: another options class, one YAML mapping level down). From the class come

* :func:`json_schema`: its JSON-Schema (draft 2020-12), every key with its description
  and default, unknown keys refused (``additionalProperties: false``);
* :func:`from_mapping`: the options from a nested mapping as read from YAML, defaults
  filled in. Unknown keys, values of the wrong type, out of bounds or not finite raise
  :class:`~heartsteer.errors.ConfigError` naming the full dotted key, e.g.
  ``config key control.seek_angle.max_deg: 270 is greater than the maximum of 180`` or
  ``config key register.bnad: unknown key`` (the messages are jsonschema's);
* :func:`to_mapping`: the nested dict back (tuples as lists), which :func:`from_mapping`
  reads to an equal object;
* :func:`check`: the same checks on an object built directly (for ``__post_init__``).

Example::

    @dataclass(frozen=True)
    class Window:
        alpha: float = opt(0.01, "s per mm of drag.", exclusive_minimum=0)
        min_steps: int = opt(10, "Shortest window, steps.", minimum=1)

    @dataclass(frozen=True)
    class Control:
        radius: float | None = opt(0.5, "r_D, mm.", exclusive_minimum=0, nullable=True)
        window: Window = sub(Window, "Window of each target.")

    from_mapping(Control, {"window": {"alpha": 0.02}}, path="control")

The JSON type of a field comes from its annotation: ``bool`` boolean, ``int`` integer,
``float`` number, ``str`` string (``choices``: an enum), ``tuple[X, ...]`` an array of X
(``tuple[X, X, X]``: of exactly three), ``X | None`` also null, an options class an
object. The checks are jsonschema's, on the generated schema (:func:`validate_mapping`, which
the scene config's :func:`heartsteer.config.validate` uses too).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from functools import cache
from typing import Any

import jsonschema

from heartsteer.errors import ConfigError

__all__ = ["SCHEMA_DIALECT", "check", "field_extra", "from_mapping", "is_options", "json_schema", "opt",
           "option_fields", "refuse_non_finite", "shown_key", "sub", "to_mapping", "validate_mapping"]

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

_META = "heartsteer.options"
_BOUNDS = (("minimum", "minimum"), ("exclusive_minimum", "exclusiveMinimum"),
           ("maximum", "maximum"), ("exclusive_maximum", "exclusiveMaximum"))


def opt(default: Any, description: str, *, minimum: float | None = None, exclusive_minimum: float | None = None,
        maximum: float | None = None, exclusive_maximum: float | None = None, choices: typing.Sequence | None = None,
        nullable: bool = False, items: Mapping[str, Any] | None = None, min_items: int | None = None,
        max_items: int | None = None, unique: bool = False, extra: Mapping[str, Any] | None = None) -> Any:
    """A dataclass field holding one option.

    Parameters
    ----------
    default
        Its default (a list is stored as a tuple).
    description : str
        What it means, for the schema and the docs.
    minimum, exclusive_minimum, maximum, exclusive_maximum : float, optional
        Bounds of a number (or of each item of an array, see ``items``).
    choices : sequence, optional
        The allowed values (a JSON-Schema enum).
    nullable : bool
        null (None) is allowed too.
    items : mapping, optional
        For an array: the same keywords (bounds, ``choices``) for each item.
    min_items, max_items : int, optional
        For an array: fewest and most items.
    unique : bool
        For an array: no item twice.
    extra : mapping, optional
        Whatever else the owner of the class keeps with the field (:func:`field_extra` reads it
        back), e.g. the scene config's default in each scene.
    """
    if isinstance(default, list):
        default = tuple(default)
    spec = {"description": description, "nullable": nullable, "choices": None if choices is None else list(choices),
            "items": dict(items or {}), "min_items": min_items, "max_items": max_items, "unique": unique,
            "minimum": minimum, "exclusive_minimum": exclusive_minimum, "maximum": maximum,
            "exclusive_maximum": exclusive_maximum, "extra": dict(extra or {})}
    return dataclasses.field(default=default, metadata={_META: spec})


def sub(cls: type, description: str) -> Any:
    """A dataclass field holding a subsection: an instance of the options class ``cls``."""
    return dataclasses.field(default_factory=cls, metadata={_META: {"description": description, "section": True}})


def field_extra(cls: type, name: str) -> dict:
    """The ``extra`` mapping given to :func:`opt` for field ``name`` of options class ``cls`` (empty for a section)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return dict(f.metadata[_META].get("extra") or {})
    raise KeyError(f"{cls.__name__} has no option {name!r}")


def option_fields(cls: type) -> tuple[tuple[str, type | None], ...]:
    """(name, options class of a section or None) of each option of ``cls``, in order."""
    return tuple((name, kind.cls if kind.json == "object" else None) for name, kind, _, _ in _fields(cls))


def is_options(cls: Any) -> bool:
    """Whether ``cls`` is an options class (a dataclass all of whose fields come from :func:`opt` or :func:`sub`)."""
    return isinstance(cls, type) and dataclasses.is_dataclass(cls) and all(
        _META in f.metadata for f in dataclasses.fields(cls) if f.init)


# ----------------------------------------------------------------------------- field kinds

@dataclasses.dataclass(frozen=True)
class _Kind:
    """What a field's annotation says: its JSON type, whether null is allowed, and its parts."""

    json: str                       # boolean, integer, number, string, array, object
    nullable: bool = False
    item: _Kind | None = None       # arrays: the item kind
    length: int | None = None       # arrays of fixed length (tuple[X, X, X])
    cls: type | None = None         # objects: the options class


_SCALARS = {bool: "boolean", int: "integer", float: "number", str: "string"}


def _kind(tp: Any) -> _Kind:
    nullable = False
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        nullable = len(args) < len(typing.get_args(tp))
        if len(args) != 1:
            raise TypeError(f"option type {tp!r}: one type, or one type or None")
        tp, origin = args[0], typing.get_origin(args[0])
    if tp in _SCALARS:
        return _Kind(_SCALARS[tp], nullable)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return _Kind("array", nullable, _kind(args[0]))
        if args and all(a == args[0] for a in args):
            return _Kind("array", nullable, _kind(args[0]), len(args))
    if is_options(tp):
        return _Kind("object", nullable, cls=tp)
    raise TypeError(f"option type {tp!r} is not supported")


@cache
def _fields(cls: type) -> tuple[tuple[str, _Kind, dict, Any], ...]:
    """(name, kind, spec, default) of each option of ``cls``."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if _META not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name}: make the field with heartsteer.options.opt or sub")
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        out.append((f.name, _kind(hints[f.name]), f.metadata[_META], default))
    return tuple(out)


# ----------------------------------------------------------------------------- schema

def _plain(value: Any) -> Any:
    """A value as YAML and JSON hold it: options objects as dicts, tuples as lists."""
    if is_options(type(value)):
        return to_mapping(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def _value_schema(kind: _Kind, spec: Mapping[str, Any]) -> dict:
    s: dict[str, Any] = {}
    if spec.get("choices") is not None:
        s["enum"] = list(spec["choices"]) + ([None] if kind.nullable and None not in spec["choices"] else [])
    else:
        s["type"] = [kind.json, "null"] if kind.nullable else kind.json
    for name, key in _BOUNDS:
        if spec.get(name) is not None:
            s[key] = spec[name]
    if kind.json == "array":
        s["items"] = _value_schema(kind.item, spec.get("items") or {})
        lo, hi = _item_counts(kind, spec)
        if lo is not None:
            s["minItems"] = lo
        if hi is not None:
            s["maxItems"] = hi
        if spec.get("unique"):
            s["uniqueItems"] = True
    return s


def _item_counts(kind: _Kind, spec: Mapping[str, Any]) -> tuple[int | None, int | None]:
    """Fewest and most items of an array (a fixed-length tuple's length unless the field says otherwise)."""
    lo, hi = spec.get("min_items"), spec.get("max_items")
    return (kind.length if lo is None else lo), (kind.length if hi is None else hi)


def json_schema(cls: type, *, title: str | None = None, description: str | None = None) -> dict:
    """The JSON-Schema (draft 2020-12) of an options class: every key with its description and default.

    ``description`` defaults to the first paragraph of the class docstring."""
    schema: dict[str, Any] = {"$schema": SCHEMA_DIALECT}
    if title is not None:
        schema["title"] = title
    schema.update(_object_schema(cls, description))
    return schema


def _object_schema(cls: type, description: str | None) -> dict:
    if description is None:
        description = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())
    props = {}
    for name, kind, spec, default in _fields(cls):
        if kind.json == "object":
            props[name] = {**_object_schema(kind.cls, spec["description"]), "default": _plain(default)}
        else:
            props[name] = {**_value_schema(kind, spec), "default": _plain(default), "description": spec["description"]}
    return {"type": "object", "additionalProperties": False, "description": description, "properties": props}


# ----------------------------------------------------------------------------- checks

def shown_key(key: Any) -> str:
    """A key as messages show it: plain words as they are, anything odder quoted (one line)."""
    text = str(key)
    return text if re.fullmatch(r"[\w-]+", text) else repr(text)


def _first_non_finite(value: Any, path: tuple = ()) -> tuple | None:
    """Path of the first NaN or infinite number in nested mappings and lists (None: there is none)."""
    if isinstance(value, float) and not math.isfinite(value):
        return path
    if isinstance(value, Mapping):
        items = value.items()
    elif isinstance(value, (list, tuple)):
        items = enumerate(value)
    else:
        return None
    for key, item in items:
        found = _first_non_finite(item, (*path, key))
        if found is not None:
            return found
    return None


def _key(path: str, below) -> str:
    return ".".join([*([path] if path else []), *(shown_key(p) for p in below)]) or "(top level)"


def validate_mapping(mapping: Any, schema: Mapping | jsonschema.protocols.Validator, path: str = "") -> None:
    """Raise ConfigError naming the first key of ``mapping`` (dotted, under ``path``) that ``schema``
    (a JSON-Schema or a validator made of one) refuses, with jsonschema's message; NaN and infinity
    are refused everywhere (JSON-Schema bounds let them through)."""
    validator = schema if hasattr(schema, "iter_errors") else jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(mapping), key=lambda e: list(e.absolute_path))
    if errors:
        raise ConfigError(f"config key {_key(path, errors[0].absolute_path)}: {errors[0].message}")
    refuse_non_finite(mapping, path)


def refuse_non_finite(mapping: Any, path: str = "") -> None:
    """Raise ConfigError naming the first NaN or infinite number in ``mapping`` (nested)."""
    bad = _first_non_finite(mapping)
    if bad is not None:
        value = mapping
        for p in bad:
            value = value[p]
        raise ConfigError(f"config key {_key(path, bad)}: {value} is not a finite number")


@cache
def _validator(cls: type) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(json_schema(cls))


def _refuse_unknown(cls: type, mapping: Mapping, path: str) -> None:
    """ConfigError naming the first key of ``mapping`` (and of its subsections) that ``cls`` has not."""
    kinds = {name: kind for name, kind, _, _ in _fields(cls)}
    for key, value in mapping.items():
        if key not in kinds:
            raise ConfigError(f"config key {path}.{shown_key(key)}: unknown key")
        if kinds[key].json == "object" and isinstance(value, Mapping):
            _refuse_unknown(kinds[key].cls, value, f"{path}.{key}")


def _convert(value: Any, kind: _Kind) -> Any:
    """A checked value as the options hold it: arrays as tuples (numbers in them as floats), integers as int."""
    if value is None:
        return None
    if kind.json == "array":
        return tuple(float(v) if kind.item.json == "number" and v is not None else _convert(v, kind.item)
                     for v in value)
    if kind.json == "integer" and isinstance(value, float):
        return int(value)
    return value


def from_mapping(cls: type, mapping: Mapping | None, path: str = "control") -> Any:
    """The options in ``mapping`` (nested as in YAML), every other one at its default.

    Parameters
    ----------
    cls : type
        The options class.
    mapping : mapping or None
        Keys of ``cls`` (a subsection: a mapping of its own keys). None: the defaults.
    path : str
        Dotted key of the mapping in the config, for messages.

    Raises
    ------
    ConfigError
        Naming the first bad key in full: ``config key control.window.alpha: 'quick' is
        not of type 'number'``, ``config key register.bnad: unknown key``.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"config key {path}: a mapping is expected, got {type(mapping).__name__}")
    _refuse_unknown(cls, mapping, path)
    validate_mapping(mapping, _validator(cls), path)
    return _build(cls, mapping)


def _build(cls: type, mapping: Mapping) -> Any:
    """The options of a checked ``mapping``."""
    kinds = {name: kind for name, kind, _, _ in _fields(cls)}
    return cls(**{key: _build(kinds[key].cls, value) if kinds[key].json == "object" else _convert(value, kinds[key])
                  for key, value in mapping.items()})


def check(obj: Any, path: str) -> None:
    """Raise ConfigError naming the first field of options object ``obj`` that :func:`from_mapping` would refuse."""
    for name, kind, _, _ in _fields(type(obj)):
        value = getattr(obj, name)
        if kind.json == "object" and not isinstance(value, kind.cls):
            raise ConfigError(f"config key {_key(path, (name,))}: {value!r} is not a {kind.cls.__name__}")
    validate_mapping(to_mapping(obj), _validator(type(obj)), path)


def to_mapping(obj: Any) -> dict:
    """The nested dict of an options object (tuples as lists): what :func:`from_mapping` reads back to it."""
    return {name: _plain(getattr(obj, name)) for name, _, _, _ in _fields(type(obj))}
