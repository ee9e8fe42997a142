"""Build a model and its initial state from a validated simulation config.

This module sits between the config (a plain dict, see :mod:`heartsteer.config`)
and the core packages, which take only arrays and keyword arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from heartsteer.dynamics import Activation, Model, SolverOptions, active_strain, build_model
from heartsteer.errors import ConfigError
from heartsteer.mesh import Mesh, SpringKind

_KINDS = {"structural": SpringKind.STRUCTURAL, "shear": SpringKind.SHEAR,
          "bending": SpringKind.BENDING, "transmural": SpringKind.TRANSMURAL}


@dataclass(frozen=True, eq=False)
class Scene:
    mesh: Mesh
    model: Model
    solver: SolverOptions


def build_mesh(config: dict) -> Mesh:
    """The mesh a config asks for."""
    from heartsteer import mesh as meshgen

    scene, m = config["scene"], config.get("mesh", {})
    if scene == "thin_shell":
        return meshgen.thin_shell(nx=m["nx"], ny=m["ny"], spacing=m["spacing"], thickness=m["thickness"])
    if scene == "skirt":
        return meshgen.skirt(n_around=m["n_around"], n_rings=m["n_rings"], thickness=m["thickness"])
    if scene == "heart":
        if m.get("file"):  # a patient-adapted heart (register/mesh_ed.vtu), labels and fibres kept
            from heartsteer.io import meshvtu

            return meshvtu.read(m["file"], name="heart")
        from heartsteer.config import HEART_SHAPE_KEYS

        shape = {k: m[k] for k in HEART_SHAPE_KEYS if m.get(k) is not None}
        return meshgen.generic_heart(resolution=m["resolution"], layers=m["layers"], **shape)
    if scene == "mesh":
        from heartsteer.io.meshfile import mesh_from_file

        if not m.get("file"):
            raise ConfigError("config key mesh.file: scene 'mesh' needs a mesh file")
        return mesh_from_file(m["file"], scale=m.get("scale", 1.0), thickness=m.get("thickness"))
    raise ConfigError(f"config key scene: unknown scene {scene!r}")


def _node_gains(mesh: Mesh, gains: dict | None, transmural: float = 0.0):
    """Per-node active strain gains of a heart (None: every gain 1)."""
    from heartsteer.dynamics import GAIN_KEYS, regional_gains

    values = {**GAIN_KEYS, **(gains or {})}
    if values == GAIN_KEYS and (not transmural or mesh.layer is None):
        return None  # the transmural gradient needs wall layers: a mesh without them beats evenly
    if mesh.layer is None:
        raise ConfigError(f"config key heartbeat.gains: mesh {mesh.name} has no wall layers to find its regions in")
    from heartsteer.mesh.regions import wall_regions

    region, height = wall_regions(mesh)
    layer = np.asarray(mesh.layer, float)
    depth = layer / max(float(layer.max()), 1.0)
    return regional_gains(region, height, **values, depth=depth, transmural=float(transmural))


def build_scene(config: dict, mesh: Mesh | None = None) -> Scene:
    """Mesh, model and solver options for a validated config.

    ``mesh`` replaces the configured geometry (e.g. a patient-adapted heart)
    while keeping the configured material.
    """
    mesh = build_mesh(config) if mesh is None else mesh
    mat, sim = config["material"], config["simulation"]
    stiffness = {_KINDS[k]: float(v) for k, v in (mat.get("stiffness") or {}).items() if v is not None}
    weights = {_KINDS[k]: float(v) for k, v in (mat.get("kind_weights") or {}).items()} or None
    beat = config.get("heartbeat", {})
    activation = eps = None
    if beat.get("enabled") and mesh.fibres is not None and mesh.transmural is not None:
        activation = Activation(period=beat["period"], systole=beat["systole"], relaxation=beat["relaxation"])
        eps = active_strain(mesh.points, mesh.springs, mesh.fibres, mesh.transmural,
                            fibre=beat["fibre"], sheet=beat["sheet"], cross=beat["cross"],
                            gains=_node_gains(mesh, beat.get("gains"), beat.get("transmural", 0.0)))
    anchors = config.get("anchors", {})
    if anchors.get("region", "base") == "apex":
        from dataclasses import replace

        from heartsteer.mesh.surfaces import apex_anchor_nodes

        mesh = replace(mesh, anchors=apex_anchor_nodes(mesh, radius=anchors.get("apex_radius", 10.0)))
    model = build_model(
        mesh,
        density=mat["density"],
        stiffness=stiffness or None,
        youngs_modulus=mat.get("youngs_modulus"),
        kind_weights=weights,
        damping_ratio=mat.get("damping_ratio", 0.0),
        gravity=np.asarray(sim.get("gravity", [0.0, 0.0, 0.0]), float),
        drag=sim.get("drag", 0.0),
        anchor_stiffness=anchors.get("stiffness", 0.0),
        anchor_damping_ratio=anchors.get("damping_ratio", 1.0),
        activation=activation,
        activation_strain=eps,
        bulk_modulus=_bulk_modulus(mat),
        volume_floor=float(mat.get("volume_floor", 0.8)),
    )
    s = config.get("solver", {})
    solver = SolverOptions(rtol=s.get("rtol", 1e-6), atol=s.get("atol", 0.0),
                           position_tol=s.get("position_tol", 0.0),
                           max_iterations=s.get("max_iterations", 500),
                           speed_limit=s.get("speed_limit", 1e5))
    return Scene(mesh=mesh, model=model, solver=solver)


def model_arrays(model: Model) -> tuple[dict, dict]:
    """The ``/mesh`` and ``/springs`` groups of a trajectory file for a model."""
    mesh = {"points": model.rest_points, "cells": model.cells, "node_labels": model.node_labels,
            "mass": model.mass, "fixed": model.fixed}
    if len(model.anchor_nodes):
        mesh["anchors"] = model.anchor_nodes
    springs = {"index": model.spring_index, "rest_length": model.rest_length,
               "stiffness": model.stiffness, "damping": model.damping, "kind": model.spring_kind,
               "activation_strain": model.activation_strain}
    return mesh, springs


def pilot_coefficients(config: dict) -> dict[str, float]:
    """The heart scene config's pilot coefficients
    (:data:`heartsteer.registration.pilot_fit.PILOT_COEFFICIENTS`), stiffness scale 1."""
    from heartsteer.dynamics import GAIN_KEYS

    beat = config["heartbeat"]
    gains = {**GAIN_KEYS, **(beat.get("gains") or {})}
    return {**{k: float(v) for k, v in gains.items()}, "systole": float(beat["systole"]),
            "relaxation": float(beat["relaxation"]), "stiffness_scale": 1.0}


def _bulk_modulus(material: dict) -> float:
    """κ = ``bulk_ratio`` × ``youngs_modulus``, Pa (0 without a ratio)."""
    ratio = float(material.get("bulk_ratio", 0.0) or 0.0)
    if ratio == 0.0:
        return 0.0
    modulus = material.get("youngs_modulus")
    if modulus is None:
        raise ConfigError("config key material.bulk_ratio: a volume term needs material.youngs_modulus")
    return ratio * float(modulus)


def pilot_overrides(coefficients: dict[str, float], config: dict) -> dict:
    """The config fragment that gives a heart scene config these pilot coefficients.

    The stiffness scale multiplies the config's ``material.youngs_modulus``.

    Raises
    ------
    ConfigError
        If the scale is not 1 and the config sets no Young's modulus to scale.
    """
    from heartsteer.dynamics import GAIN_KEYS

    over: dict = {"heartbeat": {"systole": float(coefficients["systole"]),
                                "relaxation": float(coefficients["relaxation"]),
                                "gains": {k: float(coefficients[k]) for k in GAIN_KEYS}}}
    scale = float(coefficients.get("stiffness_scale", 1.0))
    modulus = config["material"].get("youngs_modulus")
    if modulus is None:
        if scale != 1.0:
            raise ConfigError("config key material.youngs_modulus: a pilot stiffness scale needs a Young's modulus")
    else:
        over["material"] = {"youngs_modulus": float(modulus) * scale}
    return over
