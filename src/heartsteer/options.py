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
object. Only the standard library is used.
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

from heartsteer.errors import ConfigError

__all__ = ["SCHEMA_DIALECT", "check", "from_mapping", "is_options", "json_schema", "opt", "sub", "to_mapping"]

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

_META = "heartsteer.options"
_BOUNDS = (("minimum", "minimum"), ("exclusive_minimum", "exclusiveMinimum"),
           ("maximum", "maximum"), ("exclusive_maximum", "exclusiveMaximum"))


def opt(default: Any, description: str, *, minimum: float | None = None, exclusive_minimum: float | None = None,
        maximum: float | None = None, exclusive_maximum: float | None = None, choices: typing.Sequence | None = None,
        nullable: bool = False, items: Mapping[str, Any] | None = None, min_items: int | None = None,
        max_items: int | None = None, unique: bool = False) -> Any:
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
    """
    if isinstance(default, list):
        default = tuple(default)
    spec = {"description": description, "nullable": nullable, "choices": None if choices is None else list(choices),
            "items": dict(items or {}), "min_items": min_items, "max_items": max_items, "unique": unique,
            "minimum": minimum, "exclusive_minimum": exclusive_minimum, "maximum": maximum,
            "exclusive_maximum": exclusive_maximum}
    return dataclasses.field(default=default, metadata={_META: spec})


def sub(cls: type, description: str) -> Any:
    """A dataclass field holding a subsection: an instance of the options class ``cls``."""
    return dataclasses.field(default_factory=cls, metadata={_META: {"description": description, "section": True}})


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

def _shown(key: Any) -> str:
    """A key as messages show it: plain words as they are, anything odder quoted."""
    text = str(key)
    return text if re.fullmatch(r"[\w-]+", text) else repr(text)


def _is(json_type: str, value: Any) -> bool:
    if json_type == "boolean":
        return isinstance(value, bool)
    if json_type == "integer":
        return (isinstance(value, int) and not isinstance(value, bool)) or (
            isinstance(value, float) and value.is_integer())
    if json_type == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if json_type == "string":
        return isinstance(value, str)
    if json_type == "array":
        return isinstance(value, (list, tuple))
    return isinstance(value, Mapping)


def _problem(value: Any, kind: _Kind, spec: Mapping[str, Any]) -> tuple[tuple, str] | None:
    """(path below the key, message) of the first thing wrong with ``value``, or None.

    The messages are those of jsonschema for the same schema (:func:`json_schema`); a
    NaN or infinity, which JSON-Schema bounds let through, is refused too."""
    if value is None:
        if kind.nullable:
            return None
        if spec.get("choices") is not None:
            return (), f"{value!r} is not one of {spec['choices']!r}"
        return (), f"{value!r} is not of type {_type_names(kind)}"
    if spec.get("choices") is not None:
        choices = list(spec["choices"]) + ([None] if kind.nullable else [])
        if not any(value == c and isinstance(value, bool) == isinstance(c, bool) for c in choices):
            return (), f"{value!r} is not one of {choices!r}"
        return None
    if not _is(kind.json, value):
        return (), f"{value!r} is not of type {_type_names(kind)}"
    if isinstance(value, float) and not math.isfinite(value):
        return (), f"{value} is not a finite number"
    if kind.json in ("integer", "number"):
        for name, text in (("minimum", "is less than the minimum of"),
                           ("exclusive_minimum", "is less than or equal to the minimum of"),
                           ("maximum", "is greater than the maximum of"),
                           ("exclusive_maximum", "is greater than or equal to the maximum of")):
            bound = spec.get(name)
            if bound is None:
                continue
            bad = {"minimum": value < bound, "exclusive_minimum": value <= bound,
                   "maximum": value > bound, "exclusive_maximum": value >= bound}[name]
            if bad:
                return (), f"{value!r} {text} {bound!r}"
    if kind.json == "array":
        item_spec = spec.get("items") or {}
        for i, item in enumerate(value):
            found = _problem(item, kind.item, item_spec)
            if found is not None:
                return (i, *found[0]), found[1]
        lo, hi = _item_counts(kind, spec)
        shown = list(value)
        if lo is not None and len(value) < lo:
            return (), f"{shown!r} should be non-empty" if lo == 1 else f"{shown!r} is too short"
        if hi is not None and len(value) > hi:
            return (), f"{shown!r} is expected to be empty" if hi == 0 else f"{shown!r} is too long"
        if spec.get("unique") and len({repr(v) for v in value}) < len(value):
            return (), f"{shown!r} has non-unique elements"
    return None


def _type_names(kind: _Kind) -> str:
    names = [kind.json, "null"] if kind.nullable else [kind.json]
    return ", ".join(repr(n) for n in names)


def _fail(path: str, below: tuple, message: str) -> ConfigError:
    key = ".".join([path, *(_shown(p) for p in below)])
    return ConfigError(f"config key {key}: {message}")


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
    specs = {name: (kind, spec) for name, kind, spec, _ in _fields(cls)}
    for key in mapping:
        if key not in specs:
            raise ConfigError(f"config key {path}.{_shown(key)}: unknown key")
    values = {}
    for key, value in mapping.items():
        kind, spec = specs[key]
        if kind.json == "object":
            if not isinstance(value, Mapping):
                raise _fail(path, (key,), f"{value!r} is not of type 'object'")
            values[key] = from_mapping(kind.cls, value, f"{path}.{key}")
            continue
        found = _problem(value, kind, spec)
        if found is not None:
            raise _fail(path, (key, *found[0]), found[1])
        values[key] = _convert(value, kind)
    return cls(**values)


def check(obj: Any, path: str) -> None:
    """Raise ConfigError naming the first field of options object ``obj`` that :func:`from_mapping` would refuse."""
    for name, kind, spec, _ in _fields(type(obj)):
        value = getattr(obj, name)
        if kind.json == "object":
            if not isinstance(value, kind.cls):
                raise _fail(path, (name,), f"{value!r} is not a {kind.cls.__name__}")
            check(value, f"{path}.{name}")
            continue
        found = _problem(value, kind, spec)
        if found is not None:
            raise _fail(path, (name, *found[0]), found[1])


def to_mapping(obj: Any) -> dict:
    """The nested dict of an options object (tuples as lists): what :func:`from_mapping` reads back to it."""
    return {name: _plain(getattr(obj, name)) for name, _, _, _ in _fields(type(obj))}
