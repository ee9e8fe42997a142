"""Options of the register stage: the ``register:`` section of a config, its schema and defaults.

:data:`REGISTER_SCHEMA` (JSON-Schema 2020-12) gives every key a description and a
default; :func:`register_options` validates a mapping against it (unknown keys are
an error naming the key) and returns a :class:`RegisterOptions` with the defaults
filled in. Core functions take the dataclass, never the mapping.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import jsonschema

from heartsteer.errors import ConfigError

__all__ = ["REGISTER_SCHEMA", "RegisterOptions", "register_options"]

_TYPES = ["lv_endo", "lv_epi", "rv_endo", "rv_epi"]

#: JSON-Schema of the ``register:`` section. Every key has a description and a default.
REGISTER_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "register",
    "description": "Registration of the generic heart to a patient's contours, and image targets.",
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "ed_frame": {
            "type": "integer",
            "minimum": 0,
            "default": 0,
            "description": "Image frame of end-diastole (0-based); the mesh is fitted to it and it maps to "
            "simulation time 0.",
        },
        "template_rv_arc_apex_deg": {
            "type": "array",
            "items": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 300},
            "default": [150.0, 100.0, 50.0],
            "description": "Generic hearts to choose from, by the angle between their RV insertion lines on the "
            "RV apex ring (mesh.rv_arc_apex_deg; 150 = along meridians, as at the base): the one "
            "whose similarity fit leaves the RV endocardium closest to the end-diastolic contours "
            "is registered (RVs narrow toward the apex by different amounts: the real study's "
            "from 127 to 53 degrees, our phantoms' from 156 to 74). Empty, or mesh.rv_arc_apex_deg "
            "set in the config: the configured heart.",
        },
        "template_rv_apex_fraction": {
            "type": "array",
            "items": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1},
            "default": [0.2, 0.14],
            "description": "Heights of the generic heart's RV apex (mesh.rv_apex_fraction, a fraction of the "
            "LV's apex-to-base length; 0.2 is the generic heart's), tried in turn: the heart is "
            "registered with the first, and while its pilot leaves RV contours unreached at some "
            "frame (an apical short-axis slice whose RV it does not reach gets no RV targets "
            "there: RVs reach toward the apex by different amounts), registered again (fit, "
            "pilot, targets) with the next; the try whose pilot misses the fewest, then lies "
            "nearest, is kept. Only the first with --pilot. Empty, or mesh.rv_apex_fraction set "
            "in the config: the configured height.",
        },
        "apex_from_taper": {
            "type": "boolean",
            "default": True,
            "description": "Without long-axis contours, stretch (or shorten) the LV below the most "
            "apical short-axis slice in the nonrigid fit so that its endocardial tip "
            "reaches the apex extrapolated from the cavity sections' taper "
            "(heartsteer.registration.frame.apex_levels), the epicardium moving with "
            "it. Off: the generic heart's shape decides where the apex lies below "
            "the stack.",
        },
        "apex_weight": {
            "type": "number",
            "minimum": 0,
            "default": 1.0,
            "description": "apex_from_taper: weight of each pulled node, as an image point's (times the "
            "surface's mean edge length).",
        },
        "min_slices": {
            "type": "integer",
            "minimum": 2,
            "default": 3,
            "description": "Fewest short-axis slices with a closed LV endocardium at end-diastole.",
        },
        "base_margin": {
            "type": "number",
            "minimum": 0,
            "maximum": 2,
            "default": 0.5,
            "description": "Base plane above the highest point of the most basal complete LV ring, in "
            "slice spacings along the long axis (used when there are no mitral valve "
            "points).",
        },
        "use_valves": {
            "type": "boolean",
            "default": True,
            "description": "Take the base level from MITRAL_VALVE landmarks when the contours have them.",
        },
        "use_long_axis": {
            "type": "boolean",
            "default": True,
            "description": "Fit the long-axis (LAX_) contours too, image to model only.",
        },
        "long_axis_weight": {
            "type": "number",
            "minimum": 0,
            "default": 1.0,
            "description": "Weight of a long-axis contour point relative to a short-axis one.",
        },
        "rv_epi_weight": {
            "type": "number",
            "minimum": 0,
            "default": 0.5,
            "description": "Weight of the RV epicardium (free wall outside) relative to the other types.",
        },
        "symmetric_weight": {
            "type": "number",
            "minimum": 0,
            "default": 1.0,
            "description": "Weight of the model-to-image direction (per mm of model contour) relative "
            "to the image-to-model one (per mm of image contour).",
        },
        "huber_mm": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 3.0,
            "description": "In-plane distance (mm) beyond which a correspondence counts linearly (Huber "
            "loss), so stray contour points do not dominate.",
        },
        "base_sigma_mm": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 4.0,
            "description": "Uncertainty of the base level (mm): how strongly the similarity keeps the "
            "model's base plane at the frame's base level when it does not hold it "
            "(hold_base).",
        },
        "hold_base": {
            "type": "string",
            "enum": ["auto", "always", "never"],
            "default": "auto",
            "description": "Whether the similarity holds the model's base plane exactly at the frame's "
            "base level (the valves, else base_margin above the top of the most basal "
            "complete LV ring) instead of trading it against the contours (base_sigma_mm). "
            "auto: hold "
            "it when no long-axis contours are fitted, since short-axis slices do not see "
            "the base and their pull on it is only the generic shape's taper.",
        },
        "anisotropy_sigma": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 0.15,
            "description": "Uncertainty of log(axial scale / radial scale) in the similarity fit.",
        },
        "similarity_iterations": {
            "type": "integer",
            "minimum": 1,
            "default": 20,
            "description": "Gauss-Newton (ICP) iterations of the similarity fit, each with its "
            "pairs "
            "found again; then the last pairs are kept and the fit runs to "
            "convergence.",
        },
        "nonrigid_iterations": {
            "type": "integer",
            "minimum": 0,
            "default": 12,
            "description": "Gauss-Newton (ICP) iterations of the smooth nonrigid fit, each with "
            "its pairs found again (0: similarity only); then the last pairs are "
            "kept and the fit runs to convergence (nonrigid_tolerance_mm).",
        },
        "nonrigid_tolerance_mm": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 1.0e-4,
            "description": "The nonrigid fit has converged when a step with its last pairs "
            "moves no node by more than this (mm).",
        },
        "barrier": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 1.0,
            "description": "Weight of the nonrigid fit's barrier that keeps every tetrahedron above "
            "min_volume_ratio and its principal stretches within max_stretch (per mm³ of "
            "tetrahedron, relative to the data weight per volume).",
        },
        "smoothness": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 1.0,
            "description": "Weight of the bending energy (squared Laplacian of the node displacements) in "
            "the nonrigid fit; larger is smoother and less exact.",
        },
        "membrane": {
            "type": "number",
            "minimum": 0,
            "default": 0.005,
            "description": "Weight of the membrane energy (squared gradient of the node displacements) in "
            "the nonrigid fit, relative to the bending energy's scale: it resists local "
            "stretch.",
        },
        "smoothing_length_mm": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 12.0,
            "description": "Length (mm) over which the nonrigid displacement may bend freely: the "
            "bending energy is scaled by its fourth power.",
        },
        "transmural_coupling": {
            "type": "number",
            "exclusiveMinimum": 0,
            "maximum": 1,
            "default": 0.1,
            "description": "Weight of the bending energy's edges between adjacent layers of a "
            "wall, "
            "relative to the edges within a layer (1: one uniform Laplacian). "
            "Below 1 each layer bends as a smooth sheet while the wall may "
            "thicken or thin, so that the fit is not pulled toward the "
            "template's wall thickness.",
        },
        "min_volume_ratio": {
            "type": "number",
            "exclusiveMinimum": 0,
            "maximum": 1,
            "default": 0.25,
            "description": "Smallest tetrahedron volume after / before the nonrigid fit: its "
            "barrier grows without bound there.",
        },
        "max_stretch": {
            "type": "number",
            "minimum": 1,
            "default": 2.5,
            "description": "Largest principal stretch (and 1/smallest) of any tetrahedron in the nonrigid "
            "fit, relative to the similarity-aligned mesh: its barrier grows without bound "
            "there.",
        },
        "pilot_min_volume_ratio": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "maximum": 1,
            "default": 0.35,
            "description": "The pilot on the adapted mesh must keep every tetrahedron above "
            "this "
            "fraction of its rest volume, or the warp is backed off as when the "
            "pilot diverges: a tetrahedron the beat flattens further snaps "
            "through "
            "under the slightest control (the real study's LV base is squeezed "
            "to "
            "0.20). null: only divergence counts.",
        },
        "local_backoffs": {
            "type": "integer",
            "minimum": 0,
            "default": 6,
            "description": "When the pilot fails, halve the warp this many times around the node where "
            "it failed (a 25 mm cosine bump on the generic mesh) before backing the "
            "whole "
            "warp off. The real study then keeps its full fit away from the LV base (ED "
            "contour distances 1.19 / 0.82 / 3.0 mm instead of 2.09 / 1.62 / 5.0 with "
            "the "
            "whole warp halved). 0: back the whole warp off at once.",
        },
        "tune_pilot": {
            "type": "boolean",
            "default": True,
            "description": "Fit the pilot's own coefficients to the patient before targets are derived "
            "(heartsteer.registration.pilot_fit, pilot_fit_method); written to "
            "register/pilot.yaml. The generic beat ejects about 55 % whatever the "
            "patient; the tuned pilot contracts as far as the patient's images do "
            "(bench/population.py: the LV EF error falls by about half on the tune "
            "seeds). It copies the images' contraction, our segmentation's errors "
            "included. false: the config's (generic) coefficients.",
        },
        "pilot_fit_gradient": {
            "type": "boolean",
            "default": False,
            "description": "pilot_fit_method contraction: also match the LV's systolic wall "
            "thickening from base to apex (basal half of the short-axis "
            "slices minus apical half) with the apex_to_base gain gradient. "
            "Off: on the tune seeds it made the EF errors larger.",
        },
        "pilot_fit_method": {
            "enum": ["contraction", "compass"],
            "default": "contraction",
            "description": "tune_pilot: contraction scales the LV (free wall and septum together) "
            "and RV (free wall) active-strain gains until the pilot's cavities "
            "contract as far as the images' do, on the same short-axis sections "
            "(heartsteer.registration.pilot_fit.match_contraction: a secant search, "
            "stopped short of a gain at which the pilot fails); compass fits all "
            "seven coefficients to the contour distances and volume curves by a "
            "pattern search (tune_pilot).",
        },
        "pilot_fit_runs": {
            "type": "integer",
            "minimum": 1,
            "default": 16,
            "description": "tune_pilot: most pilot runs the search may spend (each at pilot_fit_dt).",
        },
        "pilot_fit_frames": {
            "type": "integer",
            "minimum": 1,
            "default": 8,
            "description": "tune_pilot: image frames (besides end-diastole, spread over the cycle) "
            "the distance is measured at.",
        },
        "pilot_fit_dt": {
            "type": "number",
            "exclusiveMinimum": 0,
            "maximum": 0.01,
            "default": 0.004,
            "description": "tune_pilot: time step of the search's pilot runs, s (the pilot itself then "
            "runs at simulation.dt).",
        },
        "band": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 0.5,
            "description": "Targets: surface nodes within this many slice spacings of a slice plane get an "
            "in-plane target from it.",
        },
        "band_mm": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "default": None,
            "description": "Targets: the band half-width in mm (overrides band).",
        },
        "target_types": {
            "type": "array",
            "items": {"enum": _TYPES},
            "uniqueItems": True,
            "minItems": 1,
            "default": ["lv_endo", "lv_epi", "rv_endo"],
            "description": "Contour types that give targets.",
        },
        "correspondence": {
            "enum": ["arc_length", "closest"],
            "default": "closest",
            "description": "Targets: how a model contour point finds its image point on a closed "
            "contour: by relative arc length after aligning start and orientation, or "
            "the closest point. Open image contours always use the closest point.",
        },
        "max_shift_mm": {
            "type": "number",
            "exclusiveMinimum": 0,
            "default": 6.0,
            "description": "Targets: drop correspondences that would move a point farther than this (mm): "
            "the pilot is already within a few mm of the contours, so a longer shift "
            "matches a contour point to the wrong part of the image contour and would "
            "tear the wall.",
        },
        "outlier_mm": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "default": 3.0,
            "description": "Targets: drop a node's target when its shift differs by more than this (mm) "
            "from the median shift of its outlier_neighbours nearest target nodes on the "
            "same slice (a contour point matched to the wrong part of the image contour "
            "would tear the wall). null: keep every target.",
        },
        "target_spacing_mm": {
            "type": ["number", "null"],
            "exclusiveMinimum": 0,
            "default": 10.0,
            "description": "Targets: control nodes at least this far apart (mm, on the "
            "end-diastolic mesh); the control spreads each one's force over "
            "the wall between them. null: every surface node near a slice.",
        },
        "outlier_neighbours": {
            "type": "integer",
            "minimum": 2,
            "default": 8,
            "description": "Targets: nodes whose median shift a target is checked against.",
        },
        "min_weight": {
            "type": "number",
            "minimum": 0,
            "maximum": 1,
            "default": 0.1,
            "description": "Targets: weight of a node at the band's edge (1 on the plane).",
        },
        "phase_alignment": {
            "enum": ["lv_area", "linear"],
            "default": "lv_area",
            "description": "How image frames map to simulation time. linear: by the fraction of the "
            "cycle. lv_area: then warped piecewise-linearly so that the LV cavity area "
            "curve of the images (summed over the short-axis slices with a closed LV in "
            "every frame) falls through and rises back through each of phase_levels, "
            "and "
            "reaches its minimum, when the pilot's cut through the same planes does "
            "(heartsteer.registration.phase; linear when there is no systole to align). "
            "The real study relaxes 60-100 ms later than the generic beat: aligned, its "
            "pilot comes 0.2 mm closer to the LV contours.",
        },
        "phase_levels": {
            "type": "array",
            "items": {"type": "number", "exclusiveMinimum": 0, "exclusiveMaximum": 1},
            "minItems": 1,
            "uniqueItems": True,
            "default": [0.3, 0.6, 0.85],
            "description": "phase_alignment lv_area: levels of the normalized LV cavity area (1 at "
            "end-diastole, 0 at end-systole) whose crossings are matched.",
        },
        "include_ed_frame": {
            "type": "boolean",
            "default": False,
            "description": "Targets: also give targets at end-diastole (simulation time 0, where the "
            "pilot starts on the fitted mesh).",
        },
    },
}


@dataclass(frozen=True)
class RegisterOptions:
    """Validated register options; see :data:`REGISTER_SCHEMA` for each field."""

    ed_frame: int = 0
    template_rv_arc_apex_deg: tuple[float, ...] = (150.0, 100.0, 50.0)
    template_rv_apex_fraction: tuple[float, ...] = (0.2, 0.14)
    apex_from_taper: bool = True
    apex_weight: float = 1.0
    min_slices: int = 3
    base_margin: float = 0.5
    use_valves: bool = True
    use_long_axis: bool = True
    long_axis_weight: float = 1.0
    rv_epi_weight: float = 0.5
    symmetric_weight: float = 1.0
    huber_mm: float = 3.0
    base_sigma_mm: float = 4.0
    hold_base: str = "auto"
    anisotropy_sigma: float = 0.15
    similarity_iterations: int = 20
    nonrigid_iterations: int = 12
    nonrigid_tolerance_mm: float = 1.0e-4
    barrier: float = 1.0
    smoothness: float = 1.0
    membrane: float = 0.005
    smoothing_length_mm: float = 12.0
    transmural_coupling: float = 0.1
    min_volume_ratio: float = 0.25
    max_stretch: float = 2.5
    pilot_min_volume_ratio: float | None = 0.35
    local_backoffs: int = 6
    tune_pilot: bool = True
    pilot_fit_method: str = "contraction"
    pilot_fit_gradient: bool = False
    pilot_fit_runs: int = 16
    pilot_fit_frames: int = 8
    pilot_fit_dt: float = 0.004
    band: float = 0.5
    band_mm: float | None = None
    target_types: tuple[str, ...] = ("lv_endo", "lv_epi", "rv_endo")
    correspondence: str = "closest"
    max_shift_mm: float = 6.0
    outlier_mm: float | None = 3.0
    outlier_neighbours: int = 8
    target_spacing_mm: float | None = 10.0
    min_weight: float = 0.1
    phase_alignment: str = "lv_area"
    phase_levels: tuple[float, ...] = (0.3, 0.6, 0.85)
    include_ed_frame: bool = False

    def to_dict(self) -> dict:
        d = asdict(self)
        d["target_types"] = list(self.target_types)
        d["phase_levels"] = list(self.phase_levels)
        d["template_rv_arc_apex_deg"] = list(self.template_rv_arc_apex_deg)
        d["template_rv_apex_fraction"] = list(self.template_rv_apex_fraction)
        return d


def _check_defaults() -> None:
    props = REGISTER_SCHEMA["properties"]
    names = {f.name for f in fields(RegisterOptions)}
    assert names == set(props), names ^ set(props)


_check_defaults()


def register_options(config: dict | None = None, **overrides) -> RegisterOptions:
    """Validate a ``register:`` mapping (and keyword overrides) and fill in the defaults.

    Raises
    ------
    ConfigError
        Naming the first bad key, e.g. ``config key register.band: -1 is less than or
        equal to the minimum of 0`` or ``config key register.bnad: unknown key``.
    """
    if config is None:
        config = {}
    if not isinstance(config, dict):
        raise ConfigError(f"config key register: expected a mapping, got {type(config).__name__}")
    merged = {**config, **overrides}
    for key in merged:
        if key not in REGISTER_SCHEMA["properties"]:
            raise ConfigError(f"config key register.{key}: unknown key")
        if isinstance(merged[key], float) and not math.isfinite(merged[key]):
            raise ConfigError(f"config key register.{key}: {merged[key]} is not a finite number")
    validator = jsonschema.Draft202012Validator(REGISTER_SCHEMA)
    errors = sorted(validator.iter_errors(merged), key=lambda e: list(e.absolute_path))
    if errors:
        err = errors[0]
        key = ".".join(str(p) for p in err.absolute_path)
        raise ConfigError(f"config key register{'.' + key if key else ''}: {err.message}")
    values = {k: v["default"] for k, v in REGISTER_SCHEMA["properties"].items()}
    values.update(merged)
    values["target_types"] = tuple(values["target_types"])
    values["phase_levels"] = tuple(float(x) for x in values["phase_levels"])
    values["template_rv_arc_apex_deg"] = tuple(float(x) for x in values["template_rv_arc_apex_deg"])
    values["template_rv_apex_fraction"] = tuple(float(x) for x in values["template_rv_apex_fraction"])
    return RegisterOptions(**values)
