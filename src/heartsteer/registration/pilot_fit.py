"""A patient-tuned pilot: the pilot's own coefficients fitted to the patient's contours.

Jeon & Choi's pilot is a run "with tentative coefficients". Here those coefficients
are the patient's: before targets are derived, a handful of pilot runs fit

* the active contraction (a gain on the active strain) of the LV free wall, the
  septum and the RV free wall, and its gradient from apex to base
  (:func:`heartsteer.dynamics.regional_gains`);
* the beat's timing: the phases of peak contraction and of the end of relaxation;
* the passive stiffness, as a scale of the Young's modulus,

so that the controller only steers the residual.

The measure is the pilot's in-plane distance to the contours over a few frames
spread over the cycle (end-diastole excluded: the pilot starts on the fitted mesh
there whatever its coefficients), with the same model-to-contour pairs as the
registration (:mod:`heartsteer.registration._pairs`): their residuals are linear in
the node positions, so a candidate's distance is ``r0 + J (X - X0)`` from the pairs
built once at the incumbent pilot (``X0``), rebuilt whenever a sweep moved it. The
measure is a Huber mean, ``sqrt(Σ ω ρ(r) / Σ ω)`` in mm (``ρ(r) = r²`` up to the
registration's ``huber_mm``, linear beyond).

With the images' cavity volume curves (summation of discs, given by the caller), the
measure also holds the mismatch of the LV and RV volume curves, each relative to its
end-diastolic volume, in mm of the equivalent uniform endocardial displacement
(``δ = (V/V_ED - V_img/V_img,ED) · V_ED / A_ED`` with ``A_ED`` the cavity's surface area):
``sqrt(D² + mean δ²)``: in-plane distances alone can favour a weaker beat than the
images' volumes show.

The search is a compass (coordinate pattern) search: each coefficient in turn is
stepped up, and if that is no better, down; a sweep without a gain halves the steps.
It needs no derivative, spends at most ``pilot_fit_runs`` runs, and treats a pilot
that diverges (or squeezes a tetrahedron too far) as infinitely far, so the fit
stays where the pilot is stable. Everything is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.mesh import cavity_volume
from heartsteer.registration._pairs import Target, build_pairs
from heartsteer.registration.fit import frame_targets
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.options import RegisterOptions

__all__ = ["PILOT_COEFFICIENTS", "PilotCoefficient", "PilotTuning", "fit_frames", "tune_pilot"]

_F = NDArray[np.float64]

#: Gap kept between the phase of peak contraction and the end of relaxation.
MIN_RELAXATION_GAP = 0.1


@dataclass(frozen=True)
class PilotCoefficient:
    """One fitted coefficient: its bounds and the search's first step."""

    name: str
    lower: float
    upper: float
    step: float
    description: str


#: The coefficients fitted, in the order the search visits them.
PILOT_COEFFICIENTS: tuple[PilotCoefficient, ...] = (
    PilotCoefficient("lv_free_wall", 0.3, 2.5, 0.2, "active strain gain of the LV free wall"),
    PilotCoefficient("septum", 0.3, 2.5, 0.2, "active strain gain of the septum"),
    PilotCoefficient("rv_free_wall", 0.3, 2.5, 0.2, "active strain gain of the RV free wall"),
    PilotCoefficient("apex_to_base", -1.0, 1.0, 0.4, "gradient of the gain from apex to base"),
    PilotCoefficient("systole", 0.15, 0.6, 0.04, "phase of peak contraction, fraction of the cycle"),
    PilotCoefficient("relaxation", 0.3, 0.95, 0.06, "phase at which relaxation ends, fraction of the cycle"),
    PilotCoefficient("stiffness_scale", 0.5, 2.0, 0.3, "scale of the passive Young's modulus"),
)


@dataclass
class PilotTuning:
    """What :func:`tune_pilot` found.

    Attributes
    ----------
    coefficients : dict of str to float
        The fitted coefficients (:data:`PILOT_COEFFICIENTS` names).
    start : dict of str to float
        The coefficients the search started from (the config's).
    distance_mm : dict
        ``before`` / ``after``: the measure (mm) at the start and at the result, each from
        pairs built at that pilot (exact, not linearized); ``frames``: the frames used.
    runs : int
        Pilot runs spent (the start's included); ``diverged``: how many of them diverged.
    history : list of dict
        Every run: the coefficients tried, the measure (None: diverged) and whether kept.
    """

    coefficients: dict[str, float]
    start: dict[str, float]
    distance_mm: dict
    runs: int
    diverged: int
    history: list[dict] = field(default_factory=list)
    reason: str = ""

    def summary(self) -> dict:
        return {"coefficients": {k: round(v, 6) for k, v in self.coefficients.items()},
                "start": {k: round(v, 6) for k, v in self.start.items()},
                "distance_mm": self.distance_mm, "runs": self.runs, "diverged": self.diverged,
                "reason": self.reason, "history": self.history}


def fit_frames(contours: ContourSet, *, ed_frame: int, count: int) -> list[int]:
    """Up to ``count`` frames with contours, end-diastole excluded, spread evenly over the cycle."""
    frames = [f for f in contours.frames() if f != ed_frame]
    if len(frames) <= count:
        return frames
    picks = np.unique(np.round(np.linspace(0, len(frames) - 1, count)).astype(int))
    return [frames[i] for i in picks]


class _VolumeTerm:
    """Mean square mismatch (mm²) of the cavities' relative volume curves at the fit frames."""

    def __init__(self, rest: _F, curves: dict, frames: list[int], ed_frame: int):
        self.parts = []
        for tri, image in curves.values():
            image = np.asarray(image, float)
            if not (np.isfinite(image[ed_frame]) and image[ed_frame] > 0):
                continue
            ratio = image[frames] / image[ed_frame]
            v0 = cavity_volume(rest, tri)
            p = rest[tri]
            area = 0.5 * float(np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())
            if v0 > 0 and area > 0 and np.isfinite(ratio).any():
                self.parts.append((tri, ratio, v0, v0 / area))

    def mean_square(self, positions: list[_F]) -> float:
        sq = []
        for tri, ratio, v0, length in self.parts:
            for X, r in zip(positions, ratio):
                if np.isfinite(r):
                    sq.append(((cavity_volume(X, tri) / v0 - r) * length) ** 2)
        return float(np.mean(sq)) if sq else 0.0


class _Linearized:
    """The measure of node positions at the fit frames, linear about the pilot the pairs were built at."""

    def __init__(self, positions: list[_F], surfaces: dict, targets: list[list[Target]], options: RegisterOptions,
                 volumes: _VolumeTerm | None = None):
        self.volumes = volumes
        self.huber = float(options.huber_mm)
        self.X0 = positions
        self.parts = []
        for X, tg in zip(positions, targets):
            pairs = build_pairs(X, surfaces, tg, symmetric_weight=options.symmetric_weight)
            if len(pairs):
                self.parts.append((pairs.jacobian(len(X)), pairs.r0, pairs.omega))
            else:
                self.parts.append(None)
        self.total_weight = float(sum(p[2].sum() for p in self.parts if p is not None))

    def measure(self, positions: list[_F]) -> float:
        if self.total_weight <= 0:
            return float("nan")
        s = 0.0
        for part, X, X0 in zip(self.parts, positions, self.X0):
            if part is None:
                continue
            J, r0, omega = part
            r = np.abs(r0 + J @ (X - X0).ravel())
            s += float(omega @ np.where(r <= self.huber, r * r, 2 * self.huber * r - self.huber**2))
        extra = self.volumes.mean_square(positions) if self.volumes is not None else 0.0
        return float(np.sqrt(s / self.total_weight + extra))


def _clip(c: PilotCoefficient, value: float) -> float:
    return float(min(max(value, c.lower), c.upper))


def tune_pilot(run: Callable[[dict[str, float]], Callable[[float], _F] | None], start: dict[str, float],
               contours: ContourSet, surfaces: dict[str, NDArray[np.int64]], sim_times: ArrayLike,
               options: RegisterOptions, *, rest: ArrayLike | None = None, volume_curves: dict | None = None,
               progress: Callable[[int, float], None] | None = None) -> PilotTuning:
    """Fit the pilot's coefficients to the contours by a compass search.

    Parameters
    ----------
    run : callable
        ``run(coefficients)`` simulates the pilot with these coefficients (a mapping of
        every :data:`PILOT_COEFFICIENTS` name) and returns its positions as a function of
        simulation time, ``t -> (n, 3)`` mm, or None when it diverged.
    start : dict of str to float
        Where the search starts (the config's coefficients); clipped to the bounds.
    contours : ContourSet
    surfaces : dict
        :func:`~heartsteer.registration.contour_surfaces` of the adapted mesh.
    sim_times : sequence of float
        Simulation time of every image frame, s (:func:`~heartsteer.registration.simulation_times`).
    options : RegisterOptions
        ``pilot_fit_runs``, ``pilot_fit_frames``, ``ed_frame`` and the pairs' weights.
    rest : array_like of shape (n, 3), optional
        The adapted mesh's nodes (end-diastole); needed with ``volume_curves``.
    volume_curves : dict, optional
        ``{name: (triangles, image_volumes)}``: a cavity's endocardial triangles and the
        images' volume of it at every frame (any unit; NaN where unknown).
    progress : callable, optional
        Called as ``progress(runs, best)`` after every run.

    Returns
    -------
    PilotTuning
        ``coefficients == start`` (clipped) with a ``reason`` when the start itself diverged
        or no frame besides end-diastole has contours.
    """
    spec = {c.name: c for c in PILOT_COEFFICIENTS}
    x = {c.name: _clip(c, float(start[c.name])) for c in PILOT_COEFFICIENTS}
    frames = fit_frames(contours, ed_frame=options.ed_frame, count=options.pilot_fit_frames)
    targets = [frame_targets(contours, f, options, types=options.target_types) for f in frames]
    times = [float(sim_times[f]) for f in frames]
    history: list[dict] = []
    counts = {"runs": 0, "diverged": 0}

    def simulate(c: dict[str, float]) -> list[_F] | None:
        counts["runs"] += 1
        pilot = run(dict(c))
        if pilot is None:
            counts["diverged"] += 1
            return None
        return [np.asarray(pilot(t), float) for t in times]

    def result(best, before, after, reason=""):
        return PilotTuning(coefficients=best, start=dict(x), runs=counts["runs"], diverged=counts["diverged"],
                           distance_mm={"before": before, "after": after, "frames": frames}, history=history,
                           reason=reason)

    if not frames or not any(targets):
        return result(dict(x), None, None, "no frame besides end-diastole has contours")
    positions = simulate(x)
    if positions is None:
        history.append({"coefficients": dict(x), "distance_mm": None, "kept": False})
        return result(dict(x), None, None, "the pilot with the starting coefficients diverged")
    volumes = None
    if volume_curves:
        if rest is None:
            raise ValueError("tune_pilot: volume_curves need the rest positions")
        volumes = _VolumeTerm(np.asarray(rest, float), volume_curves, frames, options.ed_frame)
    lin = _Linearized(positions, surfaces, targets, options, volumes)
    best, best_value = dict(x), lin.measure(positions)
    before = best_value
    history.append({"coefficients": dict(best), "distance_mm": round(best_value, 6), "kept": True})
    if progress is not None:
        progress(counts["runs"], best_value)
    steps = {c.name: c.step for c in PILOT_COEFFICIENTS}
    best_positions = positions
    while counts["runs"] < options.pilot_fit_runs:
        improved = False
        for name in spec:
            for sign in (1.0, -1.0):
                if counts["runs"] >= options.pilot_fit_runs:
                    break
                trial = dict(best)
                trial[name] = _clip(spec[name], best[name] + sign * steps[name])
                if trial["relaxation"] < trial["systole"] + MIN_RELAXATION_GAP or trial[name] == best[name]:
                    continue
                got = simulate(trial)
                value = lin.measure(got) if got is not None else None
                kept = value is not None and np.isfinite(value) and value < best_value - 1e-4
                history.append({"coefficients": dict(trial), "distance_mm": None if value is None else round(value, 6),
                                "kept": bool(kept)})
                if progress is not None:
                    progress(counts["runs"], best_value if not kept else value)
                if kept:
                    best, best_value, best_positions, improved = trial, value, got, True
                    break
        if improved:
            # the pairs follow the pilot: measure again from pairs built where it now is
            lin = _Linearized(best_positions, surfaces, targets, options, volumes)
            best_value = lin.measure(best_positions)
        else:
            steps = {k: v / 2 for k, v in steps.items()}
            if all(steps[c.name] < c.step / 8 for c in PILOT_COEFFICIENTS):
                break
    return result(best, round(before, 6), round(best_value, 6))

