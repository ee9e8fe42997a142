"""Model-to-contour correspondences, linearized in the node displacements.

Each *pair* ties a point of the model surface (a combination of up to four nodes)
to an image contour point of the same type on the same slice, and measures their
distance **in the slice plane** along the model contour's in-plane normal ``m``:

    r = n · (d - p) / |P n|,     r(U) ≈ r - n · u_p / |P n|

with ``n`` the unit face normal, ``P`` the projection onto the plane (``m = P n / |P n|``),
``d`` the image point, ``p`` the model point and ``u_p`` its displacement. This is the
first-order change of the in-plane distance when the surface moves by ``u``: the surface
moving by ``n·u`` along its normal moves its slice contour by ``n·u / |P n|`` in the plane.
``|P n|`` is floored at :data:`MIN_IN_PLANE` where the surface runs nearly parallel to the
plane.

Directions:

* image → model: every image point to its closest point on the model's cut;
* model → image (short axis only): every model cut point to the closest image point,
  within an open reference's angular extent; weighted by the arc length it stands for;
* a slice where the model has no cut of that type yet: image points to the nearest
  surface node, point-to-plane in 3-D (it pulls the model onto the slice).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from heartsteer.imaging.metrics import angular_extent_mask
from heartsteer.registration.contours import ImageContour
from heartsteer.registration.slicing import SlicePlane, closest_on_polylines, cut_surface

MIN_IN_PLANE = 0.3


@dataclass(frozen=True, eq=False)
class Target:
    """The image contours of one type on one slice, with how much they count."""

    plane: SlicePlane
    type: str
    view: str
    arcs: list[ImageContour]
    weight: float
    centre: NDArray[np.float64] | None  # for an open reference's angular extent
    symmetric: bool

    @property
    def points(self) -> NDArray[np.float64]:
        return np.vstack([a.points for a in self.arcs])

    @property
    def polylines(self) -> list[NDArray[np.float64]]:
        return [a.polyline for a in self.arcs]

    @property
    def closed(self) -> bool:
        return all(a.closed for a in self.arcs)

    @property
    def step(self) -> float:
        """Typical spacing of the image points, mm."""
        steps = [np.linalg.norm(np.diff(a.points, axis=0), axis=1) for a in self.arcs if len(a.points) > 1]
        return float(np.median(np.concatenate(steps))) if steps else 1.0


@dataclass(eq=False)
class Pairs:
    nodes: NDArray[np.int64]  # (P, 4)
    w: NDArray[np.float64]  # (P, 4)
    normal: NDArray[np.float64]  # (P, 3)
    scale: NDArray[np.float64]  # (P,)
    r0: NDArray[np.float64]  # (P,)
    omega: NDArray[np.float64]  # (P,)
    group: NDArray[np.int64]  # (P,) target index
    inverse: NDArray[np.bool_]  # (P,) model -> image

    def __len__(self) -> int:
        return len(self.r0)

    def jacobian(self, n_nodes: int) -> csr_matrix:
        """d r / d U, shape (P, 3 n): U flattened node-major (x0, y0, z0, x1, ...)."""
        P = len(self.r0)
        vals = -(self.scale[:, None, None] * self.w[:, :, None] * self.normal[:, None, :])  # (P, 4, 3)
        cols = 3 * self.nodes[:, :, None] + np.arange(3)[None, None, :]
        rows = np.broadcast_to(np.arange(P)[:, None, None], cols.shape)
        return csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(P, 3 * n_nodes))


def _vertex_normals(X: NDArray[np.float64], tri: NDArray[np.int64]) -> NDArray[np.float64]:
    p = X[tri]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = np.zeros_like(X)
    for k in range(3):
        np.add.at(out, tri[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _in_plane_scale(normal: NDArray[np.float64], plane_normal: NDArray[np.float64]) -> NDArray[np.float64]:
    pn = normal - (normal @ plane_normal)[:, None] * plane_normal
    return 1.0 / np.maximum(np.linalg.norm(pn, axis=1), MIN_IN_PLANE)


def build_pairs(X: NDArray[np.float64], surfaces: dict[str, NDArray[np.int64]], targets: list[Target], *,
                symmetric_weight: float = 1.0) -> Pairs:
    """Pairs for every target at node positions ``X`` (n, 3)."""
    out: dict[str, list] = {k: [] for k in ("nodes", "w", "normal", "scale", "r0", "omega", "group", "inverse")}

    def add(nodes, w, normal, scale, r0, omega, g, inverse):
        out["nodes"].append(nodes)
        out["w"].append(w)
        out["normal"].append(normal)
        out["scale"].append(scale)
        out["r0"].append(r0)
        out["omega"].append(omega)
        out["group"].append(np.full(len(r0), g, np.int64))
        out["inverse"].append(np.full(len(r0), inverse, bool))

    trees: dict[str, tuple] = {}
    vertex_normals: dict[str, NDArray[np.float64]] = {}
    for g, tg in enumerate(targets):
        tri = surfaces[tg.type]
        nu = tg.plane.normal
        d_img = tg.points
        step = tg.step
        cuts = cut_surface(X, tri, tg.plane)
        if not cuts:
            if tg.type not in trees:
                nodes = np.unique(tri)
                trees[tg.type] = (nodes, cKDTree(X[nodes]), _vertex_normals(X, tri))
            nodes, tree, vn = trees[tg.type]
            _, j = tree.query(d_img)
            k = nodes[j]
            n = vn[k]
            r0 = np.einsum("ij,ij->i", n, d_img - X[k])
            P = len(k)
            add(np.repeat(k[:, None], 4, axis=1), np.tile([1.0, 0, 0, 0], (P, 1)), n, np.ones(P), r0,
                np.full(P, tg.weight * step), g, False)
            continue
        if tg.type not in vertex_normals:
            vertex_normals[tg.type] = _vertex_normals(X, tri)
        vn = vertex_normals[tg.type]
        lines = [c.polyline for c in cuts]
        # image -> model
        _, which, seg, ts, p = closest_on_polylines(d_img, lines)
        nodes = np.empty((len(d_img), 4), np.int64)
        w = np.empty((len(d_img), 4))
        normal = np.empty((len(d_img), 3))
        for ci, cut in enumerate(cuts):
            m = which == ci
            if not m.any():
                continue
            s = seg[m]
            s1 = (s + 1) % len(cut.points)
            t = ts[m]
            nodes[m] = np.c_[cut.edges[s], cut.edges[s1]]
            w[m] = np.c_[(1 - t) * (1 - cut.t[s]), (1 - t) * cut.t[s], t * (1 - cut.t[s1]), t * cut.t[s1]]
        normal = _interpolated_normals(vn, nodes, w)
        scale = _in_plane_scale(normal, nu)
        r0 = np.einsum("ij,ij->i", normal, d_img - p) * scale
        omega = np.full(len(r0), tg.weight * step) * _beyond_end_weight(d_img, p, which, seg, ts, cuts, step)
        add(nodes, w, normal, scale, r0, omega, g, False)
        if not tg.symmetric or symmetric_weight <= 0:
            continue
        _add_inverse(add, cuts, vn, tg, g, symmetric_weight, restrict=not tg.closed)
    if not out["r0"]:
        z = np.zeros(0)
        return Pairs(np.zeros((0, 4), np.int64), np.zeros((0, 4)), np.zeros((0, 3)), z, z, z,
                     np.zeros(0, np.int64), np.zeros(0, bool))
    return Pairs(*(np.concatenate(out[k]) for k in ("nodes", "w", "normal", "scale", "r0", "omega", "group",
                                                        "inverse")))


def _beyond_end_weight(d_img, p, which, seg, ts, cuts, step: float) -> NDArray[np.float64]:
    """Weights of image points whose closest model point is an open cut's end.

    Such a point lies beyond where the model surface ends (its base rim): its distance
    runs along the cut, not across the surface, so the point-to-plane pull along the end
    face's normal cannot close it and only swings the rim back and forth. Its weight
    falls off smoothly with how far beyond the end it lies, ``exp(-(τ / step)²)``, 1 at
    the end itself, so a point's weight does not jump as the end moves past it.
    """
    weight = np.ones(len(d_img))
    for ci, cut in enumerate(cuts):
        if cut.closed or len(cut.points) < 2:
            continue
        last = len(cut.points) - 2
        for end, at_end, inward in ((0, (seg == 0) & (ts <= 0.0), 1), (-1, (seg == last) & (ts >= 1.0), -2)):
            m = (which == ci) & at_end
            if not m.any():
                continue
            tangent = cut.points[end] - cut.points[inward]
            tangent /= max(float(np.linalg.norm(tangent)), 1e-12)
            beyond = np.maximum((d_img[m] - p[m]) @ tangent, 0.0)
            weight[m] = np.exp(-((beyond / max(step, 1e-6)) ** 2))
    return weight


def _interpolated_normals(
    vn: NDArray[np.float64], nodes: NDArray[np.int64], w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Unit normals at surface points ``Σ w_k x[nodes_k]``: the vertex normals blended with
    the same weights (Phong), so a point's normal moves continuously as it slides from one
    face to the next, and with it its in-plane distance and its pull."""
    n = np.einsum("pk,pkd->pd", w, vn[nodes])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def _add_inverse(add, cuts, vn, tg: Target, g: int, symmetric_weight: float, *, restrict: bool) -> None:
    """Model -> image pairs of every cut point (within an open reference's extent if ``restrict``)."""
    nu = tg.plane.normal
    d_img = tg.points
    ref = tg.polylines
    for cut in cuts:
        v = cut.points
        k = len(v)
        nseg = len(cut.faces)
        if cut.closed:
            seglen = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)
            arc = 0.5 * (seglen + np.roll(seglen, 1))
        else:
            seglen = np.linalg.norm(np.diff(v, axis=0), axis=1)
            arc = np.zeros(k)
            arc[:nseg] += 0.5 * seglen
            arc[1:] += 0.5 * seglen
        vn_cut = _interpolated_normals(vn, cut.edges, np.c_[1 - cut.t, cut.t])
        keep = np.ones(k, bool)
        if restrict:
            ref2 = tg.plane.to_plane(d_img)
            c2 = tg.plane.to_plane(tg.centre if tg.centre is not None else d_img.mean(axis=0))
            keep = angular_extent_mask(tg.plane.to_plane(v), ref2, c2)
        if not keep.any():
            continue
        _, _, _, _, q = closest_on_polylines(v[keep], ref)
        nrm = vn_cut[keep]
        sc = _in_plane_scale(nrm, nu)
        r0 = np.einsum("ij,ij->i", nrm, q - v[keep]) * sc
        e = cut.edges[keep]
        t = cut.t[keep]
        P = len(r0)
        add(np.c_[e, e[:, :1], e[:, :1]], np.c_[1 - t, t, np.zeros(P), np.zeros(P)], nrm, sc, r0,
            tg.weight * symmetric_weight * arc[keep], g, True)


def huber(r: NDArray[np.float64], delta: float) -> NDArray[np.float64]:
    """IRLS weights of the Huber loss."""
    a = np.abs(r)
    return np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-12))


__all__ = ["MIN_IN_PLANE", "Pairs", "Target", "build_pairs", "huber"]
