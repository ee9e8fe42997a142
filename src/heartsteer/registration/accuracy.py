"""How closely a simulated heart follows a patient's contours, frame by frame (ARCHITECTURE §8 metrics).

At every image frame the trajectory (pilot or controlled) is sampled at the frame's
simulation time, cut by every slice plane, and compared with the image contours of
the same type (:func:`heartsteer.registration.compare.compare_frame`: in-plane, mm,
symmetric mean distance). The summary is the mean over every (frame, slice) pair
of a type; the per-frame table keeps each slice's curve over the cycle, which the
report plots pilot against controlled.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.registration.compare import compare_frame, summarize_distances
from heartsteer.registration.contours import ContourSet

__all__ = ["contour_distances_over_time"]


def contour_distances_over_time(
    positions_at: Callable[[float], NDArray[np.float64]],
    surfaces: dict[str, NDArray[np.int64]],
    contours: ContourSet,
    frame_times: ArrayLike,
    *,
    types: tuple[str, ...] = ("lv_endo", "lv_epi", "rv_endo"),
    frames: ArrayLike | None = None,
) -> tuple[dict, dict]:
    """Contour distances of a trajectory to the image contours at every frame.

    Parameters
    ----------
    positions_at : callable
        ``positions_at(t) -> (n, 3)`` node positions (mm) at simulation time ``t`` (s),
        e.g. a :class:`~heartsteer.registration.PilotSampler`.
    surfaces : dict
        :func:`heartsteer.registration.contour_surfaces` of the mesh.
    contours : ContourSet
        The reference contours (the patient's, or a phantom's truth).
    frame_times : array_like of shape (F,), s
        Simulation time of every image frame (``/frames/time``).
    types : tuple of str
        Contour types compared.
    frames : array_like of int, optional
        Frames compared (default every frame of ``contours``).

    Returns
    -------
    summary : dict
        Per type, :func:`~heartsteer.registration.compare.summarize_distances` over all
        frames and slices (``symmetric_mm`` is the mean).
    per_frame : dict
        ``{type: {slice id (str): [mm or None per frame]}}``, frames in order; None
        where the image has no contour of that type or the model misses the slice.
    """
    times = np.asarray(frame_times, float).reshape(-1)
    frame_list = list(contours.frames()) if frames is None else [int(f) for f in frames]
    results: dict = {}
    per_frame: dict[str, dict[str, list]] = {t: {} for t in types}
    for f in frame_list:
        if not 0 <= f < len(times):
            raise ValueError(f"frame {f} has no simulation time (frame_times has {len(times)})")
        X = np.asarray(positions_at(float(times[f])), float)
        for key, value in compare_frame(X, surfaces, contours, f, view="all", types=types).items():
            results[(f,) + key] = value
    slices = sorted({k[-2] for k in results})
    for typ in types:
        for sid in slices:
            row = []
            for f in frame_list:
                v = results.get((f, sid, typ))
                row.append(None if v is None else float(v["symmetric"]))
            if any(x is not None for x in row):
                per_frame[typ][str(sid)] = row
    return summarize_distances(results, types=types), per_frame
