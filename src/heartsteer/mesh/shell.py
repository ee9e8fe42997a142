"""The thin shell scene (paper Figs. 3-4) and the grid triangulation it shares with the skirt."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh._mesh import Mesh
from heartsteer.mesh.springs import springs_from_cells


def grid_triangles(nu: int, nv: int, *, periodic_u: bool = False) -> NDArray[np.int64]:
    """Triangles of an ``nu`` x ``nv`` node grid with alternating ("union jack") diagonals.

    Node ``(i, j)`` has index ``j * nu + i``. Square ``(i, j)`` is split along
    ``(i, j)-(i+1, j+1)`` when ``i + j`` is even and along ``(i+1, j)-(i, j+1)``
    otherwise, so that diagonals meet in fours and the sheet has no preferred
    shear direction. Triangles are counter-clockwise in (i, j).

    Parameters
    ----------
    nu, nv : int
        Nodes along u (fastest index) and v.
    periodic_u : bool, default False
        Close the grid in u (node ``nu`` is node 0), as for a tube. Use an even ``nu``
        to keep the diagonal pattern across the seam.

    Returns
    -------
    ndarray of shape (m, 3), int64
    """
    cu = nu if periodic_u else nu - 1
    i, j = np.meshgrid(np.arange(cu), np.arange(nv - 1), indexing="xy")
    i, j = i.ravel(), j.ravel()
    i1 = (i + 1) % nu
    p00, p10 = j * nu + i, j * nu + i1
    p01, p11 = (j + 1) * nu + i, (j + 1) * nu + i1
    even = (i + j) % 2 == 0
    t1 = np.where(even[:, None], np.stack([p00, p10, p11], 1), np.stack([p00, p10, p01], 1))
    t2 = np.where(even[:, None], np.stack([p00, p11, p01], 1), np.stack([p10, p11, p01], 1))
    return np.concatenate([t1, t2]).astype(np.int64)


def thin_shell(*, nx: int = 20, ny: int = 20, spacing: float = 5.0, thickness: float = 1.0) -> Mesh:
    """A flat square sheet (the falling thin shell of Jeon & Choi, Figs. 3-4).

    Parameters
    ----------
    nx, ny : int, default 20
        Nodes along x and y (node ``(i, j)`` has index ``j * nx + i``).
    spacing : float, mm, default 5.0
        Grid spacing; the sheet is ``(nx - 1) * spacing`` wide.
    thickness : float, mm, default 1.0
        Shell thickness, stored for the lumped masses.

    Returns
    -------
    Mesh
        ``nx * ny`` nodes in the z = 0 plane, centred at the origin, triangulated with
        alternating diagonals (:func:`grid_triangles`), springs from
        :func:`springs_from_cells`, nothing fixed, name ``"thin_shell"``.
    """
    if nx < 2 or ny < 2:
        raise InputError(f"thin_shell: nx and ny must be at least 2, got nx={nx}, ny={ny}")
    if not spacing > 0 or not thickness > 0:
        raise InputError(f"thin_shell: spacing and thickness must be positive, got {spacing}, {thickness}")
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    points = np.stack(
        [(i.ravel() - (nx - 1) / 2) * spacing, (j.ravel() - (ny - 1) / 2) * spacing, np.zeros(nx * ny)], axis=1
    )
    cells = grid_triangles(nx, ny)
    springs, kind = springs_from_cells(points, cells, name="thin_shell")
    return Mesh(points, cells, springs, kind, thickness=float(thickness), name="thin_shell")
