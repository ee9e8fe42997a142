"""Configuration of the simulation stages: defaults per scene, schema, loading.

The core packages never see a file: the CLI calls :func:`load_config`, which
merges a user's YAML over the scene defaults, validates the result against
:data:`SCHEMA` (JSON-Schema 2020-12) and returns a plain dict. Errors name the
key, e.g. ``config key simulation.dt: -1 is less than or equal to the minimum of 0``.
Each built-in scene's defaults are :data:`SCENE_DEFAULTS` (``configs/scenes/<scene>.yaml``
shows them; tests/unit/test_config.py keeps the two equal). The other stages' sections
(``segment:``, ``register:``, ``control:``, ``report:``) are option dataclasses read by
:mod:`heartsteer.options`.
"""

from __future__ import annotations

import copy
import os
import re
from typing import Any

from heartsteer.errors import ConfigError, InputError
from heartsteer.io import yamlfile
from heartsteer.options import refuse_non_finite, shown_key, validate_mapping

SCENES = ("thin_shell", "skirt", "heart", "mesh")

#: Top-level keys that belong to other stages' configs and may share a file.
OTHER_STAGE_KEYS = frozenset({"segment", "register", "control", "report", "study", "edits", "patient"})

_POS = {"type": "number", "exclusiveMinimum": 0}

#: Shape parameters of the generic heart a config may set (``mesh:`` of scene heart).
HEART_SHAPE_KEYS = {
    "length": "apex to base plane, mm",
    "lv_radius": "LV endocardial short semi-axis, mm",
    "lv_semi_axis": "LV endocardial long semi-axis, mm",
    "lv_wall": "LV wall thickness at the equator, mm",
    "rv_depth": "largest RV cavity width, septum to free wall, mm",
    "rv_wall": "RV free-wall thickness, mm",
    "rv_arc_deg": "angle between the anterior and posterior RV insertion lines at the base, degrees",
    "rv_arc_apex_deg": "the same angle on the RV apex ring (linear in between), degrees",
    "rv_apex_fraction": "height of the RV apex as a fraction of the LV meridian from apex to base",
}
_NONNEG = {"type": "number", "minimum": 0}
_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}

#: JSON-Schema of a simulation config. Every key has a description.
SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "scene": {"enum": list(SCENES), "description": "Built-in scene, or 'mesh' for mesh.file."},
        "mesh": {
            "type": "object",
            "additionalProperties": False,
            "description": "Geometry of the object.",
            "properties": {
                "file": {
                    "type": ["string", "null"],
                    "description": "Mesh file (VTU, VTK, OBJ, STL, ...) for scene 'mesh'; for scene 'heart', a "
                                   "heartsteer heart VTU (register/mesh_ed.vtu) to beat instead of the generic heart.",
                },
                "scale": {**_POS, "description": "Factor from file units to mm."},
                "thickness": {
                    "type": ["number", "null"],
                    "exclusiveMinimum": 0,
                    "description": "Shell thickness (mm) for lumped masses of triangle meshes.",
                },
                "resolution": {**_POS, "description": "Heart: node density relative to the default 3372-node mesh."},
                "layers": {"type": "integer", "minimum": 2, "description": "Heart: wall layers."},
                **{
                    k: {
                        **_POS,
                        "description": f"Heart: {d} (heartsteer.mesh.generic_heart's {k}; its default when absent).",
                    }
                    for k, d in HEART_SHAPE_KEYS.items()
                },
                "nx": {"type": "integer", "minimum": 2, "description": "Thin shell: nodes along x."},
                "ny": {"type": "integer", "minimum": 2, "description": "Thin shell: nodes along y."},
                "spacing": {**_POS, "description": "Thin shell: node spacing, mm."},
                "n_around": {"type": "integer", "minimum": 3, "description": "Skirt: nodes around."},
                "n_rings": {"type": "integer", "minimum": 2, "description": "Skirt: rings from waist to hem."},
            },
        },
        "material": {
            "type": "object",
            "additionalProperties": False,
            "description": "Mass and spring parameters.",
            "properties": {
                "density": {**_POS, "description": "g/mm^3 (1.06e-3 for myocardium)."},
                "youngs_modulus": {
                    "type": ["number", "null"],
                    "exclusiveMinimum": 0,
                    "description": "Pa; springs get k = E * l0 * kind weight. Overrides 'stiffness'.",
                },
                "stiffness": {
                    "type": "object",
                    "additionalProperties": False,
                    "description": "Spring stiffness per kind, g/s^2 (used when youngs_modulus is null).",
                    "properties": {
                        k: {
                            "type": ["number", "null"],
                            "exclusiveMinimum": 0,
                            "description": f"{k} springs, g/s^2 (null: none of them)",
                        }
                        for k in ("structural", "shear", "bending", "transmural")
                    },
                },
                "kind_weights": {
                    "type": "object",
                    "additionalProperties": False,
                    "description": "Relative stiffness per kind under youngs_modulus.",
                    "properties": {
                        k: {**_NONNEG, "description": f"weight of {k} springs"}
                        for k in ("structural", "shear", "bending", "transmural")
                    },
                },
                "damping_ratio": {**_NONNEG, "description": "Spring damping as a fraction of critical."},
            },
        },
        "simulation": {
            "type": "object",
            "additionalProperties": False,
            "description": "Time stepping.",
            "properties": {
                "dt": {**_POS, "description": "Step, s."},
                "duration": {**_POS, "description": "Simulated time, s."},
                "integrator": {
                    "enum": ["bdf2", "backward_euler", "symplectic_euler"],
                    "description": "Time integrator.",
                },
                "output_dt": {
                    "type": ["number", "null"],
                    "exclusiveMinimum": 0,
                    "description": "Interval between stored samples, s (null: every step).",
                },
                "gravity": {**_VEC3, "description": "mm/s^2."},
                "drag": {**_NONNEG, "description": "Viscous drag on every node, 1/s."},
            },
        },
        "anchors": {
            "type": "object",
            "additionalProperties": False,
            "description": "Springs tying the heart's base ring (or apex) to its rest position.",
            "properties": {
                "stiffness": {**_NONNEG, "description": "g/s^2 per anchored node."},
                "damping_ratio": {**_NONNEG, "description": "Fraction of critical damping."},
                "region": {
                    "enum": ["base", "apex"],
                    "description": "Which nodes are anchored: the base ring, "
                    "or the epicardium within apex_radius of the apex (the apex stays still and "
                    "the base descends, as in cine images).",
                },
                "apex_radius": {**_POS, "description": "mm: the apical patch anchored when region is apex."},
            },
        },
        "heartbeat": {
            "type": "object",
            "additionalProperties": False,
            "description": "Active strain of the myocardium in the pilot.",
            "properties": {
                "enabled": {"type": "boolean", "description": "Beat the heart."},
                "period": {**_POS, "description": "Cardiac cycle, s."},
                "systole": {
                    "type": "number",
                    "exclusiveMinimum": 0,
                    "exclusiveMaximum": 1,
                    "description": "Phase of peak contraction (fraction of the cycle).",
                },
                "relaxation": {
                    "type": "number",
                    "exclusiveMinimum": 0,
                    "maximum": 1,
                    "description": "Phase at which relaxation ends.",
                },
                "fibre": {
                    "type": "number",
                    "exclusiveMinimum": -1,
                    "maximum": 0,
                    "description": "Active strain along the fibres.",
                },
                "sheet": {"type": "number", "minimum": 0, "description": "Active strain across the wall."},
                "cross": {
                    "type": "number",
                    "exclusiveMinimum": -1,
                    "maximum": 0,
                    "description": "Active strain across the fibres in the wall plane.",
                },
                "transmural": {
                    "type": "number",
                    "exclusiveMinimum": -1,
                    "exclusiveMaximum": 1,
                    "description": "Gradient of the active strain across the wall: its scale is 1 + transmural at the "
                                   "endocardium and 1 - transmural at the epicardium, linear in the wall layer "
                                   "between (heart meshes with wall layers; one without them beats evenly). Hearts "
                                   "shorten about twice as much at the endocardium; without it the pilot squeezes its "
                                   "endocardial elements flat before the LV ejects 65 % (issue #21).",
                },
                "gains": {
                    "type": "object",
                    "additionalProperties": False,
                    "description": "Regional scale of the active strain (a patient-tuned pilot sets these; heart scene "
                                   "only).",
                    "properties": {
                        "lv_free_wall": {**_NONNEG, "description": "Gain of the LV free wall."},
                        "septum": {**_NONNEG, "description": "Gain of the septum."},
                        "rv_free_wall": {**_NONNEG, "description": "Gain of the RV free wall."},
                        "apex_to_base": {
                            "type": "number",
                            "minimum": -2,
                            "maximum": 2,
                            "description": "Gradient of the gain along the long axis, from apex (height 0) to base "
                                           "(height 1): g·(1 + apex_to_base·(h - 1/2)).",
                        },
                    },
                },
            },
        },
        "solver": {
            "type": "object",
            "additionalProperties": False,
            "description": "Linear solver and divergence detection.",
            "properties": {
                "rtol": {**_POS, "description": "CG relative residual."},
                "atol": {**_NONNEG, "description": "CG absolute residual floor."},
                "position_tol": {
                    **_NONNEG,
                    "description": "Also stop CG once the estimated error of every node's next position is below this, "
                                   "mm (0: off).",
                },
                "max_iterations": {"type": "integer", "minimum": 1, "description": "CG iteration cap per step."},
                "speed_limit": {**_POS, "description": "A node faster than this (mm/s) means divergence."},
            },
        },
    },
}

_COMMON = {
    "simulation": {"integrator": "bdf2", "drag": 0.0, "gravity": [0.0, 0.0, 0.0], "output_dt": None},
    "solver": {"rtol": 1e-6, "atol": 0.0, "position_tol": 0.0, "max_iterations": 500, "speed_limit": 1e5},
}

#: Defaults of each built-in scene.
SCENE_DEFAULTS: dict[str, dict[str, Any]] = {
    "thin_shell": {
        "mesh": {"nx": 20, "ny": 20, "spacing": 5.0, "thickness": 1.0},
        "material": {
            "density": 1.0e-3,
            "youngs_modulus": None,
            "stiffness": {"structural": 2.0e4, "shear": 5.0e3, "bending": 1.0e3},
            "damping_ratio": 0.05,
        },
        "simulation": {"dt": 1e-3, "duration": 0.5, "gravity": [0.0, 0.0, -9810.0], "output_dt": 0.01},
    },
    "skirt": {
        "mesh": {"n_around": 36, "n_rings": 55, "thickness": 1.0},
        "material": {
            "density": 3.0e-4,
            "youngs_modulus": None,
            "stiffness": {"structural": 2.0e5, "shear": 2.0e4, "bending": 1.0e3},
            "damping_ratio": 0.05,
        },
        "simulation": {"dt": 2e-3, "duration": 2.0, "gravity": [0.0, 0.0, -9810.0], "drag": 0.5, "output_dt": 0.02},
    },
    "heart": {
        "mesh": {"resolution": 1.0, "layers": 4},
        "material": {
            "density": 1.06e-3,
            "youngs_modulus": 2.0e4,
            "damping_ratio": 0.2,
            "kind_weights": {"structural": 1.0, "shear": 0.5, "bending": 0.25, "transmural": 1.0},
        },
        "simulation": {"dt": 1e-3, "duration": 0.8, "drag": 5.0, "output_dt": 0.01},
        "anchors": {"stiffness": 2.0e4, "damping_ratio": 0.5, "region": "apex", "apex_radius": 30.0},
        "heartbeat": {
            "enabled": True,
            "period": 0.8,
            "systole": 0.35,
            "relaxation": 0.6,
            "fibre": -0.18,
            "sheet": 0.50,
            "cross": -0.15,
            "transmural": 0.2,
            "gains": {"lv_free_wall": 1.0, "septum": 1.0, "rv_free_wall": 1.0, "apex_to_base": 0.0},
        },
        # CG also stops once no node's next position is off by more than 0.01 µm: at 1 ms
        # that is 1 iteration instead of 3, and the beat moves 3.5 µm from the rtol-only
        # run over 0.8 s (bench/step.py).
        "solver": {"position_tol": 1e-5},
    },
    "mesh": {
        "mesh": {"file": None, "scale": 1.0, "thickness": 2.0},
        "material": {
            "density": 1.06e-3,
            "youngs_modulus": None,
            "stiffness": {"structural": 2.0e4, "shear": 5.0e3, "bending": 1.0e3},
            "damping_ratio": 0.1,
        },
        "simulation": {"dt": 1e-3, "duration": 0.5, "gravity": [0.0, 0.0, -9810.0], "output_dt": 0.01},
    },
}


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
    return deep_merge(deep_merge(_COMMON, SCENE_DEFAULTS[scene]), {"scene": scene})


def read_yaml(path: str | os.PathLike[str]) -> dict:
    """A YAML mapping from a file, or ConfigError naming the file."""
    data = yamlfile.load(path, what="config", error=ConfigError)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config must be a mapping of keys, got {type(data).__name__}")
    return data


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
    # the other stages' sections too: their own validators may let NaN through
    refuse_non_finite(user)
    # Keys of the other stages may share the file; anything else is a typo.
    for key in user:
        if key not in SCHEMA["properties"] and key not in OTHER_STAGE_KEYS:
            raise ConfigError(f"config key {shown_key(key)}: unknown key")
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
