"""Configuration of the simulation stages: defaults per scene, schema, loading.

The core packages never see a file: the CLI calls :func:`load_config`, which
merges a user's YAML over the scene defaults, validates the result against
:data:`SCHEMA` (JSON-Schema 2020-12) and returns a plain dict. Errors name the
key, e.g. ``config key simulation.dt: -1 is less than or equal to the minimum of 0``.

The scene config is option dataclasses (:class:`SceneConfig` and its sections) made
with :mod:`heartsteer.options`, like every other stage's: each field holds its
description, its bounds and its default in each scene. :data:`SCHEMA` and
:data:`SCENE_DEFAULTS` are generated from them; ``configs/scenes/<scene>.yaml`` shows
the defaults and tests/unit/test_config.py keeps the two equal. The other stages'
sections (``segment:``, ``register:``, ``control:``, ``report:``) are read by
:func:`heartsteer.options.from_mapping` into their own option classes.
"""

from __future__ import annotations

import copy
import os
import re
from dataclasses import dataclass
from typing import Any

from heartsteer.errors import ConfigError, InputError
from heartsteer.io import yamlfile
from heartsteer.options import (
    field_extra,
    json_schema,
    opt,
    option_fields,
    refuse_non_finite,
    shown_key,
    sub,
    validate_mapping,
)

SCENES = ("thin_shell", "skirt", "heart", "mesh")

#: Top-level keys that belong to other stages' configs and may share a file.
OTHER_STAGE_KEYS = frozenset({"segment", "register", "control", "report", "study", "edits", "patient"})

# ----------------------------------------------------------------------------- the scene config

_ALL = "*"  # a default every scene shares


def _o(description: str, defaults: dict[str, Any] | None = None, *, shape: bool = False, **bounds: Any) -> Any:
    """An option of the scene config with its default in each scene that has one.

    ``defaults`` maps a scene (``"*"``: every scene not named) to its default; a scene that
    has none leaves the key out of its defaults. The field's own default, which the schema
    shows, is the heart scene's (the default scene). ``shape``: a shape parameter of
    :func:`heartsteer.mesh.generic_heart`, passed on when the config sets it."""
    scenes = dict(defaults or {})
    if shape:
        description = f"Heart: {description} (heartsteer.mesh.generic_heart's default when absent)."
    return opt(scenes.get("heart", scenes.get(_ALL)), description, extra={"scenes": scenes, "shape": shape},
               **bounds)


_THIN, _SKIRT, _HEART, _MESH = SCENES[0], SCENES[1], SCENES[2], SCENES[3]


@dataclass(frozen=True)
class Mesh:
    """Geometry of the object."""

    file: str | None = _o("Mesh file (VTU, VTK, OBJ, STL, ...) for scene 'mesh'; for scene 'heart', a heartsteer "
                          "heart VTU (register/mesh_ed.vtu) to beat instead of the generic heart.",
                          {_MESH: None}, nullable=True)
    scale: float = _o("Factor from file units to mm.", {_MESH: 1.0}, exclusive_minimum=0)
    nx: int = _o("Thin shell: nodes along x.", {_THIN: 20}, minimum=2)
    ny: int = _o("Thin shell: nodes along y.", {_THIN: 20}, minimum=2)
    spacing: float = _o("Thin shell: node spacing, mm.", {_THIN: 5.0}, exclusive_minimum=0)
    n_around: int = _o("Skirt: nodes around.", {_SKIRT: 36}, minimum=3)
    n_rings: int = _o("Skirt: rings from waist to hem.", {_SKIRT: 55}, minimum=2)
    thickness: float | None = _o("Shell thickness (mm) for lumped masses of triangle meshes.",
                                 {_THIN: 1.0, _SKIRT: 1.0, _MESH: 2.0}, exclusive_minimum=0, nullable=True)
    resolution: float = _o("Heart: node density relative to the default 3372-node mesh.", {_HEART: 1.0},
                           exclusive_minimum=0)
    layers: int = _o("Heart: wall layers.", {_HEART: 4}, minimum=2)
    length: float = _o("apex to base plane, mm", shape=True, exclusive_minimum=0)
    lv_radius: float = _o("LV endocardial short semi-axis, mm", shape=True, exclusive_minimum=0)
    lv_semi_axis: float = _o("LV endocardial long semi-axis, mm", shape=True, exclusive_minimum=0)
    lv_wall: float = _o("LV wall thickness at the equator, mm", shape=True, exclusive_minimum=0)
    rv_depth: float = _o("largest RV cavity width, septum to free wall, mm", shape=True, exclusive_minimum=0)
    rv_wall: float = _o("RV free-wall thickness, mm", shape=True, exclusive_minimum=0)
    rv_arc_deg: float = _o("angle between the anterior and posterior RV insertion lines at the base, degrees",
                           shape=True, exclusive_minimum=0)
    rv_arc_apex_deg: float = _o("the same angle on the RV apex ring (linear in between), degrees", shape=True,
                                exclusive_minimum=0)
    rv_apex_fraction: float = _o("height of the RV apex as a fraction of the LV meridian from apex to base",
                                 shape=True, exclusive_minimum=0)


@dataclass(frozen=True)
class Stiffness:
    """Spring stiffness per kind, g/s^2 (used when youngs_modulus is null)."""

    structural: float | None = _o("structural springs, g/s^2 (null: none of them)",
                                  {_THIN: 2.0e4, _SKIRT: 2.0e5, _MESH: 2.0e4}, exclusive_minimum=0, nullable=True)
    shear: float | None = _o("shear springs, g/s^2 (null: none of them)",
                             {_THIN: 5.0e3, _SKIRT: 2.0e4, _MESH: 5.0e3}, exclusive_minimum=0, nullable=True)
    bending: float | None = _o("bending springs, g/s^2 (null: none of them)",
                               {_THIN: 1.0e3, _SKIRT: 1.0e3, _MESH: 1.0e3}, exclusive_minimum=0, nullable=True)
    transmural: float | None = _o("transmural springs, g/s^2 (null: none of them)", exclusive_minimum=0,
                                  nullable=True)


@dataclass(frozen=True)
class KindWeights:
    """Relative stiffness per kind under youngs_modulus."""

    structural: float = _o("weight of structural springs", {_HEART: 1.0}, minimum=0)
    shear: float = _o("weight of shear springs", {_HEART: 0.5}, minimum=0)
    bending: float = _o("weight of bending springs", {_HEART: 0.25}, minimum=0)
    transmural: float = _o("weight of transmural springs", {_HEART: 1.0}, minimum=0)


@dataclass(frozen=True)
class Material:
    """Mass and spring parameters."""

    density: float = _o("g/mm^3 (1.06e-3 for myocardium).",
                        {_THIN: 1.0e-3, _SKIRT: 3.0e-4, _HEART: 1.06e-3, _MESH: 1.06e-3}, exclusive_minimum=0)
    youngs_modulus: float | None = _o("Pa; springs get k = E * l0 * kind weight. Overrides 'stiffness'.",
                                      {_THIN: None, _SKIRT: None, _HEART: 2.0e4, _MESH: None},
                                      exclusive_minimum=0, nullable=True)
    stiffness: Stiffness = sub(Stiffness, "Spring stiffness per kind, g/s^2 (used when youngs_modulus is null).")
    damping_ratio: float = _o("Spring damping as a fraction of critical.",
                              {_THIN: 0.05, _SKIRT: 0.05, _HEART: 0.2, _MESH: 0.1}, minimum=0)
    kind_weights: KindWeights = sub(KindWeights, "Relative stiffness per kind under youngs_modulus.")
    bulk_ratio: float = _o("Bulk modulus kappa of each tetrahedron's volume floor, over youngs_modulus (0: "
                           "none): a tetrahedron squeezed below volume_floor of its rest volume V0 resists with "
                           "the energy 1/2 kappa |V0| (V/V0 - volume_floor)^2, which keeps walls one or two "
                           "tetrahedra thick from flattening.", {_ALL: 0.0}, minimum=0)
    volume_floor: float = _o("Fraction of its rest volume below which a tetrahedron resists (with bulk_ratio > 0).",
                             {_ALL: 0.8}, exclusive_minimum=0, maximum=1)


@dataclass(frozen=True)
class Simulation:
    """Time stepping."""

    integrator: str = _o("Time integrator.", {_ALL: "bdf2"}, choices=("bdf2", "backward_euler", "symplectic_euler"))
    drag: float = _o("Viscous drag on every node, 1/s.", {_ALL: 0.0, _SKIRT: 0.5, _HEART: 5.0}, minimum=0)
    gravity: tuple[float, float, float] = _o("mm/s^2.", {_ALL: [0.0, 0.0, 0.0], _THIN: [0.0, 0.0, -9810.0],
                                                         _SKIRT: [0.0, 0.0, -9810.0], _MESH: [0.0, 0.0, -9810.0]})
    output_dt: float | None = _o("Interval between stored samples, s (null: every step).",
                                 {_ALL: None, _THIN: 0.01, _SKIRT: 0.02, _HEART: 0.01, _MESH: 0.01},
                                 exclusive_minimum=0, nullable=True)
    dt: float = _o("Step, s.", {_THIN: 1e-3, _SKIRT: 2e-3, _HEART: 1e-3, _MESH: 1e-3}, exclusive_minimum=0)
    duration: float = _o("Simulated time, s.", {_THIN: 0.5, _SKIRT: 2.0, _HEART: 0.8, _MESH: 0.5},
                         exclusive_minimum=0)


@dataclass(frozen=True)
class Anchors:
    """Springs tying the heart's base ring (or apex) to its rest position."""

    stiffness: float = _o("g/s^2 per anchored node.", {_HEART: 2.0e4}, minimum=0)
    damping_ratio: float = _o("Fraction of critical damping.", {_HEART: 0.5}, minimum=0)
    region: str = _o("Which nodes are anchored: the base ring, or the epicardium within apex_radius of the apex "
                     "(the apex stays still and the base descends, as in cine images).", {_HEART: "apex"},
                     choices=("base", "apex"))
    apex_radius: float = _o("mm: the apical patch anchored when region is apex.", {_HEART: 30.0},
                            exclusive_minimum=0)


@dataclass(frozen=True)
class Gains:
    """Regional scale of the active strain (a patient-tuned pilot sets these; heart scene only)."""

    lv_free_wall: float = _o("Gain of the LV free wall.", {_HEART: 1.0}, minimum=0)
    septum: float = _o("Gain of the septum.", {_HEART: 1.0}, minimum=0)
    rv_free_wall: float = _o("Gain of the RV free wall.", {_HEART: 1.0}, minimum=0)
    apex_to_base: float = _o("Gradient of the gain along the long axis, from apex (height 0) to base (height 1): "
                             "g·(1 + apex_to_base·(h - 1/2)).", {_HEART: 0.0}, minimum=-2, maximum=2)


@dataclass(frozen=True)
class Heartbeat:
    """Active strain of the myocardium in the pilot."""

    enabled: bool = _o("Beat the heart.", {_HEART: True})
    period: float = _o("Cardiac cycle, s.", {_HEART: 0.8}, exclusive_minimum=0)
    systole: float = _o("Phase of peak contraction (fraction of the cycle).", {_HEART: 0.35},
                        exclusive_minimum=0, exclusive_maximum=1)
    relaxation: float = _o("Phase at which relaxation ends.", {_HEART: 0.6}, exclusive_minimum=0, maximum=1)
    fibre: float = _o("Active strain along the fibres.", {_HEART: -0.18}, exclusive_minimum=-1, maximum=0)
    sheet: float = _o("Active strain across the wall.", {_HEART: 0.50}, minimum=0)
    cross: float = _o("Active strain across the fibres in the wall plane.", {_HEART: -0.15},
                      exclusive_minimum=-1, maximum=0)
    transmural: float = _o("Gradient of the active strain across the wall: its scale is 1 + transmural at the "
                           "endocardium and 1 - transmural at the epicardium, linear in the wall layer between "
                           "(heart meshes with wall layers; one without them beats evenly). Hearts shorten more at "
                           "the endocardium; without it the pilot squeezes its endocardial elements flat before the "
                           "LV ejects a normal stroke volume (issue #21).", {_HEART: 0.2},
                           exclusive_minimum=-1, exclusive_maximum=1)
    gains: Gains = sub(Gains, "Regional scale of the active strain (a patient-tuned pilot sets these; heart scene "
                              "only).")


@dataclass(frozen=True)
class Solver:
    """Linear solver and divergence detection."""

    rtol: float = _o("CG relative residual.", {_ALL: 1e-6}, exclusive_minimum=0)
    atol: float = _o("CG absolute residual floor.", {_ALL: 0.0}, minimum=0)
    # The heart's CG also stops once no node's next position is off by more than 0.01 µm, which
    # saves most iterations at 1 ms for a beat that moves far below the images' precision
    # (bench/step.py measures both).
    position_tol: float = _o("Also stop CG once the estimated error of every node's next position is below this, "
                             "mm (0: off).", {_ALL: 0.0, _HEART: 1e-5}, minimum=0)
    max_iterations: int = _o("CG iteration cap per step.", {_ALL: 500}, minimum=1)
    speed_limit: float = _o("A node faster than this (mm/s) means divergence.", {_ALL: 1e5}, exclusive_minimum=0)


@dataclass(frozen=True)
class SceneConfig:
    """A simulation config: the scene and its sections."""

    scene: str = opt(_HEART, "Built-in scene, or 'mesh' for mesh.file.", choices=SCENES)
    simulation: Simulation = sub(Simulation, "Time stepping.")
    solver: Solver = sub(Solver, "Linear solver and divergence detection.")
    mesh: Mesh = sub(Mesh, "Geometry of the object.")
    material: Material = sub(Material, "Mass and spring parameters.")
    anchors: Anchors = sub(Anchors, "Springs tying the heart's base ring (or apex) to its rest position.")
    heartbeat: Heartbeat = sub(Heartbeat, "Active strain of the myocardium in the pilot.")


def _scene_defaults(cls: type, scene: str) -> dict[str, Any]:
    """The defaults of ``scene`` in options class ``cls``: the keys that scene has a default for."""
    out: dict[str, Any] = {}
    for name, section in option_fields(cls):
        if section is not None:
            inner = _scene_defaults(section, scene)
            if inner:
                out[name] = inner
            continue
        scenes = field_extra(cls, name).get("scenes", {})
        if scene in scenes:
            out[name] = copy.deepcopy(scenes[scene])
        elif _ALL in scenes:
            out[name] = copy.deepcopy(scenes[_ALL])
    return out


def _shape_keys(cls: type) -> tuple[str, ...]:
    return tuple(name for name, section in option_fields(cls) if section is None and field_extra(cls, name)["shape"])


#: Defaults of each built-in scene, from the option classes (each field holds its default per scene).
SCENE_DEFAULTS: dict[str, dict[str, Any]] = {scene: _scene_defaults(SceneConfig, scene) for scene in SCENES}

#: Shape parameters of the generic heart a config may set (``mesh:`` of scene heart).
HEART_SHAPE_KEYS: tuple[str, ...] = _shape_keys(Mesh)


def _heart_defaults_shown(schema: dict, values: dict) -> dict:
    """``schema`` with each key's default the heart scene's (``values``), and none where the heart has none."""
    for key, sub_schema in schema.get("properties", {}).items():
        if key in values:
            sub_schema["default"] = copy.deepcopy(values[key])
        else:
            sub_schema.pop("default", None)
        if "properties" in sub_schema:
            _heart_defaults_shown(sub_schema, values.get(key, {}))
    return schema


#: JSON-Schema (draft 2020-12) of a simulation config, generated from :class:`SceneConfig`:
#: every key with its description, bounds and the heart scene's default.
SCHEMA: dict[str, Any] = _heart_defaults_shown(json_schema(SceneConfig), {**SCENE_DEFAULTS[_HEART], "scene": _HEART})


#: A patient id: 1-64 letters, digits, '.', '_' or '-', starting with a letter or digit. It names
#: folders and files and appears in HTML reports, so path separators, '..' and HTML-special
#: characters (< > & " ') are refused rather than escaped.
PATIENT_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def check_patient_id(value: str, *, source: str = "--patient-id") -> str:
    """``value`` if it is a safe patient id (:data:`PATIENT_ID_PATTERN`), else InputError naming ``source``."""
    if not isinstance(value, str) or not PATIENT_ID_PATTERN.fullmatch(value):
        raise InputError(
            f"{source} {value!r}: use 1-64 letters, digits, '.', '_' or '-', starting with a "
            f"letter or digit (it names files)"
        )
    return value


def deep_merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``, dicts recursively."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def defaults(scene: str) -> dict:
    if scene not in SCENE_DEFAULTS:
        raise ConfigError(f"config key scene: unknown scene {scene!r}; expected one of {', '.join(SCENES)}")
    return deep_merge(SCENE_DEFAULTS[scene], {"scene": scene})


def read_yaml(path: str | os.PathLike[str]) -> dict:
    """A YAML mapping from a file, or ConfigError naming the file."""
    data = yamlfile.load(path, what="config", error=ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping of keys, got {type(data).__name__}")
    return data


def check_top_level(settings: dict) -> None:
    """Raise ConfigError for a NaN or infinity anywhere in ``settings`` (the other stages'
    sections too) or a top-level key that is neither a simulation key nor one of
    :data:`OTHER_STAGE_KEYS` (those may share the file; anything else is a typo)."""
    refuse_non_finite(settings)
    for key in settings:
        if key not in SCHEMA["properties"] and key not in OTHER_STAGE_KEYS:
            raise ConfigError(f"config key {shown_key(key)}: unknown key")


def validate(config: dict, schema: dict | None = None) -> None:
    """Raise ConfigError naming the first offending key.

    NaN and infinity are refused everywhere (JSON-Schema bounds let NaN through;
    an option that can be switched off takes null)."""
    validate_mapping(config, SCHEMA if schema is None else schema)


def load_config(
    path: str | os.PathLike[str] | list | tuple | None = None,
    *,
    scene: str | None = None,
    overrides: dict | None = None,
) -> dict:
    """Scene defaults, then the file at ``path`` (or the files of a list, each over the one
    before), then ``overrides``; validated."""
    if path is None:
        user = {}
    elif isinstance(path, (list, tuple)):
        user = {}
        for p in path:
            user = deep_merge(user, read_yaml(p))
    else:
        user = read_yaml(path)
    check_top_level(user)
    user = {k: v for k, v in user.items() if k in SCHEMA["properties"]}
    scene = scene or user.get("scene") or "heart"
    if user.get("scene") not in (None, scene):
        raise ConfigError(f"config key scene: the file says {user['scene']!r} but {scene!r} was asked for")
    if scene not in SCENES:
        raise ConfigError(f"config key scene: unknown scene {scene!r}; expected one of {', '.join(SCENES)}")
    validate(user)
    config = deep_merge(defaults(scene), user)
    if overrides:
        config = deep_merge(config, overrides)
    validate(config)
    return config
