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

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from heartsteer.clinical.discs import section_area
from heartsteer.imaging.contours import resample_polyline
from heartsteer.mesh import cavity_volume
from heartsteer.registration._pairs import Target, build_pairs
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.fit import frame_targets
from heartsteer.registration.options import RegisterOptions
from heartsteer.registration.slicing import cut_surface

__all__ = ["CHAMBER_GAINS", "GRADIENT_KEY", "PILOT_COEFFICIENTS", "ContractionMeasure", "PilotCoefficient",
           "PilotTuning", "fit_frames", "match_contraction", "tune_pilot"]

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



# --------------------------------------------------------------------------- contraction match

#: The gains each chamber's contraction scales (their ratios kept as the config has them).
CHAMBER_GAINS = {"lv_endo": ("lv_free_wall", "septum"), "rv_endo": ("rv_free_wall",)}
#: Largest change of a chamber's gain in one step of :func:`match_contraction` (a factor).
MAX_GAIN_STEP = 1.5
#: The key of the LV's thickening gradient in :class:`ContractionMeasure`'s figures.
GRADIENT_KEY = "lv_thickening_gradient"
#: The gradient is matched once within this (thickening fraction, basal minus apical).
GRADIENT_TOLERANCE = 0.02
#: Largest change of ``apex_to_base`` in one step of :func:`match_contraction`.
MAX_GRADIENT_STEP = 0.6
#: Angular sectors about the LV centre in which a section's wall thickness is measured.
THICKNESS_SECTORS = 36
#: A chamber's contraction is matched once within this (fraction of its end-diastolic area).
CONTRACTION_TOLERANCE = 0.01
#: The search stops when no gain would change by more than this fraction (small: where a
#: chamber's contraction rises steeply with its gain, 1 % of gain is more than the tolerance).
MIN_GAIN_CHANGE = 0.002
#: The search stops after this many steps in a row that matched no better than the best run:
#: each chamber may need its first (proportional) step and a secant before the pair improves,
#: the other chamber's coupling through the septum undoing what it matched.
MAX_WORSE_STEPS = 4


class ContractionMeasure:
    """How far each cavity contracts, in the images and in a pilot, on the same sections.

    For a cavity type (``lv_endo``, ``rv_endo``), the short-axis slices with a contour of it
    at end-diastole and at frame ``f`` give the images' area ratio
    ``r(f) = Σ A(f) / Σ A(ED)`` over those slices; end-systole is the frame of the
    smallest ratio, and the images' contraction is ``c = 1 - r(ES)``. A pilot's is
    ``1 - min_t Σ A_pilot(t) / Σ A_pilot(0)`` over the same slices, from its surfaces cut
    by the same planes (through-plane motion included, as the images see it), at
    the sample times given: its timing does not enter, only how far it contracts.
    A cavity with fewer than ``min_slices`` such slices is left out.

    ``gradient``: also the LV's systolic wall thickening from base to apex
    (:data:`GRADIENT_KEY`). Of the LV slices with endo- and epicardial contours at
    end-diastole and at the LV's end-systole (at least four; an epicardium covering at least
    a quarter of the way round), the basal and the apical half (the apex where the sections
    are smaller) each give a thickening ``Σ t(ES) / Σ t(ED) - 1``, a section's wall
    thickness ``t`` the mean in-plane distance from its epicardium to its endocardium over
    the sectors (:data:`THICKNESS_SECTORS` about the LV centre) that the images'
    end-diastolic epicardium covers: contours that leave out the septum (biv-me's, and
    ours) and a model's cut, which does not, are measured on the same free wall. The figure
    is the basal half's minus the apical's. A pilot's is measured on the same planes
    between its first sample and the one where its LV sections are smallest.
    """

    def __init__(self, contours: ContourSet, surfaces: dict[str, NDArray[np.int64]], *, ed_frame: int,
                 types: tuple[str, ...] = ("lv_endo", "rv_endo"), min_slices: int = 2, gradient: bool = False):
        self.contours, self.surfaces = contours, surfaces
        self.parts: dict[str, tuple[list[int], float]] = {}
        self.gradient: tuple[list[int], list[int], float] | None = None
        self.sectors: dict[int, NDArray[np.bool_]] = {}
        es_frames: dict[str, int] = {}
        for typ in types:
            if typ not in surfaces:
                continue
            base = [s for s in contours.slices("SAX", frame=ed_frame, type=typ)]
            best = None
            for f in contours.frames():
                if f == ed_frame:
                    continue
                here = [s for s in base if contours.get(f, s, typ)]
                if len(here) < min_slices:
                    continue
                a_ed = sum(self._image_area(ed_frame, s, typ) for s in here)
                a_f = sum(self._image_area(f, s, typ) for s in here)
                if a_ed > 0 and (best is None or a_f / a_ed < best[1]):
                    best = (here, a_f / a_ed, f)
            if best is not None:
                self.parts[typ] = (best[0], 1.0 - best[1])
                es_frames[typ] = best[2]
        if gradient and "lv_endo" in self.parts and "lv_epi" in surfaces:
            slices, es = self.parts["lv_endo"][0], es_frames["lv_endo"]
            self.sectors = self._covered_sectors(slices, ed_frame, es)
            if len(self.sectors) >= 4:
                self.gradient = self._gradient_part(ed_frame, es)

    def _covered_sectors(self, slices: list[int], ed: int, es: int) -> dict[int, NDArray[np.bool_]]:
        """The slices whose LV endo- and epicardium have contours at ED and ES, each with the
        sectors its end-diastolic epicardium covers (at least a quarter of the way round)."""
        cs, out = self.contours, {}
        for s in slices:
            if all(cs.get(f, s, t) for f in (ed, es) for t in ("lv_endo", "lv_epi")):
                covered = self._sectors(cs.get(ed, s, "lv_endo"), cs.get(ed, s, "lv_epi"), s)
                if covered.sum() >= THICKNESS_SECTORS // 4:
                    out[s] = covered
        return out

    def _gradient_part(self, ed: int, es: int) -> tuple[list[int], list[int], float] | None:
        cs = self.contours
        usable = list(self.sectors)
        normal = cs.planes[usable[0]].normal
        height = np.array([float(np.asarray(cs.planes[s].position, float) @ normal) for s in usable])
        order = [usable[i] for i in np.argsort(height)]
        half = len(order) // 2
        low, high = order[:half], order[-half:]
        area = {s: self._image_area(ed, s, "lv_endo") for s in usable}
        basal, apical = (low, high) if sum(area[s] for s in low) > sum(area[s] for s in high) else (high, low)

        def arcs(k, s, typ):
            return cs.get((ed, es)[k], s, typ)

        g = self._thickening(basal, arcs) - self._thickening(apical, arcs)
        return (basal, apical, float(g)) if np.isfinite(g) else None

    def _thickening(self, group: list[int], arcs) -> float:
        """``Σ t(ES) / Σ t(ED) - 1`` over the slices ``group``; ``arcs(k, slice, type)`` gives a
        section's arcs (image contours or cuts) at end-diastole (``k`` 0) and end-systole (1)."""
        t = [[self._thickness(arcs(k, s, "lv_endo"), arcs(k, s, "lv_epi"), s) for s in group] for k in (0, 1)]
        return sum(t[1]) / sum(t[0]) - 1.0

    def _in_plane(self, arcs, sid: int) -> _F:
        """Points every 0.5 mm along ``arcs`` (closed ones all the way round), in-plane (k, 2)."""
        pts = [resample_polyline(a.polyline, 0.5) for a in arcs]
        return self.contours.planes[sid].to_plane(np.vstack(pts) if pts else np.zeros((0, 3)))

    def _angles(self, endo_uv: _F, uv: _F) -> NDArray[np.int64]:
        d = uv - endo_uv.mean(axis=0)
        th = np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
        return np.minimum((th / (2 * np.pi) * THICKNESS_SECTORS).astype(np.int64), THICKNESS_SECTORS - 1)

    def _sectors(self, endo, epi, sid: int) -> NDArray[np.bool_]:
        """The sectors about the LV centre that the images' end-diastolic epicardium covers."""
        endo_uv, epi_uv = self._in_plane(endo, sid), self._in_plane(epi, sid)
        covered = np.zeros(THICKNESS_SECTORS, bool)
        if len(endo_uv) and len(epi_uv):
            covered[self._angles(endo_uv, epi_uv)] = True
        return covered

    def _thickness(self, endo, epi, sid: int) -> float:
        """A section's wall thickness (mm): the mean distance from its epicardium (image arcs or
        a cut), where the images' end-diastolic epicardium covers it, to its endocardium."""
        endo_uv, epi_uv = self._in_plane(endo, sid), self._in_plane(epi, sid)
        if len(endo_uv) < 3 or not len(epi_uv):
            return float("nan")
        keep = self.sectors[sid][self._angles(endo_uv, epi_uv)]
        if not keep.any():
            return float("nan")
        return float(cKDTree(endo_uv).query(epi_uv[keep])[0].mean())

    def _image_area(self, frame: int, sid: int, typ: str) -> float:
        return section_area(self.contours.get(frame, sid, typ), self.contours.planes[sid].normal)

    def _model_area(self, X: _F, sid: int, typ: str) -> float:
        plane = self.contours.planes[sid]
        return section_area(cut_surface(X, self.surfaces[typ], plane), plane.normal)

    @property
    def images(self) -> dict[str, float]:
        """The images' contraction of each cavity measured (and the LV's thickening gradient)."""
        out = {typ: c for typ, (_, c) in self.parts.items()}
        if self.gradient is not None:
            out[GRADIENT_KEY] = self.gradient[2]
        return out

    def pilot(self, positions: list[_F]) -> dict[str, float]:
        """A pilot's contraction of each cavity, from its node positions at the sample times
        (the first at end-diastole)."""
        out, smallest = {}, {}
        for typ, (slices, _) in self.parts.items():
            areas = np.array([sum(self._model_area(X, s, typ) for s in slices) for X in positions])
            out[typ] = float(1.0 - areas.min() / areas[0]) if areas[0] > 0 else float("nan")
            smallest[typ] = int(np.argmin(areas))
        if self.gradient is not None:
            basal, apical, _ = self.gradient
            X = (positions[0], positions[smallest["lv_endo"]])

            def cuts(k, s, typ):
                return cut_surface(X[k], self.surfaces[typ], self.contours.planes[s])

            out[GRADIENT_KEY] = float(self._thickening(basal, cuts) - self._thickening(apical, cuts))
        return out


def match_contraction(run: Callable[[dict[str, float]], Callable[[float], _F] | None], start: dict[str, float],
                      measure: ContractionMeasure, sample_times: ArrayLike, *, max_runs: int,
                      progress: Callable[[int, float], None] | None = None) -> PilotTuning:
    """Scale each chamber's active contraction until the pilot contracts as far as the images.

    Each cavity of ``measure`` (the LV: the LV free wall and septum gains together; the
    RV: the RV free wall gain) is matched on its own contraction ``c``
    (:class:`ContractionMeasure`). ``c`` grows with the gain nearly in proportion, so the
    first step scales each gain by ``c_images / c_pilot`` and later ones by the secant
    through the chamber's last run and, once the goal is bracketed, the nearest run on its
    other side (else the run before), each by at most :data:`MAX_GAIN_STEP` and
    within :data:`PILOT_COEFFICIENTS`' bounds. A run that diverges (or squeezes a
    tetrahedron too far: ``run`` returns None) caps the gains it raised: the next
    try goes halfway back to the last stable run. A gain it lowered is not capped, so the
    next try can be that run again, to the bit: the search then stops (the pilot is
    deterministic, the run would fail again; the search used to make it until its runs ran
    out). The chambers are coupled through the
    septum (a weaker LV also lets the RV contract less), so each step starts from the last
    stable run even when that one matched worse, and the search stops after
    :data:`MAX_WORSE_STEPS` such steps in a row. With the LV's thickening gradient in
    ``measure`` (:data:`GRADIENT_KEY`), ``apex_to_base`` is matched to it alike, by steps
    added rather than factors (the first :data:`PILOT_COEFFICIENTS`' step toward the
    images', then secants, each at most :data:`MAX_GRADIENT_STEP`): a base that contracts
    more than the apex thickens more. Every other coefficient stays at ``start``. The
    result is the stable run whose figures lie nearest the images' (sum of squares); all
    is deterministic.

    Parameters
    ----------
    run : callable
        As for :func:`tune_pilot`.
    start : dict of str to float
        The config's coefficients (every :data:`PILOT_COEFFICIENTS` name).
    measure : ContractionMeasure
    sample_times : array_like of float, s
        Times over one beat at which a pilot's contraction is measured, the first 0.
    max_runs : int
        Pilot runs to spend at most (the start's included).
    progress : callable, optional
        ``progress(runs, mismatch)`` after each run.

    Returns
    -------
    PilotTuning
        ``distance_mm`` holds the contractions: ``{"images": {...}, "before": {...},
        "after": {...}}`` (fractions of the end-diastolic section area).
    """
    spec = {c.name: c for c in PILOT_COEFFICIENTS}
    x = {c.name: _clip(c, float(start[c.name])) for c in PILOT_COEFFICIENTS}
    times = [float(t) for t in np.asarray(sample_times, float)]
    goal = measure.images
    history: list[dict] = []
    counts = {"runs": 0, "diverged": 0}

    def result(best, before, after, reason=""):
        return PilotTuning(coefficients=best, start=dict(x), runs=counts["runs"], diverged=counts["diverged"],
                           distance_mm={"images": _round(goal), "before": _round(before), "after": _round(after)},
                           history=history, reason=reason)

    def mismatch(c: dict[str, float]) -> float:
        return float(sum((c[t] - goal[t]) ** 2 for t in goal))

    def evaluate(coeffs: dict[str, float]) -> dict[str, float] | None:
        counts["runs"] += 1
        pilot = run(dict(coeffs))
        got = None if pilot is None else measure.pilot([np.asarray(pilot(t), float) for t in times])
        history.append({"coefficients": dict(coeffs), "contraction": None if got is None else _round(got)})
        if got is None:
            counts["diverged"] += 1
        if progress is not None:
            progress(counts["runs"], float("nan") if got is None else mismatch(got))
        return got

    if not goal:
        return result(dict(x), None, None, "no cavity has short-axis contours at end-diastole and another frame")
    first = evaluate(x)
    if first is None:
        return result(dict(x), None, None, "the pilot with the starting coefficients diverged")
    stable = [(dict(x), first)]        # every stable run, in order; the last is where steps start
    best, best_c = dict(x), first
    last_failed: dict | None = None
    worse = 0
    while counts["runs"] < max_runs and mismatch(best_c) > 0:
        cur, cur_c = stable[-1]
        if all(abs(cur_c[t] - goal[t]) <= _tolerance(t) for t in goal):
            break
        trial = dict(cur)
        for typ, keys in CHAMBER_GAINS.items():
            if typ not in goal:
                continue
            g0, c0 = cur[keys[0]], cur_c[typ]
            if abs(c0 - goal[typ]) <= CONTRACTION_TOLERANCE:
                continue    # matched: left as it is
            # the secant through this run and the nearest-gain stable run on the goal's other side
            # (regula falsi: it stays inside the bracket, where c may rise steeply with the gain),
            # else the last stable run of different gain, else proportion (c = 0 at gain 0)
            others = [r for r in reversed(stable[:-1]) if abs(r[0][keys[0]] - g0) > 1e-9]
            across = [r for r in others if (r[1][typ] - goal[typ]) * (c0 - goal[typ]) < 0]
            other = min(across, key=lambda r: abs(r[0][keys[0]] - g0)) if across else next(iter(others), None)
            if other is not None and abs(other[1][typ] - c0) > 1e-6:
                slope = (other[1][typ] - c0) / (other[0][keys[0]] - g0)
                factor = (g0 + (goal[typ] - c0) / slope) / g0 if slope > 0 else goal[typ] / max(c0, 1e-6)
            else:
                factor = goal[typ] / max(c0, 1e-6)
            factor = min(max(factor, 1.0 / MAX_GAIN_STEP), MAX_GAIN_STEP)
            if last_failed is not None and last_failed[keys[0]] > g0:
                # below the gain that failed: at most halfway to it
                factor = min(factor, 0.5 * (1.0 + last_failed[keys[0]] / g0))
            for k in keys:
                trial[k] = _clip(spec[k], cur[k] * factor)
        if GRADIENT_KEY in goal and abs(cur_c[GRADIENT_KEY] - goal[GRADIENT_KEY]) > GRADIENT_TOLERANCE:
            trial["apex_to_base"] = _gradient_step(stable, goal[GRADIENT_KEY], last_failed, spec["apex_to_base"])
        if all(abs(trial[k] - cur[k]) <= MIN_GAIN_CHANGE * max(abs(cur[k]), 1e-9) for k in trial):
            break   # at the gain where the pilot fails, or matched as far as it goes
        if trial == last_failed:
            break   # the run that just failed, again: a pilot is deterministic, it would fail again
        got = evaluate(trial)
        if got is None:
            last_failed = trial
            continue
        stable.append((dict(trial), got))
        if mismatch(got) < mismatch(best_c):
            best, best_c, worse = dict(trial), got, 0
        else:
            worse += 1
            if worse >= MAX_WORSE_STEPS:
                break
    return result(best, first, best_c)


def _tolerance(key: str) -> float:
    return GRADIENT_TOLERANCE if key == GRADIENT_KEY else CONTRACTION_TOLERANCE


def _gradient_step(stable: list, goal: float, last_failed: dict | None, spec: PilotCoefficient) -> float:
    """The next ``apex_to_base`` of :func:`match_contraction`: from the last stable run, the secant
    through it and the nearest run on the goal's other side (else the run before), or the
    coefficient's first step toward the goal; at most :data:`MAX_GRADIENT_STEP`, and at most
    halfway to a value that failed."""
    cur, cur_c = stable[-1]
    a0, g0 = cur["apex_to_base"], cur_c[GRADIENT_KEY]
    others = [r for r in reversed(stable[:-1]) if abs(r[0]["apex_to_base"] - a0) > 1e-9]
    across = [r for r in others if (r[1][GRADIENT_KEY] - goal) * (g0 - goal) < 0]
    other = min(across, key=lambda r: abs(r[0]["apex_to_base"] - a0)) if across else next(iter(others), None)
    step = None
    if other is not None:
        slope = (other[1][GRADIENT_KEY] - g0) / (other[0]["apex_to_base"] - a0)
        if slope > 0:
            step = (goal - g0) / slope
    if step is None:
        step = float(np.copysign(spec.step, goal - g0))
    step = float(np.clip(step, -MAX_GRADIENT_STEP, MAX_GRADIENT_STEP))
    if last_failed is not None and (last_failed["apex_to_base"] - a0) * step > 0:
        step = float(np.copysign(min(abs(step), 0.5 * abs(last_failed["apex_to_base"] - a0)), step))
    return _clip(spec, a0 + step)


def _round(d: dict | None) -> dict | None:
    return None if d is None else {k: round(float(v), 4) for k, v in d.items()}
