"""The patient's image slices as planes in 3D, for ParaView (ARCHITECTURE §10).

Layout written by :func:`write`::

    folder/{name}.pvd                         one entry per image frame (time in s)
    folder/{name}/{name}_NNNN.vtm             one multiblock per frame, a block per slice
    folder/{name}/{name}_NNNN/..._K.vti       slice K of that frame

Each slice is a ``vtkImageData`` with an origin, spacing and **direction matrix**, so
it sits at its true place in patient coordinates (LPS, mm; ARCHITECTURE §3) next to
the simulated heart: its columns ``[X, Y, N]`` are the row direction ``X``, the
column direction ``Y`` and the normal ``N = X × Y``. One cell per pixel: pixel
(row r, col c) is the cell whose centre is ``P + c Δc X + r Δr Y``, so the plane's
corners are the outer corners of the corner pixels, ``P - ½Δc X - ½Δr Y`` and so on.
Cell data: the pixel values (``intensity`` for images, ``label`` for label maps) and
``slice_id``; a slice whose intensities are all integers of 16 bits (DICOM's stored
values) keeps them as uint16/int16, else float32. Files are VTK XML, appended raw zlib
(:mod:`heartsteer.io._vtkxml`). ParaView 5.10 or later honours the direction matrix.

:func:`read_planes` takes either a patient folder (DICOM, NIfTI or PNG, read with the
image readers) or a ``heartsteer segment`` output folder (geometry from
``guidepoints/SliceInfoFile.txt`` and the label maps of ``labels.nii.gz``).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import check_slice_geometry
from heartsteer.io._vtkxml import write_xml
from heartsteer.io.atomic import atomic_dir, atomic_path

__all__ = ["ImagePlane", "detect_format", "plane_corners", "planes_from_segment", "planes_from_stack",
           "read", "read_planes", "write"]

#: Image formats :func:`read_planes` reads from a patient folder (ARCHITECTURE §4).
FORMATS = ("dicom", "nifti", "png")


@dataclass(frozen=True, eq=False)
class ImagePlane:
    """One slice's pixels over the frames, with its patient geometry.

    Attributes
    ----------
    slice_id : int
    position : ndarray of shape (3,), mm
        Patient position (LPS) of the centre of pixel (0, 0).
    orientation : ndarray of shape (6,)
        Row direction ``X`` then column direction ``Y``.
    pixel_spacing : ndarray of shape (2,), mm
        ``(Δr, Δc)``.
    images : ndarray of shape (F, rows, cols), float32
        Pixel values per frame.
    frame_times : ndarray of shape (F,), s
    kind : str
        ``"intensity"`` (image) or ``"label"`` (ACDC label codes).
    """

    slice_id: int
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    pixel_spacing: NDArray[np.float64]
    images: NDArray[np.float32]
    frame_times: NDArray[np.float64]
    kind: str = "intensity"

    def __post_init__(self) -> None:
        where = f"image plane of slice {self.slice_id}"
        pos, ori, sp = check_slice_geometry(where, self.position, self.orientation, self.pixel_spacing)
        images = np.asarray(self.images, np.float32)
        if images.ndim != 3 or min(images.shape) < 1:
            raise InputError(f"{where}: images must have shape (frames, rows, cols), got {images.shape}")
        ft = np.asarray(self.frame_times, float).reshape(-1)
        if ft.shape != (images.shape[0],) or not np.all(np.isfinite(ft)):
            raise InputError(f"{where}: {ft.size} frame times for {images.shape[0]} frames")
        if self.kind not in ("intensity", "label"):
            raise InputError(f"{where}: kind must be 'intensity' or 'label', got {self.kind!r}")
        object.__setattr__(self, "slice_id", int(self.slice_id))
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "pixel_spacing", sp)
        object.__setattr__(self, "images", images)
        object.__setattr__(self, "frame_times", ft)

    @property
    def n_frames(self) -> int:
        return int(self.images.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return int(self.images.shape[1]), int(self.images.shape[2])

    @property
    def axes(self) -> NDArray[np.float64]:
        """(3, 3) matrix whose columns are ``X``, ``Y`` and ``N = X × Y``."""
        x, y = self.orientation[:3], self.orientation[3:]
        n = np.cross(x, y)
        return np.stack([x, y, n / np.linalg.norm(n)], axis=1)


def plane_corners(plane: ImagePlane) -> NDArray[np.float64]:
    """Patient positions (mm) of the four outer pixel corners, shape (4, 3).

    In order: before pixel (0, 0), after pixel (0, cols-1), after pixel (rows-1, cols-1),
    after pixel (rows-1, 0) (i.e. row/col coordinates (-½, -½), (-½, cols-½),
    (rows-½, cols-½), (rows-½, -½)).
    """
    rows, cols = plane.shape
    rc = np.array([[-0.5, -0.5], [-0.5, cols - 0.5], [rows - 0.5, cols - 0.5], [rows - 0.5, -0.5]])
    dr, dc = plane.pixel_spacing
    x, y = plane.orientation[:3], plane.orientation[3:]
    return plane.position + (rc[:, 1:2] * dc) * x + (rc[:, 0:1] * dr) * y


def planes_from_stack(stack) -> list[ImagePlane]:
    """The planes of a :class:`~heartsteer.imaging.stack.SliceStack` (its intensities)."""
    return [ImagePlane(s.slice_id, s.position, s.orientation, s.pixel_spacing, s.images, s.frame_times)
            for s in stack.slices]


def planes_from_segment(folder: str | os.PathLike[str], *, frame_times: ArrayLike | None = None) -> list[ImagePlane]:
    """The label maps of a ``heartsteer segment`` folder as planes.

    Parameters
    ----------
    folder : path-like
        Holds ``guidepoints/SliceInfoFile.txt`` and ``labels.nii.gz`` (slices in the
        order of SliceInfoFile.txt, as ``heartsteer segment`` writes them).
    frame_times : array_like of shape (F,), s, optional
        Default: frames spread evenly over 1 s (the label file stores no times).
    """
    from heartsteer.io import gpfile, nifti

    folder = Path(folder)
    info_path = folder / "guidepoints" / "SliceInfoFile.txt"
    label_path = folder / "labels.nii.gz"
    for p in (info_path, label_path):
        if not p.is_file():
            raise InputError(f"{folder}: not a segment folder ({p.relative_to(folder)} is missing)")
    infos = gpfile.read_slice_info(info_path)
    labels = nifti.read_label_volume(label_path)
    if labels.shape[0] != len(infos):
        raise InputError(f"{label_path}: {labels.shape[0]} slices but SliceInfoFile.txt has {len(infos)}")
    n_frames = labels.shape[1]
    ft = (np.arange(n_frames) / n_frames if frame_times is None
          else np.asarray(frame_times, float).reshape(-1))
    if ft.shape != (n_frames,):
        raise InputError(f"{label_path}: {n_frames} frames but {ft.size} frame times")
    return [ImagePlane(info.slice_id, info.position, info.orientation, info.pixel_spacing,
                       labels[k].astype(np.float32), ft, kind="label") for k, info in enumerate(infos)]


def detect_format(path: str | os.PathLike[str]) -> str:
    """``"segment"``, ``"nifti"``, ``"png"`` or ``"dicom"`` for a folder, from what it holds."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: image folder not found")
    if path.is_file():
        if path.name.endswith((".nii", ".nii.gz")):
            return "nifti"
        raise InputError(f"{path}: give a folder of images (DICOM, NIfTI, PNG) or a segment folder")
    if (path / "guidepoints" / "SliceInfoFile.txt").is_file() and (path / "labels.nii.gz").is_file():
        return "segment"
    if any(path.glob("*_4d.nii*")):
        return "nifti"
    if (path / "geometry.json").is_file():
        return "png"
    return "dicom"


def read_planes(path: str | os.PathLike[str], *, format: str | None = None,
                patient_id: str = "patient") -> list[ImagePlane]:
    """Image planes from a patient folder or a segment folder.

    Parameters
    ----------
    path : path-like
    format : {"dicom", "nifti", "png", "segment"}, optional
        Default: :func:`detect_format`.
    patient_id : str
        Passed to the image readers (never written by this module).
    """
    fmt = format or detect_format(path)
    if fmt == "segment":
        return planes_from_segment(path)
    if fmt == "nifti":
        from heartsteer.io import nifti

        stack = nifti.read(path, patient_id=patient_id)
    elif fmt == "dicom":
        from heartsteer.io import dicom

        stack = dicom.read(path, patient_id=patient_id)
    elif fmt == "png":
        from heartsteer.io import png

        stack = png.read(path, patient_id=patient_id)
    else:
        raise InputError(f"image format must be one of dicom, nifti, png, segment, got {fmt!r}")
    return planes_from_stack(stack)


def _pixel_dtype(images: NDArray) -> np.dtype:
    """uint16 or int16 when every pixel of every frame is such an integer (DICOM's and most
    NIfTI's stored values): the same numbers in half the bytes of float32, which compress
    better too; else the images' own dtype. One dtype per slice, so that ParaView sees the
    same array type in every frame."""
    v = np.asarray(images)
    if v.size and np.issubdtype(v.dtype, np.floating) and np.all(np.isfinite(v)) and np.all(v == np.round(v)):
        lo, hi = float(v.min()), float(v.max())
        for dtype in (np.uint16, np.int16):
            info = np.iinfo(dtype)
            if info.min <= lo and hi <= info.max:
                return np.dtype(dtype)
    return v.dtype


def _image_data(plane: ImagePlane, frame: int, dtype=None):
    import pyvista as pv

    rows, cols = plane.shape
    dr, dc = plane.pixel_spacing
    axes = plane.axes
    grid = pv.ImageData(dimensions=(cols + 1, rows + 1, 1), spacing=(dc, dr, 1.0))
    grid.direction_matrix = axes
    # origin: the outer corner of pixel (0, 0), half a pixel before its centre along X and Y
    grid.origin = plane.position - 0.5 * dc * axes[:, 0] - 0.5 * dr * axes[:, 1]
    # cells run with the column index fastest: exactly images[frame] in C order
    values = plane.images[frame].reshape(-1)
    grid.cell_data[plane.kind] = (
        values.astype(np.int32) if plane.kind == "label" else values.astype(dtype or values.dtype)
    )
    grid.cell_data["slice_id"] = np.full(rows * cols, plane.slice_id, np.int32)
    return grid


def write(
    folder: str | os.PathLike[str],
    planes: Sequence[ImagePlane],
    *,
    name: str = "images",
    times: ArrayLike | None = None,
    every: int = 1,
) -> Path:
    """Write the planes as a ParaView series ``folder/{name}.pvd`` (see the module docstring).

    Parameters
    ----------
    folder : path-like
        Output folder (created); the frames go to ``folder/{name}/``, replaced as a whole.
    planes : sequence of ImagePlane
        Same number of frames each.
    name : str
    times : array_like of shape (F,), s, optional
        Time of each frame in the series; default the first plane's frame times. Give the
        frames' simulation times (``frames/time`` of ``register/targets.h5``) to animate
        the planes with a pilot or controlled series.
    every : int
        Write every ``every``-th frame (the last one is always written).

    Returns
    -------
    Path of the ``.pvd`` file.
    """
    import pyvista as pv

    planes = list(planes)
    if not planes:
        raise InputError("image planes: nothing to write")
    n_frames = {p.n_frames for p in planes}
    if len(n_frames) != 1:
        raise InputError(f"image planes: slices have different frame counts {sorted(n_frames)}")
    (n_f,) = n_frames
    t = planes[0].frame_times if times is None else np.asarray(times, float).reshape(-1)
    if t.shape != (n_f,) or not np.all(np.isfinite(t)):
        raise InputError(f"image planes: {t.size} times for {n_f} frames")
    if every < 1:
        raise InputError(f"image planes: every must be >= 1, got {every}")
    if not name or any(ch in name for ch in "/\\") or name.startswith("."):
        raise InputError(f"image planes: bad series name {name!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    frames = sorted(set(range(0, n_f, every)) | {n_f - 1})
    entries = []
    dtypes = [_pixel_dtype(p.images) for p in planes]
    with atomic_dir(folder / name) as tmp:
        for out_index, f in enumerate(frames):
            block = pv.MultiBlock()
            for p, dtype in zip(planes, dtypes):
                block.append(_image_data(p, f, dtype), f"slice_{p.slice_id}")
            fname = f"{name}_{out_index:04d}.vtm"
            write_xml(tmp / fname, block)  # appended raw zlib: lossless, no base64
            entries.append((float(t[f]), f"{name}/{fname}"))
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for time, rel in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(time), group="", part="0", file=rel)
    ET.indent(root)
    pvd = folder / f"{name}.pvd"
    with atomic_path(pvd) as tmp_pvd:
        ET.ElementTree(root).write(tmp_pvd, xml_declaration=True, encoding="utf-8")
    return pvd


def read(path: str | os.PathLike[str]) -> list[ImagePlane]:
    """Read a series of :func:`write` back into planes (frame times from the ``.pvd``).

    Raises
    ------
    InputError
        Unreadable files, or frames that disagree on the slices.
    """
    import pyvista as pv

    from heartsteer.io.vtk import read_pvd

    entries = read_pvd(path)
    if not entries:
        raise InputError(f"{path}: no frames")
    times = np.array([t for t, _ in entries])
    per_slice: dict[int, dict] = {}
    for k, (_, file) in enumerate(entries):
        try:
            block = pv.read(file)
        except Exception as exc:  # VTK readers raise many kinds
            raise InputError(f"{file}: not a readable multiblock ({type(exc).__name__})") from None
        ids = set()
        for grid in block:
            kind = "label" if "label" in grid.cell_data else "intensity"
            sid = int(grid.cell_data["slice_id"][0])
            ids.add(sid)
            nx, ny, _ = (int(d) - 1 for d in grid.dimensions)
            axes = np.asarray(grid.direction_matrix, float)
            dc, dr, _ = (float(s) for s in grid.spacing)
            entry = per_slice.setdefault(sid, {
                "kind": kind, "axes": axes, "spacing": (dr, dc), "images": [],
                "position": np.asarray(grid.origin, float) + 0.5 * dc * axes[:, 0] + 0.5 * dr * axes[:, 1]})
            entry["images"].append(np.asarray(grid.cell_data[kind], np.float32).reshape(ny, nx))
        if k and ids != set(per_slice):
            raise InputError(f"{file}: slices {sorted(ids)} differ from the first frame's {sorted(per_slice)}")
    return [ImagePlane(sid, e["position"], np.r_[e["axes"][:, 0], e["axes"][:, 1]], e["spacing"],
                       np.stack(e["images"]), times, kind=e["kind"]) for sid, e in per_slice.items()]
