"""Model contours vs image contours over a patient's slices and frames.

For every slice and type where the image has a contour, the model (node positions
at that frame) is cut by the slice plane and compared with
:func:`heartsteer.registration.slicing.contour_distance` (in-plane, mm, image =
reference; ``symmetric`` is the mean of ``ref_to_ours`` and ``ours_to_ref``). A
type the image has but the model does not reach on that slice counts as *missed*
and is reported apart, not averaged. The angular extent of an open reference is
taken about the LV cavity centroid for the LV epicardium and about the image
contour's own centroid for the RV types.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.registration.contours import CONTOUR_TYPES, ContourSet, ImageContour
from heartsteer.registration.frame import polygon_area_centroid
from heartsteer.registration.slicing import contour_distance, cut_surface

__all__ = ["compare_frame", "lv_centre", "lv_loop", "summarize_distances"]


def lv_loop(contours: ContourSet, frame: int, slice_id: int) -> ImageContour | None:
    """The slice's closed LV endocardium at a frame (the longest closed loop), or None."""
    loops = [a for a in contours.get(frame, slice_id, "lv_endo") if a.closed]
    return max(loops, key=lambda a: len(a.points)) if loops else None


def lv_centre(contours: ContourSet, frame: int, slice_id: int) -> NDArray[np.float64] | None:
    """Area centroid (patient mm) of the slice's closed LV endocardium at a frame, or None."""
    loop = lv_loop(contours, frame, slice_id)
    if loop is None:
        return None
    pl = contours.planes[slice_id]
    return pl.from_plane(polygon_area_centroid(pl.to_plane(loop.points))[1])


def compare_frame(points: ArrayLike, surfaces: dict[str, NDArray[np.int64]], contours: ContourSet, frame: int, *,
                  view: str = "SAX", types: tuple[str, ...] = CONTOUR_TYPES, step: float = 1.0) -> dict:
    """Distances of one frame.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
        Node positions at the frame.
    surfaces : dict
        :func:`heartsteer.registration.contour_surfaces` of the mesh.
    contours : ContourSet
    frame : int
    view : str, default "SAX"
        ``"SAX"``, ``"LAX"`` or ``"all"``.

    Returns
    -------
    dict
        ``{(slice_id, type): distances}`` (see :func:`contour_distance`), with
        ``None`` for a contour the model does not reach.
    """
    q = np.asarray(points, float)
    out = {}
    for (sid, typ), arcs in contours.of_frame(frame).items():
        if typ not in types or (view != "all" and contours.views[sid] != view):
            continue
        plane = contours.planes[sid]
        d = plane.distance_to_plane(q)
        cuts = cut_surface(q, surfaces[typ], plane, distances=d)
        centre = lv_centre(contours, frame, sid) if typ == "lv_epi" else None
        out[(sid, typ)] = contour_distance([c.polyline for c in cuts], [a.polyline for a in arcs], plane,
                                           centre=centre, step=step) if cuts else None
    return out


def summarize_distances(results: dict, *, types: tuple[str, ...] = CONTOUR_TYPES) -> dict:
    """Per type: mean ``symmetric``, ``ref_to_ours``, ``ours_to_ref`` (mm), max ``symmetric``,
    the number compared and missed, and the mean per slice.

    ``results`` maps keys ending in ``(..., slice_id, type)`` (e.g. ``(frame, slice_id,
    type)`` or ``(slice_id, type)``) to :func:`contour_distance` dicts or None.
    """
    summary = {}
    for typ in types:
        items = [(k, v) for k, v in results.items() if k[-1] == typ]
        got = [(k, v) for k, v in items if v is not None]
        if not items:
            continue
        entry = {"n": len(got), "missed": len(items) - len(got)}
        if got:
            sym = np.array([v["symmetric"] for _, v in got])
            entry.update(symmetric_mm=float(sym.mean()), max_mm=float(sym.max()),
                         ref_to_ours_mm=float(np.mean([v["ref_to_ours"] for _, v in got])),
                         ours_to_ref_mm=float(np.mean([v["ours_to_ref"] for _, v in got])))
            per_slice = {}
            for k, v in got:
                per_slice.setdefault(str(k[-2]), []).append(v["symmetric"])
            entry["per_slice_mm"] = {
                s: float(np.mean(x)) for s, x in sorted(per_slice.items(), key=lambda i: int(i[0]))
            }
        summary[typ] = entry
    return summary
