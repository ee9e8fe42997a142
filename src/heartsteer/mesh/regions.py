"""Wall regions of a labelled, layered heart: LV free wall, septum, RV free wall, and height.

Only the node labels (:class:`~heartsteer.mesh.NodeLabel`) and wall layers of a
:class:`~heartsteer.mesh.Mesh` are used, so the generic heart and any copy of it
adapted to a patient get the same regions node for node.

* The LV wall below the outermost layer is the part of the mesh (over tetrahedron
  edges between such nodes) that holds the LV endocardium: the RV's lower layers
  touch the LV only through the outermost layer (:func:`lv_wall_low`).
* The LV wall is every node of a tetrahedron with such a node; the RV free wall is
  the rest.
* The septum is the part of the LV wall whose nearest node on the LV wall's outer
  layer lies on the RV endocardium too (the septal surface the RV cavity rests on).
* Height runs along the LV's long axis: 0 at the LV endocardial node farthest from the
  base ring's centroid (the apex), 1 at that centroid (the base); clipped to [0, 1].
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh, NodeLabel

__all__ = ["WallRegion", "lv_wall_low", "wall_regions"]

_TET_EDGES = ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))


class WallRegion(IntEnum):
    """Values of :func:`wall_regions`' region array."""

    LV_FREE_WALL = 0
    SEPTUM = 1
    RV_FREE_WALL = 2


def _check(mesh: Mesh, what: str) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int8]]:
    cells = np.asarray(mesh.cells, np.int64)
    if cells.ndim != 2 or cells.shape[1] != 4:
        raise InputError(f"{what}: mesh {mesh.name} has no tetrahedra")
    if mesh.layer is None:
        raise InputError(f"{what}: mesh {mesh.name} has no wall layers")
    labels = np.asarray(mesh.node_labels)
    if not (labels == NodeLabel.LV_ENDO).any():
        raise InputError(f"{what}: mesh {mesh.name} has no LV endocardial nodes (label 1)")
    return cells, np.asarray(mesh.layer, np.int64), labels


def lv_wall_low(mesh: Mesh) -> NDArray[np.bool_]:
    """Nodes of the LV wall below its outermost layer, shape (n,), bool.

    Raises
    ------
    InputError
        If the mesh has no tetrahedra, no layers or no LV endocardium.
    """
    cells, layer, labels = _check(mesh, "lv_wall_low")
    low = layer < int(layer.max())
    e = np.concatenate([cells[:, [i, j]] for i, j in _TET_EDGES])
    both = low[e[:, 0]] & low[e[:, 1]]
    n = mesh.n_nodes
    g = coo_matrix((np.ones(int(both.sum())), (e[both, 0], e[both, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    return low & np.isin(comp, np.unique(comp[(labels == NodeLabel.LV_ENDO) & low]))


def wall_regions(mesh: Mesh) -> tuple[NDArray[np.int8], NDArray[np.float64]]:
    """Region (:class:`WallRegion`) and long-axis height of every node.

    Returns
    -------
    region : ndarray of shape (n,), int8
    height : ndarray of shape (n,), float64
        0 at the LV endocardial apex, 1 at the base ring's centroid.
    """
    cells, layer, labels = _check(mesh, "wall_regions")
    low = lv_wall_low(mesh)
    lv = np.zeros(mesh.n_nodes, bool)
    lv[cells[low[cells].any(axis=1)].ravel()] = True
    region = np.full(mesh.n_nodes, WallRegion.RV_FREE_WALL, np.int8)
    region[lv] = WallRegion.LV_FREE_WALL
    p = np.asarray(mesh.points, float)
    outer = np.flatnonzero(lv & (layer == int(layer.max())))
    if len(outer) and (labels == NodeLabel.RV_ENDO).any():
        # the outer layer's septal nodes carry the RV endocardial label
        septal_surface = labels[outer] == NodeLabel.RV_ENDO
        _, nearest = cKDTree(p[outer]).query(p[lv])
        region[np.flatnonzero(lv)[septal_surface[nearest]]] = WallRegion.SEPTUM
    base = labels == NodeLabel.BASE
    endo = np.flatnonzero(labels == NodeLabel.LV_ENDO)
    centre = p[base].mean(axis=0) if base.any() else p.mean(axis=0)
    apex = p[endo[np.argmax(np.linalg.norm(p[endo] - centre, axis=1))]]
    axis = centre - apex
    length = float(np.linalg.norm(axis))
    if length <= 0:
        raise InputError(f"wall_regions: mesh {mesh.name} has no long axis (apex at the base)")
    height = np.clip((p - apex) @ axis / length**2, 0.0, 1.0)
    return region, height
