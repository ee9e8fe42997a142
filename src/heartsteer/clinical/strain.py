"""Green-Lagrange strain of the LV on local cardiac directions, twist and torsion.

Per tetrahedron, ``F = [x_i - x_0] [X_i - X_0]⁻¹`` (current edges over reference edges,
exact for linear elements) and ``E = ½ (FᵀF − I)`` against the end-diastolic pose.
Directions at end-diastole, per tetrahedron:

* radial ``r``: the wall normal, the gradient of the wall-layer coordinate (0 at the
  endocardium; layered meshes), else the direction away from the long axis in the
  short-axis plane; where the wall normal runs within about 11° of the long axis (the
  apex) the in-plane direction is used, since circumferential is undefined there;
* circumferential ``c = e_z × r`` (normalized): counterclockwise seen from the base;
* longitudinal ``l = r × c``: in the wall, toward the base.

Twist is the rotation of the apical ring (AHA 13–16) minus that of the basal ring
(1–6) about the end-diastolic long axis, positive counterclockwise seen from the
apex; each ring's rotation is the mean of its nodes' angle changes about the ring's
own centroid (so a translation is not a rotation). Torsion is twist over the distance
between the two rings' centroids at end-diastole. Both are model-predicted: cine
contours do not see the rotation of the wall.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.clinical.aha import LVFrame
from heartsteer.errors import InputError

__all__ = ["COMPONENTS", "deformation_gradients", "green_lagrange", "local_directions", "resolved_strain",
           "ring_rotation_deg", "segment_means", "tets_to_nodes", "twist_deg"]

#: Strain components, in the order of the last axis of :func:`resolved_strain`.
COMPONENTS = ("circumferential", "radial", "longitudinal")


def _edges(points: NDArray, cells: NDArray) -> NDArray:
    p = points[..., cells, :]
    return np.stack([p[..., 1, :] - p[..., 0, :], p[..., 2, :] - p[..., 0, :], p[..., 3, :] - p[..., 0, :]], axis=-1)


def deformation_gradients(reference: ArrayLike, current: ArrayLike, cells: ArrayLike) -> NDArray[np.float64]:
    """F of every tetrahedron: shape (m, 3, 3), or (T, m, 3, 3) for ``current`` of shape (T, n, 3)."""
    X = np.asarray(reference, float)
    x = np.asarray(current, float)
    tets = np.asarray(cells, np.int64)
    if tets.ndim != 2 or tets.shape[1] != 4:
        raise InputError(f"strain needs tetrahedra, got cells of shape {tets.shape}")
    if x.shape[-2:] != X.shape:
        raise InputError(f"current positions {x.shape} do not match the reference {X.shape}")
    Dm_inv = np.linalg.inv(_edges(X, tets))
    return _edges(x, tets) @ Dm_inv


def green_lagrange(F: ArrayLike) -> NDArray[np.float64]:
    """``E = ½ (FᵀF − I)`` of deformation gradients (..., 3, 3)."""
    F = np.asarray(F, float)
    return 0.5 * (np.swapaxes(F, -1, -2) @ F - np.eye(3))


def local_directions(reference: ArrayLike, cells: ArrayLike, frame: LVFrame, *,
                     layer: ArrayLike | None = None) -> NDArray[np.float64]:
    """Unit (c, r, l) directions of every tetrahedron at the reference pose: shape (m, 3, 3), rows c, r, l."""
    X = np.asarray(reference, float)
    tets = np.asarray(cells, np.int64)
    centre = X[tets].mean(axis=1)
    ez = frame.axis
    d = centre - frame.apex
    planar = d - (d @ ez)[:, None] * ez
    planar /= np.maximum(np.linalg.norm(planar, axis=1, keepdims=True), 1e-12)
    r = planar
    if layer is not None:
        lay = np.asarray(layer, float)[tets]
        grad = np.einsum("mij,mj->mi", np.linalg.inv(np.swapaxes(_edges(X, tets), 1, 2)), lay[:, 1:] - lay[:, :1])
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        normal = grad / np.maximum(norm, 1e-12)
        ok = (norm[:, 0] > 1e-12) & (np.abs(normal @ ez) < 0.98)
        r = np.where(ok[:, None], normal, planar)
    c = np.cross(ez, r)
    c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
    axial = np.cross(r, c)
    return np.stack([c, r, axial], axis=1)


def resolved_strain(E: ArrayLike, directions: ArrayLike) -> NDArray[np.float64]:
    """Normal strains ``a·E·a`` for a in (c, r, l): shape (..., m, 3) from E (..., m, 3, 3) and (m, 3, 3)."""
    E = np.asarray(E, float)
    R = np.asarray(directions, float)
    return np.einsum("mki,...mij,mkj->...mk", R, E, R)


def segment_means(values: ArrayLike, segments: ArrayLike, weights: ArrayLike) -> dict[int, NDArray[np.float64]]:
    """Weighted mean of ``values`` (..., m, k) over the items of each segment 1..17 (NaN if empty)."""
    v = np.asarray(values, float)
    seg = np.asarray(segments)
    w = np.asarray(weights, float)
    out = {}
    for s in range(1, 18):
        m = seg == s
        if m.any():
            out[s] = np.tensordot(v[..., m, :], w[m], axes=([-2], [0])) / w[m].sum()
        else:
            out[s] = np.full(v.shape[:-2] + v.shape[-1:], np.nan)
    return out


def tets_to_nodes(values: ArrayLike, cells: ArrayLike, weights: ArrayLike, n_nodes: int) -> NDArray[np.float64]:
    """Weighted mean, at each node, of the values (..., m, k) of the tetrahedra around it (NaN where none)."""
    v = np.asarray(values, float)
    tets = np.asarray(cells, np.int64)
    w = np.asarray(weights, float)
    shape = v.shape[:-2] + (n_nodes, v.shape[-1])
    acc = np.zeros(shape)
    wsum = np.zeros(n_nodes)
    for j in range(4):
        np.add.at(acc, (..., tets[:, j], slice(None)), v * w[:, None])
        np.add.at(wsum, tets[:, j], w)
    with np.errstate(invalid="ignore", divide="ignore"):
        return acc / wsum[:, None]


def ring_rotation_deg(
    reference: ArrayLike, current: ArrayLike, nodes: ArrayLike, frame: LVFrame
) -> NDArray[np.float64]:
    """Mean rotation (degrees, counterclockwise seen from the apex) of ``nodes`` about their
    centroid and the reference long axis, for each pose of ``current`` (T, n, 3)."""
    X = np.asarray(reference, float)[nodes]
    x = np.asarray(current, float)[..., nodes, :]
    ez = frame.axis

    def planar(p):
        d = p - p.mean(axis=-2, keepdims=True)
        return d - (d @ ez)[..., None] * ez

    u0, u = planar(X), planar(x)
    sin = np.cross(u0, u) @ ez
    cos = np.einsum("...ij,...ij->...i", np.broadcast_to(u0, u.shape), u)
    return -np.degrees(np.arctan2(sin, cos)).mean(axis=-1)


def twist_deg(reference: ArrayLike, current: ArrayLike, segments: ArrayLike, frame: LVFrame
              ) -> tuple[NDArray[np.float64], float]:
    """Twist per pose (apical minus basal ring rotation, degrees) and the rings' distance (mm).

    ``segments`` gives the AHA segment of each node (0 for nodes outside the LV).
    """
    seg = np.asarray(segments)
    basal = np.flatnonzero((seg >= 1) & (seg <= 6))
    apical = np.flatnonzero((seg >= 13) & (seg <= 16))
    if not len(basal) or not len(apical):
        raise InputError("twist needs nodes in the basal (1-6) and apical (13-16) AHA rings")
    X = np.asarray(reference, float)
    distance = float(abs((X[basal].mean(axis=0) - X[apical].mean(axis=0)) @ frame.axis))
    twist = ring_rotation_deg(X, current, apical, frame) - ring_rotation_deg(X, current, basal, frame)
    return twist, distance
