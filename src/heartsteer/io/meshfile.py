"""Read a mesh file (VTU, VTK, OBJ, STL, PLY, ... ) into points and cells, or into a :class:`Mesh`.

OBJ is parsed here, because meshio 5.3 refuses valid files whose normal or texture
counts differ from the vertex count (such as the GHDHeart ``Standard_BiV.obj``); every
other format goes through meshio.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.mesh import Mesh
from heartsteer.mesh.springs import springs_from_cells

#: meshio cell types kept, by dimension, with the number of corner nodes used
#: (higher-order cells keep their corners).
_TETRA = {"tetra": 4, "tetra10": 4}
_SURFACE = {"triangle": 3, "triangle6": 3, "quad": 4, "quad8": 4, "quad9": 4}


def read(path: str | os.PathLike[str]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Read the points and the triangles or tetrahedra of a mesh file.

    Parameters
    ----------
    path : str or path-like
        A file meshio can read (``.vtu``, ``.vtk``, ``.stl``, ``.ply``, ``.msh``, ...)
        or a Wavefront ``.obj``.

    Returns
    -------
    points : ndarray of shape (n, 3), float64
        In the file's units (see :func:`mesh_from_file` for scaling). Exactly
        duplicated points are merged (the first occurrence keeps its place).
    cells : ndarray of shape (m, 3) or (m, 4), int64
        Tetrahedra if the file has any; otherwise triangles, quadrilaterals being split
        into two triangles. Cells that lost a corner to merging are dropped.

    Raises
    ------
    InputError
        If the file is missing, empty, unreadable, or has no triangles or tetrahedra.
    """
    file = Path(path)
    if not file.is_file():
        raise InputError(f"mesh file {file}: not found")
    if file.stat().st_size == 0:
        raise InputError(f"mesh file {file}: the file is empty")
    if file.suffix.lower() == ".obj":
        points, cells = _read_obj(file)
    else:
        points, cells = _read_meshio(file)
    if len(points) == 0:
        raise InputError(f"mesh file {file}: no points")
    if not np.isfinite(points).all():
        bad = int((~np.isfinite(points).all(axis=1)).sum())
        raise InputError(f"mesh file {file}: {bad} points are not finite")
    if len(cells) == 0:
        raise InputError(f"mesh file {file}: no triangles or tetrahedra")
    if cells.min() < 0 or cells.max() >= len(points):
        raise InputError(f"mesh file {file}: cells refer to points outside 0..{len(points) - 1}")
    points, cells = _merge_duplicates(points, cells)
    if len(cells) == 0:
        raise InputError(f"mesh file {file}: every cell is degenerate (repeated points)")
    return points, cells


def mesh_from_file(
    path: str | os.PathLike[str],
    *,
    scale: float = 1.0,
    thickness: float | None = None,
    shear: bool = True,
    bending: bool = True,
) -> Mesh:
    """A :class:`Mesh` from a mesh file: points scaled to mm and springs from its cells.

    Parameters
    ----------
    path : str or path-like
        See :func:`read`.
    scale : float, default 1.0
        Factor from the file's units to mm (e.g. 100 for the GHDHeart templates,
        whose -1 ... 1 spans 200 mm; 1000 for a file in metres).
    thickness : float, mm, optional
        Shell thickness of a triangle mesh, stored for its lumped masses.
    shear, bending : bool, default True
        Passed to :func:`~heartsteer.mesh.springs_from_cells`.

    Returns
    -------
    Mesh
        Named after the file stem; no labels, nothing fixed.
    """
    file = Path(path)
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"mesh file {file}: scale must be a positive number, got {scale!r}")
    if thickness is not None and not (np.isfinite(thickness) and thickness > 0):
        raise InputError(f"mesh file {file}: thickness must be a positive number of mm, got {thickness!r}")
    points, cells = read(file)
    points = points * float(scale)
    springs, kind = springs_from_cells(points, cells, shear=shear, bending=bending, name=file.name)
    return Mesh(
        points, cells, springs, kind, thickness=None if thickness is None else float(thickness), name=file.stem
    )


# ----------------------------------------------------------------------------- formats


def _read_obj(file: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices and fan-triangulated faces of a Wavefront OBJ (other records ignored)."""
    vertices: list[list[float]] = []
    triangles: list[tuple[int, int, int]] = []
    try:
        text = file.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"mesh file {file}: cannot read ({exc})") from exc
    for number, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        record = fields[0]
        try:
            if record == "v":
                if len(fields) < 4:
                    raise ValueError("a vertex needs three coordinates")
                vertices.append([float(x) for x in fields[1:4]])
            elif record == "f":
                corners = []
                for token in fields[1:]:
                    index = int(token.split("/", 1)[0])
                    if index == 0:
                        raise ValueError("vertex index 0 (OBJ indices start at 1)")
                    corners.append(index - 1 if index > 0 else len(vertices) + index)
                if len(corners) < 3:
                    raise ValueError(f"a face needs three vertices, got {len(corners)}")
                for k in range(1, len(corners) - 1):
                    triangles.append((corners[0], corners[k], corners[k + 1]))
        except ValueError as exc:
            shown = line.strip()[:60]
            raise InputError(f"mesh file {file}, line {number}: cannot parse {shown!r} ({exc})") from exc
    if not vertices:
        raise InputError(f"mesh file {file}: no vertices ('v' lines); is it an OBJ file?")
    cells = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    if len(cells) and (cells.min() < 0 or cells.max() >= len(vertices)):
        bad = int(((cells < 0) | (cells >= len(vertices))).any(axis=1).sum())
        raise InputError(f"mesh file {file}: {bad} faces refer to vertices that do not exist (of {len(vertices)})")
    return np.array(vertices, dtype=np.float64), cells


def _read_meshio(file: Path) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    import meshio

    try:
        # meshio prints to the console and may even sys.exit() on a file it cannot
        # place; keep its chatter out of our stderr and turn every failure into one error
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            with np.errstate(over="ignore"):  # its STL sniffing overflows on ASCII files
                data = meshio.read(file)
    except (Exception, SystemExit) as exc:  # meshio raises many kinds of errors for bad files
        if isinstance(exc, SystemExit):  # meshio's own message went to the muted console
            reason = f"meshio cannot parse it as {file.suffix or 'a mesh'}; is the file complete, with cells?"
        else:
            reason = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise InputError(f"mesh file {file}: cannot read it as a mesh ({reason})") from None
    points = np.asarray(data.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise InputError(f"mesh file {file}: points have shape {points.shape}")
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    blocks = [(b.type, np.asarray(b.data, dtype=np.int64)) for b in data.cells]
    tets = [d[:, : _TETRA[t]] for t, d in blocks if t in _TETRA and len(d)]
    if tets:
        return points, np.concatenate(tets)
    triangles = []
    for kind, cells in blocks:
        if kind not in _SURFACE or not len(cells):
            continue
        corners = cells[:, : _SURFACE[kind]]
        if corners.shape[1] == 3:
            triangles.append(corners)
        else:  # quads split along the 0-2 diagonal
            triangles.extend([corners[:, [0, 1, 2]], corners[:, [0, 2, 3]]])
    if not triangles:
        found = ", ".join(sorted({t for t, _ in blocks})) or "none"
        raise InputError(f"mesh file {file}: no triangles or tetrahedra (cell types: {found})")
    return points, np.concatenate(triangles)


def _merge_duplicates(
    points: NDArray[np.float64], cells: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Merge exactly equal points, keeping first-occurrence order; drop collapsed cells."""
    clean = points + 0.0  # -0.0 -> 0.0, so that equal coordinates have equal bytes
    _, first, inverse = np.unique(clean, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if len(first) == len(points):
        return points, cells
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    cells = rank[inverse][cells]
    s = np.sort(cells, axis=1)
    cells = cells[(s[:, 1:] != s[:, :-1]).all(axis=1)]
    return points[first[order]], cells
