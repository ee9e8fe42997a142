"""Boundary surfaces of a tetrahedral heart and the volumes of its cavities."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh, NodeLabel
from heartsteer.mesh.springs import as_cells, as_points

# faces of a positive tetrahedron (a, b, c, d) with outward normals (right-hand rule)
_TET_FACES = np.array([[1, 2, 3], [0, 2, 1], [0, 1, 3], [0, 3, 2]])
_OPPOSITE = np.array([0, 3, 2, 1])


def boundary_faces(points: ArrayLike, cells: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Faces of a tetrahedral mesh that belong to one tetrahedron only.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
    cells : array_like of shape (m, 4), int

    Returns
    -------
    faces : ndarray of shape (k, 3), int64
        Boundary triangles, oriented so that their normals (right-hand rule) point out
        of the mesh, whatever the orientation of the tetrahedra.
    cell : ndarray of shape (k,), int64
        The tetrahedron each face belongs to.
    """
    q = as_points(points)
    tets = as_cells(cells, len(q))
    if tets.shape[1] != 4:
        raise InputError(f"boundary_faces needs tetrahedra, got cells of shape {tets.shape}")
    faces = tets[:, _TET_FACES].reshape(-1, 3)
    opposite = tets[:, _OPPOSITE].reshape(-1)
    owner = np.repeat(np.arange(len(tets)), 4)
    once = _count(np.sort(faces, axis=1), len(q)) == 1
    faces, opposite, owner = faces[once], opposite[once], owner[once]
    p = q[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    inward = np.einsum("ij,ij->i", normal, q[opposite] - p[:, 0]) > 0
    faces[inward] = faces[inward][:, [0, 2, 1]]
    return faces, owner


def _count(rows: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """How many times each row of sorted node triples occurs."""
    if n < 2_000_000:  # n**3 fits in int64: count integer keys (much faster)
        key = (rows[:, 0] * n + rows[:, 1]) * n + rows[:, 2]
        _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    return counts[inverse.ravel()]


def heart_surfaces(mesh: Mesh) -> dict[str, NDArray[np.int64]]:
    """Boundary triangles of a tetrahedral heart, by surface.

    A boundary face belongs to the LV endocardium if one of its nodes is labelled
    LV_ENDO, else to the RV endocardium if one is RV_ENDO, else to the epicardium;
    faces whose nodes are all BASE form the basal plane. A face with only one node off
    the basal plane and no endocardial node (found where an RV insertion line meets
    the base) takes the surface of a neighbouring face across an edge shared by
    exactly two boundary faces.

    Parameters
    ----------
    mesh : Mesh
        Tetrahedra with :class:`NodeLabel` node labels (e.g. :func:`generic_heart`).

    Returns
    -------
    dict of str to ndarray of shape (k, 3), int64
        ``"lv_endo"``, ``"rv_endo"``, ``"epi"`` and ``"base"``: triangles oriented
        outward with respect to the myocardium (into the cavities for the endocardia).
    """
    if mesh.cells.ndim != 2 or mesh.cells.shape[1] != 4:
        raise InputError(f"heart_surfaces: mesh {mesh.name} has no tetrahedra")
    labels = np.asarray(mesh.node_labels)
    faces, _ = boundary_faces(mesh.points, mesh.cells)
    lab = labels[faces]
    is_base = lab == NodeLabel.BASE
    surface = np.full(len(faces), -1, np.int64)  # 0 lv_endo, 1 rv_endo, 2 epi, 3 base
    surface[(lab == NodeLabel.EPI).any(axis=1) & ((~is_base).sum(axis=1) >= 2)] = 2
    surface[(lab == NodeLabel.RV_ENDO).any(axis=1)] = 1
    surface[(lab == NodeLabel.LV_ENDO).any(axis=1)] = 0
    surface[is_base.all(axis=1)] = 3
    surface = _fill_from_neighbours(faces, surface)
    surface[surface < 0] = 2
    names = ("lv_endo", "rv_endo", "epi", "base")
    return {name: faces[surface == k] for k, name in enumerate(names)}


def _fill_from_neighbours(faces: NDArray[np.int64], surface: NDArray[np.int64]) -> NDArray[np.int64]:
    """Give undecided faces (-1) the surface of a decided, non-base neighbour across a
    manifold edge."""
    n = int(faces.max()) + 1
    edge = np.sort(np.stack([faces[:, [0, 1, 2]], faces[:, [1, 2, 0]]], axis=-1), axis=-1).reshape(-1, 2)
    key = edge[:, 0] * n + edge[:, 1]
    face_of = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(key, kind="stable")
    key, face_of = key[order], face_of[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    pair = starts[counts == 2]
    f1, f2 = face_of[pair], face_of[pair + 1]
    for _ in range(8):
        undecided = surface < 0
        if not undecided.any():
            break
        for a, b in ((f1, f2), (f2, f1)):
            take = undecided[a] & (surface[b] >= 0) & (surface[b] != 3)
            surface[a[take]] = surface[b[take]]
    return surface


def cavity_volume(points: ArrayLike, triangles: ArrayLike, *, signed: bool = False) -> float:
    """Volume enclosed by a cup-shaped surface once its open ends are capped.

    Each boundary loop (a connected set of edges used by one triangle only) is closed
    by a fan of triangles to the loop's centroid, and the divergence theorem gives the
    volume of the closed surface.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
    triangles : array_like of shape (k, 3), int
        A consistently oriented surface (every interior edge used once in each
        direction), e.g. a cavity from :func:`heart_surfaces`.
    signed : bool, default False
        Return the signed volume: positive when the triangle normals (right-hand
        rule) point out of the enclosed region, negative when they point into it (as
        for the endocardia of :func:`heart_surfaces`, oriented out of the
        myocardium). By default the absolute value is returned.

    Returns
    -------
    float, mm³
        The enclosed volume (divide by 1000 for mL).

    Raises
    ------
    InputError
        If the triangles are not consistently oriented.
    """
    q = as_points(points)
    tri = as_cells(triangles, len(q), name="cavity surface")
    if tri.shape[1] != 3:
        raise InputError(f"cavity_volume needs triangles, got cells of shape {tri.shape}")
    n = len(q)
    a = tri.reshape(-1)
    b = tri[:, [1, 2, 0]].reshape(-1)
    directed = a * n + b
    unique, counts = np.unique(directed, return_counts=True)
    if (counts > 1).any():
        first = unique[counts > 1][0]
        raise InputError(
            f"cavity_volume: triangles are not consistently oriented ({int((counts > 1).sum())} edges "
            f"used twice in the same direction, first: nodes {first // n}-{first % n})"
        )
    reverse = b * n + a
    open_edge = ~np.isin(reverse, unique)
    origin = q[np.unique(tri)].mean(axis=0)
    p = q - origin
    volume = _signed(p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]])
    if open_edge.any():
        ea, eb = a[open_edge], b[open_edge]
        graph = coo_matrix((np.ones(len(ea)), (ea, eb)), shape=(n, n))
        _, comp = connected_components(graph, directed=False)
        loop_nodes = np.unique(np.r_[ea, eb])
        loops = np.unique(comp[loop_nodes], return_inverse=True)[1]
        centre = np.zeros((loops.max() + 1, 3))
        np.add.at(centre, loops, p[loop_nodes])
        centre /= np.bincount(loops)[:, None]
        loop_of = np.empty(n, np.int64)
        loop_of[loop_nodes] = loops
        # the cap uses each open edge backwards, so the closed surface is consistent
        volume += _signed(p[eb], p[ea], centre[loop_of[ea]])
    return float(volume) if signed else float(abs(volume))


def _signed(a: NDArray[np.float64], b: NDArray[np.float64], c: NDArray[np.float64]) -> float:
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def apex_anchor_nodes(mesh: Mesh, *, radius: float = 10.0) -> NDArray[np.int64]:
    """Epicardial nodes within ``radius`` mm of the heart's apex.

    The long axis runs from the base nodes' centroid to the farthest epicardial node
    (the apex). In a beating heart the apex stays nearly still and the base descends
    toward it (atrioventricular plane displacement), which is what cine images show;
    anchoring these nodes instead of the base ring lets the pilot move that way.

    Raises
    ------
    InputError
        If the mesh has no base or no epicardial nodes (not a heart).
    """
    labels = np.asarray(mesh.node_labels)
    base = np.flatnonzero(labels == NodeLabel.BASE)
    epi = np.flatnonzero(labels == NodeLabel.EPI)
    if not len(base) or not len(epi):
        raise InputError(f"mesh {mesh.name}: apex anchors need base and epicardium node labels")
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"apex anchor radius must be > 0 mm, got {radius!r}")
    pts = np.asarray(mesh.points, float)
    centre = pts[base].mean(axis=0)
    apex = epi[np.argmax(np.linalg.norm(pts[epi] - centre, axis=1))]
    near = epi[np.linalg.norm(pts[epi] - pts[apex], axis=1) <= radius]
    return np.sort(near).astype(np.int64)
