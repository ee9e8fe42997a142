"""Cavity volumes of a tetrahedral heart, wall (myocardial) volumes and masses.

Conventions (ARCHITECTURE §12):

* A cavity is the region bounded by its endocardial surface and, at the base, by a
  fan of triangles from the centroid of each open rim of that surface to the rim's
  edges (:func:`heartsteer.mesh.cavity_volume`: divergence theorem, signed
  tetrahedra against the surface's centroid). The RV endocardium is the free wall and
  the septal part of the LV epicardium, so the septum bounds the RV cavity and is
  counted in the LV wall.
* The mesh has no papillary muscles or trabeculae: the endocardium is the smooth
  compact-myocardium boundary and what cine analysis counts as blood pool
  (papillary muscles included) is cavity.
* Myocardial mass is the wall volume at end-diastole times 1.05 g/mL. The LV wall is
  every tetrahedron touching an LV wall node below the outermost layer (the septum
  included); the RV wall is the rest (the free wall and its junction band).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.mesh import Mesh, cavity_volume
from heartsteer.mesh.regions import lv_wall_low

__all__ = ["MYOCARDIAL_DENSITY_G_PER_ML", "HeartParts", "cavity_volumes_ml", "heart_parts", "wall_mass_g",
           "tet_volumes"]

#: Density of myocardium used for mass, g/mL (the usual clinical convention).
MYOCARDIAL_DENSITY_G_PER_ML = 1.05


@dataclass(frozen=True, eq=False)
class HeartParts:
    """The surfaces and wall regions of a heart mesh that clinical indices use.

    Attributes
    ----------
    lv_endo, rv_endo, lv_epi : ndarray of shape (k, 3), int64
        Triangles (:func:`heartsteer.registration.contour_surfaces`): the LV
        endocardium, the RV endocardium (free wall and septum) and the whole LV
        epicardium (septum included).
    lv_tets, rv_tets : ndarray of shape (m,), bool
        Tetrahedra of the LV wall (septum included) and of the RV wall.
    lv_nodes : ndarray of shape (n,), bool
        Nodes of the LV wall's tetrahedra.
    """

    cells: NDArray[np.int64]
    lv_endo: NDArray[np.int64]
    rv_endo: NDArray[np.int64]
    lv_epi: NDArray[np.int64]
    lv_tets: NDArray[np.bool_]
    rv_tets: NDArray[np.bool_]
    lv_nodes: NDArray[np.bool_]
    layer: NDArray[np.int64] | None


def heart_parts(mesh: Mesh) -> HeartParts:
    """Split a labelled, layered tetrahedral heart into the parts clinical indices use.

    Raises
    ------
    InputError
        If the mesh has no tetrahedra, no layers or no LV endocardium.
    """
    from heartsteer.registration import contour_surfaces

    surf = contour_surfaces(mesh)
    cells = np.asarray(mesh.cells, np.int64)
    layer = np.asarray(mesh.layer, np.int64)
    lv_low = lv_wall_low(mesh)
    lv_tets = lv_low[cells].any(axis=1)
    lv_nodes = np.zeros(mesh.n_nodes, bool)
    lv_nodes[cells[lv_tets].ravel()] = True
    return HeartParts(cells=cells, lv_endo=surf["lv_endo"], rv_endo=surf["rv_endo"], lv_epi=surf["lv_epi"],
                      lv_tets=lv_tets, rv_tets=~lv_tets, lv_nodes=lv_nodes, layer=layer)


def cavity_volumes_ml(positions: ArrayLike, triangles: ArrayLike) -> NDArray[np.float64]:
    """Volume of a cavity at every frame.

    Parameters
    ----------
    positions : array_like of shape (T, n, 3) or (n, 3), mm
    triangles : array_like of shape (k, 3), int
        The cavity's endocardial surface, consistently oriented, open at the base.

    Returns
    -------
    ndarray of shape (T,), mL
        Each open rim closed by a fan of triangles from its centroid.
    """
    q = np.asarray(positions, float)
    if q.ndim == 2:
        q = q[None]
    if q.ndim != 3 or q.shape[-1] != 3:
        raise InputError(f"cavity volumes need positions of shape (T, n, 3), got {q.shape}")
    tri = np.asarray(triangles, np.int64)
    if not len(tri):
        raise InputError("cavity volumes: the cavity surface has no triangles")
    return np.array([cavity_volume(p, tri) for p in q]) / 1000.0


def tet_volumes(points: ArrayLike, cells: ArrayLike) -> NDArray[np.float64]:
    """Unsigned volume of every tetrahedron, mm³."""
    p = np.asarray(points, float)[np.asarray(cells, np.int64)]
    return np.abs(np.einsum("ij,ij->i", p[:, 1] - p[:, 0], np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]))) / 6.0


def wall_mass_g(points: ArrayLike, cells: ArrayLike, mask: ArrayLike) -> float:
    """Mass (g) of the tetrahedra ``mask`` at the given (end-diastolic) positions, 1.05 g/mL."""
    v = tet_volumes(points, cells)[np.asarray(mask, bool)]
    return float(v.sum() / 1000.0 * MYOCARDIAL_DENSITY_G_PER_ML)
