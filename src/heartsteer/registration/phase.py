"""Align the image frames' cardiac phases with the pilot's beat (ARCHITECTURE §9.3).

Mapping image time to simulation time by the fraction of the cycle alone
(:func:`heartsteer.registration.targets.simulation_times`) assumes the patient's heart
contracts and relaxes on the generic beat's schedule. It rarely does: the real study
``bivme-patient1`` reaches end-systole at the same fraction of its cycle as the generic
beat, but relaxes later, so in early diastole every frame was compared with a pilot that
had already refilled.

:func:`phase_alignment` measures both schedules on the same thing: the LV cavity area
summed over the short-axis slices that show a closed LV endocardium in every frame,
from the image contours and from the pilot's cut through the same planes (through-plane
motion included, as the images see it). On each curve, normalized to 1 at end-diastole
and 0 at its minimum, it takes the times where the curve falls through each of
``levels`` (the contraction), the minimum (end-systole, refined by a parabola) and the
times where it rises back through them (the relaxation). The frames' times are then
mapped piecewise-linearly so that each landmark of the images falls on the pilot's;
end-diastole stays at 0 and the cycle's end at the period. A level one of the curves
does not reach (a patient that never refills to it within the cycle) is left out.

The alignment is skipped, and the linear phase mapping kept, when fewer than
:data:`MIN_SLICES` slices qualify, or either curve shrinks by less than
:data:`MIN_AREA_DROP` of its end-diastolic area (no systole to align); the result says
why.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.registration.compare import lv_loop
from heartsteer.registration.contours import ContourSet
from heartsteer.registration.frame import polygon_area_centroid
from heartsteer.registration.slicing import cut_surface

__all__ = ["MIN_AREA_DROP", "MIN_SLICES", "PhaseAlignment", "cavity_area_curve", "image_area_curve",
           "phase_alignment", "phase_landmarks"]

_F = NDArray[np.float64]

#: Fewest short-axis slices with a closed LV endocardium in every frame.
MIN_SLICES = 2
#: Smallest systolic drop of the summed LV cavity area, as a fraction of end-diastole's.
MIN_AREA_DROP = 0.1
#: Smallest slope of the time warp (and 1 / it the largest): a landmark that would squeeze the
#: frames between its neighbours more than this is dropped.
MIN_WARP_SLOPE = 0.1
#: Pilot samples per cycle at which its area curve is measured.
PILOT_SAMPLES = 100


@dataclass(frozen=True)
class PhaseAlignment:
    """Simulation time of every frame, and how it was found.

    Attributes
    ----------
    times : ndarray of shape (F,), s
        Simulation time of each image frame.
    linear_times : ndarray of shape (F,), s
        What the fraction of the cycle alone gives.
    method : str
        ``"lv_area"`` (aligned) or ``"linear"``.
    reason : str
        Why the alignment was skipped (empty when aligned).
    image_landmarks, pilot_landmarks : ndarray, s
        The matched landmarks on the linear image clock and on the pilot's.
    slices : list of int
        Slices whose LV cavity areas were summed.
    area_ratio_es : dict
        ``{"image": ..., "pilot": ...}``: smallest summed area over end-diastole's.
    """

    times: _F
    linear_times: _F
    method: str
    reason: str = ""
    image_landmarks: _F = field(default_factory=lambda: np.zeros(0))
    pilot_landmarks: _F = field(default_factory=lambda: np.zeros(0))
    slices: list[int] = field(default_factory=list)
    area_ratio_es: dict = field(default_factory=dict)

    def summary(self) -> dict:
        return {"method": self.method, "reason": self.reason, "slices": list(self.slices),
                "image_landmarks_s": np.round(self.image_landmarks, 4).tolist(),
                "pilot_landmarks_s": np.round(self.pilot_landmarks, 4).tolist(),
                "area_ratio_es": {k: round(float(v), 4) for k, v in self.area_ratio_es.items()},
                "largest_shift_s": round(float(np.max(np.abs(self.times - self.linear_times), initial=0.0)), 4)}


def _loop_area(plane, points: ArrayLike) -> float:
    return abs(float(polygon_area_centroid(plane.to_plane(points))[0]))


def _qualifying_slices(contours: ContourSet) -> list[int]:
    frames = contours.frames()
    return [sid for sid in contours.slices("SAX") if all(lv_loop(contours, f, sid) is not None for f in frames)]


def image_area_curve(contours: ContourSet, slices: list[int]) -> _F:
    """Summed LV cavity area (mm²) of each frame over ``slices`` (the largest closed loop of each)."""
    out = np.zeros(contours.n_frames)
    for f in contours.frames():
        for sid in slices:
            out[f] += _loop_area(contours.planes[sid], lv_loop(contours, f, sid).points)
    return out


def cavity_area_curve(positions: Callable[[float], _F], lv_endo: NDArray[np.int64], contours: ContourSet,
                      slices: list[int], times: ArrayLike) -> _F:
    """Summed LV cavity area (mm²) of the model's cut through ``slices`` at each of ``times``
    (the longest closed loop of each cut; a plane the cavity has left adds nothing)."""
    t = np.asarray(times, float)
    out = np.zeros(len(t))
    for k, tk in enumerate(t):
        q = np.asarray(positions(float(tk)), float)
        for sid in slices:
            loops = [c for c in cut_surface(q, lv_endo, contours.planes[sid]) if c.closed]
            if loops:
                out[k] += _loop_area(contours.planes[sid], loops[0].polyline)
    return out


def phase_landmarks(t: ArrayLike, area: ArrayLike, levels: ArrayLike) -> dict[str, _F]:
    """Crossings of the normalized curve ``(a - a_min) / (a[0] - a_min)``.

    Returns ``{"down": (L,), "min": (1,), "up": (L,)}`` in the units of ``t``: the first
    time the curve falls to each level before its minimum, the minimum's time (a
    parabola through the lowest sample and its neighbours), and the first time it rises
    back to each level after it (NaN for a level it does not reach again).
    """
    t = np.asarray(t, float)
    a = np.asarray(area, float)
    k = int(np.argmin(a))
    tmin = t[k]
    if 0 < k < len(a) - 1:
        curv = a[k - 1] - 2 * a[k] + a[k + 1]
        if curv > 0:
            tmin = t[k] + 0.5 * (a[k - 1] - a[k + 1]) / curv * 0.5 * (t[k + 1] - t[k - 1])
    n = (a - a[k]) / (a[0] - a[k])
    down, up = [], []
    for level in np.asarray(levels, float):
        i = int(np.flatnonzero(n[:k + 1] <= level)[0])
        down.append(t[i] if i == 0 else t[i - 1] + (n[i - 1] - level) / (n[i - 1] - n[i]) * (t[i] - t[i - 1]))
        rise = np.flatnonzero(n[k:] >= level)
        if len(rise) == 0:
            up.append(np.nan)
            continue
        j = k + int(rise[0])
        up.append(t[j - 1] + (level - n[j - 1]) / (n[j] - n[j - 1]) * (t[j] - t[j - 1]))
    return {"down": np.array(down), "min": np.array([tmin]), "up": np.array(up)}


def _knots(lm: dict[str, _F], keep_up: NDArray[np.bool_]) -> _F:
    return np.r_[np.sort(lm["down"]), lm["min"], np.sort(lm["up"][keep_up])]


def phase_alignment(contours: ContourSet, pilot: Callable[[float], _F], lv_endo: NDArray[np.int64],
                    linear_times: ArrayLike, *, period: float,
                    levels: ArrayLike = (0.3, 0.6, 0.85)) -> PhaseAlignment:
    """Frame times aligned with the pilot's beat by LV-area landmarks (see the module docstring).

    Parameters
    ----------
    contours : ContourSet
    pilot : callable
        ``pilot(t) -> (n, 3)`` node positions over ``[0, period]`` (a
        :class:`~heartsteer.registration.PilotSampler` may end short of the period: its curve
        is measured up to its last sample).
    lv_endo : ndarray of shape (k, 3), int
        The model's LV endocardium (``contour_surfaces(mesh)["lv_endo"]``).
    linear_times : array_like of shape (F,), s
        The frames' times by the fraction of the cycle (end-diastole at 0).
    period : float, s
    levels : array_like
        Normalized area levels in (0, 1) whose crossings are matched.
    """
    lin = np.asarray(linear_times, float)

    def linear(reason: str, **kw) -> PhaseAlignment:
        return PhaseAlignment(times=lin.copy(), linear_times=lin, method="linear", reason=reason, **kw)

    slices = _qualifying_slices(contours)
    if len(slices) < MIN_SLICES:
        return linear(f"{len(slices)} short-axis slice(s) with a closed LV endocardium in every frame "
                      f"(needs {MIN_SLICES})", slices=slices)
    order = np.argsort(lin, kind="stable")
    image = image_area_curve(contours, slices)[order]
    ti = np.r_[lin[order], period]
    image = np.r_[image, image[0]]  # the cycle closes at end-diastole
    end = min(period, pilot.span[1]) if hasattr(pilot, "span") else period  # a pilot stored short of the period
    tp = np.linspace(0.0, end, PILOT_SAMPLES + 1)
    model = cavity_area_curve(pilot, lv_endo, contours, slices, tp)
    ratios = {"image": float(image.min() / image[0]) if image[0] > 0 else 1.0,
              "pilot": float(model.min() / model[0]) if model[0] > 0 else 1.0}
    for who, r in ratios.items():
        if not 1.0 - r >= MIN_AREA_DROP:
            return linear(f"the {who}'s LV cavity area shrinks by {1 - r:.0%} only "
                          f"(needs {MIN_AREA_DROP:.0%})", slices=slices, area_ratio_es=ratios)
    li, lp = phase_landmarks(ti, image, levels), phase_landmarks(tp, model, levels)
    keep = np.isfinite(li["up"]) & np.isfinite(lp["up"])
    while True:
        xi, xp = _knots(li, keep), _knots(lp, keep)
        kx, ky = np.r_[0.0, xi, period], np.r_[0.0, xp, period]
        if not (np.all(np.diff(kx) > 0) and np.all(np.diff(ky) > 0)):
            return linear("the landmarks are out of order", slices=slices, area_ratio_es=ratios,
                          image_landmarks=xi, pilot_landmarks=xp)
        slope = np.diff(ky) / np.diff(kx)
        excess = np.maximum(MIN_WARP_SLOPE / slope, slope * MIN_WARP_SLOPE)   # > 1: out of bounds
        if excess.max() <= 1.0:
            break
        # a relaxation landmark squeezing (or stretching) the frames between its neighbours more
        # than MIN_WARP_SLOPE allows: the curves relax too differently there to match that level
        n_down = len(li["down"]) + 1                    # segments up to end-systole's knot, which stay
        ups = np.flatnonzero(keep)
        worst = int(np.argmax(excess))
        if not len(ups) or worst < n_down:
            return linear(f"matching the landmarks would warp time by {slope.min():.2g}-{slope.max():.2g} "
                          f"(the bounds are {MIN_WARP_SLOPE:g}-{1 / MIN_WARP_SLOPE:g})", slices=slices,
                          area_ratio_es=ratios, image_landmarks=xi, pilot_landmarks=xp)
        # segment n_down + i ends at the (i+1)-th kept up-knot in the pilot's order (the last one
        # at the period): drop that knot (the last kept one for the final segment)
        order = np.argsort(lp["up"][keep])
        keep[ups[order[min(worst - n_down, len(ups) - 1)]]] = False
    return PhaseAlignment(times=np.interp(lin, kx, ky), linear_times=lin, method="lv_area", slices=slices,
                          image_landmarks=xi, pilot_landmarks=xp, area_ratio_es=ratios)
