"""Slice planes, mesh-surface ∩ plane intersections, and model-vs-image contour distances.

A surface (triangles over node positions, any frame) cut by a slice plane gives
ordered polylines in patient mm (or slice pixels). This is what registration fits
with, what targets are derived from, and what the report measures ("model contour
vs image contour"), so it is vectorized: numpy finds the crossing triangles and
their segments, a small numba kernel chains the segments.

Polyline convention (used by :func:`model_contours` and :func:`contour_distance`):
an ``(k, 3)`` array of ordered points; a **closed** polyline repeats its first point
at the end (so it draws closed and every distance routine can treat it as a plain
sequence of segments). :func:`is_closed` tells them apart.

Distances (:func:`contour_distance`) follow :mod:`heartsteer.imaging.metrics`:
point-to-polyline, in the slice plane, mm; the image contour is the reference.

* ``ref_to_ours``: mean over the image points of their distance to the model
  polylines;
* ``ours_to_ref``: mean over the model polylines, resampled every ``step`` mm of arc
  length (so mesh resolution does not weigh in), of their distance to the image
  polylines; for an open reference (biv-me's LV epicardium leaves out the septum,
  some RV walls are pieces) only model points within the reference's angular extent
  about ``centre`` count, as in :func:`heartsteer.imaging.metrics.compare_with_reference`;
* ``symmetric``: the mean of the two (the headline figure).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.contours import is_closed, resample_polyline
from heartsteer.imaging.metrics import angular_extent_mask
from heartsteer.imaging.stack import check_slice_geometry
from heartsteer.registration._kernels import chain_segments

__all__ = [
    "SlicePlane",
    "SurfaceCut",
    "as_plane",
    "closest_on_polylines",
    "contour_distance",
    "cut_surface",
    "is_closed",
    "model_contours",
    "resample_polyline",
]

_F = NDArray[np.float64]
_I = NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class SlicePlane:
    """The geometry of one image slice (DICOM conventions, ARCHITECTURE §3).

    Attributes
    ----------
    slice_id : int
        Slice id of SliceInfoFile.txt.
    position : ndarray of shape (3,), mm
        Patient position (LPS) of pixel (0, 0).
    orientation : ndarray of shape (6,)
        Row direction ``X`` then column direction ``Y`` (unit, orthogonal).
    pixel_spacing : ndarray of shape (2,), mm
        ``(Δr, Δc)``.
    """

    slice_id: int
    position: _F
    orientation: _F
    pixel_spacing: _F

    def __post_init__(self) -> None:
        pos, ori, sp = check_slice_geometry(f"slice {self.slice_id}", self.position,
                                            self.orientation, self.pixel_spacing)
        x, y = ori[:3], ori[3:]
        object.__setattr__(self, "slice_id", int(self.slice_id))
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "pixel_spacing", sp)
        n = np.cross(x, y)
        object.__setattr__(self, "_normal", n / np.linalg.norm(n))

    @property
    def row_direction(self) -> _F:
        return self.orientation[:3]

    @property
    def col_direction(self) -> _F:
        return self.orientation[3:]

    @property
    def normal(self) -> _F:
        """Unit slice normal ``X × Y``."""
        return self._normal

    def distance_to_plane(self, xyz: ArrayLike) -> _F:
        """Signed distance (mm) of patient points from the plane along :attr:`normal`."""
        return (np.asarray(xyz, float) - self.position) @ self.normal

    def to_plane(self, xyz: ArrayLike) -> _F:
        """In-plane coordinates ``(u, v)`` mm along ``X`` and ``Y`` from pixel (0, 0), shape (..., 2)."""
        d = np.asarray(xyz, float) - self.position
        return np.stack([d @ self.row_direction, d @ self.col_direction], axis=-1)

    def from_plane(self, uv: ArrayLike) -> _F:
        """Patient points of in-plane coordinates ``(u, v)`` mm, shape (..., 3)."""
        uv = np.asarray(uv, float)
        return self.position + uv[..., 0:1] * self.row_direction + uv[..., 1:2] * self.col_direction

    def project(self, xyz: ArrayLike) -> _F:
        """Orthogonal projection of patient points onto the plane, shape (..., 3)."""
        xyz = np.asarray(xyz, float)
        return xyz - self.distance_to_plane(xyz)[..., None] * self.normal

    def patient_to_pixel(self, xyz: ArrayLike) -> _F:
        """(row, col) pixel coordinates of the projection of patient points, shape (..., 2)."""
        uv = self.to_plane(xyz)
        dr, dc = self.pixel_spacing
        return np.stack([uv[..., 1] / dr, uv[..., 0] / dc], axis=-1)

    def pixel_to_patient(self, rc: ArrayLike) -> _F:
        """Patient points of (row, col) pixel coordinates, shape (..., 3)."""
        rc = np.asarray(rc, float)
        dr, dc = self.pixel_spacing
        return self.from_plane(np.stack([rc[..., 1] * dc, rc[..., 0] * dr], axis=-1))


def as_plane(obj) -> SlicePlane:
    """A :class:`SlicePlane` from a ``SlicePlane``, an imaging ``Slice`` or a GP ``SliceInfo``
    (anything with ``slice_id``, ``position``, ``orientation`` and ``pixel_spacing``)."""
    if isinstance(obj, SlicePlane):
        return obj
    try:
        return SlicePlane(obj.slice_id, obj.position, obj.orientation, obj.pixel_spacing)
    except AttributeError:
        raise TypeError(f"expected a slice (SlicePlane, Slice or SliceInfo), got {type(obj).__name__}") from None


# --------------------------------------------------------------------------- cutting


@dataclass(frozen=True, eq=False)
class SurfaceCut:
    """One polyline of a surface cut by a plane, with where each point sits on the mesh.

    Attributes
    ----------
    points : ndarray of shape (k, 3), mm
        Ordered intersection points (a closed cut does not repeat its first point here).
    closed : bool
        Whether the last point joins the first.
    edges : ndarray of shape (k, 2), int64
        The mesh edge ``(a, b)`` each point lies on: ``(1 - t) x_a + t x_b``.
    t : ndarray of shape (k,)
        Position along the edge, in [0, 1].
    faces : ndarray of shape (k,) if closed else (k - 1,), int64
        Index (into the triangles given) of the face holding the segment from point
        ``i`` to point ``i + 1`` (the last one of a closed cut goes back to point 0).
    """

    points: _F
    closed: bool
    edges: _I
    t: _F
    faces: _I

    @property
    def polyline(self) -> _F:
        """The points, with the first repeated at the end when closed."""
        return np.vstack([self.points, self.points[:1]]) if self.closed else self.points

    @property
    def length(self) -> float:
        p = self.polyline
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _check_points_tris(points: ArrayLike, triangles: ArrayLike) -> tuple[_F, _I]:
    q = np.asarray(points, float)
    if q.ndim != 2 or q.shape[1] != 3:
        raise InputError(f"points must have shape (n, 3), got {q.shape}")
    tri = np.asarray(triangles)
    if tri.size == 0:
        return q, np.zeros((0, 3), np.int64)
    if tri.ndim != 2 or tri.shape[1] != 3 or not np.issubdtype(tri.dtype, np.integer):
        raise InputError(f"triangles must be an integer array of shape (k, 3), got {tri.shape} {tri.dtype}")
    tri = tri.astype(np.int64, copy=False)
    if tri.min() < 0 or tri.max() >= len(q):
        raise InputError(f"triangles refer to nodes outside 0..{len(q) - 1}")
    return q, tri


def cut_surface(points: ArrayLike, triangles: ArrayLike, plane, *, distances: ArrayLike | None = None,
                min_points: int = 2) -> list[SurfaceCut]:
    """Intersect a triangulated surface with a slice plane.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
        Node positions (rest or any frame).
    triangles : array_like of shape (k, 3), int
        The surface. Consistently oriented triangles give consistently oriented cuts
        (every loop of one surface turns the same way about the plane normal).
    plane : SlicePlane, Slice or SliceInfo
    distances : array_like of shape (n,), optional
        Signed node distances to the plane, if already known (saves a product when
        several surfaces are cut by one plane).
    min_points : int, default 2
        Drop cuts with fewer points (a plane grazing a node). Points repeated where the
        plane passes through a node (several crossing edges end there) are kept once.

    Returns
    -------
    list of SurfaceCut
        Longest first. A node exactly on the plane counts as above it (symbolic
        perturbation), so cuts never double back through a vertex.
    """
    q, tri = _check_points_tris(points, triangles)
    if len(tri) == 0:
        return []
    plane = as_plane(plane)
    d = plane.distance_to_plane(q) if distances is None else np.asarray(distances, float).reshape(len(q))
    above = d >= 0.0
    s = above[tri]  # (k, 3)
    cross = s.any(axis=1) & ~s.all(axis=1)
    faces = np.flatnonzero(cross)
    if len(faces) == 0:
        return []
    t3, s3 = tri[faces], s[faces]
    s_next = np.roll(s3, -1, axis=1)  # side of the next vertex along each edge (i -> i+1)
    up = ~s3 & s_next  # edge i goes from below to above
    down = s3 & ~s_next
    e_up = np.argmax(up, axis=1)
    e_dn = np.argmax(down, axis=1)
    rows = np.arange(len(faces))
    a_up, b_up = t3[rows, e_up], t3[rows, (e_up + 1) % 3]
    a_dn, b_dn = t3[rows, e_dn], t3[rows, (e_dn + 1) % 3]
    n = len(q)
    key_up = np.minimum(a_up, b_up) * n + np.maximum(a_up, b_up)
    key_dn = np.minimum(a_dn, b_dn) * n + np.maximum(a_dn, b_dn)
    # the next segment starts on the edge where this one ends
    order = np.argsort(key_up, kind="stable")
    pos = np.searchsorted(key_up[order], key_dn)
    pos_c = np.minimum(pos, len(order) - 1)
    hit = key_up[order][pos_c] == key_dn
    nxt = np.where(hit, order[pos_c], -1).astype(np.int64)
    prv = np.full(len(faces), -1, np.int64)
    prv[nxt[hit]] = np.flatnonzero(hit)
    seg_order, start, closed = chain_segments(nxt, prv)

    def edge_point(a, b):
        da, db = d[a], d[b]
        t = da / (da - db)
        return (1.0 - t)[:, None] * q[a] + t[:, None] * q[b], t

    p_up, t_up = edge_point(a_up, b_up)
    p_dn, t_dn = edge_point(a_dn, b_dn)
    cuts = []
    for c in range(len(start) - 1):
        segs = seg_order[start[c]:start[c + 1]]
        is_closed = bool(closed[c])
        if is_closed:
            pts, tt = p_up[segs], t_up[segs]
            ed = np.stack([a_up[segs], b_up[segs]], axis=1)
        else:
            last = segs[-1:]
            pts = np.vstack([p_up[segs], p_dn[last]])
            tt = np.r_[t_up[segs], t_dn[last]]
            ed = np.vstack([np.stack([a_up[segs], b_up[segs]], axis=1), np.stack([a_dn[last], b_dn[last]], axis=1)])
        fc = faces[segs]
        # a node on the plane is where several edges end: drop the repeated points (and
        # their zero-length segments), keeping the last of each run
        nxt_pt = np.roll(pts, -1, axis=0)
        dup = np.all(np.abs(pts - nxt_pt) <= 1e-12 * (1.0 + np.abs(pts)), axis=1)
        if not is_closed:
            dup[-1] = False
        if dup.all():
            continue
        if dup.any():
            keep = ~dup
            fc = fc[keep] if is_closed else fc[keep[:-1]]
            pts, tt, ed = pts[keep], tt[keep], ed[keep]
        if len(pts) < max(min_points, 3 if is_closed else 2):
            continue
        cuts.append(SurfaceCut(points=pts, closed=is_closed, edges=ed.astype(np.int64), t=tt,
                               faces=fc.astype(np.int64)))
    cuts.sort(key=lambda cut: -cut.length)
    return cuts


def model_contours(points: ArrayLike, surfaces: dict[str, ArrayLike], slice, *, pixel: bool = False,
                   min_length: float = 0.0) -> dict[str, list[_F]]:
    """The model's contours on one slice, per surface.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
        Node positions at the frame wanted.
    surfaces : dict of str to array_like of shape (k, 3), int
        Triangles per surface type, e.g. :func:`heartsteer.registration.contour_surfaces`
        (``lv_endo``, ``lv_epi``, ``rv_endo``, ``rv_epi``) or
        :func:`heartsteer.mesh.heart_surfaces`.
    slice : SlicePlane, Slice or SliceInfo
    pixel : bool, default False
        Return (row, col) pixel coordinates, shape (k, 2), instead of patient mm.
    min_length : float, mm, default 0
        Drop polylines shorter than this.

    Returns
    -------
    dict of str to list of ndarray
        Polylines per surface (types without a cut are left out), longest first;
        closed ones repeat their first point at the end.
    """
    plane = as_plane(slice)
    q = np.asarray(points, float)
    d = plane.distance_to_plane(q)
    out: dict[str, list[_F]] = {}
    for name, tri in surfaces.items():
        lines = [c.polyline for c in cut_surface(q, tri, plane, distances=d) if c.length >= min_length]
        if lines:
            out[name] = [plane.patient_to_pixel(p) for p in lines] if pixel else lines
    return out


def closest_on_polylines(query: ArrayLike, polylines: list[ArrayLike]) -> tuple[_F, _I, _I, _F, _F]:
    """Closest point of a set of polylines to each query point.

    Parameters
    ----------
    query : array_like of shape (n, d)
    polylines : list of array_like of shape (k_i, d)
        Plain sequences of segments (a closed one repeats its first point).

    Returns
    -------
    distance : ndarray of shape (n,)
    which : ndarray of shape (n,), int64
        Index of the polyline.
    segment : ndarray of shape (n,), int64
        Segment ``i`` runs from point ``i`` to ``i + 1`` of that polyline.
    t : ndarray of shape (n,)
        Position along the segment, in [0, 1].
    closest : ndarray of shape (n, d)
    """
    p = np.asarray(query, float)
    if p.ndim != 2:
        raise InputError(f"query points must have shape (n, d), got {p.shape}")
    lines = [np.asarray(x, float) for x in polylines if len(x) > 0]
    if not lines:
        raise InputError("closest_on_polylines: no polyline")
    a_list, b_list, owner, index = [], [], [], []
    for k, line in enumerate(lines):
        if len(line) == 1:
            a_list.append(line)
            b_list.append(line)
            index.append(np.zeros(1, np.int64))
        else:
            a_list.append(line[:-1])
            b_list.append(line[1:])
            index.append(np.arange(len(line) - 1))
        owner.append(np.full(len(index[-1]), k))
    a = np.concatenate(a_list)
    ab = np.concatenate(b_list) - a
    owner = np.concatenate(owner)
    index = np.concatenate(index)
    l2 = np.einsum("sd,sd->s", ab, ab)
    l2 = np.where(l2 > 0, l2, 1.0)
    n = len(p)
    dist = np.empty(n)
    best = np.empty(n, np.int64)
    tbest = np.empty(n)
    chunk = max(1, 2_000_000 // max(1, len(a)))  # bound the (n, s) temporaries
    for lo in range(0, n, chunk):
        pp = p[lo:lo + chunk]
        ap = pp[:, None, :] - a[None]
        t = np.clip(np.einsum("nsd,sd->ns", ap, ab) / l2, 0.0, 1.0)
        diff = ap - t[..., None] * ab[None]
        d2 = np.einsum("nsd,nsd->ns", diff, diff)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(pp))
        dist[lo:lo + chunk] = np.sqrt(d2[rows, j])
        best[lo:lo + chunk] = j
        tbest[lo:lo + chunk] = t[rows, j]
    closest = a[best] + tbest[:, None] * ab[best]
    return dist, owner[best], index[best], tbest, closest


def contour_distance(model: list[ArrayLike], image: list[ArrayLike], slice, *,
                     centre: ArrayLike | None = None, step: float = 1.0) -> dict | None:
    """In-plane distances between model and image contours of one type on one slice.

    Parameters
    ----------
    model : list of array_like of shape (k, 3), mm
        Model polylines (e.g. one entry of :func:`model_contours`).
    image : list of array_like of shape (m, 3), mm
        Image (reference) polylines; closed ones repeat their first point.
    slice : SlicePlane, Slice or SliceInfo
        The plane both lie in; points are projected onto it.
    centre : array_like of shape (3,), optional
        Patient point about which an open reference's angular extent is taken
        (default: the centroid of the image points).
    step : float, mm, default 1.0
        Resampling step of the model polylines for ``ours_to_ref``.

    Returns
    -------
    dict or None
        ``ref_to_ours``, ``ours_to_ref``, ``symmetric`` (mm, see the module
        docstring), ``reference_closed`` (bool), ``n_reference`` (image points);
        None when either side is empty.
    """
    plane = as_plane(slice)
    model = [np.asarray(m, float) for m in model if len(m) > 0]
    image = [np.asarray(m, float) for m in image if len(m) > 0]
    if not model or not image:
        return None
    m2 = [plane.to_plane(m) for m in model]
    i2 = [plane.to_plane(m) for m in image]
    ref_pts = np.vstack([x[:-1] if is_closed(x) else x for x in i2])
    d_ro = float(closest_on_polylines(ref_pts, m2)[0].mean())
    ours = np.vstack([resample_polyline(x, step) for x in m2])
    ref_closed = all(is_closed(x) for x in i2)
    if not ref_closed:
        c = ref_pts.mean(axis=0) if centre is None else plane.to_plane(np.asarray(centre, float))
        mask = angular_extent_mask(ours, ref_pts, c)
        if mask.sum() >= 2:
            ours = ours[mask]
    d_or = float(closest_on_polylines(ours, i2)[0].mean())
    return {"ref_to_ours": d_ro, "ours_to_ref": d_or, "symmetric": 0.5 * (d_ro + d_or),
            "reference_closed": bool(ref_closed), "n_reference": int(len(ref_pts))}
