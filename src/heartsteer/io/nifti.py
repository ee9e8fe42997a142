"""Cine MRI in the ACDC NIfTI layout (ARCHITECTURE §4), reader and writer.

Layout of a patient folder::

    {id}_4d.nii.gz            image, array axes (x, y, slice, frame)
    Info.cfg                  "ED: n", "ES: n", "NbFrame: n" (1-based frames)
    {id}_frameNN.nii.gz       optional 3-D image of frame NN (ACDC has ED and ES)
    {id}_frameNN_gt.nii.gz    optional label map of frame NN (1-based):
                              0 background, 1 RV cavity, 2 LV myocardium, 3 LV cavity

Geometry
--------
Voxel (i, j, k) maps to RAS mm through the affine; patient LPS is
``x_LPS = -x_RAS, y_LPS = -y_RAS``. Slice k holds ``data[:, :, k, t]`` as its
image **with the first array axis i as the row and the second axis j as the
column**: pixel (row r, col c) of slice k is voxel (i=r, j=c, k). Hence, in
the Slice convention ``P + c Δc X + r Δr Y``: ``P`` is voxel (0, 0, k),
``X`` (along increasing column) is affine column 1 and ``Y`` (along
increasing row) is affine column 0, ``Δr = |affine[:3, 0]|``,
``Δc = |affine[:3, 1]|``. Images are not transposed; visual orientation may
differ from a DICOM viewer's, geometry does not.

Slice ids are ``k + 1``. Slices are ordered base → apex by the stack normal
(:func:`heartsteer.imaging.stack.order_base_to_apex`), except when the affine
is axis-aligned, which means the file carries no scanner orientation (a true
short-axis plane is oblique): then the file order k = 0, 1, ... is kept, the
ACDC convention of slice 0 at the base.

Frame times: pixdim[4] in ms when it is > 1, else ``cardiac_period`` split evenly.
"""

from __future__ import annotations

import gzip
import os
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack, order_base_to_apex
from heartsteer.io.atomic import atomic_dir

__all__ = ["find_image", "read", "read_info", "read_label_volume", "read_labels", "write", "write_label_volume"]

_LPS = np.diag([-1.0, -1.0, 1.0])  # RAS <-> LPS (its own inverse)
_FRAME_GT = re.compile(r"^(?P<id>.+)_frame(?P<n>\d+)_gt\.nii(\.gz)?$")


def _nib():
    import nibabel  # local: only this module needs nibabel

    return nibabel


def find_image(path: str | os.PathLike[str]) -> Path:
    """The ``{id}_4d.nii[.gz]`` file of a patient folder (or the file itself).

    Raises
    ------
    InputError
        None or several 4-D images in the folder.
    """
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise InputError(f"{path}: NIfTI patient folder not found")
    found = sorted(p for p in path.iterdir() if re.search(r"_4d\.nii(\.gz)?$", p.name))
    if not found:
        raise InputError(f"{path}: no {{id}}_4d.nii.gz image (ACDC layout)")
    if len(found) > 1:
        raise InputError(f"{path}: several 4-D images: {', '.join(p.name for p in found)}")
    return found[0]


def _patient_prefix(image: Path) -> str:
    return re.sub(r"_4d\.nii(\.gz)?$", "", image.name)


def read_info(path: str | os.PathLike[str]) -> dict[str, int]:
    """Read an ACDC ``Info.cfg``.

    Returns
    -------
    dict
        The integer fields present among ``ED``, ``ES``, ``NbFrame`` (as
        written: 1-based frames). Other keys (Group, Height, Weight) are not read.

    Raises
    ------
    InputError
        Unreadable file or a non-integer value (the message names the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    out: dict[str, int] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        if ":" not in line:
            continue
        key, value = (s.strip() for s in line.split(":", 1))
        if key in ("ED", "ES", "NbFrame"):
            try:
                out[key] = int(float(value))
            except ValueError:
                raise InputError(f"{path} line {lineno}: {key} must be an integer, got {value!r}") from None
    return out


def _affine_lps(img, where: str) -> NDArray[np.float64]:
    a = np.asarray(img.affine, float)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise InputError(f"{where}: invalid affine")
    out = a.copy()
    out[:3, :] = _LPS @ a[:3, :]
    return out


def _axis_aligned(a: NDArray[np.float64]) -> bool:
    r = a[:3, :3] / np.linalg.norm(a[:3, :3], axis=0)
    return bool(np.all((np.abs(r) < 1e-6) | (np.abs(np.abs(r) - 1) < 1e-6)))


def read(
    path: str | os.PathLike[str],
    *,
    patient_id: str | None = None,
    cardiac_period: float = 1.0,
) -> SliceStack:
    """Read a patient in the ACDC layout.

    Parameters
    ----------
    path : path-like
        The patient folder (or its ``{id}_4d.nii.gz``).
    patient_id : str, optional
        Stored in the stack; default the ``{id}`` of the file name.
    cardiac_period : float, default 1.0
        s; frame times are spread over it when pixdim[4] is not > 1 ms.

    Returns
    -------
    SliceStack
        Base → apex; ``ed_frame``/``es_frame`` from Info.cfg (0-based).
        ``extra["labels"]``: the label maps found, ``{frame (0-based): uint8
        array of shape (slices, rows, cols)}`` with slices in stack order;
        ``extra["nifti_slice_index"]``: k of each stack slice.

    Raises
    ------
    InputError
        Missing or unreadable files, a single frame, inconsistent Info.cfg or
        label maps (the message names the file).
    """
    if not (np.isfinite(cardiac_period) and cardiac_period > 0):
        raise ValueError(f"cardiac_period must be a positive number of seconds, got {cardiac_period!r}")
    image = find_image(path)
    folder = image.parent
    prefix = _patient_prefix(image)
    nib = _nib()
    try:
        img = nib.load(str(image))
        data = np.asarray(img.dataobj, dtype=np.float32)
    except Exception as exc:
        raise InputError(f"{image}: cannot read NIfTI image ({type(exc).__name__}: {exc})") from None
    if data.ndim == 3 or (data.ndim == 4 and data.shape[3] == 1):
        raise InputError(f"{image}: a single frame; a cine needs (x, y, slice, frame) with several frames")
    if data.ndim != 4:
        raise InputError(f"{image}: expected 4 axes (x, y, slice, frame), got shape {data.shape}")
    nx, ny, nz, nt = data.shape
    a = _affine_lps(img, str(image))
    v_row, v_col = a[:3, 0], a[:3, 1]
    dr, dc = float(np.linalg.norm(v_row)), float(np.linalg.norm(v_col))
    if dr <= 0 or dc <= 0:
        raise InputError(f"{image}: affine has a zero in-plane axis")
    if abs(v_row @ v_col) / (dr * dc) > 1e-3:
        raise InputError(f"{image}: affine in-plane axes are not perpendicular (sheared); cannot map to slices")
    zooms = img.header.get_zooms()
    dt = float(zooms[3]) if len(zooms) > 3 else 0.0
    times = np.arange(nt) * (dt / 1000.0 if dt > 1 else cardiac_period / nt)

    info_path = folder / "Info.cfg"
    info = read_info(info_path) if info_path.is_file() else {}
    if "NbFrame" in info and info["NbFrame"] != nt:
        raise InputError(f"{info_path}: NbFrame {info['NbFrame']} but {image.name} has {nt} frames")
    for key in ("ED", "ES"):
        if key in info and not 1 <= info[key] <= nt:
            raise InputError(f"{info_path}: {key} {info[key]} is outside frames 1..{nt}")
    ed = info["ED"] - 1 if "ED" in info else 0
    es = info["ES"] - 1 if "ES" in info else None

    slices = []
    for k in range(nz):
        pos = a[:3, :3] @ np.array([0.0, 0.0, k]) + a[:3, 3]
        slices.append(
            Slice(
                slice_id=k + 1,
                images=np.moveaxis(data[:, :, k, :], 2, 0),
                position=pos,
                orientation=np.concatenate([v_col / dc, v_row / dr]),
                pixel_spacing=np.array([dr, dc]),
                frame_times=times,
                source=f"{image.name} slice k={k}",
                meta={"image_file": f"{prefix}_4d_slice{k + 1:02d}", "view": "SAX", "nifti_k": k},
            )
        )
    ordered = slices if _axis_aligned(a) else order_base_to_apex(slices)
    order_k = [s.meta["nifti_k"] for s in ordered]
    labels = {f: vol[order_k] for f, vol in read_labels(folder, shape=(nx, ny, nz), prefix=prefix).items()}
    bad = sorted(f + 1 for f in labels if f >= nt)
    if bad:
        raise InputError(f"{folder}: label maps for frame(s) {bad} but the image has {nt} frames")
    return SliceStack(
        ordered,
        patient_id=patient_id or prefix,
        ed_frame=ed,
        es_frame=es,
        extra={"format": "nifti", "labels": labels, "nifti_slice_index": order_k},
    )


def read_labels(
    folder: str | os.PathLike[str], *, shape: tuple[int, int, int] | None = None, prefix: str | None = None
) -> dict[int, NDArray[np.uint8]]:
    """Read the ``{id}_frameNN_gt.nii.gz`` label maps of a patient folder.

    Parameters
    ----------
    folder : path-like
    shape : (x, y, slices), optional
        Required array shape (that of the 4-D image's first three axes).
    prefix : str, optional
        Only files of this ``{id}``.

    Returns
    -------
    dict
        ``{frame (0-based): uint8 array of shape (slices, rows, cols)}`` in file
        order k (row = array axis 0, as for the images).

    Raises
    ------
    InputError
        A label map that cannot be read, has the wrong shape or labels outside 0..3.
    """
    folder = Path(folder)
    nib = _nib()
    out: dict[int, NDArray[np.uint8]] = {}
    for p in sorted(folder.iterdir()):
        m = _FRAME_GT.match(p.name)
        if not m or (prefix is not None and m.group("id") != prefix):
            continue
        frame = int(m.group("n")) - 1
        if frame < 0:
            raise InputError(f"{p}: frame numbers are 1-based")
        try:
            vol = np.asarray(nib.load(str(p)).dataobj)
        except Exception as exc:
            raise InputError(f"{p}: cannot read label map ({type(exc).__name__})") from None
        if vol.ndim == 4 and vol.shape[3] == 1:
            vol = vol[..., 0]
        if shape is not None and vol.shape != tuple(shape):
            raise InputError(f"{p}: label map shape {vol.shape} differs from the image's {tuple(shape)}")
        if not np.all(np.isfinite(vol)) or np.any(vol != np.round(vol)) or vol.min() < 0 or vol.max() > 3:
            raise InputError(f"{p}: labels must be 0 (background), 1 (RV), 2 (LV myocardium), 3 (LV cavity)")
        if frame in out:
            raise InputError(f"{p}: a second label map for frame {frame + 1}")
        out[frame] = np.ascontiguousarray(np.moveaxis(vol.astype(np.uint8), 2, 0))
    return out


# ---------------------------------------------------------------- writer


def _stack_affine_lps(slices: list[Slice], grid_tolerance: float = 0.01) -> NDArray[np.float64]:
    s0 = slices[0]
    for s in slices[1:]:
        if s.shape != s0.shape:
            raise ValueError(f"NIfTI needs one matrix size: slice {s.slice_id} is {s.shape}, slice {s0.slice_id} "
                             f"{s0.shape}")
        if (
            np.abs(s.orientation - s0.orientation).max() > 1e-6
            or np.abs(s.pixel_spacing - s0.pixel_spacing).max() > 1e-6
        ):
            raise ValueError(f"NIfTI needs parallel slices of one pixel grid: slice {s.slice_id} differs from "
                             f"{s0.slice_id}")
    origin = s0.position
    if len(slices) > 1:
        # least-squares grid: DICOM positions are rounded to a few micrometres
        k = np.arange(len(slices), dtype=float)
        pos = np.array([s.position for s in slices])
        step, origin = np.polyfit(k, pos, 1)
        for kk, s in enumerate(slices):
            off = np.abs(s.position - (origin + kk * step)).max()
            if off > grid_tolerance:
                raise ValueError(f"NIfTI needs evenly spaced slices: slice {s.slice_id} is {off:.3g} mm off the grid")
    else:
        step = s0.normal * (s0.thickness or 1.0)
    a = np.eye(4)
    a[:3, 0] = s0.col_direction * s0.pixel_spacing[0]
    a[:3, 1] = s0.row_direction * s0.pixel_spacing[1]
    a[:3, 2] = step
    a[:3, 3] = origin
    return a


def _to_ras(a_lps: NDArray[np.float64]) -> NDArray[np.float64]:
    a = a_lps.copy()
    a[:3, :] = _LPS @ a_lps[:3, :]
    return a


def _save_gz(img, path: Path) -> None:
    # gzip ourselves with mtime 0, so that the same data gives the same bytes
    path.write_bytes(gzip.compress(img.to_bytes(), compresslevel=6, mtime=0))


def _image_dtype(arrays: list[NDArray]) -> type:
    lo = min(float(a.min()) for a in arrays)
    hi = max(float(a.max()) for a in arrays)
    integral = all(np.all(np.equal(np.round(a), a)) for a in arrays)
    if integral and 0 <= lo and hi <= 255:
        return np.uint8
    if integral and -32768 <= lo and hi <= 32767:
        return np.int16
    return np.float32


def write(
    stack: SliceStack,
    out_dir: str | os.PathLike[str],
    *,
    patient_id: str,
    labels: dict[int, NDArray[np.integer]] | None = None,
    ed_frame: int | None = None,
    es_frame: int | None = None,
    frame_images: bool = True,
) -> Path:
    """Write a stack in the ACDC layout (atomically replacing ``out_dir``).

    Parameters
    ----------
    stack : SliceStack
        Parallel, evenly spaced slices of one pixel grid (positions within
        0.01 mm of a regular grid); slice k of the file is ``stack.slices[k]``. NIfTI has one
        time axis: the first slice's mean frame step is written as pixdim[4] (ms).
    out_dir : path-like
    patient_id : str
        The ``{id}`` of the file names.
    labels : dict, optional
        ``{frame (0-based): array of shape (slices, rows, cols)}`` in ACDC codes,
        written as ``{id}_frameNN_gt.nii.gz``.
    ed_frame, es_frame : int, optional
        0-based; default those of the stack. Written 1-based to Info.cfg.
    frame_images : bool, default True
        Also write ``{id}_frameNN.nii.gz`` for ED and ES, as ACDC does.

    Returns
    -------
    Path
        ``out_dir``.
    """
    if not isinstance(patient_id, str) or not re.fullmatch(r"[A-Za-z0-9._-]+", patient_id or ""):
        raise ValueError(f"patient_id must be a word of letters, digits, '.', '_' or '-', got {patient_id!r}")
    nib = _nib()
    slices = list(stack.slices)
    a_ras = _to_ras(_stack_affine_lps(slices))
    nt = stack.n_frames
    ft = slices[0].frame_times
    dt_ms = float(np.diff(ft).mean() * 1000.0) if nt > 1 else 0.0
    data = np.stack([s.images for s in slices], axis=0)  # (z, t, rows, cols)
    data = np.transpose(data, (2, 3, 0, 1))  # (x=rows, y=cols, z, t)
    dtype = _image_dtype([data])
    ed = stack.ed_frame if ed_frame is None else ed_frame
    es = stack.es_frame if es_frame is None else es_frame
    for name, f in (("ed_frame", ed), ("es_frame", es)):
        if f is not None and not 0 <= f < nt:
            raise ValueError(f"{name} {f} is outside frames 0..{nt - 1}")

    def image(arr: NDArray, *, four_d: bool, dtype_=dtype):
        img = nib.Nifti1Image(np.asarray(arr, dtype=dtype_), a_ras)
        img.set_sform(a_ras, code=1)
        img.set_qform(a_ras, code=1)
        img.header.set_xyzt_units("mm", "msec")
        if four_d:
            zooms = (*img.header.get_zooms()[:3], dt_ms)
            img.header.set_zooms(zooms)
        return img

    with atomic_dir(out_dir) as tmp:
        _save_gz(image(data, four_d=True), tmp / f"{patient_id}_4d.nii.gz")
        lines = []
        if ed is not None:
            lines.append(f"ED: {ed + 1}")
        if es is not None:
            lines.append(f"ES: {es + 1}")
        lines.append(f"NbFrame: {nt}")
        (tmp / "Info.cfg").write_text("\n".join(lines) + "\n", encoding="utf-8")
        if frame_images:
            for f in sorted({x for x in (ed, es) if x is not None}):
                _save_gz(image(data[..., f], four_d=False), tmp / f"{patient_id}_frame{f + 1:02d}.nii.gz")
        for f, lab in sorted((labels or {}).items()):
            lab = np.asarray(lab)
            if not 0 <= f < nt:
                raise ValueError(f"labels given for frame {f}, outside 0..{nt - 1}")
            if lab.shape != (len(slices), *slices[0].shape):
                raise ValueError(
                    f"labels of frame {f} have shape {lab.shape}, expected {(len(slices), *slices[0].shape)}"
                )
            if lab.min() < 0 or lab.max() > 3:
                raise ValueError(f"labels of frame {f} must be in 0..3")
            _save_gz(image(np.moveaxis(lab, 0, 2), four_d=False, dtype_=np.uint8),
                     tmp / f"{patient_id}_frame{f + 1:02d}_gt.nii.gz")
    return Path(out_dir)


def write_label_volume(
    stack: SliceStack, path: str | os.PathLike[str], labels: NDArray[np.integer], *,
    grid_tolerance: float = 0.01,
) -> Path:
    """Write all label maps of a stack as one 4-D NIfTI (atomically).

    Parameters
    ----------
    stack : SliceStack
        Gives the geometry (as :func:`write`: slice k = ``stack.slices[k]``).
    path : path-like
        ``.nii.gz`` file.
    labels : ndarray of shape (slices, frames, rows, cols)
        ACDC codes 0 ... 3.
    grid_tolerance : float, mm
        How far a slice may sit from the least-squares regular slice grid that
        the NIfTI affine describes (scanner positions are rounded; a segmented
        real stack may be a little uneven).

    Returns
    -------
    Path

    Notes
    -----
    The array is stored as (x = row, y = column, slice, frame), uint8, with the
    affine of :func:`write` and pixdim[4] the frame step in ms.
    """
    from heartsteer.io.atomic import atomic_path

    nib = _nib()
    lab = np.asarray(labels)
    expected = (len(stack), stack.n_frames, *stack.slices[0].shape)
    if lab.shape != expected:
        raise ValueError(f"labels have shape {lab.shape}, expected (slices, frames, rows, cols) = {expected}")
    if lab.size and (lab.min() < 0 or lab.max() > 3):
        raise ValueError("labels must be ACDC codes 0 ... 3")
    a_ras = _to_ras(_stack_affine_lps(list(stack.slices), grid_tolerance))
    img = nib.Nifti1Image(np.transpose(lab, (2, 3, 0, 1)).astype(np.uint8), a_ras)
    img.set_sform(a_ras, code=1)
    img.set_qform(a_ras, code=1)
    img.header.set_xyzt_units("mm", "msec")
    ft = stack.slices[0].frame_times
    dt_ms = float(np.diff(ft).mean() * 1000.0) if len(ft) > 1 else 0.0
    img.header.set_zooms((*img.header.get_zooms()[:3], dt_ms))
    path = Path(path)
    with atomic_path(path) as tmp:
        _save_gz(img, tmp)
    return path


def read_label_volume(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read a file of :func:`write_label_volume`.

    Returns
    -------
    ndarray of shape (slices, frames, rows, cols), uint8
        Slices in file order k.

    Raises
    ------
    InputError
        Unreadable file, not 4-D, or labels outside 0 ... 3.
    """
    path = Path(path)
    try:
        vol = np.asarray(_nib().load(str(path)).dataobj)
    except Exception as exc:
        raise InputError(f"{path}: cannot read label volume ({type(exc).__name__})") from None
    if vol.ndim != 4:
        raise InputError(f"{path}: expected a 4-D label volume (x, y, slice, frame), got shape {vol.shape}")
    if vol.size and (vol.min() < 0 or vol.max() > 3 or np.any(vol != np.round(vol))):
        raise InputError(f"{path}: labels must be 0 (background), 1 (RV), 2 (LV myocardium), 3 (LV cavity)")
    return np.ascontiguousarray(np.transpose(vol.astype(np.uint8), (2, 3, 0, 1)))
