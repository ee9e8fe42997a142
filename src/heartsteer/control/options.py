"""Options of the control stage: the ``control:`` section of a scene or patient config.

:class:`ControlOptions` mirrors the section one to one: each subsection (``window:``,
``seek_angle:``, ``spread:``, ``image:``, ...) is a field holding its own options class,
and every key is declared with its default, description and bounds
(:func:`heartsteer.options.opt`). :data:`CONTROL_SCHEMA` (JSON-Schema 2020-12) is
generated from it; :func:`control_options` reads a section (a plain dict, as read from
YAML by the CLI) with :func:`heartsteer.options.from_mapping`, fills the defaults and
returns a frozen :class:`ControlOptions`. Code reads the options as the YAML nests them
(``options.seek_angle.max_deg``). Errors name the key:
``config key control.seek_angle.max_deg: ...``.

Symbols are those of ARCHITECTURE §8: window ``N = ceil(alpha |q_c - q_d| / h)``,
radius vectors ``R_i = L (q^pilot_{i+1} - q^pilot_i)``, ``K`` seek-angle candidates in
``[-Θ_i, Θ_i]``, cost ``J = β |q_θ - q_d|² + γ |u_θ|²``, force clamp ``F_max``, target
set radius ``r_D``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from heartsteer.options import from_mapping, json_schema, opt, sub, to_mapping

__all__ = ["CONTROL_SCHEMA", "AdjointOptions", "ControlOptions", "FeedforwardOptions", "ImageOptions",
           "LengthRatioOptions", "NaiveOptions", "RetryOptions", "SeekAngleOptions", "SpreadOptions",
           "WindowOptions", "control_options"]


@dataclass(frozen=True)
class WindowOptions:
    """Window of each target. (``control.window:``)"""

    alpha: float = opt(0.01,
        "alpha of the window rule N = ceil(alpha |q_c - q_d| / h), s per mm of drag: a dragged target without an "
        "explicit `window` gets alpha times its distance (the offset length for `offset` targets).",
        exclusive_minimum=0)
    min_steps: int = opt(10,
        "Shortest window, steps: a drag never gets fewer steps than this.",
        minimum=1)
    image_window: float | None = opt(None,
        "Image (slice) targets: window length, s, ending at the frame time. null: from the previous frame's time "
        "(or the run start).",
        nullable=True, exclusive_minimum=0)


@dataclass(frozen=True)
class LengthRatioOptions:
    """The L ratio that scales the pilot's steps into radius vectors. (``control.length_ratio:``)"""

    delta: float = opt(1.0,
        "delta of L = delta |q_0 - q_d| / |q_0 - q^pilot_N|: >1 makes the node cover its distance sooner than the"
        " pilot's timing says.",
        exclusive_minimum=0)
    mode: str = opt("step",
        "window: L fixed at the window start (the paper's formula). step: the same formula re-evaluated every "
        "step, remaining distance over the pilot's remaining displacement (feedback: the node arrives on time and"
        " keeps the pilot's pattern). path: remaining distance over the pilot's remaining path length (arrives on"
        " time going straight; rectifies a meandering pilot).",
        choices=("step", "window", "path"))
    max_growth: float = opt(4.0,
        "In step mode, L never exceeds this many times its value at the window start (a node that falls behind is"
        " not asked to sprint).",
        minimum=1)
    loop_guard: float = opt(0.5,
        "The pilot displacement in L's denominator is at least this fraction of the pilot's (remaining) path "
        "length (a pilot that loops back would otherwise give a huge L).",
        exclusive_minimum=0, maximum=1)
    ramp: float = opt(0.05,
        "Fraction of a window over which L eases in linearly from 1 (the pilot's own step) to its formula, as the"
        " seek angle eases in from start_deg: the node leaves its pilot motion without a jolt (a step change of L"
        " is an impulse, most of the effort of a drag along the pilot's path). 0: at once.",
        minimum=0, maximum=1)
    static_guard: float = opt(0.05,
        "If the pilot's path over the window is shorter than this fraction of the drag distance (it barely "
        "moves), its step profile is replaced by a uniform one; each step is also at least this fraction of the "
        "mean step.",
        minimum=0, maximum=1)


@dataclass(frozen=True)
class SeekAngleOptions:
    """Seek-angle candidates rotating R_i toward the target. (``control.seek_angle:``)"""

    candidates: int = opt(16,
        "K: seek-angle samples in [-Θ_i, Θ_i] (the exact angle toward the target, clamped to the range, is always"
        " added).",
        minimum=1)
    start_deg: float = opt(0.0,
        "Θ at the first step of a window, degrees: early steps keep the pilot's direction.",
        minimum=0, maximum=180)
    max_deg: float = opt(180.0,
        "Θ_max, degrees: the widest seek angle (reached after `ramp` of the window, unless max_factor gives a "
        "smaller one).",
        exclusive_minimum=0, maximum=180)
    ramp: float = opt(1.0,
        "Fraction of the window over which Θ grows linearly from start_deg to its maximum.",
        exclusive_minimum=0, maximum=1)
    max_factor: float | None = opt(2.0,
        "A path's Θ_max is at most this many times the turn the drag needs: the angle, at the window start, "
        "between the pilot's displacement over the window and the direction to the target. With ramp 1 the node "
        "then turns at a steady rate (a near-constant sideways acceleration, whose effort is close to the "
        "minimum). null: max_deg for every path.",
        nullable=True, exclusive_minimum=0)


@dataclass(frozen=True)
class RetryOptions:
    """Bounded retries of windows that missed a target. (``control.retries:``)"""

    max: int = opt(3,
        "Retries of a window whose targets were not all reached (0: none).",
        minimum=0)
    angle_increase_deg: float = opt(30.0,
        "Θ_max grows by this much per retry (capped at 180).",
        minimum=0)
    factor_increase: float = opt(1.5,
        "seek_angle.max_factor is multiplied by this per retry.",
        minimum=1)
    length_factor: float = opt(1.25,
        "delta (hence L) is multiplied by this per retry.",
        minimum=1)


@dataclass(frozen=True)
class SpreadOptions:
    """Spatial spread of each control force (§8.7). (``control.spread:``)"""

    enabled: bool = opt(True,
        "Spread each control node's force over its neighbours (§8.7).")
    radius: float | None = opt(None,
        "Spread radius, mm (geodesic along the springs, rest lengths). null: radius_edges times the median "
        "structural spring length.",
        nullable=True, exclusive_minimum=0)
    radius_edges: float = opt(3.0,
        "Spread radius in structural spring lengths when radius is null.",
        exclusive_minimum=0)
    neighbour_fraction: float = opt(0.5,
        "A node's spread radius is at most this fraction of the (geodesic) distance to the nearest other control "
        "node of its window group, so that patches do not overlap (overlapping patches make the nodes' forces "
        "nearly interchangeable and the coupled solve for them ill-conditioned).",
        exclusive_minimum=0)
    falloff: str = opt("cosine",
        "Weight w(x), x = distance / radius in [0, 1]: cosine (1 + cos pi x)/2, linear 1 - x, gaussian exp(-4.5 "
        "x^2), uniform 1. Weights are normalized so the total force is kept.",
        choices=("cosine", "linear", "gaussian", "uniform"))


@dataclass(frozen=True)
class ImageOptions:
    """The ``control.image:`` subsection: settings that replace the general ones for image (slice) targets."""

    max_deviation: float | None = opt(0.02,
        "max_deviation for image targets, spring lengths per step (the wall between control nodes follows through"
        " the spread; larger pushes tear thin walls).",
        nullable=True, exclusive_minimum=0)
    step: str = opt("predict",
        "step for image targets: predict is one solve per step.",
        choices=("predict", "exact"))
    response: str = opt("diagonal",
        "response for image targets. diagonal is measured once, on the heart without a solve, and follows the "
        "contours as closely as calibrated (on phantom01 and the real study) in much less control "
        "time; with hundreds of control nodes their spread patches shrink to single nodes, so the node's own "
        "block is nearly all of Γ. mass (eq. 16) overrates a node's motion (it ignores the "
        "springs), so fewer targets are reached.",
        choices=("calibrated", "diagonal", "mass"))
    reprobe_tolerance: float = opt(0.5,
        "reprobe_tolerance for image targets (in predict mode a drifting response is probed again at most every "
        "20 steps; the probes are most of the cost of hundreds of control nodes).",
        exclusive_minimum=0)
    anchor_clearance: float | None = opt(12.0,
        "Image targets on nodes within this distance (mm, at rest) of an anchored node are measured but not "
        "steered: pushing them would crush the wall against the held nodes (null: steer them all).",
        nullable=True, exclusive_minimum=0)
    reuse_response: bool = opt(True,
        "Keep the response Γ probed in the previous frame's window when the control nodes are the same (image "
        "targets keep their nodes from frame to frame); it is probed again only when the steps miss "
        "(reprobe_tolerance).")
    max_pilot_deviation: float | None = opt(15.0,
        "max_pilot_deviation for image targets (mm): the targets ask a few mm off the pilot (well within this on"
        " the patients measured), but the free edge of a warped heart's base can be set flapping by a small "
        "deviation (far beyond it within a window on the real study from our own segmentation, no element "
        "crushed), which the later windows then inherit.",
        nullable=True, exclusive_minimum=0)
    retries: int = opt(0,
        "retries.max for image targets: a frame's window is not re-run (the next frame's window starts from "
        "wherever this one ended).",
        minimum=0)
    store: str = opt("samples",
        "store for image targets: a beating heart under hundreds of control nodes has a nonzero force at nearly "
        "every step, and storing every step densely costs more than stepping it.",
        choices=("every_step", "samples"))


@dataclass(frozen=True)
class FeedforwardOptions:
    """The minimum-effort second pass of dragged targets. (``control.feedforward:``)"""

    enabled: bool = opt(True,
        "Dragged (ball) targets: after the window is steered, run it a second time pushed early. Each path's "
        "force is replaced by the one of least effort Σ|f|² with the same moment Σ (N - k - ½) f_k about its due "
        "step (the same displacement of a free mass there): a force decreasing linearly to zero at the due step, "
        "the minimum-effort push of a mass, which moves the body while its momentum can still carry it. The "
        "window is run with these forces alone (the re-timed pilot) and steered again off that motion, the "
        "locally optimal force added to the early push; the second run is kept if it reaches every target the "
        "first reached with less effort. Two more runs of the window. Slice (image) targets are not refined.")


@dataclass(frozen=True)
class AdjointOptions:
    """The adjoint (L-BFGS-B) baseline, method: adjoint. (``control.adjoint:``)"""

    objective: str = opt("terminal",
        "terminal: sum over paths of target_weight |e_N|²/r_D² plus effort_weight times the effort Σ h|u|² over "
        "its point-mass minimum 3 m² D² / W³ (the minimum-effort way into D). running: the locally optimal J "
        "summed over every step of the window.",
        choices=("terminal", "running"))
    target_weight: float = opt(1.0,
        "Weight of the squared terminal error in units of r_D².",
        exclusive_minimum=0)
    effort_weight: float = opt(0.1,
        "Weight of the effort relative to its point-mass minimum.",
        minimum=0)
    max_iterations: int = opt(200,
        "L-BFGS-B iteration cap.",
        minimum=1)
    ftol: float = opt(2.220446049250313e-09,
        "L-BFGS-B relative reduction of J at which it stops (scipy's default).",
        exclusive_minimum=0)
    gtol: float = opt(1e-05,
        "L-BFGS-B projected-gradient tolerance (scipy's default), scaled forces.",
        exclusive_minimum=0)
    memory: int = opt(10,
        "L-BFGS-B corrections kept (scipy's default).",
        minimum=1)


@dataclass(frozen=True)
class NaiveOptions:
    """The naive spring baseline, method: naive. (``control.naive:``)"""

    stiffness: float | None = opt(None,
        "Naive baseline spring, g/s^2. null: m_eff (2 pi / W)^2 per target.",
        nullable=True, exclusive_minimum=0)
    damping_ratio: float = opt(1.0,
        "Naive baseline damping as a fraction of critical (m_eff).",
        minimum=0)

@dataclass(frozen=True)
class ControlOptions:
    """Localized optimal control (ARCHITECTURE §8)."""

    method: str = opt("locally_optimal",
        "locally_optimal: the gradient-free controller of §8. adjoint: the L-BFGS-B baseline over all forces of "
        "each window. naive: a spring pulling each node straight at its target.",
        choices=("locally_optimal", "adjoint", "naive"))
    radius: float = opt(0.5,
        "r_D, mm: a target is reached when the node ends within this distance (in-plane distance for slice "
        "targets). Per-target `radius` overrides it.",
        exclusive_minimum=0)
    window: WindowOptions = sub(WindowOptions, "Window of each target.")
    length_ratio: LengthRatioOptions = sub(LengthRatioOptions,
        "The L ratio that scales the pilot's steps into radius vectors.")
    seek_angle: SeekAngleOptions = sub(SeekAngleOptions, "Seek-angle candidates rotating R_i toward the target.")
    beta: float = opt(1.0,
        "β, 1/mm²: weight of the squared distance to the target in J.",
        minimum=0)
    gamma: float | None = opt(None,
        "γ, (mm/µN)²: weight of |u|² in J. null: gamma_relative (a²/m_eff)², i.e. gamma_relative times the "
        "squared deviation from the free motion.",
        nullable=True, minimum=0)
    gamma_relative: float = opt(0.05,
        "γ relative to (a²/m_eff)² when gamma is null.",
        minimum=0)
    max_force: float | None = opt(None,
        "F_max, µN: clamp on each control node's total force. null: no absolute clamp.",
        nullable=True, exclusive_minimum=0)
    max_deviation: float | None = opt(0.5,
        "Clamp on each control node's force so that it moves the node at most this many of its spring lengths off"
        " its free motion per step (a guard against unreachable targets blowing up the run; null: none).",
        nullable=True, exclusive_minimum=0)
    min_volume_ratio: float | None = opt(0.5,
        "A controlled step that leaves a tetrahedron below this fraction of its volume in the pilot at the same "
        "time counts as a divergence: the window is run again more gently (null: only inverted elements count). A"
        " flattened tetrahedron of a mass-spring mesh can snap through within a few steps: with a lower limit the"
        " real study's LV base was left collapsing at a window's end, and the next window squeezed it nearly "
        "flat even uncontrolled.",
        nullable=True, exclusive_minimum=0)
    max_pilot_deviation: float | None = opt(None,
        "A controlled step that leaves a node farther than this (mm) from its pilot position counts as a "
        "divergence, and the window is run again more gently (null: no limit; image.max_pilot_deviation sets it "
        "for image targets).",
        nullable=True, exclusive_minimum=0)
    min_volume_margin: float = opt(0.1,
        "When not even the pull onto the pilot of a window keeps the volume guard (the window before left the "
        "wall collapsing: a flattened tetrahedron can snap through within a few steps), that window is run again "
        "requiring every tetrahedron to end at least this much above min_volume_ratio, then the failing one (0: "
        "redo none; the failing window then runs pulled onto the pilot past the guard as a last resort).",
        minimum=0, maximum=1)
    backtrack_windows: int = opt(3,
        "How many windows back min_volume_margin may reach: if the failing window still diverges after the window"
        " before it was redone, the one before that is redone too, and so on (1: only the window before).",
        minimum=1)
    reuse_response: bool = opt(False,
        "Keep a window group's probed response for the next group on the same control nodes instead of probing it"
        " again at its start.")
    response: str = opt("calibrated",
        "Response model in u = G⁻¹ (q_θ - q̂) (eq. 16 is G = c h² / m). mass: the node mass, as in the paper. "
        "calibrated: G from the step's own matrix (a² A⁻¹ among the control nodes, probed by CG solves at each "
        "window start and again when steps miss). diagonal: each control node's own block of a² A⁻¹ W, no "
        "coupling between control nodes, measured once (by the Neumann series of the step's block-Jacobi "
        "splitting to 1 %, or CG solves if it does not get there) and then followed every step without a solve "
        "from the node's diagonal block D_c (mass, damping and spring stiffness).",
        choices=("calibrated", "diagonal", "mass"))
    step: str = opt("exact",
        "How a controlled step is taken. predict: the force is chosen from an estimate of the uncontrolled step "
        "(the last step's velocity change, less the part the last control gave, repeated; error O(h² jerk)) and "
        "the engine takes the step with it: one solve per step, as cheap as the pilot. exact: the engine first "
        "takes the uncontrolled step, then the force's effect is added exactly by a second solve on the same "
        "matrix, with corrections (below) that land every node on its chosen candidate.",
        choices=("predict", "exact"))
    landing_corrections: int = opt(2,
        "At a target's last step, re-solve the step's (linear) response this many times so the node lands on its "
        "chosen candidate despite the response-model error.",
        minimum=0)
    step_corrections: int = opt(2,
        "At most this many such corrections at every controlled step, made only while a node misses its chosen "
        "displacement by more than correction_tolerance (neighbouring control nodes and a changing mesh make the "
        "probed response drift).",
        minimum=0)
    correction_tolerance: float = opt(0.1,
        "Relative miss of a step's chosen displacement that triggers a correction (misses below 1 % of r_D never "
        "do).",
        exclusive_minimum=0)
    reprobe_tolerance: float = opt(0.25,
        "If a step still misses by more than this (relative) after its corrections, the response is probed again "
        "at the next step.",
        exclusive_minimum=0)
    retries: RetryOptions = sub(RetryOptions, "Bounded retries of windows that missed a target.")
    spread: SpreadOptions = sub(SpreadOptions, "Spatial spread of each control force (§8.7).")
    image: ImageOptions = sub(ImageOptions,
        "Settings that replace the general ones above for image (slice) targets from registration: hundreds "
        "of control nodes on a beating heart, each a few mm from its target at every frame, where a gentle, "
        "cheap step is what keeps the wall intact.")
    feedforward: FeedforwardOptions = sub(FeedforwardOptions, "The minimum-effort second pass of dragged targets.")
    adjoint: AdjointOptions = sub(AdjointOptions, "The adjoint (L-BFGS-B) baseline, method: adjoint.")
    naive: NaiveOptions = sub(NaiveOptions, "The naive spring baseline, method: naive.")
    store: str = opt("every_step",
        "every_step: the output holds every step of every controlled window besides the samples, so "
        "/control/forces replays the run exactly from the file. samples: only the samples (output_dt) are stored;"
        " the control nodes' positions at every step are kept for the pattern metrics (/control_track) and the "
        "forces of every step in memory (ControlledRun.step_forces replays exactly).",
        choices=("every_step", "samples"))
    output_dt: float | None = opt(None,
        "Interval between stored samples, s (null: the pilot's samples).",
        nullable=True, exclusive_minimum=0)

    @property
    def section(self) -> dict:
        """The options as the ``control:`` mapping, every key filled (for the output file's config)."""
        return to_mapping(self)

    def replace(self, **changes) -> ControlOptions:
        """These options with some top-level fields changed (a subsection takes its options object)."""
        return replace(self, **changes)

    def for_image_targets(self) -> ControlOptions:
        """These options with the ``image:`` settings in place of the general ones.

        Each ``image:`` key replaces the top-level key of the same name; ``image.retries``
        replaces ``retries.max``; ``image.anchor_clearance`` has no general counterpart."""
        general = {f.name for f in fields(ControlOptions)}
        changes = {f.name: getattr(self.image, f.name) for f in fields(ImageOptions)
                   if f.name in general and f.name != "retries"}
        return replace(self, **changes, retries=replace(self.retries, max=self.image.retries))


#: JSON-Schema of the ``control:`` section, generated from :class:`ControlOptions`.
#: Every key has a description and a default.
CONTROL_SCHEMA: dict[str, Any] = json_schema(ControlOptions)


def control_options(section: dict | None = None, **overrides: Any) -> ControlOptions:
    """Validate a ``control:`` section and fill its defaults.

    Parameters
    ----------
    section : dict, optional
        The ``control:`` mapping of a config (nested as in :data:`CONTROL_SCHEMA`).
    **overrides
        Top-level :class:`ControlOptions` fields to set after the section (e.g. ``store="samples"``).

    Raises
    ------
    ConfigError
        Naming the first bad key, e.g. ``config key control.beta: -1 is less than the minimum of 0``.
    """
    options = from_mapping(ControlOptions, section, "control")
    unknown = set(overrides) - {f.name for f in fields(ControlOptions)}
    if unknown:
        raise TypeError(f"unknown control options: {', '.join(sorted(unknown))}")
    return replace(options, **overrides) if overrides else options
