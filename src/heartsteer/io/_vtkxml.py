"""VTK XML files as small as lossless allows (issue #19): appended raw binary, zlib.

pyvista's ``save`` and meshio's ``write`` put the binary data inline as base64 (a third
more bytes than the data); here every XML writer puts it in one appended block of raw
bytes (``EncodeAppendedData`` off), compressed with zlib, which ParaView, VTK, pyvista and
meshio read. The values are the ones given, in their own dtypes: nothing is rounded.

meshio 5.3's parser of raw appended data fails on some of them ("buffer size must be a
multiple of element size": a 617-node heart whose bytes happen to fall that way), so
:func:`read_mesh` falls back on VTK's own reader, which wrote it
(:func:`read_unstructured`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["read_mesh", "read_unstructured", "unstructured_grid", "write_xml"]

#: VTK cell type of a cell block by its number of nodes.
_VTK_CELL = {1: 1, 2: 3, 3: 5, 4: 10}  # vertex, line, triangle, tetra
#: meshio's cell type names of VTK's linear cells.
_MESHIO_CELL = {1: "vertex", 3: "line", 5: "triangle", 9: "quad", 10: "tetra", 12: "hexahedron", 13: "wedge",
                14: "pyramid"}
#: zlib level of the VTK compressor (VTK maps 1-9; 5 compresses nearly as well as 9 here, much faster).
ZLIB_LEVEL = 5


def _writer_for(data):
    from vtkmodules import vtkIOXML

    for cls, name in (("vtkUnstructuredGrid", "vtkXMLUnstructuredGridWriter"),
                      ("vtkMultiBlockDataSet", "vtkXMLMultiBlockDataWriter"),
                      ("vtkImageData", "vtkXMLImageDataWriter"),
                      ("vtkPolyData", "vtkXMLPolyDataWriter")):
        if data.IsA(cls):
            return getattr(vtkIOXML, name)()
    raise TypeError(f"no XML writer for {data.GetClassName()}")


def write_xml(path: str | os.PathLike[str], data) -> Path:
    """Write a VTK data object (or pyvista dataset) as VTK XML: appended raw, zlib.

    The file type follows the object (``.vtu``, ``.vtm`` with its pieces beside it,
    ``.vti``, ``.vtp``); give ``path`` the matching extension.
    """
    path = Path(path)
    w = _writer_for(data)
    w.SetFileName(str(path))
    w.SetInputData(data)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    w.SetCompressorTypeToZLib()
    w.SetCompressionLevel(ZLIB_LEVEL)
    w.SetHeaderTypeToUInt64()
    if w.Write() != 1:
        raise OSError(f"{path}: VTK could not write the file")
    return path


def unstructured_grid(points: NDArray[np.float64], cells: NDArray[np.int64],
                      point_data: Mapping[str, NDArray] | None = None):
    """A ``vtkUnstructuredGrid`` of one cell block (all cells with the same node count).

    Connectivity is stored as 32-bit integers when the node count allows (half the bytes
    of VTK's 64-bit ids; every reader widens them again). Point data keep their dtypes
    (booleans become uint8).
    """
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import VTK_INT, VTK_LONG_LONG, vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkUnstructuredGrid

    pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    cells = np.asarray(cells, np.int64)
    cells = cells.reshape(len(cells), -1) if cells.size else np.zeros((0, 1), np.int64)
    k = cells.shape[1]
    if k not in _VTK_CELL:
        raise ValueError(f"cells with {k} nodes have no VTK cell type here")
    grid = vtkUnstructuredGrid()
    vp = vtkPoints()
    vp.SetData(numpy_to_vtk(pts, deep=True))
    grid.SetPoints(vp)
    small = len(pts) < 2**31 - 1 and cells.size < 2**31 - 1
    itype, vtype = (np.int32, VTK_INT) if small else (np.int64, VTK_LONG_LONG)
    offsets = np.arange(0, k * len(cells) + 1, k, dtype=itype)
    ca = vtkCellArray()
    ca.SetData(numpy_to_vtk(offsets, deep=True, array_type=vtype),
               numpy_to_vtk(np.ascontiguousarray(cells.ravel(), itype), deep=True, array_type=vtype))
    grid.SetCells(_VTK_CELL[k], ca)
    for name, value in (point_data or {}).items():
        v = np.asarray(value)
        if v.dtype == np.bool_:
            v = v.astype(np.uint8)
        v = np.ascontiguousarray(v.reshape(len(pts), -1) if v.ndim > 1 else v)
        arr = numpy_to_vtk(v, deep=True)
        arr.SetName(str(name))
        grid.GetPointData().AddArray(arr)
    return grid


def read_mesh(path: str | os.PathLike[str]):
    """``meshio.read``, quiet, and for a ``.vtu`` it cannot parse, VTK's reader
    (:func:`read_unstructured`). meshio prints to the console and calls ``sys.exit()`` on
    some files it cannot parse: both are kept in, and when neither reader reads the file,
    meshio's failure (an exception or ``SystemExit``) is raised for the caller to word."""
    import contextlib
    import io

    import meshio

    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            return meshio.read(path)
    except (Exception, SystemExit):  # meshio raises many kinds
        fallback = read_unstructured(path) if Path(path).suffix.lower() == ".vtu" else None
        if fallback is None:
            raise
        return fallback


def read_unstructured(path: str | os.PathLike[str]):
    """A ``.vtu`` file read by VTK's XML reader, as a ``meshio.Mesh`` (points, its linear cells
    by type, point data); None when VTK cannot read it or it has no points. VTK's own
    messages are kept off the console."""
    import meshio
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkObject
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(path))
    shown = vtkObject.GetGlobalWarningDisplay()
    vtkObject.GlobalWarningDisplayOff()
    try:
        reader.Update()
    finally:
        vtkObject.SetGlobalWarningDisplay(shown)
    grid = reader.GetOutput()
    if reader.GetErrorCode() != 0 or grid is None or grid.GetNumberOfPoints() == 0:
        return None
    points = vtk_to_numpy(grid.GetPoints().GetData()).astype(float)
    cells = []
    if grid.GetNumberOfCells():
        conn = vtk_to_numpy(grid.GetCells().GetConnectivityArray()).astype(np.int64)
        offsets = vtk_to_numpy(grid.GetCells().GetOffsetsArray()).astype(np.int64)
        types = vtk_to_numpy(grid.GetCellTypes())
        for t in np.unique(types):
            if int(t) not in _MESHIO_CELL:
                continue
            idx = np.flatnonzero(types == t)
            size = offsets[idx + 1] - offsets[idx]
            if np.any(size != size[0]):
                return None
            cells.append((_MESHIO_CELL[int(t)], conn[offsets[idx][:, None] + np.arange(size[0])]))
    pd = grid.GetPointData()
    # copies: the arrays must outlive the reader's grid
    point_data = {pd.GetArrayName(i): np.array(vtk_to_numpy(pd.GetArray(i))) for i in range(pd.GetNumberOfArrays())}
    return meshio.Mesh(points, cells, point_data=point_data)
