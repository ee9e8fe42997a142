"""Lumped node masses of shells and volumes."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.mesh.springs import as_cells, as_points

#: Density of myocardium, g/mm³ (1.06 g/mL).
MYOCARDIUM_DENSITY = 1.06e-3

#: A cell is degenerate when its area (volume) is below this fraction of its longest
#: edge squared (cubed): flat to rounding error.
_FLAT = 1e-12


def cell_measures(points: ArrayLike, cells: ArrayLike, *, name: str = "mesh") -> NDArray[np.float64]:
    """Area of each triangle (mm²) or unsigned volume of each tetrahedron (mm³).

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
    cells : array_like of shape (m, 3) or (m, 4), int

    Returns
    -------
    ndarray of shape (m,), float64
    """
    q = as_points(points, name=name)
    c = as_cells(cells, len(q), name=name)
    return _measures(q, c)


def _measures(q: NDArray[np.float64], c: NDArray[np.int64]) -> NDArray[np.float64]:
    e1 = q[c[:, 1]] - q[c[:, 0]]
    e2 = q[c[:, 2]] - q[c[:, 0]]
    if c.shape[1] == 3:
        return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    e3 = q[c[:, 3]] - q[c[:, 0]]
    return np.abs(np.einsum("ij,ij->i", e1, np.cross(e2, e3))) / 6.0


def lumped_masses(
    points: ArrayLike,
    cells: ArrayLike,
    *,
    density: float,
    thickness: float | None = None,
    name: str = "mesh",
) -> NDArray[np.float64]:
    """Lumped node masses: each cell's mass shared equally among its nodes.

    Parameters
    ----------
    points : array_like of shape (n, 3), mm
        Rest positions.
    cells : array_like of shape (m, 3) or (m, 4), int
        Triangles (a shell of the given thickness) or tetrahedra.
    density : float, g/mm³
        Mass density (:data:`MYOCARDIUM_DENSITY` = 1.06e-3 for heart muscle).
    thickness : float, mm, optional
        Shell thickness; required for triangles, ignored for tetrahedra.
    name : str, default "mesh"
        Name used in error messages.

    Returns
    -------
    ndarray of shape (n,), float64, g
        Triangles get ``area / 3 * thickness * density`` from each cell, tetrahedra
        ``volume / 4 * density``. Nodes in no cell (rare: stray points of a file) get the
        mean mass of the others, so that every mass is positive.

    Raises
    ------
    InputError
        For a non-positive density or thickness, a missing thickness for a shell, or a
        cell of zero area or volume (the message names the count and the first cell).
    """
    q = as_points(points, name=name)
    c = as_cells(cells, len(q), name=name)
    if not (np.isfinite(density) and density > 0):
        raise InputError(f"mesh {name}: density must be a positive number of g/mm³, got {density!r}")
    if c.shape[1] == 3:
        if thickness is None:
            raise InputError(f"mesh {name}: a triangle mesh needs a shell thickness (mm) for its masses")
        if not (np.isfinite(thickness) and thickness > 0):
            raise InputError(f"mesh {name}: thickness must be a positive number of mm, got {thickness!r}")
        per_cell = float(density) * float(thickness)
    else:
        per_cell = float(density)
    measure = _measures(q, c)
    longest = np.max(
        [np.linalg.norm(q[c[:, a]] - q[c[:, b]], axis=1) for a in range(c.shape[1]) for b in range(a)], axis=0
    )
    flat = measure <= _FLAT * longest ** (c.shape[1] - 1)
    if flat.any():
        what = "area" if c.shape[1] == 3 else "volume"
        first = int(np.flatnonzero(flat)[0])
        raise InputError(
            f"mesh {name}: {int(flat.sum())} cells have zero {what} (first: cell {first} = {c[first].tolist()})"
        )
    share = measure * per_cell / c.shape[1]
    mass = np.zeros(len(q))
    for col in range(c.shape[1]):
        mass += np.bincount(c[:, col], weights=share, minlength=len(q))
    orphan = mass == 0
    if orphan.any():
        mass[orphan] = mass[~orphan].mean()
    return mass
