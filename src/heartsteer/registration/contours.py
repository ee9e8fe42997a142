"""Image contours for registration: guide-point records sorted into arcs per frame, slice and type.

Registration compares four model surfaces with the patient's contours:

=========  ==================================  =======================================
type       guide-point kinds (SAX_ and LAX_)   model surface (:func:`contour_surfaces`)
=========  ==================================  =======================================
lv_endo    *_LV_ENDOCARDIAL                    LV endocardium
lv_epi     *_LV_EPICARDIAL                     LV epicardium, septum included
rv_endo    *_RV_FREEWALL + *_RV_SEPTUM         RV endocardium (free wall and septum)
rv_epi     *_RV_EPICARDIAL                     the RV free wall's outer surface
=========  ==================================  =======================================

Each record is split into *arcs* where a step is much longer than the contour's
usual step (biv-me's RV free walls start mid-way along the wall and jump across the
insertion points; its LV epicardium leaves out the septum), treating the record as
cyclic: a record whose every step, last-to-first included, is short is a closed
loop. An RV free-wall arc and a septum arc that meet at both ends are joined into
one closed loop. Landmarks (``MITRAL_VALVE``, ``APEX_POINT``, ...) are kept apart.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import SliceContour
from heartsteer.registration.slicing import SlicePlane, as_plane

__all__ = ["CONTOUR_TYPES", "ContourSet", "ImageContour", "contour_set", "split_arcs"]

#: Contour types compared with the model, in report order.
CONTOUR_TYPES = ("lv_endo", "lv_epi", "rv_endo", "rv_epi")

_KIND_TYPE = {
    "LV_ENDOCARDIAL": "lv_endo",
    "LV_EPICARDIAL": "lv_epi",
    "RV_FREEWALL": "rv_endo",
    "RV_SEPTUM": "rv_endo",
    "RV_EPICARDIAL": "rv_epi",
}

#: A step this many times the contour's median step (and at least _GAP_MIN_MM) splits it.
_GAP_FACTOR = 3.0
_GAP_MIN_MM = 4.0

#: Contour points farther than this from their slice plane mean the geometry is inconsistent.
OFF_PLANE_TOLERANCE_MM = 1.0


@dataclass(frozen=True, eq=False)
class ImageContour:
    """One arc (or closed loop) of an image contour.

    Attributes
    ----------
    frame, slice_id : int
    type : str
        One of :data:`CONTOUR_TYPES`.
    view : str
        ``"SAX"`` or ``"LAX"``.
    points : ndarray of shape (k, 3), mm
        Ordered, on the slice plane; a closed loop does not repeat its first point.
    closed : bool
    kinds : tuple of str
        The guide-point kinds it came from (two for a joined RV loop).
    """

    frame: int
    slice_id: int
    type: str
    view: str
    points: NDArray[np.float64]
    closed: bool
    kinds: tuple[str, ...] = ()

    @property
    def polyline(self) -> NDArray[np.float64]:
        """Points with the first repeated at the end when closed (the :mod:`.slicing` convention)."""
        return np.vstack([self.points, self.points[:1]]) if self.closed else self.points


@dataclass(frozen=True, eq=False)
class ContourSet:
    """A patient's contours, ready for registration.

    Attributes
    ----------
    arcs : dict
        ``{(frame, slice_id, type): [ImageContour, ...]}``.
    planes : dict of int to SlicePlane
        Geometry of every slice that has contours.
    views : dict of int to str
        ``"SAX"`` or ``"LAX"`` per slice id.
    landmarks : dict
        ``{(frame, kind): ndarray (k, 3)}`` of the landmark points (valves, apex, RV inserts).
    n_frames : int
        Frames of the cycle (the highest frame seen + 1, or as given).
    """

    arcs: dict[tuple[int, int, str], list[ImageContour]]
    planes: dict[int, SlicePlane]
    views: dict[int, str]
    landmarks: dict[tuple[int, str], NDArray[np.float64]] = field(default_factory=dict)
    n_frames: int = 1

    def get(self, frame: int, slice_id: int, type: str) -> list[ImageContour]:
        return self.arcs.get((int(frame), int(slice_id), type), [])

    def slices(self, view: str | None = None, *, frame: int | None = None, type: str | None = None) -> list[int]:
        """Slice ids (sorted) with contours, optionally of one view, frame and type."""
        ids = {k[1] for k in self.arcs if (frame is None or k[0] == frame) and (type is None or k[2] == type)}
        return sorted(i for i in ids if view is None or self.views.get(i) == view)

    def frames(self) -> list[int]:
        return sorted({k[0] for k in self.arcs})

    def of_frame(self, frame: int) -> dict[tuple[int, str], list[ImageContour]]:
        """``{(slice_id, type): arcs}`` of one frame."""
        return {(k[1], k[2]): v for k, v in self.arcs.items() if k[0] == frame}


def split_arcs(points: NDArray[np.float64], *, gap_factor: float = _GAP_FACTOR,
               gap_min: float = _GAP_MIN_MM) -> list[tuple[NDArray[np.float64], bool]]:
    """Split an ordered contour at its long steps, treating it as cyclic.

    Returns
    -------
    list of (points (k, 3), closed)
        One closed loop when no step (last-to-first included) is long; otherwise the
        open arcs between the long steps, longest first (single points dropped).
    """
    p = np.asarray(points, float)
    if len(p) < 2:
        return [(p, False)] if len(p) else []
    step = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)  # step i: point i -> i+1 (cyclic)
    typical = float(np.median(step[:-1])) if len(p) > 2 else float(step[0])
    limit = max(gap_factor * typical, gap_min)
    gaps = np.flatnonzero(step > limit)
    if len(gaps) == 0:
        return [(p, len(p) >= 4)]
    arcs = []
    starts = (gaps + 1) % len(p)
    ends = np.roll(gaps, -1)
    for s, e in zip(starts, ends):
        idx = np.arange(s, e + 1) if e >= s else np.r_[np.arange(s, len(p)), np.arange(0, e + 1)]
        if len(idx) >= 2:
            arcs.append((p[idx], False))
    arcs.sort(key=lambda a: -len(a[0]))
    return arcs


def _join(a: NDArray[np.float64], b: NDArray[np.float64], limit: float) -> NDArray[np.float64] | None:
    """Join two open arcs into one loop if both joints are short."""
    fwd = (np.linalg.norm(a[-1] - b[0]), np.linalg.norm(b[-1] - a[0]))
    rev = (np.linalg.norm(a[-1] - b[-1]), np.linalg.norm(b[0] - a[0]))
    if max(fwd) <= max(rev):
        joints, loop = fwd, np.vstack([a, b])
    else:
        joints, loop = rev, np.vstack([a, b[::-1]])
    return loop if max(joints) <= limit else None


def contour_set(records: Iterable[SliceContour], slices: Iterable, *, n_frames: int | None = None,
                off_plane_tolerance: float = OFF_PLANE_TOLERANCE_MM) -> ContourSet:
    """Sort guide-point records into the arcs registration uses.

    Parameters
    ----------
    records : iterable of SliceContour
        E.g. :func:`heartsteer.io.gpfile.read_gpfiles`, a segmentation's
        ``guide_point_records``, or the contours of a phantom.
    slices : iterable of SliceInfo, Slice or SlicePlane
        Geometry of the slices (``SliceInfoFile.txt``).
    n_frames : int, optional
        Frames of the cycle; default the highest frame seen + 1.
    off_plane_tolerance : float, mm
        Largest distance of a contour point from its slice plane.

    Raises
    ------
    InputError
        No contours; a record on a slice without geometry; points off their slice
        plane (inconsistent geometry); a negative frame.
    """
    planes = {}
    for s in slices:
        plane = as_plane(s)
        planes[plane.slice_id] = plane
    records = list(records)
    arcs: dict[tuple[int, int, str], list[ImageContour]] = {}
    raw: dict[tuple[int, int, str], list[tuple[str, NDArray[np.float64]]]] = {}
    landmarks: dict[tuple[int, str], list[NDArray[np.float64]]] = {}
    views: dict[int, str] = {}
    max_frame = -1
    for r in records:
        if r.frame < 0:
            raise InputError(f"contour {r.kind} of slice {r.slice_id}: negative frame {r.frame}")
        pts = np.asarray(r.points, float)
        if not np.all(np.isfinite(pts)):
            raise InputError(f"contour {r.kind} of slice {r.slice_id}, frame {r.frame}: non-finite points")
        view, _, rest = r.kind.partition("_")
        if view not in ("SAX", "LAX") or rest not in _KIND_TYPE:
            landmarks.setdefault((r.frame, r.kind), []).append(pts)
            continue
        if r.slice_id not in planes:
            raise InputError(f"contour {r.kind} of frame {r.frame} is on slice {r.slice_id}, "
                             f"which has no geometry (SliceInfoFile.txt)")
        off = np.abs(planes[r.slice_id].distance_to_plane(pts))
        if off.max() > off_plane_tolerance:
            raise InputError(
                f"inconsistent geometry: contour {r.kind} of slice {r.slice_id}, frame {r.frame} lies up to "
                f"{off.max():.1f} mm off its slice plane (tolerance {off_plane_tolerance} mm)")
        if views.setdefault(r.slice_id, view) != view:
            raise InputError(f"slice {r.slice_id} has both SAX and LAX contours")
        max_frame = max(max_frame, r.frame)
        raw.setdefault((r.frame, r.slice_id, _KIND_TYPE[rest]), []).append((rest, planes[r.slice_id].project(pts)))
    if not raw:
        raise InputError("no ventricular contours (SAX_/LAX_ LV and RV kinds) among the guide points")
    for (frame, sid, typ), parts in raw.items():
        out: list[ImageContour] = []
        view = views[sid]
        if typ == "rv_endo":
            free = [a for kind, p in parts if kind == "RV_FREEWALL" for a in split_arcs(p)]
            sept = [a for kind, p in parts if kind == "RV_SEPTUM" for a in split_arcs(p)]
            joined = None
            if len(free) == 1 and len(sept) == 1 and not free[0][1] and not sept[0][1]:
                steps = np.linalg.norm(np.diff(np.vstack([free[0][0], sept[0][0]]), axis=0), axis=1)
                limit = max(_GAP_FACTOR * float(np.median(steps)), _GAP_MIN_MM)
                joined = _join(free[0][0], sept[0][0], limit)
            if joined is not None:
                out.append(ImageContour(frame, sid, typ, view, joined, True, ("RV_FREEWALL", "RV_SEPTUM")))
            else:
                for kind, group in (("RV_FREEWALL", free), ("RV_SEPTUM", sept)):
                    out.extend(ImageContour(frame, sid, typ, view, p, c, (kind,)) for p, c in group)
        else:
            for kind, p in parts:
                out.extend(ImageContour(frame, sid, typ, view, a, c, (kind,)) for a, c in split_arcs(p))
        if out:
            arcs[(frame, sid, typ)] = out
    n = max_frame + 1 if n_frames is None else int(n_frames)
    if n <= max_frame:
        raise InputError(f"contours of frame {max_frame} but only {n} frames")
    lm = {k: np.vstack(v) for k, v in landmarks.items()}
    used = {k[1] for k in arcs}
    return ContourSet(arcs=dict(sorted(arcs.items())), planes={i: planes[i] for i in sorted(used)},
                      views={i: views[i] for i in sorted(used)}, landmarks=lm, n_frames=n)
