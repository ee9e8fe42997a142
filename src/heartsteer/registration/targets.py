"""Image targets: where the pilot's surface nodes should be at each image frame (ARCHITECTURE §9.3).

For every image frame and slice:

1. **Phase**: the frame's time after end-diastole, as a fraction of the image cycle,
   gives the simulation time ``t_sim = phase · period`` (:func:`simulation_times`);
   with ``phase_alignment: lv_area`` (the default) these times are then warped so that
   the images' LV cavity area curve passes its landmarks (end-systole, and the crossings
   of ``phase_levels`` on the way down and back up) when the pilot's does
   (:func:`heartsteer.registration.phase.phase_alignment`). The pilot is evaluated there
   (cubic Hermite between its samples when velocities are stored, else linear).
2. **Model contours**: each target type's surface (:func:`contour_surfaces`) is cut
   by the slice plane (:func:`heartsteer.registration.slicing.cut_surface`).
3. **Correspondence**: every point of the model contour gets a point of the image
   contour of the same type. On closed contours, by relative arc length
   (``correspondence: arc_length``): both loops turned the same way, the model's
   start matched to the image point at the same relative arc length after the cyclic
   shift that brings them closest (least squares over the shifts). On open image
   contours (and with ``correspondence: closest``): the closest image point, for model
   points within the open contour's angular extent only. Shifts above
   ``max_shift_mm`` are dropped as unmatched.
4. **Nodes**: both nodes of every mesh edge the model contour crosses take the mean
   shift of the contour points on their edges (weighted by nearness along the edge),
   so moving them by it moves the contour onto the image contour; other nodes of the
   surface within the band (``band`` slice spacings, or ``band_mm``) take the shift of
   the model contour point nearest to their in-plane projection. A node near several
   planes keeps the nearest one; a node on two types of one slice (the septum is LV
   epicardium and RV endocardium) takes their weighted mean shift.
5. **Rows**: ``target = pilot position + shift`` (in the slice plane), ``normal`` =
   the slice normal (only the in-plane error counts), ``weight = max(min_weight,
   1 - (d / band)²)`` for a node at distance ``d`` from the plane (``min_weight`` beyond
   the band), ``time = t_sim``, with the image frame and slice id.

6. **Plausible and sparse** (defaults): correspondences longer than ``max_shift_mm`` are
   dropped; at each frame a node whose shift is more than ``outlier_mm`` off the median
   of its ``outlier_neighbours`` nearest target nodes on the slice is dropped
   (:func:`consistent_shifts`); and only control nodes at least ``target_spacing_mm``
   apart on the end-diastolic mesh are kept (:func:`spaced_nodes`), the control's
   spread carrying each one's force over the wall between them.

The table is what :func:`heartsteer.io.edits.read_target_table` returns and
:func:`heartsteer.control.image_target_set` takes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.dynamics.motion import interpolate
from heartsteer.errors import InputError
from heartsteer.imaging.contours import arc_length
from heartsteer.imaging.metrics import angular_extent_mask
from heartsteer.registration.compare import compare_frame, lv_centre, summarize_distances
from heartsteer.registration.contours import CONTOUR_TYPES, ContourSet, ImageContour
from heartsteer.registration.options import RegisterOptions, register_options
from heartsteer.registration.phase import phase_alignment
from heartsteer.registration.slicing import SlicePlane, SurfaceCut, closest_on_polylines, cut_surface

__all__ = ["ImageTargets", "PilotSampler", "build_image_targets", "consistent_shifts", "match_contours",
           "simulation_times", "slice_spacing", "slice_targets", "spaced_nodes"]

_F = NDArray[np.float64]
_I = NDArray[np.int64]


# --------------------------------------------------------------------------- phase


def simulation_times(n_frames: int | None = None, *, period: float, frame_times: ArrayLike | None = None,
                     ed_frame: int = 0, image_period: float | None = None) -> _F:
    """Simulation time of each image frame, by the fraction of the cardiac cycle.

    ``phase_f = ((t_f - t_ED) mod T) / T`` with ``T`` the image cycle and
    ``t_sim,f = phase_f · period``.

    Parameters
    ----------
    n_frames : int, optional
        Frames of the cycle, evenly spaced (``t_f = f``, ``T = n_frames``): what guide-point
        files alone tell.
    period : float, s
        The simulation's cardiac period (config ``heartbeat.period``).
    frame_times : array_like of shape (F,), s, optional
        Frame times (e.g. DICOM trigger times) instead of ``n_frames``.
    ed_frame : int, default 0
        The end-diastolic frame, at simulation time 0.
    image_period : float, s, optional
        The image cycle ``T``; default ``F · Δt`` with ``Δt`` the median frame interval.

    Returns
    -------
    ndarray of shape (F,), s
        In ``[0, period)``.
    """
    if not (isinstance(period, (int, float)) and np.isfinite(period) and period > 0):
        raise InputError(f"period must be a number > 0 s, got {period!r}")
    if frame_times is None:
        if n_frames is None or int(n_frames) < 1:
            raise InputError(f"give frame_times or n_frames >= 1, got n_frames={n_frames!r}")
        t = np.arange(int(n_frames), dtype=float)
        T = float(n_frames) if image_period is None else None
        if image_period is not None:
            raise InputError("image_period needs frame_times (s)")
    else:
        t = np.asarray(frame_times, float).reshape(-1)
        if len(t) < 1 or not np.all(np.isfinite(t)):
            raise InputError("frame_times must be finite numbers")
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            raise InputError("frame_times must increase")
        if image_period is not None:
            T = float(image_period)
        else:
            T = float(len(t) * np.median(np.diff(t))) if len(t) > 1 else 1.0
        if not (np.isfinite(T) and T > 0) or (len(t) > 1 and t[-1] - t[0] >= T + 1e-9):
            raise InputError(f"image cycle {T!r} s is not longer than the frames' span")
    if not 0 <= int(ed_frame) < len(t):
        raise InputError(f"ed_frame {ed_frame} is outside 0..{len(t) - 1}")
    phase = np.mod(t - t[int(ed_frame)], T) / T
    return phase * float(period)


# --------------------------------------------------------------------------- pilot


@dataclass(frozen=True, eq=False)
class PilotSampler:
    """Node positions of a pilot trajectory at any time of its span.

    Parameters
    ----------
    time : ndarray of shape (T,), s
    positions : ndarray of shape (T, n, 3), mm
    velocities : ndarray of shape (T, n, 3), mm/s, optional
        Enables cubic Hermite interpolation (exact at the samples, C¹); linear without.
    """

    time: _F
    positions: _F
    velocities: _F | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.time, float).reshape(-1)
        q = np.asarray(self.positions, float)
        if q.ndim != 3 or q.shape[0] != len(t) or q.shape[2] != 3:
            raise InputError(f"pilot positions {q.shape} do not match {len(t)} times")
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            raise InputError("pilot times must increase")
        if not np.all(np.isfinite(q)):
            raise InputError("pilot positions are not finite")
        object.__setattr__(self, "time", t)
        object.__setattr__(self, "positions", q)
        if self.velocities is not None:
            v = np.asarray(self.velocities, float)
            if v.shape != q.shape:
                raise InputError(f"pilot velocities {v.shape} differ from positions {q.shape}")
            object.__setattr__(self, "velocities", v)

    @property
    def span(self) -> tuple[float, float]:
        return float(self.time[0]), float(self.time[-1])

    def __call__(self, t: float) -> _F:
        """Every node's position at time ``t`` (s), (n, 3) mm (:func:`heartsteer.dynamics.motion.interpolate`)."""
        tt = self.time
        if t < tt[0] - 1e-9 or t > tt[-1] + 1e-9:
            raise InputError(f"the pilot covers {tt[0]:g}-{tt[-1]:g} s but a frame maps to {t:g} s "
                             f"(simulate at least one heartbeat period)")
        if len(tt) == 1:
            return self.positions[0].copy()
        return interpolate(tt, self.positions, self.velocities, [t])[0]


# --------------------------------------------------------------------------- correspondence


def _signed_area(uv: _F) -> float:
    x, y = uv[:, 0], uv[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _arc_length_match(model_uv: _F, image_uv: _F) -> _F:
    """Image point (uv) for every model loop vertex, by relative arc length (both closed)."""
    if _signed_area(model_uv) * _signed_area(image_uv) < 0:
        image_uv = image_uv[::-1]
    sm, si = arc_length(model_uv, closed=True), arc_length(image_uv, closed=True)
    Lm, Li = float(sm[-1]), float(si[-1])
    fm = sm[:-1] / Lm  # relative arc length of each model vertex
    closed_img = np.vstack([image_uv, image_uv[:1]])
    fi = si / Li

    def at(f):  # image point at relative arc length f (periodic)
        f = np.mod(f, 1.0)
        return np.stack([np.interp(f, fi, closed_img[:, 0]), np.interp(f, fi, closed_img[:, 1])], axis=-1)

    shifts = np.linspace(0.0, 1.0, 256, endpoint=False)
    cost = np.array([np.sum((at(fm + c) - model_uv) ** 2) for c in shifts])
    best = shifts[int(np.argmin(cost))]
    fine = best + np.linspace(-1 / 256, 1 / 256, 33)
    cost = np.array([np.sum((at(fm + c) - model_uv) ** 2) for c in fine])
    return at(fm + fine[int(np.argmin(cost))])


def match_contours(cuts: list[SurfaceCut], arcs: list[ImageContour], plane: SlicePlane, *,
                   method: str = "arc_length", centre: ArrayLike | None = None,
                   max_shift: float = np.inf) -> list[tuple[_F, NDArray[np.bool_]]]:
    """In-plane shift of every model contour point onto the image contour.

    Parameters
    ----------
    cuts : list of SurfaceCut
        The model contours of one type on the slice.
    arcs : list of ImageContour
        The image contours of the same type.
    plane : SlicePlane
    method : ``"arc_length"`` or ``"closest"``
        For the longest closed cut against a single closed image loop; every other
        case uses the closest image point.
    centre : array_like of shape (3,), optional
        Centre of an open image contour's angular extent (default its centroid).
    max_shift : float, mm
        Larger shifts are marked unmatched.

    Returns
    -------
    list of (shift (k, 3), matched (k,) bool), one per cut
    """
    img_pts = np.vstack([a.points for a in arcs])
    img_uv = plane.to_plane(img_pts)
    polylines = [plane.to_plane(a.polyline) for a in arcs]
    img_closed = len(arcs) == 1 and arcs[0].closed
    c_uv = plane.to_plane(np.asarray(centre, float)) if centre is not None else img_uv.mean(axis=0)
    out = []
    loop_done = False
    for cut in cuts:
        uv = plane.to_plane(cut.points)
        matched = np.ones(len(uv), bool)
        if method == "arc_length" and img_closed and cut.closed and not loop_done and len(uv) >= 3:
            q = _arc_length_match(uv, plane.to_plane(arcs[0].points))
            loop_done = True
        else:
            _, _, _, _, q = closest_on_polylines(uv, polylines)
            if not all(a.closed for a in arcs):
                matched &= angular_extent_mask(uv, img_uv, c_uv)
        shift_uv = q - uv
        matched &= np.linalg.norm(shift_uv, axis=1) <= max_shift
        shift = shift_uv[:, :1] * plane.row_direction + shift_uv[:, 1:2] * plane.col_direction
        out.append((shift, matched))
    return out


# --------------------------------------------------------------------------- targets


def slice_spacing(contours: ContourSet) -> float:
    """Median distance (mm) between neighbouring short-axis slices along their mean normal."""
    sax = [contours.planes[s] for s in contours.slices("SAX")]
    if len(sax) < 2:
        return float("nan")
    normals = np.array([p.normal for p in sax])
    normals *= np.where(normals @ normals[0] < 0, -1.0, 1.0)[:, None]
    n = normals.sum(axis=0)
    n /= np.linalg.norm(n)
    depth = np.sort([p.position @ n for p in sax])
    gaps = np.diff(depth)
    gaps = gaps[gaps > 1e-3]
    return float(np.median(gaps)) if len(gaps) else float("nan")


def slice_targets(points: _F, surfaces: dict[str, _I], arcs: dict[str, list[ImageContour]], plane: SlicePlane, *,
                  band: float, options: RegisterOptions, centres: dict[str, _F | None] | None = None,
                  allowed: NDArray[np.bool_] | None = None) -> dict[str, _F]:
    """Targets of one slice at one frame.

    Parameters
    ----------
    points : ndarray of shape (n, 3), mm
        Node positions (the pilot at the frame's time).
    surfaces : dict
        :func:`heartsteer.registration.contour_surfaces`.
    arcs : dict of str to list of ImageContour
        The slice's image contours per type (only ``options.target_types`` are used).
    plane : SlicePlane
    band : float, mm
        Half-width of the band of nodes around the plane.
    centres : dict, optional
        Centre of the angular extent of an open image contour, per type.
    allowed : ndarray of shape (n,), bool, optional
        Nodes that may get targets (default all; fixed nodes should be excluded).

    Returns
    -------
    dict
        Columns ``node`` (k,), ``shift`` (k, 3) mm (in the plane), ``weight`` (k,),
        ``distance`` (k,) mm (|node - plane|), ``type`` (k,) (index into
        :data:`~heartsteer.registration.contours.CONTOUR_TYPES`) and ``crossing`` (k,) bool,
        one row per node and type.
    """
    n = len(points)
    d = plane.distance_to_plane(points)
    allowed = np.ones(n, bool) if allowed is None else allowed
    centres = centres or {}
    rows: dict[str, list] = {k: [] for k in ("node", "shift", "weight", "distance", "type", "crossing")}
    for typ in options.target_types:
        if typ not in arcs or not arcs[typ]:
            continue
        tri = surfaces[typ]
        cuts = cut_surface(points, tri, plane, distances=d)
        if not cuts:
            continue
        matches = match_contours(cuts, arcs[typ], plane, method=options.correspondence, centre=centres.get(typ),
                                 max_shift=options.max_shift_mm)
        acc = np.zeros((n, 3))
        wsum = np.zeros(n)
        for cut, (shift, ok) in zip(cuts, matches):
            e, t = cut.edges[ok], cut.t[ok]
            for col, wt in ((0, 1.0 - t), (1, t)):
                np.add.at(acc, e[:, col], wt[:, None] * shift[ok])
                np.add.at(wsum, e[:, col], wt)
        crossing = wsum > 1e-9
        # band nodes: the shift of the nearest model contour point (interpolated along it)
        surf_nodes = np.unique(tri)
        near = surf_nodes[(np.abs(d[surf_nodes]) <= band) & ~crossing[surf_nodes]]
        band_shift = np.zeros((0, 3))
        band_ok = np.zeros(0, bool)
        if len(near):
            polylines = [c.polyline for c in cuts]
            _, which, seg, ts, _ = closest_on_polylines(plane.project(points[near]), polylines)
            band_shift = np.zeros((len(near), 3))
            band_ok = np.zeros(len(near), bool)
            for ci, (cut, (shift, ok)) in enumerate(zip(cuts, matches)):
                m = which == ci
                if not m.any():
                    continue
                s0 = seg[m]
                s1 = (s0 + 1) % len(cut.points)
                good = ok[s0] & ok[s1]
                tt = ts[m][:, None]
                band_shift[m] = (1 - tt) * shift[s0] + tt * shift[s1]
                band_ok[m] = good
        nodes = np.r_[np.flatnonzero(crossing), near[band_ok]]
        shifts = np.vstack([acc[crossing] / wsum[crossing, None], band_shift[band_ok]])
        keep = allowed[nodes]
        nodes, shifts = nodes[keep], shifts[keep]
        dist = np.abs(d[nodes])
        weight = np.where(dist < band, np.maximum(options.min_weight, 1.0 - (dist / band) ** 2), options.min_weight)
        rows["node"].append(nodes)
        rows["shift"].append(shifts)
        rows["weight"].append(weight)
        rows["distance"].append(dist)
        rows["type"].append(np.full(len(nodes), CONTOUR_TYPES.index(typ)))
        rows["crossing"].append(np.r_[np.ones(int(crossing.sum()), bool), np.zeros(int(band_ok.sum()), bool)][keep])
    if not rows["node"]:
        return {"node": np.zeros(0, np.int64), "shift": np.zeros((0, 3)), "weight": np.zeros(0),
                "distance": np.zeros(0), "type": np.zeros(0, np.int64), "crossing": np.zeros(0, bool)}
    return {k: np.concatenate(v) for k, v in rows.items()}


def consistent_shifts(points: _F, shift: _F, slice_id: _I, *, limit: float, neighbours: int = 8) -> NDArray[np.bool_]:
    """Which target shifts agree with their neighbours' (one frame).

    A node's shift is kept when it lies within ``limit`` mm of the component-wise median
    shift of its ``neighbours`` nearest target nodes of the same slice (itself excluded).
    The wall's motion is smooth along a slice, so a shift far off its neighbours' comes
    from a contour point matched to the wrong part of the image contour.

    Parameters
    ----------
    points : ndarray of shape (k, 3), mm
        The target nodes' positions.
    shift : ndarray of shape (k, 3), mm
    slice_id : ndarray of shape (k,), int
    limit : float, mm
    neighbours : int

    Returns
    -------
    ndarray of shape (k,), bool
    """
    from scipy.spatial import cKDTree

    keep = np.ones(len(points), bool)
    for sid in np.unique(slice_id):
        rows = np.flatnonzero(slice_id == sid)
        if len(rows) <= 2:
            continue
        k = min(neighbours, len(rows) - 1) + 1
        _, nb = cKDTree(points[rows]).query(points[rows], k=k)
        med = np.median(shift[rows][nb[:, 1:]], axis=1)
        keep[rows] = np.linalg.norm(shift[rows] - med, axis=1) <= limit
    return keep


def spaced_nodes(points: _F, node: _I, weight: _F, *, spacing: float) -> _I:
    """Control nodes at least ``spacing`` mm apart, chosen greedily from the target rows.

    Nodes that carry the most target weight over all frames (on a slice plane at most
    frames) come first; a node is taken unless a taken node lies closer than
    ``spacing`` (at the positions ``points``, e.g. the end-diastolic mesh). Fewer,
    spread-out control nodes whose forces are spread over the wall between them move
    it smoothly; a force on every surface node fights the wall's own stiffness node by
    node and can tear thin walls.
    """
    from scipy.spatial import cKDTree

    uniq, inv = np.unique(node, return_inverse=True)
    total = np.bincount(inv, weights=weight, minlength=len(uniq))
    order = uniq[np.lexsort((uniq, -total))]
    tree = cKDTree(points[order])
    taken = np.zeros(len(order), bool)
    blocked = np.zeros(len(order), bool)
    for i in range(len(order)):
        if blocked[i]:
            continue
        taken[i] = True
        blocked[tree.query_ball_point(points[order[i]], spacing - 1e-9)] = True
    return np.sort(order[taken])


@dataclass(frozen=True, eq=False)
class ImageTargets:
    """The image targets of a patient, one row per (node, frame), and the frames' times.

    Attributes
    ----------
    node, frame, slice : ndarray of shape (P,), int64
    time : ndarray of shape (P,), s
        The frame's simulation time.
    target : ndarray of shape (P, 3), mm
    weight : ndarray of shape (P,)
    normal : ndarray of shape (P, 3)
        Unit slice normal.
    shift : ndarray of shape (P, 3), mm
        ``target - pilot position`` (in the slice plane).
    frame_times : ndarray of shape (F,), s
        Simulation time of every image frame.
    pilot_distances : dict
        Per type, the pilot's contour distances over all frames
        (:func:`heartsteer.registration.compare.summarize_distances`).
    counts : dict
        Rows per frame, matched and unmatched (slice, type) contours.
    phase : dict or None
        How the frames' times were aligned with the pilot's beat
        (:meth:`heartsteer.registration.phase.PhaseAlignment.summary`; None: not tried).
    """

    node: _I
    time: _F
    target: _F
    frame: _I
    slice: _I
    weight: _F
    normal: _F
    shift: _F
    frame_times: _F
    pilot_distances: dict = field(default_factory=dict)
    counts: dict = field(default_factory=dict)
    phase: dict | None = None

    def __len__(self) -> int:
        return len(self.node)

    def table(self) -> dict[str, NDArray]:
        """The columns of ``targets.h5`` (:func:`heartsteer.io.edits.write_target_table`)."""
        return {"node": self.node, "time": self.time, "target": self.target, "frame": self.frame,
                "slice": self.slice, "weight": self.weight, "normal": self.normal}

    def summary(self) -> dict:
        mag = np.linalg.norm(self.shift, axis=1) if len(self) else np.zeros(1)
        return {"rows": int(len(self)), "nodes": int(len(np.unique(self.node))),
                "frames": int(len(np.unique(self.frame))), "shift_mm_median": float(np.median(mag)),
                "shift_mm_max": float(mag.max()), "frame_times_s": self.frame_times.tolist(),
                "pilot_contour_distance_mm": self.pilot_distances, **self.counts,
                "phase_alignment": self.phase or {"method": "linear", "reason": "off"}}


def build_image_targets(pilot: PilotSampler | Callable[[float], _F], surfaces: dict[str, _I], contours: ContourSet, *,
                  period: float, options: RegisterOptions | None = None, frame_times: ArrayLike | None = None,
                  image_period: float | None = None, fixed: ArrayLike | None = None,
                  measure: bool = True) -> ImageTargets:
    """Targets of every frame and slice (see the module docstring).

    Parameters
    ----------
    pilot : PilotSampler or callable
        ``pilot(t) -> (n, 3)`` node positions at simulation time ``t``.
    surfaces : dict
        :func:`heartsteer.registration.contour_surfaces` of the mesh.
    contours : ContourSet
    period : float, s
        Simulation cardiac period.
    options : RegisterOptions, optional
    frame_times : array_like of shape (F,), s, optional
        Image frame times; default evenly spaced frames (``contours.n_frames``).
    image_period : float, s, optional
        The image cycle the frame times lie in (:func:`simulation_times`); needed when the
        frames do not spread evenly over it (a study of end-diastole and end-systole alone).
    fixed : array_like of shape (n,), bool, optional
        Nodes that cannot be controlled (no targets).
    measure : bool, default True
        Also measure the pilot's contour distances (``pilot_distances``).

    Raises
    ------
    InputError
        If a frame's time lies outside the pilot, or the band is not positive.
    """
    options = options or register_options()
    sim_t = simulation_times(contours.n_frames, period=period, frame_times=frame_times, ed_frame=options.ed_frame,
                             image_period=image_period)
    phase = None
    if options.phase_alignment == "lv_area" and "lv_endo" in surfaces:
        phase = phase_alignment(contours, pilot, surfaces["lv_endo"], sim_t, period=period,
                                levels=options.phase_levels)
        sim_t = phase.times
    spacing = slice_spacing(contours)
    band = options.band_mm if options.band_mm is not None else options.band * spacing
    if not (np.isfinite(band) and band > 0):
        raise InputError(
            "targets: the band around the slices is undefined (one short-axis slice; set register.band_mm)"
        )
    cols: dict[str, list] = {k: [] for k in ("node", "time", "target", "frame", "slice", "weight", "normal", "shift")}
    per_frame: dict[str, int] = {}
    matched = unmatched = dropped = 0
    distances = {}
    for f in contours.frames():
        t = float(sim_t[f])
        if t == 0.0 and not options.include_ed_frame:
            continue
        X = np.asarray(pilot(t), float)
        allowed = np.ones(len(X), bool) if fixed is None else ~np.asarray(fixed, bool)
        best: dict[int, tuple] = {}  # node -> (distance, slice, shift, weight, normal)
        by_slice: dict[int, dict[str, list[ImageContour]]] = {}
        for (sid, typ), arcs in contours.of_frame(f).items():
            by_slice.setdefault(sid, {})[typ] = arcs
        for sid, arcs in by_slice.items():
            plane = contours.planes[sid]
            centres = {"lv_epi": lv_centre(contours, f, sid)}
            rows = slice_targets(X, surfaces, arcs, plane, band=band, options=options, centres=centres,
                                 allowed=allowed)
            types_here = {CONTOUR_TYPES.index(k) for k in arcs if k in options.target_types}
            got = set(rows["type"].tolist())
            matched += len(types_here & got)
            unmatched += len(types_here - got)
            if not len(rows["node"]):
                continue
            # one row per node: the weighted mean over types (septum), the largest weight
            order = np.argsort(rows["node"], kind="stable")
            node = rows["node"][order]
            uniq, start = np.unique(node, return_index=True)
            w = rows["weight"][order]
            ws = np.add.reduceat(w, start)
            sh = np.add.reduceat(rows["shift"][order] * w[:, None], start, axis=0) / ws[:, None]
            wmax = np.maximum.reduceat(w, start)
            dist = np.minimum.reduceat(rows["distance"][order], start)
            for k, nd in enumerate(uniq):
                prev = best.get(int(nd))
                if prev is None or dist[k] < prev[0]:
                    best[int(nd)] = (float(dist[k]), sid, sh[k], float(wmax[k]), plane.normal)
        if measure:
            for key, v in compare_frame(X, surfaces, contours, f, view="all",
                                        types=tuple(options.target_types)).items():
                distances[(f,) + key] = v
        if not best:
            continue
        nodes = np.array(sorted(best), np.int64)
        vals = [best[int(i)] for i in nodes]
        shift = np.array([v[2] for v in vals])
        slice_of = np.array([v[1] for v in vals], np.int64)
        if options.outlier_mm is not None:
            keep = consistent_shifts(X[nodes], shift, slice_of, limit=options.outlier_mm,
                                     neighbours=options.outlier_neighbours)
            dropped += int((~keep).sum())
            nodes, shift, slice_of = nodes[keep], shift[keep], slice_of[keep]
            vals = [v for v, k in zip(vals, keep) if k]
            if not len(nodes):
                continue
        cols["node"].append(nodes)
        cols["time"].append(np.full(len(nodes), t))
        cols["target"].append(X[nodes] + shift)
        cols["frame"].append(np.full(len(nodes), f, np.int64))
        cols["slice"].append(slice_of)
        cols["weight"].append(np.array([v[3] for v in vals]))
        cols["normal"].append(np.array([v[4] for v in vals]))
        cols["shift"].append(shift)
        per_frame[str(f)] = len(nodes)
    if cols["node"]:
        c = {k: np.concatenate(v) for k, v in cols.items()}
        if options.target_spacing_mm is not None and len(c["node"]):
            chosen = spaced_nodes(np.asarray(pilot(0.0), float), c["node"], c["weight"],
                                  spacing=options.target_spacing_mm)
            keep = np.isin(c["node"], chosen)
            c = {k: v[keep] for k, v in c.items()}
            per_frame = {str(f): int(np.sum(c["frame"] == int(f))) for f in per_frame}
    else:
        c = {"node": np.zeros(0, np.int64), "time": np.zeros(0), "target": np.zeros((0, 3)),
             "frame": np.zeros(0, np.int64), "slice": np.zeros(0, np.int64), "weight": np.zeros(0),
             "normal": np.zeros((0, 3)), "shift": np.zeros((0, 3))}
    return ImageTargets(**c, frame_times=sim_t,
                        pilot_distances=summarize_distances(distances, types=tuple(options.target_types)),
                        counts={"rows_per_frame": per_frame, "contours_matched": matched,
                                "contours_unmatched": unmatched, "outliers_dropped": dropped,
                                "band_mm": float(band)},
                        phase=None if phase is None else phase.summary())
