"""ParaView series: a ``.pvd`` collection of ``.vtu`` frames (ARCHITECTURE §10).

Each frame stores the current positions as its points and point data such as
``displacement`` (from the rest mesh), ``velocity``, ``control_force`` and
``deviation_from_pilot``. The series goes to a temporary folder that is
renamed when complete.

Frames are VTK XML with the data appended as raw zlib-compressed binary and 32-bit
connectivity (:mod:`heartsteer.io._vtkxml`): lossless, every value in its own dtype
(float64 stays float64), far smaller than meshio's inline-base64 files (``bench/sizes.py``
compares them), and read by ParaView, pyvista and meshio alike.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import meshio
import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.io._vtkxml import read_mesh, unstructured_grid, write_xml
from heartsteer.io.atomic import atomic_dir, atomic_path


def _cell_block(cells: NDArray[np.int64]) -> list[tuple[str, NDArray]]:
    cells = np.asarray(cells, np.int64)
    if cells.size == 0:
        return [("vertex", np.arange(0, dtype=np.int64).reshape(0, 1))]
    kind = {2: "line", 3: "triangle", 4: "tetra"}.get(cells.shape[1])
    if kind is None:
        raise InputError(f"cells with {cells.shape[1]} nodes cannot be written to VTK")
    return [(kind, cells)]


def write_series(
    folder: str | os.PathLike[str],
    *,
    name: str,
    rest_points: NDArray[np.float64],
    cells: NDArray[np.int64],
    time: NDArray[np.float64],
    positions: NDArray[np.float64],
    point_data: Mapping[str, NDArray] | None = None,
    static_point_data: Mapping[str, NDArray] | None = None,
    every: int = 1,
) -> Path:
    """Write ``folder/name.pvd`` and ``folder/name/name_NNNN.vtu``.

    Parameters
    ----------
    folder : path
        Output folder (created). The frames go to ``folder/name/``.
    rest_points : (n, 3) mm; cells : (m, 3|4)
    time : (T,) s; positions : (T, n, 3) mm
    point_data : mapping of name -> (T, n) or (T, n, 3), optional
        Per-frame data; ``displacement`` is always added.
    static_point_data : mapping of name -> (n,) or (n, 3), optional
        Data repeated in every frame (node labels, masses).
    every : int
        Write every ``every``-th sample (the last one is always written).

    Returns
    -------
    Path of the ``.pvd`` file.
    """
    folder = Path(folder)
    time = np.asarray(time, float)
    positions = np.asarray(positions, float)
    if positions.ndim != 3 or positions.shape[0] != len(time):
        raise InputError(f"positions of shape {positions.shape} do not match {len(time)} times")
    frames = sorted(set(range(0, len(time), max(1, every))) | {len(time) - 1})
    blocks = _cell_block(cells)  # checks the cells' node count
    cells = blocks[0][1]
    point_data = dict(point_data or {})
    static = {k: np.asarray(v) for k, v in (static_point_data or {}).items()}
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    with atomic_dir(folder / name) as tmp:
        for out_index, k in enumerate(frames):
            data = {"displacement": positions[k] - rest_points}
            for key, series in point_data.items():
                data[key] = np.asarray(series[k])
            data.update(static)
            fname = f"{name}_{out_index:04d}.vtu"
            write_xml(tmp / fname, unstructured_grid(positions[k], cells, data))
            entries.append((float(time[k]), f"{name}/{fname}"))
    pvd = folder / f"{name}.pvd"
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, rel in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(t), group="", part="0", file=rel)
    ET.indent(root)
    with atomic_path(pvd) as tmp_pvd:
        ET.ElementTree(root).write(tmp_pvd, xml_declaration=True, encoding="utf-8")
    return pvd


def read_pvd(path: str | os.PathLike[str]) -> list[tuple[float, Path]]:
    """The (time, frame file) entries of a ``.pvd`` collection, in order."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise InputError(f"{path}: not a readable .pvd file ({exc})") from None
    out = []
    for ds in root.iter("DataSet"):
        out.append((float(ds.get("timestep", "nan")), path.parent / ds.get("file", "")))
    return out


def read_frame(path: str | os.PathLike[str]) -> meshio.Mesh:
    """One ``.vtu`` frame as a meshio mesh (read by VTK where meshio cannot parse it)."""
    try:
        return read_mesh(path)
    except (Exception, SystemExit) as exc:  # meshio raises many kinds, and exits on some files
        raise InputError(f"{path}: not a readable VTU file ({exc})") from None
