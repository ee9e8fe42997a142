"""The model surfaces that image contours are compared with.

:func:`heartsteer.mesh.heart_surfaces` gives the boundary of the myocardium:
``lv_endo``, ``rv_endo`` (free wall and the septal LV epicardium inside the RV),
``epi`` (LV free wall and RV free wall outside) and ``base``. An image's LV
epicardium, though, runs round the whole LV, septum included, and under the RV
insertions, where the model's LV epicardium is an *inner* surface (the RV wall
and its junction rest on it). :func:`contour_surfaces` builds it from the layers:

* LV wall nodes below the outermost layer form a part of the mesh (over tetrahedron
  edges) that holds the LV endocardium and no RV node: the RV's lower layers touch
  the LV only through the outermost layer;
* the LV epicardium is every face, on the outermost layer, of a tetrahedron with such
  a node (a prism top of the LV wall), oriented away from the LV;
* the RV epicardium is the rest of ``epi``.

Only the node labels and layers of :class:`~heartsteer.mesh.Mesh` are used, so any
generic heart with the documented labels works, whatever its resolution or layers.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh import Mesh, NodeLabel, heart_surfaces
from heartsteer.mesh.regions import lv_wall_low

__all__ = ["contour_surfaces", "surface_nodes"]

_TET_FACES = np.array([[1, 2, 3], [0, 2, 1], [0, 1, 3], [0, 3, 2]])
_OPPOSITE = np.array([0, 3, 2, 1])


def _face_keys(faces: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    s = np.sort(faces, axis=1)
    return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]


def contour_surfaces(mesh: Mesh) -> dict[str, NDArray[np.int64]]:
    """Triangles of the surfaces compared with image contours.

    Parameters
    ----------
    mesh : Mesh
        A tetrahedral heart with :class:`~heartsteer.mesh.NodeLabel` labels and
        ``layer`` (e.g. :func:`heartsteer.mesh.generic_heart`, or its adapted copy).

    Returns
    -------
    dict of str to ndarray of shape (k, 3), int64
        ``lv_endo`` (into the LV cavity), ``lv_epi`` (the whole LV epicardium, septum
        and the part under the RV junction included, oriented away from the LV),
        ``rv_endo`` (free wall and septum, into the RV cavity), ``rv_epi`` (the RV
        free wall's outer surface), ``epi`` (the outer boundary) and ``base``.

    Raises
    ------
    InputError
        If the mesh has no tetrahedra, no layers or no LV endocardium.
    """
    if mesh.cells.ndim != 2 or mesh.cells.shape[1] != 4:
        raise InputError(f"contour_surfaces: mesh {mesh.name} has no tetrahedra")
    if mesh.layer is None:
        raise InputError(f"contour_surfaces: mesh {mesh.name} has no wall layers")
    labels = np.asarray(mesh.node_labels)
    layer = np.asarray(mesh.layer)
    if not (labels == NodeLabel.LV_ENDO).any():
        raise InputError(f"contour_surfaces: mesh {mesh.name} has no LV endocardial nodes (label 1)")
    surf = heart_surfaces(mesh)
    tets = np.asarray(mesh.cells, np.int64)
    n = mesh.n_nodes
    top = int(layer.max())
    lv_low = lv_wall_low(mesh)
    lv_tet = lv_low[tets].any(axis=1)
    faces = tets[lv_tet][:, _TET_FACES].reshape(-1, 3)
    opposite = tets[lv_tet][:, _OPPOSITE].reshape(-1)
    on_top = (layer[faces] == top).all(axis=1)
    faces, opposite = faces[on_top], opposite[on_top]
    # orient away from the LV (the opposite vertex is inside the wall)
    q = np.asarray(mesh.points, float)
    p = q[faces]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    inward = np.einsum("ij,ij->i", nrm, q[opposite] - p[:, 0]) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    _, first = np.unique(_face_keys(faces, n), return_index=True)
    lv_epi = faces[np.sort(first)]
    epi = surf["epi"]
    rv_epi = epi[~np.isin(_face_keys(epi, n), _face_keys(lv_epi, n))]
    return {"lv_endo": surf["lv_endo"], "lv_epi": lv_epi, "rv_endo": surf["rv_endo"], "rv_epi": rv_epi,
            "epi": epi, "base": surf["base"]}


def surface_nodes(triangles: NDArray[np.int64]) -> NDArray[np.int64]:
    """Sorted unique nodes of a set of triangles."""
    return np.unique(np.asarray(triangles, np.int64))
