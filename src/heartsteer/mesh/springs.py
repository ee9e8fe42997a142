"""Springs of a mass-spring model, derived from the cells of any mesh (ARCHITECTURE §7).

Kinds (:class:`~heartsteer.mesh.SpringKind`):

* structural: the mesh edges (for a layered volume, the edges within a layer);
* transmural: edges between wall layers that run along the wall normal;
* shear: across each edge of a triangle mesh, the two vertices opposite it, and the
  diagonal edges between the layers of a layered volume;
* bending: two-ring "skip" springs as in Choi & Ko (2002): for each edge (i, j), the
  node k beyond j that continues the line i -> j most straightly.

A pair of nodes gets one spring, of the first kind in the order structural,
transmural, shear, bending.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import SpringKind

#: A skip spring i-j-k is made only when the path turns by less than this angle's
#: cosine (about 41 degrees). It is above cos 45 degrees on purpose: a diagonal meeting a
#: grid line at 45 degrees is not a straight continuation, so a regular grid gets exactly
#: its every-other-node springs and no knight moves.
STRAIGHT_COS = 0.75

#: A between-layer edge is transmural when it is the one best aligned with the wall
#: normal at one of its ends and the angle between it and the normal has at least this
#: cosine (about 45 degrees).
TRANSMURAL_COS = 0.7

_TRIANGLE_EDGES = np.array([[0, 1], [1, 2], [2, 0]])
_TETRA_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def springs_from_cells(
    points: ArrayLike,
    cells: ArrayLike,
    *,
    layer: ArrayLike | None = None,
    normals: ArrayLike | None = None,
    shear: bool = True,
    bending: bool = True,
    name: str = "mesh",
) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
    """Structural, transmural, shear and bending springs of a triangle or tetrahedral mesh.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
        Rest positions of the nodes.
    cells : array_like of shape (m, 3) or (m, 4), int
        Triangles or tetrahedra (node indices).
    layer : array_like of shape (n,), int, optional
        Wall layer of each node (tetrahedra only; ignored for triangles). With layers,
        edges within a layer are structural, and an edge between layers is transmural
        when it is the one best aligned with the wall normal at one of its ends
        (cosine > ``TRANSMURAL_COS``) and shear otherwise; bending springs are made
        within each layer only. Without layers every tetrahedron edge is structural.
    normals : array_like of shape (n, 3), optional
        Wall normal per node, used with ``layer`` (sign does not matter). By default it
        is estimated from the in-layer neighbours (the direction in which they spread
        least).
    shear : bool, default True
        Make shear springs. For a layered volume these are the diagonal edges between
        layers, which are tetrahedron edges: leaving them out makes the wall soft in
        transverse shear.
    bending : bool, default True
        Make bending (skip) springs.
    name : str, default "mesh"
        Name of the mesh, used in error messages.

    Returns
    -------
    index : ndarray of shape (s, 2), int64
        Node pairs, ``i < j``, unique, sorted lexicographically.
    kind : ndarray of shape (s,), int8
        :class:`SpringKind` of each spring.

    Raises
    ------
    InputError
        When there are no cells, a cell has an index outside ``0 .. n-1`` or a repeated
        node, a point is not finite, or a spring would have zero length. The message
        gives the count and the first offender.

    Notes
    -----
    A triangle-mesh pair opposite an edge (a, b) that runs straight through a or b
    (a path c-a-d turning by less than ``STRAIGHT_COS``) spans two collinear edges: it
    resists bending, not shear, so it is left to the bending (skip) springs, which
    include it when it is the straightest continuation. On a grid triangulated with
    alternating ("union jack") diagonals this gives the classic cloth springs: the
    grid lines and one diagonal per square (structural), the other diagonal (shear) and
    every-other-node springs along the straight mesh lines (bending).
    """
    q = as_points(points, name=name)
    c = as_cells(cells, len(q), name=name)
    n = len(q)
    edges = unique_edges(c, n)
    check_spring_lengths(q, edges, name=name)  # before anything divides by a length
    parts: list[tuple[NDArray[np.int64], int]] = []
    if c.shape[1] == 3:
        parts.append((edges, SpringKind.STRUCTURAL))
        if shear:
            parts.append((_opposite_pairs(q, c, n), SpringKind.SHEAR))
        if bending:
            parts.append((skip_pairs(q, edges), SpringKind.BENDING))
    else:
        if layer is None:
            parts.append((edges, SpringKind.STRUCTURAL))
            if bending:
                parts.append((skip_pairs(q, edges), SpringKind.BENDING))
        else:
            lay = np.asarray(layer)
            if lay.shape != (n,):
                raise InputError(f"mesh {name}: layer has shape {lay.shape}, expected ({n},)")
            lay = lay.astype(np.int64)
            within = lay[edges[:, 0]] == lay[edges[:, 1]]
            in_layer = edges[within]
            across = edges[~within]
            nrm = _node_normals(q, in_layer, normals, name)
            is_transmural = _transmural(q, across, lay, nrm)
            parts.append((in_layer, SpringKind.STRUCTURAL))
            parts.append((across[is_transmural], SpringKind.TRANSMURAL))
            if shear:
                parts.append((across[~is_transmural], SpringKind.SHEAR))
            if bending:
                parts.append((skip_pairs(q, in_layer), SpringKind.BENDING))
    index, kind = _merge(parts, n)
    check_spring_lengths(q, index, name=name)
    return index, kind


# ----------------------------------------------------------------------------- validation


def as_points(points: ArrayLike, *, name: str = "mesh") -> NDArray[np.float64]:
    """Return ``points`` as a float64 (n, 3) array, or raise :class:`InputError`."""
    q = np.asarray(points, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 3:
        raise InputError(f"mesh {name}: points have shape {q.shape}, expected (n, 3)")
    if len(q) == 0:
        raise InputError(f"mesh {name}: no points")
    bad = ~np.isfinite(q).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"mesh {name}: {int(bad.sum())} points are not finite (first: node {first} = {q[first].tolist()})"
        )
    return q


def as_cells(cells: ArrayLike, n_points: int, *, name: str = "mesh") -> NDArray[np.int64]:
    """Return ``cells`` as an int64 (m, 3) or (m, 4) array, or raise :class:`InputError`."""
    c = np.asarray(cells)
    if c.size == 0:
        raise InputError(f"mesh {name}: no cells")
    if c.ndim != 2 or c.shape[1] not in (3, 4):
        raise InputError(
            f"mesh {name}: cells have shape {c.shape}, expected (m, 3) triangles or (m, 4) tetrahedra"
        )
    if not np.issubdtype(c.dtype, np.integer):
        if not (np.issubdtype(c.dtype, np.floating) and np.all(np.isfinite(c)) and np.all(c == np.round(c))):
            raise InputError(f"mesh {name}: cells are of type {c.dtype}, expected integer node indices")
    c = c.astype(np.int64)
    out = (c < 0) | (c >= n_points)
    if out.any():
        row, col = (int(v[0]) for v in np.nonzero(out))
        raise InputError(
            f"mesh {name}: {int(out.sum())} cell node indices are outside 0..{n_points - 1} "
            f"(first: cell {row} has node {int(c[row, col])})"
        )
    s = np.sort(c, axis=1)
    repeated = (s[:, 1:] == s[:, :-1]).any(axis=1)
    if repeated.any():
        first = int(np.flatnonzero(repeated)[0])
        raise InputError(
            f"mesh {name}: {int(repeated.sum())} cells have a repeated node "
            f"(first: cell {first} = {c[first].tolist()})"
        )
    return c


def check_spring_lengths(q: NDArray[np.float64], index: NDArray[np.int64], *, name: str = "mesh") -> None:
    """Raise :class:`InputError` if any spring joins two nodes at the same place."""
    if len(index) == 0:
        return
    length = np.linalg.norm(q[index[:, 1]] - q[index[:, 0]], axis=1)
    extent = float(np.linalg.norm(q.max(axis=0) - q.min(axis=0)))
    zero = length <= 1e-12 * max(extent, np.finfo(float).tiny)
    if zero.any():
        i, j = index[np.flatnonzero(zero)[0]]
        raise InputError(
            f"mesh {name}: {int(zero.sum())} springs have zero length (first: nodes {int(i)}-{int(j)}); "
            "merge duplicated points"
        )


# ----------------------------------------------------------------------------- pieces


def unique_edges(cells: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """Unique undirected edges ``(i < j)`` of triangles or tetrahedra, sorted."""
    local = _TRIANGLE_EDGES if cells.shape[1] == 3 else _TETRA_EDGES
    pairs = cells[:, local].reshape(-1, 2)
    return _decode(np.unique(_encode(pairs, n)), n)


def _encode(pairs: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    lo = np.minimum(pairs[:, 0], pairs[:, 1])
    hi = np.maximum(pairs[:, 0], pairs[:, 1])
    return lo * np.int64(n) + hi


def _decode(keys: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    return np.stack([keys // n, keys % n], axis=1).astype(np.int64)


def _opposite_pairs(q: NDArray[np.float64], tri: NDArray[np.int64], n: int) -> NDArray[np.int64]:
    """For each edge shared by two triangles, the two vertices opposite it (not straight)."""
    a = tri[:, [0, 1, 2]].reshape(-1)
    b = tri[:, [1, 2, 0]].reshape(-1)
    opp = tri[:, [2, 0, 1]].reshape(-1)
    key = _encode(np.stack([a, b], axis=1), n)
    order = np.argsort(key, kind="stable")
    key, a, b, opp = key[order], a[order], b[order], opp[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    counts = np.diff(np.r_[starts, len(key)])
    # every pair of triangles around an edge (two for a manifold edge)
    first, second = [], []
    for size in np.unique(counts[counts >= 2]):
        st = starts[counts == size]
        for u in range(size):
            for v in range(u + 1, size):
                first.append(st + u)
                second.append(st + v)
    if not first:
        return np.zeros((0, 2), np.int64)
    f = np.concatenate(first)
    s = np.concatenate(second)
    ea, eb, c, d = a[f], b[f], opp[f], opp[s]
    keep = c != d
    ea, eb, c, d = ea[keep], eb[keep], c[keep], d[keep]
    straight = (_turn_cos(q, c, ea, d) > STRAIGHT_COS) | (_turn_cos(q, c, eb, d) > STRAIGHT_COS)
    pairs = np.stack([c[~straight], d[~straight]], axis=1)
    return _decode(np.unique(_encode(pairs, n)), n)


def _turn_cos(
    q: NDArray[np.float64], i: NDArray[np.int64], j: NDArray[np.int64], k: NDArray[np.int64]
) -> NDArray[np.float64]:
    """Cosine of the angle between i->j and j->k (1 for a straight path)."""
    u = q[j] - q[i]
    v = q[k] - q[j]
    den = np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1)
    return np.einsum("ij,ij->i", u, v) / np.where(den > 0, den, 1.0)


def skip_pairs(q: NDArray[np.float64], edges: NDArray[np.int64]) -> NDArray[np.int64]:
    """Two-ring skip springs (Choi & Ko): for each directed edge i -> j of ``edges``, the
    neighbour k of j (k != i) for which i -> j -> k is straightest, kept when the cosine
    of the turning angle exceeds :data:`STRAIGHT_COS`.

    Parameters
    ----------
    q : ndarray of shape (n, 3)
        Node positions.
    edges : ndarray of shape (e, 2), int64
        Undirected edges.

    Returns
    -------
    ndarray of shape (b, 2), int64
        Unique pairs ``i < k``, sorted.
    """
    n = len(q)
    if len(edges) == 0:
        return np.zeros((0, 2), np.int64)
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    vec = q[dst] - q[src]
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    # candidates for directed edge e = (i -> j): every directed edge f = (j -> k)
    count = indptr[dst + 1] - indptr[dst]
    e_of = np.repeat(np.arange(len(src)), count)
    offset = np.arange(len(e_of)) - np.repeat(np.cumsum(count) - count, count)
    f_of = indptr[dst][e_of] + offset
    cos = np.einsum("ij,ij->i", unit[e_of], unit[f_of])
    cos[dst[f_of] == src[e_of]] = -np.inf
    # the straightest candidate per directed edge (candidates are grouped by e; every
    # group is non-empty because j -> i is always a candidate)
    best = np.maximum.reduceat(cos, np.cumsum(count) - count)
    hit = np.flatnonzero((cos == np.repeat(best, count)) & (cos > STRAIGHT_COS))
    first = hit[np.r_[True, e_of[hit][1:] != e_of[hit][:-1]]] if len(hit) else hit
    pairs = np.stack([src[e_of[first]], dst[f_of[first]]], axis=1)
    return _decode(np.unique(_encode(pairs, n)), n)


def _node_normals(
    q: NDArray[np.float64], in_layer: NDArray[np.int64], normals: ArrayLike | None, name: str
) -> NDArray[np.float64]:
    n = len(q)
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != (n, 3) or not np.isfinite(nrm).all():
            raise InputError(f"mesh {name}: normals must be a finite ({n}, 3) array, got shape {nrm.shape}")
        length = np.linalg.norm(nrm, axis=1, keepdims=True)
        return nrm / np.where(length > 0, length, 1.0)
    # the direction in which the in-layer neighbours spread least
    d = q[in_layer[:, 1]] - q[in_layer[:, 0]]
    outer = (d[:, :, None] * d[:, None, :]).reshape(-1, 9)
    cov = np.zeros((n, 9))
    for end in (in_layer[:, 0], in_layer[:, 1]):
        for m in range(9):
            cov[:, m] += np.bincount(end, weights=outer[:, m], minlength=n)
    _, vecs = np.linalg.eigh(cov.reshape(n, 3, 3))
    return vecs[:, :, 0]


def _transmural(
    q: NDArray[np.float64], across: NDArray[np.int64], layer: NDArray[np.int64], nrm: NDArray[np.float64]
) -> NDArray[np.bool_]:
    """Which between-layer edges run along the wall normal (see :func:`springs_from_cells`)."""
    if len(across) == 0:
        return np.zeros(0, bool)
    swap = layer[across[:, 0]] > layer[across[:, 1]]
    lo = np.where(swap, across[:, 1], across[:, 0])
    hi = np.where(swap, across[:, 0], across[:, 1])
    d = q[hi] - q[lo]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    result = np.zeros(len(across), bool)
    for end in (lo, hi):
        cos = np.abs(np.einsum("ij,ij->i", d, nrm[end]))
        pick = np.lexsort((-cos, end))
        best = pick[np.r_[True, end[pick][1:] != end[pick][:-1]]]
        result[best[cos[best] > TRANSMURAL_COS]] = True
    return result


def _merge(parts: Sequence[tuple[NDArray[np.int64], int]], n: int) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
    """One spring per pair, of the first kind listed."""
    keys = np.concatenate([_encode(p, n) for p, _ in parts]) if parts else np.zeros(0, np.int64)
    kinds = np.concatenate([np.full(len(p), k, np.int8) for p, k in parts]) if parts else np.zeros(0, np.int8)
    unique, first = np.unique(keys, return_index=True)
    return _decode(unique, n), kinds[first]
