"""Spatial spread of control forces (ARCHITECTURE §8.7) and mesh neighbourhoods.

A control node's force ``f`` is applied as ``w_j f`` on every free node ``j``
within the spread radius of it, with weights falling off with the geodesic
distance (shortest path along the springs, rest lengths) and summing to one,
so the total force is kept and the pose has no spike at the control node.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import njit
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import dijkstra

from heartsteer.errors import InputError
from heartsteer.mesh import SpringKind

FALLOFFS = ("cosine", "linear", "gaussian", "uniform")


def falloff_weights(x: NDArray[np.float64], falloff: str) -> NDArray[np.float64]:
    """Weight of a neighbour at relative distance ``x`` = d / radius in [0, 1]."""
    if falloff == "cosine":
        return 0.5 * (1.0 + np.cos(np.pi * np.clip(x, 0.0, 1.0)))
    if falloff == "linear":
        return np.clip(1.0 - x, 0.0, 1.0)
    if falloff == "gaussian":
        return np.exp(-4.5 * x * x)
    if falloff == "uniform":
        return np.ones_like(x)
    raise InputError(f"spread falloff must be one of {', '.join(FALLOFFS)}, got {falloff!r}")


def spring_graph(model) -> sp.csr_matrix:
    """Symmetric (n, n) sparse graph of the springs weighted by rest length, mm."""
    i, j = model.spring_index[:, 0], model.spring_index[:, 1]
    n = model.n_nodes
    g = sp.coo_matrix((model.rest_length, (i, j)), shape=(n, n)).tocsr()
    return g.maximum(g.T).tocsr()


def structural_neighbours(model) -> list[NDArray[np.int64]]:
    """1-ring of every node over the structural springs (mesh edges)."""
    idx = model.spring_index[model.spring_kind == SpringKind.STRUCTURAL]
    n = model.n_nodes
    a = sp.coo_matrix((np.ones(len(idx)), (idx[:, 0], idx[:, 1])), shape=(n, n)).tocsr()
    a = (a + a.T).tocsr()
    return [a.indices[a.indptr[k]:a.indptr[k + 1]] for k in range(n)]


def median_edge_length(model) -> float:
    """Median rest length of the structural springs (all springs if there are none), mm."""
    structural = model.rest_length[model.spring_kind == SpringKind.STRUCTURAL]
    return float(np.median(structural if len(structural) else model.rest_length))


def geodesic_distances(model, sources: ArrayLike, limit: float, targets: ArrayLike | None = None) -> sp.csr_matrix:
    """Shortest spring-path distance (rest lengths) from each source to the nodes within
    ``limit`` (only to ``targets``, if given), as a sparse (len(sources), n) matrix (the
    source itself at distance 0 is stored explicitly as a tiny positive number).

    The numbers are scipy's ``dijkstra(spring_graph(model), directed=False, limit=limit)``.
    With a finite limit a search that stops there runs from each source in turn
    (:func:`_dijkstra_within`): its cost grows with the nodes within reach, not with the
    (sources × n) table that scipy fills."""
    sources = np.asarray(sources, np.int64)
    graph = spring_graph(model)
    n = model.n_nodes
    if np.isfinite(limit):
        keep = np.ones(n, np.bool_)
        if targets is not None:
            keep[:] = False
            keep[np.asarray(targets, np.int64)] = True
        rows, cols, vals = _dijkstra_within(*_csr_arrays(graph), sources, float(limit), keep, False)
        return sp.csr_matrix((np.maximum(vals, 1e-300), (rows, cols)), shape=(len(sources), n))
    rows, cols, vals = [], [], []
    for lo in range(0, len(sources), 256):
        chunk = sources[lo:lo + 256]
        d = dijkstra(graph, directed=False, indices=chunk, limit=limit)
        if targets is not None:
            d[:, np.setdiff1d(np.arange(n), targets)] = np.inf
        r, c = np.nonzero(np.isfinite(d))
        rows.append(r + lo)
        cols.append(c)
        vals.append(np.maximum(d[r, c], 1e-300))
    rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    vals = np.concatenate(vals) if vals else np.zeros(0)
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(sources), n))


def _csr_arrays(graph: sp.csr_matrix) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """(indptr, indices, data) of a CSR graph in the types :func:`_dijkstra_within` takes."""
    return graph.indptr.astype(np.int64), graph.indices.astype(np.int64), graph.data.astype(np.float64)


@njit(cache=True, nogil=True, inline="always")
def _heap_set(keys, items, i, key, item):
    keys[i] = key
    items[i] = item


@njit(cache=True, nogil=True, inline="always")
def _heap_push(keys, items, size, key, item):
    """Push (key, item) onto the binary min-heap held in keys[:size], items[:size]."""
    i = size
    while i > 0 and keys[(i - 1) >> 1] > key:       # sift the hole up
        _heap_set(keys, items, i, keys[(i - 1) >> 1], items[(i - 1) >> 1])
        i = (i - 1) >> 1
    _heap_set(keys, items, i, key, item)
    return size + 1


@njit(cache=True, nogil=True, inline="always")
def _heap_pop(keys, items, size):
    """(key, item, size) of the heap's least key, removed."""
    key, item = keys[0], items[0]
    size -= 1
    i = 0
    child = 1
    while child < size:                              # sift the hole down
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= keys[size]:
            break
        _heap_set(keys, items, i, keys[child], items[child])
        i, child = child, 2 * child + 1
    _heap_set(keys, items, i, keys[size], items[size])
    return key, item, size


@njit(cache=True, nogil=True)
def _dijkstra_within(indptr, indices, weights, sources, limit, keep, first_only):
    """(rows, cols, distances) of the nodes flagged in ``keep`` within ``limit`` of each
    source (row = the source's index; in the order the search settles them). With
    ``first_only`` each search stops at the first flagged node other than its source.

    Dijkstra with a binary heap on the symmetric CSR graph, one source at a time: a
    node's distance is the least ``d(u) + w(u, v)`` over its settled neighbours u, the
    number scipy's ``dijkstra(..., limit=limit)`` gives, and a node at exactly ``limit``
    is kept, as there."""
    n = indptr.shape[0] - 1
    dist = np.full(n, np.inf)
    done = np.zeros(n, np.bool_)
    touched = np.empty(n, np.int64)
    keys = np.empty(indices.shape[0] + 1)          # at most one entry per edge, plus the source
    items = np.empty(indices.shape[0] + 1, np.int64)
    size = 0
    rows = np.empty(1024, np.int64)
    cols = np.empty(1024, np.int64)
    vals = np.empty(1024)
    for r in range(sources.shape[0]):
        s = sources[r]
        dist[s] = 0.0
        touched[0] = s
        nt = 1
        heap = _heap_push(keys, items, 0, 0.0, s)
        while heap:
            d, u, heap = _heap_pop(keys, items, heap)
            if done[u]:
                continue
            done[u] = True
            if keep[u]:
                if size == rows.shape[0]:
                    rows = np.concatenate((rows, np.empty(size, np.int64)))
                    cols = np.concatenate((cols, np.empty(size, np.int64)))
                    vals = np.concatenate((vals, np.empty(size)))
                rows[size] = r
                cols[size] = u
                vals[size] = d
                size += 1
                if first_only and u != s:
                    break
            for e in range(indptr[u], indptr[u + 1]):
                v = indices[e]
                nd = d + weights[e]
                if not done[v] and nd <= limit and nd < dist[v]:
                    if dist[v] == np.inf:
                        touched[nt] = v
                        nt += 1
                    dist[v] = nd
                    heap = _heap_push(keys, items, heap, nd, v)
        for k in range(nt):
            dist[touched[k]] = np.inf
            done[touched[k]] = False
    return rows[:size], cols[:size], vals[:size]


def neighbour_limited_radii(model, nodes: ArrayLike, radius: float, fraction: float) -> NDArray[np.float64]:
    """Per node, ``min(radius, fraction × geodesic distance to the nearest other node of nodes)``."""
    nodes = np.asarray(nodes, np.int64)
    uniq, inverse = np.unique(nodes, return_inverse=True)
    out = np.full(len(uniq), float(radius))
    if len(uniq) > 1:
        # each search stops at the nearest other node: the first of them it settles
        graph = spring_graph(model)
        is_node = np.zeros(model.n_nodes, np.bool_)
        is_node[uniq] = True
        rows, cols, vals = _dijkstra_within(*_csr_arrays(graph), uniq, float(radius / fraction), is_node, True)
        other = cols != uniq[rows]
        nearest = np.full(len(uniq), np.inf)
        nearest[rows[other]] = vals[other]
        out = np.minimum(out, fraction * nearest)
    return out[inverse]


def spread_matrix(model, nodes: ArrayLike, *, radius, falloff: str = "cosine",
                  enabled: bool = True) -> sp.csc_matrix:
    """Force-spread weights, a sparse (n, len(nodes)) matrix whose columns sum to 1.

    Column ``p`` holds the weights with which the force of control node
    ``nodes[p]`` is applied to each node: ``u = W f`` for forces ``f`` (P, 3).

    Parameters
    ----------
    model : Model
    nodes : array_like of int
        Control nodes (free nodes; repeats allowed).
    radius : float, array_like of shape (len(nodes),), or None
        Spread radius, mm (geodesic), one for all or one per node. None or
        ``enabled=False``: no spread (each force acts on its node alone).
    falloff : str
        One of :data:`FALLOFFS`.
    """
    nodes = np.asarray(nodes, np.int64)
    n, P = model.n_nodes, len(nodes)
    if not enabled or radius is None or P == 0:
        return sp.csc_matrix((np.ones(P), (nodes, np.arange(P))), shape=(n, P))
    radii = np.broadcast_to(np.asarray(radius, float), (P,))
    if not np.all(np.isfinite(radii) & (radii > 0)):
        raise InputError(f"spread radius must be > 0 mm, got {radius}")
    uniq, first, inverse = np.unique(nodes, return_index=True, return_inverse=True)
    r_u = radii[first]
    dist = geodesic_distances(model, uniq, float(r_u.max())).tocoo()
    keep = ~model.fixed[dist.col] & (dist.data <= r_u[dist.row])
    r, c, d = dist.row[keep], dist.col[keep], dist.data[keep]
    w = falloff_weights(np.where(d <= 1e-200, 0.0, d) / r_u[r], falloff)
    sums = np.bincount(r, weights=w, minlength=len(uniq))
    w = w / sums[r]
    per_unique = sp.csc_matrix((w, (c, r)), shape=(n, len(uniq)))
    return per_unique[:, inverse].tocsc()


def k_ring(neighbours: list[NDArray[np.int64]], node: int, k: int) -> NDArray[np.int64]:
    """Nodes within ``k`` structural edges of ``node``, the node itself excluded."""
    seen = {int(node)}
    frontier = {int(node)}
    for _ in range(k):
        frontier = {int(j) for i in frontier for j in neighbours[i]} - seen
        seen |= frontier
    seen.discard(int(node))
    return np.array(sorted(seen), np.int64)


def laplacian_magnitude(positions: NDArray[np.float64], neighbours: list[NDArray[np.int64]],
                        nodes: ArrayLike | None = None) -> NDArray[np.float64]:
    """|q_i - mean of its 1-ring| (umbrella discrete Laplacian), mm, for ``nodes`` (default all)."""
    nodes = np.arange(len(positions)) if nodes is None else np.asarray(nodes, np.int64)
    out = np.empty(len(nodes))
    for k, i in enumerate(nodes):
        nb = neighbours[i]
        out[k] = np.linalg.norm(positions[i] - positions[nb].mean(axis=0)) if len(nb) else 0.0
    return out
