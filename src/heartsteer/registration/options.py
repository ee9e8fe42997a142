"""Options of the register stage: the ``register:`` section of a config, its schema and defaults.

:class:`RegisterOptions` declares every key with its default, description and bounds
(:func:`heartsteer.options.opt`); :data:`REGISTER_SCHEMA` (JSON-Schema 2020-12) is
generated from it, and :func:`register_options` reads a mapping with
:func:`heartsteer.options.from_mapping` (unknown keys are an error naming the key) and
returns a :class:`RegisterOptions` with the defaults filled in. Core functions take the
dataclass, never the mapping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from heartsteer.options import from_mapping, json_schema, opt, to_mapping

__all__ = ["REGISTER_SCHEMA", "RegisterOptions", "register_options"]


@dataclass(frozen=True)
class RegisterOptions:
    """Registration of the generic heart to a patient's contours, and image targets."""

    ed_frame: int = opt(0,
        "Image frame of end-diastole (0-based); the mesh is fitted to it and it maps to simulation time 0.",
        minimum=0)
    template_rv_arc_apex_deg: tuple[float, ...] = opt((150.0, 100.0, 50.0),
        "Generic hearts to choose from, by the angle between their RV insertion lines on the RV apex ring "
        "(mesh.rv_arc_apex_deg; 150 = along meridians, as at the base): the one whose similarity fit leaves the "
        "RV endocardium closest to the end-diastolic contours is registered (RVs narrow toward the apex by "
        "different amounts, the real study's and our phantoms' among them). Empty, or "
        "mesh.rv_arc_apex_deg set in the config: the configured heart.",
        items={"exclusive_minimum": 0, "exclusive_maximum": 300})
    template_rv_apex_fraction: tuple[float, ...] = opt((0.2, 0.14),
        "Heights of the generic heart's RV apex (mesh.rv_apex_fraction, a fraction of the LV's apex-to-base "
        "length; 0.2 is the generic heart's), tried in turn: the heart is registered with the first, and while "
        "its pilot leaves RV contours unreached at some frame (an apical short-axis slice whose RV it does not "
        "reach gets no RV targets there: RVs reach toward the apex by different amounts), registered again (fit, "
        "pilot, targets) with the next; the try whose pilot misses the fewest, then lies nearest, is kept. Only "
        "the first with --pilot. Empty, or mesh.rv_apex_fraction set in the config: the configured height.",
        items={"exclusive_minimum": 0, "exclusive_maximum": 1})
    apex_from_taper: bool = opt(True,
        "Without long-axis contours, stretch (or shorten) the LV below the most apical short-axis slice in the "
        "nonrigid fit so that its endocardial tip reaches the apex extrapolated from the cavity sections' taper "
        "(heartsteer.registration.frame.apex_levels), the epicardium moving with it. Off: the generic heart's "
        "shape decides where the apex lies below the stack.")
    apex_weight: float = opt(1.0,
        "apex_from_taper: weight of each pulled node, as an image point's (times the surface's mean edge length).",
        minimum=0)
    min_slices: int = opt(3,
        "Fewest short-axis slices with a closed LV endocardium at end-diastole.",
        minimum=2)
    base_margin: float = opt(0.5,
        "Base plane above the highest point of the most basal complete LV ring, in slice spacings along the long "
        "axis (used when there are no mitral valve points).",
        minimum=0, maximum=2)
    use_valves: bool = opt(True,
        "Take the base level from MITRAL_VALVE landmarks when the contours have them.")
    use_long_axis: bool = opt(True,
        "Fit the long-axis (LAX_) contours too, image to model only.")
    long_axis_weight: float = opt(1.0,
        "Weight of a long-axis contour point relative to a short-axis one.",
        minimum=0)
    rv_epi_weight: float = opt(0.5,
        "Weight of the RV epicardium (free wall outside) relative to the other types.",
        minimum=0)
    symmetric_weight: float = opt(1.0,
        "Weight of the model-to-image direction (per mm of model contour) relative to the image-to-model one (per"
        " mm of image contour).",
        minimum=0)
    huber_mm: float = opt(3.0,
        "In-plane distance (mm) beyond which a correspondence counts linearly (Huber loss), so stray contour "
        "points do not dominate.",
        exclusive_minimum=0)
    base_sigma_mm: float = opt(4.0,
        "Uncertainty of the base level (mm): how strongly the similarity keeps the model's base plane at the "
        "frame's base level when it does not hold it (hold_base).",
        exclusive_minimum=0)
    hold_base: str = opt("auto",
        "Whether the similarity holds the model's base plane exactly at the frame's base level (the valves, else "
        "base_margin above the top of the most basal complete LV ring) instead of trading it against the contours"
        " (base_sigma_mm). auto: hold it when no long-axis contours are fitted, since short-axis slices do not "
        "see the base and their pull on it is only the generic shape's taper.",
        choices=("auto", "always", "never"))
    anisotropy_sigma: float = opt(0.15,
        "Uncertainty of log(axial scale / radial scale) in the similarity fit.",
        exclusive_minimum=0)
    similarity_iterations: int = opt(20,
        "Gauss-Newton (ICP) iterations of the similarity fit, each with its pairs found again; then the last "
        "pairs are kept and the fit runs to convergence.",
        minimum=1)
    nonrigid_iterations: int = opt(12,
        "Gauss-Newton (ICP) iterations of the smooth nonrigid fit, each with its pairs found again (0: similarity"
        " only); then the last pairs are kept and the fit runs to convergence (nonrigid_tolerance_mm).",
        minimum=0)
    nonrigid_tolerance_mm: float = opt(0.0001,
        "The nonrigid fit has converged when a step with its last pairs moves no node by more than this (mm).",
        exclusive_minimum=0)
    barrier: float = opt(1.0,
        "Weight of the nonrigid fit's barrier that keeps every tetrahedron above min_volume_ratio and its "
        "principal stretches within max_stretch (per mm³ of tetrahedron, relative to the data weight per volume).",
        exclusive_minimum=0)
    smoothness: float = opt(1.0,
        "Weight of the bending energy (squared Laplacian of the node displacements) in the nonrigid fit; larger "
        "is smoother and less exact.",
        exclusive_minimum=0)
    membrane: float = opt(0.005,
        "Weight of the membrane energy (squared gradient of the node displacements) in the nonrigid fit, relative"
        " to the bending energy's scale: it resists local stretch.",
        minimum=0)
    smoothing_length_mm: float = opt(12.0,
        "Length (mm) over which the nonrigid displacement may bend freely: the bending energy is scaled by its "
        "fourth power.",
        exclusive_minimum=0)
    transmural_coupling: float = opt(0.1,
        "Weight of the bending energy's edges between adjacent layers of a wall, relative to the edges within a "
        "layer (1: one uniform Laplacian). Below 1 each layer bends as a smooth sheet while the wall may thicken "
        "or thin, so that the fit is not pulled toward the template's wall thickness.",
        exclusive_minimum=0, maximum=1)
    min_volume_ratio: float = opt(0.25,
        "Smallest tetrahedron volume after / before the nonrigid fit: its barrier grows without bound there.",
        exclusive_minimum=0, maximum=1)
    max_stretch: float = opt(2.5,
        "Largest principal stretch (and 1/smallest) of any tetrahedron in the nonrigid fit, relative to the "
        "similarity-aligned mesh: its barrier grows without bound there.",
        minimum=1)
    pilot_min_volume_ratio: float | None = opt(0.35,
        "The pilot on the adapted mesh must keep every tetrahedron above this fraction of its rest volume, or the"
        " warp is backed off as when the pilot diverges: a tetrahedron the beat flattens further snaps through "
        "under the slightest control (the real study's LV base is squeezed far below it). null: only divergence "
        "counts.",
        nullable=True, exclusive_minimum=0, maximum=1)
    local_backoffs: int = opt(6,
        "When the pilot fails, halve the warp this many times around the node where it failed (a 25 mm cosine "
        "bump on the generic mesh) before backing the whole warp off. The real study then keeps its full fit away"
        " from the LV base (closer ED contour distances than with the whole warp halved). 0: back the whole warp "
        "off at once.",
        minimum=0)
    pilot_contraction_backoffs: tuple[float, ...] = opt((0.5, 0.3),
        "When the pilot fails on every adapted mesh (every warp fraction, after the local back-offs) with the "
        "config's active contraction, register again with the LV, septum and RV gains scaled by each of these in "
        "turn (a heart whose shape buckles under the generic beat), the tuned pilot then starting from there. "
        "Empty: fail at once.",
        items={"exclusive_minimum": 0, "exclusive_maximum": 1})
    tune_pilot: bool = opt(True,
        "Fit the pilot's own coefficients to the patient before targets are derived "
        "(heartsteer.registration.pilot_fit, pilot_fit_method); written to register/pilot.yaml. The generic beat "
        "ejects the same fraction whatever the patient; the tuned pilot contracts as far as the patient's images "
        "do (bench/population.py measures the LV EF error on the tune seeds). It copies the images' "
        "contraction, our segmentation's errors included. false: the config's (generic) coefficients.")
    pilot_fit_method: str = opt("contraction",
        "tune_pilot: contraction scales the LV (free wall and septum together) and RV (free wall) active-strain "
        "gains until the pilot's cavities contract as far as the images' do, on the same short-axis sections "
        "(heartsteer.registration.pilot_fit.match_contraction: a secant search, stopped short of a gain at which "
        "the pilot fails); compass fits all seven coefficients to the contour distances and volume curves by a "
        "pattern search (tune_pilot).",
        choices=("contraction", "compass"))
    pilot_fit_gradient: bool = opt(False,
        "pilot_fit_method contraction: also match the LV's systolic wall thickening from base to apex (basal half"
        " of the short-axis slices minus apical half) with the apex_to_base gain gradient. Off: on the tune seeds"
        " it made the EF errors larger.")
    pilot_fit_runs: int = opt(16,
        "tune_pilot: most pilot runs the search may spend (each at pilot_fit_dt).",
        minimum=1)
    pilot_fit_frames: int = opt(8,
        "tune_pilot: image frames (besides end-diastole, spread over the cycle) the distance is measured at.",
        minimum=1)
    pilot_fit_dt: float = opt(0.004,
        "tune_pilot: time step of the search's pilot runs, s (the pilot itself then runs at simulation.dt).",
        exclusive_minimum=0, maximum=0.01)
    band: float = opt(0.5,
        "Targets: surface nodes within this many slice spacings of a slice plane get an in-plane target from it.",
        exclusive_minimum=0)
    band_mm: float | None = opt(None,
        "Targets: the band half-width in mm (overrides band).",
        nullable=True, exclusive_minimum=0)
    target_types: tuple[str, ...] = opt(("lv_endo", "lv_epi", "rv_endo"),
        "Contour types that give targets.",
        items={"choices": ("lv_endo", "lv_epi", "rv_endo", "rv_epi")}, unique=True, min_items=1)
    correspondence: str = opt("closest",
        "Targets: how a model contour point finds its image point on a closed contour: by relative arc length "
        "after aligning start and orientation, or the closest point. Open image contours always use the closest "
        "point.",
        choices=("arc_length", "closest"))
    max_shift_mm: float = opt(6.0,
        "Targets: drop correspondences that would move a point farther than this (mm): the pilot is already "
        "within a few mm of the contours, so a longer shift matches a contour point to the wrong part of the "
        "image contour and would tear the wall.",
        exclusive_minimum=0)
    outlier_mm: float | None = opt(3.0,
        "Targets: drop a node's target when its shift differs by more than this (mm) from the median shift of its"
        " outlier_neighbours nearest target nodes on the same slice (a contour point matched to the wrong part of"
        " the image contour would tear the wall). null: keep every target.",
        nullable=True, exclusive_minimum=0)
    outlier_neighbours: int = opt(8,
        "Targets: nodes whose median shift a target is checked against.",
        minimum=2)
    target_spacing_mm: float | None = opt(10.0,
        "Targets: control nodes at least this far apart (mm, on the end-diastolic mesh); the control spreads each"
        " one's force over the wall between them. null: every surface node near a slice.",
        nullable=True, exclusive_minimum=0)
    min_weight: float = opt(0.1,
        "Targets: weight of a node at the band's edge (1 on the plane).",
        minimum=0, maximum=1)
    phase_alignment: str = opt("lv_area",
        "How image frames map to simulation time. linear: by the fraction of the cycle. lv_area: then warped "
        "piecewise-linearly so that the LV cavity area curve of the images (summed over the short-axis slices "
        "with a closed LV in every frame) falls through and rises back through each of phase_levels, and reaches "
        "its minimum, when the pilot's cut through the same planes does (heartsteer.registration.phase; linear "
        "when there is no systole to align). The real study relaxes later than the generic beat: "
        "aligned, its pilot comes closer to the LV contours.",
        choices=("lv_area", "linear"))
    phase_levels: tuple[float, ...] = opt((0.3, 0.6, 0.85),
        "phase_alignment lv_area: levels of the normalized LV cavity area (1 at end-diastole, 0 at end-systole) "
        "whose crossings are matched.",
        items={"exclusive_minimum": 0, "exclusive_maximum": 1}, min_items=1, unique=True)
    include_ed_frame: bool = opt(False,
        "Targets: also give targets at end-diastole (simulation time 0, where the pilot starts on the fitted "
        "mesh).")

    def to_dict(self) -> dict:
        """The options as the ``register:`` mapping (lists for the tuples)."""
        return to_mapping(self)


#: JSON-Schema of the ``register:`` section, generated from :class:`RegisterOptions`.
#: Every key has a description and a default.
REGISTER_SCHEMA: dict[str, Any] = json_schema(RegisterOptions, title="register")


def register_options(config: dict | None = None, **overrides) -> RegisterOptions:
    """Validate a ``register:`` mapping (and keyword overrides) and fill in the defaults.

    Raises
    ------
    ConfigError
        Naming the first bad key, e.g. ``config key register.band: -1 is less than or
        equal to the minimum of 0`` or ``config key register.bnad: unknown key``.
    """
    if config is not None and not isinstance(config, dict):
        from_mapping(RegisterOptions, config, "register")  # raises, naming the section
    return from_mapping(RegisterOptions, {**(config or {}), **overrides}, "register")
