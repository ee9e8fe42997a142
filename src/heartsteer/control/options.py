"""Options of the control stage: the ``control:`` section of a scene or patient config.

:data:`CONTROL_SCHEMA` (JSON-Schema 2020-12) gives every key a ``description`` and
a ``default``; :func:`control_options` validates a section (a plain dict, as read
from YAML by the CLI), fills the defaults and returns a frozen
:class:`ControlOptions`. Errors name the key: ``config key control.seek_angle.max_deg: ...``.

Symbols are those of ARCHITECTURE §8: window ``N = ceil(alpha |q_c - q_d| / h)``,
radius vectors ``R_i = L (q^pilot_{i+1} - q^pilot_i)``, ``K`` seek-angle candidates in
``[-Θ_i, Θ_i]``, cost ``J = β |q_θ - q_d|² + γ |u_θ|²``, force clamp ``F_max``, target
set radius ``r_D``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Any

from heartsteer.errors import ConfigError


def _num(default, description, *, minimum=None, exclusive_minimum=None, maximum=None,
         nullable=False, integer=False):
    s: dict[str, Any] = {"type": (["integer", "null"] if integer else ["number", "null"]) if nullable
                         else ("integer" if integer else "number"),
                         "default": default, "description": description}
    if minimum is not None:
        s["minimum"] = minimum
    if exclusive_minimum is not None:
        s["exclusiveMinimum"] = exclusive_minimum
    if maximum is not None:
        s["maximum"] = maximum
    return s


def _group(description: str, properties: dict) -> dict:
    return {"type": "object", "additionalProperties": False, "description": description,
            "default": {k: v["default"] for k, v in properties.items()}, "properties": properties}


_WINDOW = {
    "alpha": _num(0.01, "alpha of the window rule N = ceil(alpha |q_c - q_d| / h), s per mm of "
                  "drag: a dragged target without an explicit `window` gets alpha times its "
                  "distance (the offset length for `offset` targets).", exclusive_minimum=0),
    "min_steps": _num(10, "Shortest window, steps: a drag never gets fewer steps than this.",
                      minimum=1, integer=True),
    "image_window": _num(None, "Image (slice) targets: window length, s, ending at the frame "
                         "time. null: from the previous frame's time (or the run start).",
                         exclusive_minimum=0, nullable=True),
}

_LENGTH = {
    "delta": _num(1.0, "delta of L = delta |q_0 - q_d| / |q_0 - q^pilot_N|: >1 makes the node "
                  "cover its distance sooner than the pilot's timing says.", exclusive_minimum=0),
    "mode": {"enum": ["step", "window", "path"], "default": "step",
             "description": "window: L fixed at the window start (the paper's formula). step: the "
                            "same formula re-evaluated every step, remaining distance over the "
                            "pilot's remaining displacement (feedback: the node arrives on time "
                            "and keeps the pilot's pattern). path: remaining distance over the "
                            "pilot's remaining path length (arrives on time going straight; "
                            "rectifies a meandering pilot)."},
    "max_growth": _num(4.0, "In step mode, L never exceeds this many times its value at the "
                       "window start (a node that falls behind is not asked to sprint).",
                       minimum=1),
    "loop_guard": _num(0.5, "The pilot displacement in L's denominator is at least this "
                       "fraction of the pilot's (remaining) path length (a pilot that loops "
                       "back would otherwise give a huge L).", exclusive_minimum=0, maximum=1),
    "ramp": _num(0.05, "Fraction of a window over which L eases in linearly from 1 (the "
                 "pilot's own step) to its formula, as the seek angle eases in from start_deg: "
                 "the node leaves its pilot motion without a jolt (a step change of L is an "
                 "impulse, most of the effort of a drag along the pilot's path). 0: at once.",
                 minimum=0, maximum=1),
    "static_guard": _num(0.05, "If the pilot's path over the window is shorter than this fraction "
                         "of the drag distance (it barely moves), its step profile is replaced "
                         "by a uniform one; each step is also at least this fraction of the "
                         "mean step.", minimum=0, maximum=1),
}

_SEEK = {
    "candidates": _num(16, "K: seek-angle samples in [-Θ_i, Θ_i] (the exact angle toward the "
                       "target, clamped to the range, is always added).", minimum=1, integer=True),
    "start_deg": _num(0.0, "Θ at the first step of a window, degrees: early steps keep the "
                      "pilot's direction.", minimum=0, maximum=180),
    "max_deg": _num(180.0, "Θ_max, degrees: the widest seek angle (reached after `ramp` of the "
                    "window, unless max_factor gives a smaller one).", exclusive_minimum=0, maximum=180),
    "ramp": _num(1.0, "Fraction of the window over which Θ grows linearly from start_deg to "
                 "its maximum.", exclusive_minimum=0, maximum=1),
    "max_factor": _num(2.0, "A path's Θ_max is at most this many times the turn the drag needs: "
                       "the angle, at the window start, between the pilot's displacement over "
                       "the window and the direction to the target. With ramp 1 the node then "
                       "turns at a steady rate (a near-constant sideways acceleration, whose "
                       "effort is close to the minimum). null: max_deg for every path.",
                       exclusive_minimum=0, nullable=True),
}

_RETRIES = {
    "max": _num(3, "Retries of a window whose targets were not all reached (0: none).",
                minimum=0, integer=True),
    "angle_increase_deg": _num(30.0, "Θ_max grows by this much per retry (capped at 180).",
                               minimum=0),
    "factor_increase": _num(1.5, "seek_angle.max_factor is multiplied by this per retry.",
                            minimum=1),
    "length_factor": _num(1.25, "delta (hence L) is multiplied by this per retry.", minimum=1),
}

_SPREAD = {
    "enabled": {"type": "boolean", "default": True,
                "description": "Spread each control node's force over its neighbours (§8.7)."},
    "radius": _num(None, "Spread radius, mm (geodesic along the springs, rest lengths). "
                   "null: radius_edges times the median structural spring length.",
                   exclusive_minimum=0, nullable=True),
    "radius_edges": _num(3.0, "Spread radius in structural spring lengths when radius is null.",
                         exclusive_minimum=0),
    "neighbour_fraction": _num(0.5, "A node's spread radius is at most this fraction of the "
                               "(geodesic) distance to the nearest other control node of its "
                               "window group, so that patches do not overlap (overlapping "
                               "patches make the nodes' forces nearly interchangeable and the "
                               "coupled solve for them ill-conditioned).", exclusive_minimum=0),
    "falloff": {"enum": ["cosine", "linear", "gaussian", "uniform"], "default": "cosine",
                "description": "Weight w(x), x = distance / radius in [0, 1]: cosine "
                               "(1 + cos pi x)/2, linear 1 - x, gaussian exp(-4.5 x^2), uniform 1. "
                               "Weights are normalized so the total force is kept."},
}

_IMAGE = {
    "max_deviation": _num(0.02, "max_deviation for image targets, spring lengths per step (the "
                          "wall between control nodes follows through the spread; larger pushes "
                          "tear thin walls).", exclusive_minimum=0, nullable=True),
    "step": {"enum": ["predict", "exact"], "default": "predict",
             "description": "step for image targets: predict is one solve per step."},
    "response": {"enum": ["calibrated", "diagonal", "mass"], "default": "diagonal",
                 "description": "response for image targets. diagonal is measured once, on the heart "
                                "without a solve, and follows "
                                "the contours as closely as calibrated (phantom01 and the real study "
                                "to 0.01 mm) in a third of the control time; with hundreds of "
                                "control nodes their spread patches shrink to single nodes, so the "
                                "node's own block is nearly all of Γ. mass (eq. 16) overrates a "
                                "node's motion by about half (it ignores the springs), so fewer "
                                "targets are reached."},
    "reprobe_tolerance": _num(0.5, "reprobe_tolerance for image targets (in predict mode a "
                              "drifting response is probed again at most every 20 steps; the "
                              "probes are most of the cost of hundreds of control nodes).",
                              exclusive_minimum=0),
    "anchor_clearance": _num(12.0, "Image targets on nodes within this distance (mm, at rest) of an "
                             "anchored node are measured but not steered: pushing them would "
                             "crush the wall against the held nodes (null: steer them all).",
                             exclusive_minimum=0, nullable=True),
    "reuse_response": {"type": "boolean", "default": True,
                       "description": "Keep the response Γ probed in the previous frame's window when "
                                      "the control nodes are the same (image targets keep their nodes "
                                      "from frame to frame); it is probed again only when the steps "
                                      "miss (reprobe_tolerance)."},
    "max_pilot_deviation": _num(15.0, "max_pilot_deviation for image targets (mm): the targets ask a few "
                                "mm off the pilot (5.6-10 mm at most on the patients measured), but the free "
                                "edge of a warped heart's base can be set flapping by a small "
                                "deviation (20-45 mm within a window on the real study from our own "
                                "segmentation, no element crushed), which the later windows then "
                                "inherit.", exclusive_minimum=0, nullable=True),
    "retries": _num(0, "retries.max for image targets: a frame's window is not re-run (the "
                    "next frame's window starts from wherever this one ended).", minimum=0,
                    integer=True),
    "store": {"enum": ["every_step", "samples"], "default": "samples",
              "description": "store for image targets: a beating heart under hundreds of control "
                             "nodes has a nonzero force at nearly every step, and storing every "
                             "step densely costs more than stepping it (187 MB per patient)."},
}

_FEEDFORWARD = {
    "enabled": {"type": "boolean", "default": True,
                "description": "Dragged (ball) targets: after the window is steered, run it a second "
                               "time pushed early. Each path's force is replaced by the one of least "
                               "effort Σ|f|² with the same moment Σ (N - k - ½) f_k about its due step "
                               "(the same displacement of a free mass there): a force decreasing "
                               "linearly to zero at the due step, the minimum-effort push of a "
                               "mass, which moves the body while its momentum can still carry it. "
                               "The window is run with these forces alone (the re-timed pilot) and "
                               "steered again off that motion, the locally optimal force added to "
                               "the early push; the second run is kept if it reaches every target "
                               "the first reached with less effort. Two more runs of the window. "
                               "Slice (image) targets are not refined."},
}

_ADJOINT = {
    "objective": {"enum": ["terminal", "running"], "default": "terminal",
                  "description": "terminal: sum over paths of target_weight |e_N|²/r_D² plus "
                                 "effort_weight times the effort Σ h|u|² over its point-mass "
                                 "minimum 3 m² D² / W³ (the minimum-effort way into D). running: "
                                 "the locally optimal J summed over every step of the window."},
    "target_weight": _num(1.0, "Weight of the squared terminal error in units of r_D².",
                          exclusive_minimum=0),
    "effort_weight": _num(0.1, "Weight of the effort relative to its point-mass minimum.",
                          minimum=0),
    "max_iterations": _num(200, "L-BFGS-B iteration cap.", minimum=1, integer=True),
    "ftol": _num(2.220446049250313e-09, "L-BFGS-B relative reduction of J at which it stops "
                 "(scipy's default).", exclusive_minimum=0),
    "gtol": _num(1e-05, "L-BFGS-B projected-gradient tolerance (scipy's default), scaled forces.",
                 exclusive_minimum=0),
    "memory": _num(10, "L-BFGS-B corrections kept (scipy's default).", minimum=1, integer=True),
}

_NAIVE = {
    "stiffness": _num(None, "Naive baseline spring, g/s^2. null: m_eff (2 pi / W)^2 per target.",
                      exclusive_minimum=0, nullable=True),
    "damping_ratio": _num(1.0, "Naive baseline damping as a fraction of critical (m_eff).",
                          minimum=0),
}

_PROPERTIES = {
    "method": {"enum": ["locally_optimal", "adjoint", "naive"], "default": "locally_optimal",
               "description": "locally_optimal: the gradient-free controller of §8. adjoint: the "
                              "L-BFGS-B baseline over all forces of each window. naive: a spring "
                              "pulling each node straight at its target."},
    "radius": _num(0.5, "r_D, mm: a target is reached when the node ends within this distance "
                   "(in-plane distance for slice targets). Per-target `radius` overrides it.",
                   exclusive_minimum=0),
    "window": _group("Window of each target.", _WINDOW),
    "length_ratio": _group("The L ratio that scales the pilot's steps into radius vectors.",
                           _LENGTH),
    "seek_angle": _group("Seek-angle candidates rotating R_i toward the target.", _SEEK),
    "beta": _num(1.0, "β, 1/mm²: weight of the squared distance to the target in J.", minimum=0),
    "gamma": _num(None, "γ, (mm/µN)²: weight of |u|² in J. null: gamma_relative (a²/m_eff)², "
                  "i.e. gamma_relative times the squared deviation from the free motion.",
                  minimum=0, nullable=True),
    "gamma_relative": _num(0.05, "γ relative to (a²/m_eff)² when gamma is null.", minimum=0),
    "max_force": _num(None, "F_max, µN: clamp on each control node's total force. null: no "
                      "absolute clamp.", exclusive_minimum=0, nullable=True),
    "max_deviation": _num(0.5, "Clamp on each control node's force so that it moves the node at "
                          "most this many of its spring lengths off its free motion per step "
                          "(a guard against unreachable targets blowing up the run; null: none).",
                          exclusive_minimum=0, nullable=True),
    "min_volume_ratio": _num(0.5, "A controlled step that leaves a tetrahedron below this fraction "
                             "of its volume in the pilot at the same time counts as a divergence: "
                             "the window is run again more gently (null: only inverted elements "
                             "count). A flattened tetrahedron of a mass-spring mesh can snap through "
                             "within a few steps: at 0.35 the real study's LV base was left "
                             "collapsing (0.59, 0.49, 0.40 in three steps) at a window's end, and "
                             "the next window squeezed it to 0.09 even uncontrolled.",
                             exclusive_minimum=0, nullable=True),
    "max_pilot_deviation": _num(None, "A controlled step that leaves a node farther than this (mm) from "
                                "its pilot position counts as a divergence, and the window is run "
                                "again more gently (null: no limit; image.max_pilot_deviation sets it "
                                "for image targets).", exclusive_minimum=0, nullable=True),
    "min_volume_margin": _num(0.1, "When not even the pull onto the pilot of a window keeps the volume "
                              "guard (the window before left the wall collapsing: a flattened "
                              "tetrahedron can snap through within a few steps), that window is run "
                              "again requiring every tetrahedron to end at least this much above "
                              "min_volume_ratio, then the failing one (0: redo none; the failing "
                              "window then runs pulled onto the pilot past the guard as a last resort).",
                              minimum=0, maximum=1),
    "backtrack_windows": _num(3, "How many windows back min_volume_margin may reach: if the failing "
                              "window still diverges after the window before it was redone, the one "
                              "before that is redone too, and so on (1: only the window before).",
                              minimum=1, integer=True),
    "reuse_response": {"type": "boolean", "default": False,
                       "description": "Keep a window group's probed response for the next group on the "
                                      "same control nodes instead of probing it again at its start."},
    "response": {"enum": ["calibrated", "diagonal", "mass"], "default": "calibrated",
                 "description": "Response model in u = G⁻¹ (q_θ - q̂) (eq. 16 is G = c h² / m). "
                                "mass: the node mass, as in the paper. calibrated: G from the "
                                "step's own matrix (a² A⁻¹ among the control nodes, probed by CG "
                                "solves at each window start and again when steps miss). "
                                "diagonal: each control node's own block of a² A⁻¹ W, no coupling "
                                "between control nodes, measured once (by the Neumann series of the "
                                "step's block-Jacobi splitting to 1 %, or CG solves if it does not get "
                                "there) and then followed every step without a solve from the node's "
                                "diagonal block D_c (mass, damping and spring stiffness)."},
    "step": {"enum": ["predict", "exact"], "default": "exact",
             "description": "How a controlled step is taken. predict: the force is chosen from an "
                            "estimate of the uncontrolled step (the last step's velocity change, "
                            "less the part the last control gave, repeated; error O(h² jerk)) and "
                            "the engine takes the step with it: one solve per step, as cheap as "
                            "the pilot. exact: the engine first takes the uncontrolled step, then "
                            "the force's effect is added exactly by a second solve on the same "
                            "matrix, with corrections (below) that land every node on its chosen "
                            "candidate."},
    "landing_corrections": _num(2, "At a target's last step, re-solve the step's (linear) "
                                "response this many times so the node lands on its chosen "
                                "candidate despite the response-model error.", minimum=0,
                                integer=True),
    "step_corrections": _num(2, "At most this many such corrections at every controlled step, "
                             "made only while a node misses its chosen displacement by more "
                             "than correction_tolerance (neighbouring control nodes and a "
                             "changing mesh make the probed response drift).", minimum=0,
                             integer=True),
    "correction_tolerance": _num(0.1, "Relative miss of a step's chosen displacement that "
                                 "triggers a correction (misses below 1 % of r_D never do).",
                                 exclusive_minimum=0),
    "reprobe_tolerance": _num(0.25, "If a step still misses by more than this (relative) after "
                              "its corrections, the response is probed again at the next step.",
                              exclusive_minimum=0),
    "retries": _group("Bounded retries of windows that missed a target.", _RETRIES),
    "spread": _group("Spatial spread of each control force (§8.7).", _SPREAD),
    "image": _group("Settings that replace the general ones above for image (slice) targets from "
                    "registration: hundreds of control nodes on a beating heart, each a few mm from its "
                    "target at every frame, where a gentle, cheap step is what keeps the wall intact.",
                    _IMAGE),
    "feedforward": _group("The minimum-effort second pass of dragged targets.", _FEEDFORWARD),
    "adjoint": _group("The adjoint (L-BFGS-B) baseline, method: adjoint.", _ADJOINT),
    "naive": _group("The naive spring baseline, method: naive.", _NAIVE),
    "store": {"enum": ["every_step", "samples"], "default": "every_step",
              "description": "every_step: the output holds every step of every controlled window "
                             "besides the samples, so /control/forces replays the run exactly from "
                             "the file. samples: only the samples (output_dt) are stored; the "
                             "control nodes' positions at every step are kept for the pattern "
                             "metrics (/control_track) and the forces of every step in memory "
                             "(ControlledRun.step_forces replays exactly)."},
    "output_dt": _num(None, "Interval between stored samples, s (null: the pilot's samples).",
                      exclusive_minimum=0, nullable=True),
}

#: JSON-Schema of the ``control:`` section. Every key has a description and a default.
CONTROL_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "type": "object",
    "additionalProperties": False,
    "description": "Localized optimal control (ARCHITECTURE §8).",
    "properties": _PROPERTIES,
}


def schema_defaults(schema: dict = CONTROL_SCHEMA) -> dict:
    """The defaults of every key of ``schema``, as a nested dict."""
    out = {}
    for key, sub in schema["properties"].items():
        out[key] = schema_defaults(sub) if sub.get("type") == "object" else copy.deepcopy(sub["default"])
    return out


@dataclass(frozen=True)
class ControlOptions:
    """Every control parameter, flattened; see :data:`CONTROL_SCHEMA` for each meaning."""

    method: str = "locally_optimal"
    radius: float = 0.5
    alpha: float = 0.01
    min_window_steps: int = 10
    image_window: float | None = None
    delta: float = 1.0
    length_mode: str = "step"
    loop_guard: float = 0.5
    max_growth: float = 4.0
    static_guard: float = 0.05
    length_ramp: float = 0.05
    candidates: int = 16
    seek_start_deg: float = 0.0
    seek_max_deg: float = 180.0
    seek_ramp: float = 1.0
    seek_max_factor: float | None = 2.0
    beta: float = 1.0
    gamma: float | None = None
    gamma_relative: float = 0.05
    max_force: float | None = None
    max_deviation: float | None = 0.5
    min_volume_ratio: float | None = 0.5
    max_pilot_deviation: float | None = None
    min_volume_margin: float = 0.1
    backtrack_windows: int = 3
    response: str = "calibrated"
    step_mode: str = "exact"
    landing_corrections: int = 2
    step_corrections: int = 2
    correction_tolerance: float = 0.1
    reprobe_tolerance: float = 0.25
    max_retries: int = 3
    retry_angle_deg: float = 30.0
    retry_factor_increase: float = 1.5
    retry_length_factor: float = 1.25
    spread: bool = True
    spread_radius: float | None = None
    spread_radius_edges: float = 3.0
    spread_falloff: str = "cosine"
    spread_neighbour_fraction: float = 0.5
    feedforward: bool = True
    adjoint_objective: str = "terminal"
    adjoint_target_weight: float = 1.0
    adjoint_effort_weight: float = 0.1
    adjoint_max_iterations: int = 200
    adjoint_ftol: float = 2.220446049250313e-09
    adjoint_gtol: float = 1e-05
    adjoint_memory: int = 10
    image_max_deviation: float | None = 0.02
    image_max_pilot_deviation: float | None = 15.0
    image_step_mode: str = "predict"
    image_response: str = "diagonal"
    image_reprobe_tolerance: float = 0.5
    image_max_retries: int = 0
    image_anchor_clearance: float | None = 12.0
    image_reuse_response: bool = True
    image_store: str = "samples"
    store: str = "every_step"
    reuse_response: bool = False
    naive_stiffness: float | None = None
    naive_damping_ratio: float = 1.0
    output_dt: float | None = None
    #: The validated section these options came from (for the output file's config).
    section: dict = field(default_factory=dict, compare=False, repr=False)

    def replace(self, **changes) -> ControlOptions:
        from dataclasses import replace

        return replace(self, **changes)

    def for_image_targets(self) -> ControlOptions:
        """These options with the ``image:`` settings in place of the general ones."""
        return self.replace(max_deviation=self.image_max_deviation, step_mode=self.image_step_mode,
                            max_pilot_deviation=self.image_max_pilot_deviation,
                            response=self.image_response,
                            reprobe_tolerance=self.image_reprobe_tolerance, max_retries=self.image_max_retries,
                            reuse_response=self.image_reuse_response, store=self.image_store)


#: ControlOptions field -> path in the config section.
_PATHS = {
    "method": ("method",),
    "radius": ("radius",),
    "alpha": ("window", "alpha"),
    "min_window_steps": ("window", "min_steps"),
    "image_window": ("window", "image_window"),
    "delta": ("length_ratio", "delta"),
    "length_mode": ("length_ratio", "mode"),
    "loop_guard": ("length_ratio", "loop_guard"),
    "max_growth": ("length_ratio", "max_growth"),
    "static_guard": ("length_ratio", "static_guard"),
    "length_ramp": ("length_ratio", "ramp"),
    "candidates": ("seek_angle", "candidates"),
    "seek_start_deg": ("seek_angle", "start_deg"),
    "seek_max_deg": ("seek_angle", "max_deg"),
    "seek_ramp": ("seek_angle", "ramp"),
    "seek_max_factor": ("seek_angle", "max_factor"),
    "beta": ("beta",),
    "gamma": ("gamma",),
    "gamma_relative": ("gamma_relative",),
    "max_force": ("max_force",),
    "max_deviation": ("max_deviation",),
    "min_volume_ratio": ("min_volume_ratio",),
    "max_pilot_deviation": ("max_pilot_deviation",),
    "min_volume_margin": ("min_volume_margin",),
    "backtrack_windows": ("backtrack_windows",),
    "response": ("response",),
    "step_mode": ("step",),
    "landing_corrections": ("landing_corrections",),
    "step_corrections": ("step_corrections",),
    "correction_tolerance": ("correction_tolerance",),
    "reprobe_tolerance": ("reprobe_tolerance",),
    "max_retries": ("retries", "max"),
    "retry_angle_deg": ("retries", "angle_increase_deg"),
    "retry_factor_increase": ("retries", "factor_increase"),
    "retry_length_factor": ("retries", "length_factor"),
    "spread": ("spread", "enabled"),
    "spread_radius": ("spread", "radius"),
    "spread_radius_edges": ("spread", "radius_edges"),
    "spread_falloff": ("spread", "falloff"),
    "spread_neighbour_fraction": ("spread", "neighbour_fraction"),
    "feedforward": ("feedforward", "enabled"),
    "adjoint_objective": ("adjoint", "objective"),
    "adjoint_target_weight": ("adjoint", "target_weight"),
    "adjoint_effort_weight": ("adjoint", "effort_weight"),
    "adjoint_max_iterations": ("adjoint", "max_iterations"),
    "adjoint_ftol": ("adjoint", "ftol"),
    "adjoint_gtol": ("adjoint", "gtol"),
    "adjoint_memory": ("adjoint", "memory"),
    "image_max_deviation": ("image", "max_deviation"),
    "image_max_pilot_deviation": ("image", "max_pilot_deviation"),
    "image_step_mode": ("image", "step"),
    "image_response": ("image", "response"),
    "image_reprobe_tolerance": ("image", "reprobe_tolerance"),
    "image_max_retries": ("image", "retries"),
    "image_anchor_clearance": ("image", "anchor_clearance"),
    "image_reuse_response": ("image", "reuse_response"),
    "reuse_response": ("reuse_response",),
    "naive_stiffness": ("naive", "stiffness"),
    "naive_damping_ratio": ("naive", "damping_ratio"),
    "output_dt": ("output_dt",),
    "store": ("store",),
    "image_store": ("image", "store"),
}
assert set(_PATHS) == {f.name for f in fields(ControlOptions)} - {"section"}


def control_options(section: dict | None = None, **overrides: Any) -> ControlOptions:
    """Validate a ``control:`` section, fill its defaults, and flatten it.

    Parameters
    ----------
    section : dict, optional
        The ``control:`` mapping of a config (nested as in :data:`CONTROL_SCHEMA`).
    **overrides
        :class:`ControlOptions` fields to set after the section (e.g. ``spread=False``).

    Raises
    ------
    ConfigError
        Naming the first bad key, e.g. ``config key control.beta: -1 is less than the minimum of 0``.
    """
    from heartsteer.config import deep_merge, validate

    section = {} if section is None else section
    if not isinstance(section, dict):
        raise ConfigError(f"config key control: a mapping is expected, got {type(section).__name__}")
    wrapper = {"type": "object", "properties": {"control": CONTROL_SCHEMA}}
    validate({"control": section}, wrapper)
    full = deep_merge(schema_defaults(), section)
    values = {}
    for name, path in _PATHS.items():
        node = full
        for p in path:
            node = node[p]
        values[name] = node
    unknown = set(overrides) - set(values)
    if unknown:
        raise TypeError(f"unknown control options: {', '.join(sorted(unknown))}")
    values.update(overrides)
    for name, path in _PATHS.items():
        node = full
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = values[name]
    return ControlOptions(**values, section=full)
