"""The adapted rest mesh as VTU: ``register/mesh_ed.vtu`` (ARCHITECTURE §1).

One VTK unstructured grid of tetrahedra, in patient mm, with point data

=================  ==========  ==============================================
``node_labels``    int8 (n,)   :class:`~heartsteer.mesh.NodeLabel`
``layer``          int16 (n,)  wall layer, 0 at each endocardium
``fibres``         (n, 3)      unit myofibre direction
``transmural``     (n, 3)      unit wall normal, endocardium → epicardium
``anchor``         uint8 (n,)  1 for nodes held by anchor springs (the base)
``fixed``          uint8 (n,)  1 for nodes whose motion is prescribed
=================  ==========  ==============================================

(each present when the mesh has it). Springs are not stored: :func:`read` makes
them again with :func:`heartsteer.mesh.springs_from_cells` from the tetrahedra, the
layers and the wall normals, as the generic heart does, so every stage that reads
the file builds the same model. ParaView opens the file as it is (VTK XML, appended
raw zlib data, :mod:`heartsteer.io._vtkxml`).
"""

from __future__ import annotations

import os
from pathlib import Path

import meshio
import numpy as np

from heartsteer.errors import InputError
from heartsteer.io._vtkxml import read_mesh, unstructured_grid, write_xml
from heartsteer.io.atomic import atomic_path
from heartsteer.mesh import Mesh
from heartsteer.mesh.springs import springs_from_cells

__all__ = ["is_heart_mesh", "mesh_from_arrays", "read", "write"]


def write(path: str | os.PathLike[str], mesh: Mesh) -> Path:
    """Write a tetrahedral :class:`Mesh` with its node data (atomically).

    Raises
    ------
    InputError
        If the mesh has no tetrahedra or non-finite points.
    """
    cells = np.asarray(mesh.cells, np.int64)
    if cells.ndim != 2 or cells.shape[1] != 4:
        raise InputError(f"meshvtu.write: mesh {mesh.name} has no tetrahedra")
    pts = np.asarray(mesh.points, float)
    if not np.all(np.isfinite(pts)):
        raise InputError(f"meshvtu.write: mesh {mesh.name} has non-finite points")
    n = len(pts)
    pd = {"node_labels": np.asarray(mesh.node_labels, np.int8)}
    if mesh.layer is not None:
        pd["layer"] = np.asarray(mesh.layer, np.int16)
    if mesh.fibres is not None:
        pd["fibres"] = np.asarray(mesh.fibres, float)
    if mesh.transmural is not None:
        pd["transmural"] = np.asarray(mesh.transmural, float)
    anchor = np.zeros(n, np.uint8)
    anchor[np.asarray(mesh.anchors, np.int64)] = 1
    pd["anchor"] = anchor
    pd["fixed"] = np.asarray(mesh.fixed, np.uint8)
    path = Path(path)
    with atomic_path(path) as tmp:
        write_xml(tmp, unstructured_grid(pts, cells, pd))  # appended raw zlib, 32-bit connectivity
    return path


def mesh_from_arrays(points, cells, point_data: dict, *, name: str = "heart") -> Mesh:
    """A :class:`Mesh` from tetrahedra and the point data of the module docstring;
    springs from :func:`heartsteer.mesh.springs_from_cells` with the layers and wall normals."""
    pts = np.asarray(points, float)
    tets = np.asarray(cells, np.int64)
    n = len(pts)

    def get(key, dtype, shape):
        if key not in point_data:
            return None
        v = np.asarray(point_data[key])
        if v.shape != shape:
            raise InputError(f"mesh {name}: point data {key} has shape {v.shape}, expected {shape}")
        if np.issubdtype(v.dtype, np.floating) and not np.all(np.isfinite(v)):
            raise InputError(f"mesh {name}: point data {key} is not finite")
        return v.astype(dtype)

    layer = get("layer", np.int16, (n,))
    transmural = get("transmural", float, (n, 3))
    springs, kind = springs_from_cells(pts, tets, layer=layer, normals=transmural, name=name)
    labels = get("node_labels", np.int8, (n,))
    anchor = get("anchor", bool, (n,))
    fixed = get("fixed", bool, (n,))
    return Mesh(points=pts, cells=tets, springs=springs, spring_kind=kind,
                node_labels=labels if labels is not None else np.zeros(n, np.int8),
                fixed=fixed if fixed is not None else np.zeros(n, bool),
                anchors=np.flatnonzero(anchor).astype(np.int64) if anchor is not None else np.zeros(0, np.int64),
                fibres=get("fibres", float, (n, 3)), transmural=transmural, layer=layer, name=name)


def _meshio_read(path: Path) -> meshio.Mesh:
    """:func:`heartsteer.io._vtkxml.read_mesh` (meshio, quiet, and VTK's reader for a VTU
    meshio cannot parse), with every failure an InputError naming the file: meshio's
    ``sys.exit()`` on a VTU it cannot parse (e.g. one without cells) must not end the process."""
    try:
        return read_mesh(path)
    except (Exception, SystemExit) as exc:  # meshio raises many kinds
        if isinstance(exc, SystemExit):  # meshio's own message went to the muted console
            raise InputError(f"{path}: cannot read mesh (meshio cannot parse it; is the file complete, "
                             f"with cells?)") from None
        reason = " ".join(str(exc).split())[:200]
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {reason})") from None


def read(path: str | os.PathLike[str], *, name: str | None = None) -> Mesh:
    """Read a mesh written by :func:`write` (point data optional) into a :class:`Mesh`.

    Raises
    ------
    InputError
        Missing or unreadable file, no tetrahedra, non-finite points, point data of the
        wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    m = _meshio_read(path)
    tets = [c.data for c in m.cells if c.type == "tetra"]
    if not tets:
        raise InputError(f"{path}: no tetrahedra")
    pts = np.asarray(m.points, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise InputError(f"{path}: points must be finite (n, 3)")
    return mesh_from_arrays(pts, np.concatenate(tets), dict(m.point_data), name=name or path.stem)


def is_heart_mesh(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a heart written by :func:`write` (a VTU with node labels and
    fibres), which should beat as the heart scene rather than load as a bare mesh."""
    path = Path(path)
    if path.suffix.lower() != ".vtu" or not path.is_file():
        return False
    try:
        m = _meshio_read(path)
    except InputError:  # not ours: the generic mesh reader reports what is wrong with it
        return False
    return {"node_labels", "fibres"} <= set(m.point_data) and any(c.type == "tetra" for c in m.cells)
