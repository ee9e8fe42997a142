"""Cine MRI from DICOM folders (ARCHITECTURE §4), and a writer for synthetic patients.

Reading
-------
:func:`read_study` walks a folder recursively (any file names) and returns
every cine slice; :func:`read` returns its short-axis :class:`SliceStack`.

1. Headers are read first, pixel data later and only for the slices used.
   Files that are not DICOM are skipped unless their name ends in ``.dcm``,
   ``.dicom`` or ``.ima`` (then they are reported as unreadable); objects
   without an image (reports, presentation states, DICOMDIR) and secondary
   captures are skipped. Enhanced (multi-frame) MR files are split into frames.
2. Images are grouped into slices by SeriesInstanceUID + ImagePositionPatient
   (+ ImageOrientationPatient). Frames are sorted by TriggerTime, else by
   InstanceNumber; frame times are TriggerTime / 1000 (s), else the cardiac
   period (NominalInterval, else ``cardiac_period``) split evenly.
3. A slice is a cine when it has at least two frames with distinct trigger
   times and its series is not a localizer, mapping, perfusion, late
   enhancement or flow series (by ImageType / SeriesDescription). Other
   slices are listed in :attr:`DicomStudy.skipped`.
4. The short-axis stack is the orientation cluster with the most distinct
   slice positions: for each cine slice the slices whose normal is within
   ``sax_angle`` (30°) of it; then the mean normal of the best cluster, and
   every cine slice within 30° of that mean normal. It needs at least two
   positions (long-axis series have one position each). Two short-axis slices
   in the same plane (a repeated acquisition) keep the later series.
5. Slices are ordered base → apex along the stack normal, the apex lying to
   the patient's left, anterior and inferior
   (:func:`heartsteer.imaging.stack.order_base_to_apex`).

Slice ids
---------
Every cine slice of the study (short and long axis) gets id 1, 2, ... in the
order of (SeriesNumber, lowest InstanceNumber, position along its normal).
This is the numbering of biv-me's SliceInfoFile.txt: for the reference study
``bivme-patient1`` the series numbers are Se11 = 7001, Se1 = 8001, ...,
Se5 = 12001, Se6 = 14001, Se7 = 16001, Se8 = 17001, Se9 = 19001, Se10 = 22001,
so the short-axis stack Se11, Se1 ... Se5 (base → apex) has ids 1 ... 6 and the
long-axis series Se6, Se7, Se8, Se9, Se10 have ids 7 ... 11, exactly as in its
SliceInfoFile.txt. Contours written with these ids compare with the reference
GP files slice by slice. Single-frame and other non-cine series do not take ids.

Privacy
-------
Only geometry, timing, pixel data, SeriesNumber and file names (relative to
the folder read) enter the returned structures. Patient names, ids, birth
dates, UIDs and free-text descriptions are never stored, logged or put in
messages; errors name files and slices only.

Writing
-------
:func:`write` writes each slice of a stack as one MR series (SeriesNumber =
slice id, so the reader gives the same ids when they are 1 ... n), one file per
frame: ``{out_dir}/slice_{id:03d}/frame_{t:03d}.dcm``. UIDs are derived
deterministically from the patient id; PatientName = PatientID = the patient
id; no birth date or other personal data.
"""

from __future__ import annotations

import logging
import os
import uuid
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack, mean_normal, order_base_to_apex
from heartsteer.io.atomic import atomic_dir

__all__ = ["DicomStudy", "read", "read_study", "write"]

log = logging.getLogger(__name__)

_DICOM_SUFFIXES = {".dcm", ".dicom", ".ima"}
_SECONDARY_CAPTURE = "1.2.840.10008.5.1.4.1.1.7"
#: Words of a SeriesDescription (lower case) that mark a series as not a cine.
_NON_CINE_WORDS = (
    "localizer", "localiser", "scout", "survey", "molli", "t1map", "t1_map", "t2map", "t2_map",
    "mapping", "perf", "psir", "lge", "flow", "haste",
)
_MR_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.4"
#: MR Image, Enhanced MR Image, Enhanced MR Color Image, Legacy Converted Enhanced MR Image Storage.
_MR_IMAGE_CLASSES = {_MR_IMAGE_STORAGE, f"{_MR_IMAGE_STORAGE}.1", f"{_MR_IMAGE_STORAGE}.3", f"{_MR_IMAGE_STORAGE}.4"}


@dataclass
class _Image:
    """Header facts of one image (one file, or one frame of a multi-frame file)."""

    path: Path
    rel: str
    frame_index: int | None
    series_key: str  # SeriesInstanceUID: used for grouping only, never stored
    series_number: int | None
    instance_number: int | None
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    spacing: NDArray[np.float64]
    rows: int
    cols: int
    trigger_time: float | None  # ms
    thickness: float | None
    nominal_interval: float | None  # ms
    non_cine_reason: str | None


@dataclass
class _Group:
    images: list[_Image]
    problem: str | None = None
    slice_id: int = 0

    @property
    def first(self) -> _Image:
        return self.images[0]

    @property
    def normal(self) -> NDArray[np.float64]:
        o = self.first.orientation
        n = np.cross(o[:3], o[3:])
        return n / np.linalg.norm(n)

    def where(self) -> str:
        sn = self.first.series_number
        series = f"series {sn}" if sn is not None else "series without SeriesNumber"
        if self.slice_id:
            return f"slice {self.slice_id} ({series}, {self.first.rel})"
        return f"{series} ({self.first.rel})"


@dataclass(frozen=True, eq=False)
class DicomStudy:
    """All cine slices of a DICOM folder.

    Attributes
    ----------
    short_axis : SliceStack
        The short-axis stack, base → apex.
    long_axis : list of Slice
        The other cine slices (``meta["view"] == "LAX"``), by slice id; empty
        when read with ``long_axis=False``.
    skipped : list of (str, str)
        Files or slices left out, with the reason (file paths relative to the
        folder read).
    """

    short_axis: SliceStack
    long_axis: list[Slice] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    @property
    def slices(self) -> list[Slice]:
        """Short- and long-axis slices, by slice id."""
        return sorted([*self.short_axis.slices, *self.long_axis], key=lambda s: s.slice_id)


# ---------------------------------------------------------------- header pass


def _pydicom():
    import pydicom  # local: core code must not need pydicom to import heartsteer

    return pydicom


def _float_list(value, n: int) -> NDArray[np.float64] | None:
    if value is None:
        return None
    try:
        arr = np.array([float(v) for v in value], float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == (n,) and np.all(np.isfinite(arr)) else None


def _opt_float(value) -> float | None:
    if value is None or value == "":
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _opt_int(value) -> int | None:
    v = _opt_float(value)
    return int(round(v)) if v is not None else None


def _non_cine_reason(ds) -> str | None:
    image_type = [str(v).upper() for v in (ds.get("ImageType") or [])]
    if "LOCALIZER" in image_type:
        return "localizer"
    if "PHASE" in image_type or (len(image_type) > 2 and image_type[2] == "P"):
        return "phase image"
    desc = str(ds.get("SeriesDescription", "") or "").lower()
    for word in _NON_CINE_WORDS:
        if word in desc:
            return f"series description marks a non-cine acquisition ({word})"
    return None


def _item(seq_owner, keyword: str):
    seq = seq_owner.get(keyword) if seq_owner is not None else None
    return seq[0] if seq else None


def _frame_value(per_frame, shared, seq: str, attr: str):
    for owner in (per_frame, shared):
        item = _item(owner, seq)
        if item is not None and attr in item:
            return item.get(attr)
    return None


def _header_images(path: Path, rel: str, ds) -> list[_Image]:
    """The images of one dataset (one, or one per frame of an enhanced file)."""
    where = f"{rel}" + (f" (series {ds.get('SeriesNumber')})" if ds.get("SeriesNumber") is not None else "")
    series_key = str(ds.get("SeriesInstanceUID", "") or f"no-uid:{path.parent}")
    series_number = _opt_int(ds.get("SeriesNumber"))
    non_cine = _non_cine_reason(ds)
    rows, cols = _opt_int(ds.get("Rows")), _opt_int(ds.get("Columns"))
    n_frames = _opt_int(ds.get("NumberOfFrames")) or 1
    per_frame_seq = ds.get("PerFrameFunctionalGroupsSequence")
    if per_frame_seq is not None and n_frames >= 1:
        shared = _item(ds, "SharedFunctionalGroupsSequence")
        out = []
        for f in range(n_frames):
            pf = per_frame_seq[f] if f < len(per_frame_seq) else None
            pos = _float_list(_frame_value(pf, shared, "PlanePositionSequence", "ImagePositionPatient"), 3)
            ori = _float_list(_frame_value(pf, shared, "PlaneOrientationSequence", "ImageOrientationPatient"), 6)
            sp = _float_list(_frame_value(pf, shared, "PixelMeasuresSequence", "PixelSpacing"), 2)
            _check_geometry(where + f" frame {f + 1}", pos, ori, sp)
            tt = _opt_float(_frame_value(pf, shared, "CardiacSynchronizationSequence",
                                         "NominalCardiacTriggerDelayTime"))
            temporal = _opt_int(_frame_value(pf, shared, "FrameContentSequence", "TemporalPositionIndex"))
            th = _opt_float(_frame_value(pf, shared, "PixelMeasuresSequence", "SliceThickness"))
            out.append(
                _Image(path, f"{rel}#{f + 1}", f, series_key, series_number,
                       temporal if temporal is not None else f + 1, pos, ori, sp, rows, cols, tt, th,
                       _opt_float(ds.get("NominalInterval")), non_cine)
            )
        return out
    pos = _float_list(ds.get("ImagePositionPatient"), 3)
    ori = _float_list(ds.get("ImageOrientationPatient"), 6)
    sp = _float_list(ds.get("PixelSpacing"), 2)
    _check_geometry(where, pos, ori, sp)
    return [
        _Image(path, rel, None, series_key, series_number, _opt_int(ds.get("InstanceNumber")), pos, ori, sp,
               rows, cols, _opt_float(ds.get("TriggerTime")), _opt_float(ds.get("SliceThickness")),
               _opt_float(ds.get("NominalInterval")), non_cine)
    ]


def _check_geometry(where: str, pos, ori, sp) -> None:
    missing = [name for name, v in (("ImagePositionPatient", pos), ("ImageOrientationPatient", ori),
                                    ("PixelSpacing", sp)) if v is None]
    if missing:
        raise InputError(
            f"{where}: missing or invalid {', '.join(missing)}; cine images need ImagePositionPatient, "
            f"ImageOrientationPatient and PixelSpacing to place them in the patient"
        )
    x, y = ori[:3], ori[3:]
    if abs(np.linalg.norm(x) - 1) > 1e-2 or abs(np.linalg.norm(y) - 1) > 1e-2 or abs(x @ y) > 1e-2:
        raise InputError(f"{where}: ImageOrientationPatient {ori.tolist()} is not two orthonormal directions")
    if np.any(sp <= 0):
        raise InputError(f"{where}: PixelSpacing {sp.tolist()} must be positive")


def _classify(path: Path, rel: str, ds) -> list[_Image] | str:
    """The images of a dataset, or why it holds none."""
    if len(ds) == 0:
        raise InputError(f"{rel}: corrupt DICOM file (no data elements after the preamble)")
    if ds.get("Rows") is None or ds.get("Columns") is None:
        meta = getattr(ds, "file_meta", None)
        sop = str(ds.get("SOPClassUID", "") or (meta.get("MediaStorageSOPClassUID", "") if meta else "") or "")
        if sop in _MR_IMAGE_CLASSES:
            # an MR image object whose header stops before Rows/Columns: cut short, not a report
            raise InputError(f"{rel}: MR image header without Rows/Columns (file truncated?)")
        return "no image"
    if str(ds.get("SOPClassUID", "")).startswith(_SECONDARY_CAPTURE):
        return "secondary capture"
    return _header_images(path, rel, ds)


def _scan(root: Path) -> tuple[list[_Image], list[tuple[str, str]]]:
    pydicom = _pydicom()
    from pydicom.errors import InvalidDicomError

    if root.is_file():
        files = [root]
        base = root.parent
    elif root.is_dir():
        files = sorted(p for p in root.rglob("*") if p.is_file())
        base = root
    else:
        raise InputError(f"{root}: DICOM folder not found")
    images: list[_Image] = []
    skipped: list[tuple[str, str]] = []
    n_dicom = 0
    for path in files:
        rel = path.relative_to(base).as_posix()
        if any(part.startswith(".") for part in path.relative_to(base).parts):
            continue  # hidden files and folders (.DS_Store, .git, our own temporary files)
        try:
            with warnings.catch_warnings():
                # pydicom's validation warnings may quote header values (names, dates): keep them quiet
                warnings.simplefilter("ignore")
                ds = pydicom.dcmread(path, stop_before_pixels=True)
                found = _classify(path, rel, ds)
        except InvalidDicomError:
            if path.suffix.lower() in _DICOM_SUFFIXES:
                raise InputError(f"{rel}: not a readable DICOM file (no DICOM header)") from None
            skipped.append((rel, "not a DICOM file"))
            continue
        except InputError:
            raise
        except (OSError, EOFError) as exc:
            raise InputError(f"{rel}: cannot read DICOM file ({type(exc).__name__})") from None
        except Exception as exc:  # pydicom raises assorted errors on corrupt headers
            raise InputError(f"{rel}: corrupt or truncated DICOM header ({type(exc).__name__})") from None
        n_dicom += 1
        if isinstance(found, str):
            skipped.append((rel, found))
        else:
            images.extend(found)
    if n_dicom == 0:
        raise InputError(f"{root}: no DICOM files found")
    if not images:
        raise InputError(f"{root}: no DICOM images found (only {n_dicom} non-image objects)")
    return images, skipped


# ---------------------------------------------------------------- grouping


def _group(images: list[_Image]) -> list[_Group]:
    groups: dict[tuple, list[_Image]] = {}
    for im in images:
        key = (im.series_key, *np.round(im.position, 2), *np.round(im.orientation, 3))
        groups.setdefault(key, []).append(im)
    out = []
    for ims in groups.values():
        tts = [im.trigger_time for im in ims]
        if all(t is not None for t in tts):
            ims.sort(key=lambda im: (im.trigger_time, im.instance_number or 0, im.rel))
        else:
            ims.sort(key=lambda im: (im.instance_number if im.instance_number is not None else 0, im.rel))
        g = _Group(ims)
        shapes = {(im.rows, im.cols) for im in ims}
        if len(shapes) > 1:
            a, b = sorted(shapes)[:2]
            fa = next(im.rel for im in ims if (im.rows, im.cols) == a)
            fb = next(im.rel for im in ims if (im.rows, im.cols) == b)
            g.problem = f"mixed matrix sizes {a[0]}x{a[1]} ({fa}) and {b[0]}x{b[1]} ({fb}) in one slice"
        elif any(np.abs(im.spacing - ims[0].spacing).max() > 1e-4 for im in ims):
            g.problem = "mixed pixel spacings in one slice"
        out.append(g)
    return out


def _cine_reason(g: _Group) -> str | None:
    """Why a group is not a cine slice (None when it is)."""
    if g.first.non_cine_reason:
        return g.first.non_cine_reason
    if len(g.images) < 2:
        return "a single frame (not a cine)"
    tts = [im.trigger_time for im in g.images]
    if all(t is not None for t in tts) and len(set(np.round(tts, 3))) < len(tts):
        return f"repeated trigger times ({len(set(np.round(tts, 3)))} distinct for {len(tts)} images)"
    return None


def _assign_ids(groups: list[_Group]) -> None:
    def key(g: _Group):
        sn = g.first.series_number
        inst = min((im.instance_number for im in g.images if im.instance_number is not None), default=0)
        return (sn if sn is not None else 1 << 40, inst, float(g.first.position @ g.normal), g.first.rel)

    for i, g in enumerate(sorted(groups, key=key), start=1):
        g.slice_id = i


def _short_axis(groups: list[_Group], cos_max: float) -> list[_Group]:
    if not groups:
        return []
    normals = np.array([g.normal for g in groups])
    close = np.abs(normals @ normals.T) >= cos_max

    def n_positions(members: np.ndarray) -> int:
        idx = np.flatnonzero(members)
        ref = normals[idx[0]]
        depth = np.array([groups[i].first.position @ ref for i in idx])
        return len(np.unique(np.round(depth / 0.5)))

    scores = [(n_positions(close[i]), int(close[i].sum()), -i) for i in range(len(groups))]
    best = max(range(len(groups)), key=lambda i: scores[i])
    members = np.flatnonzero(close[best])
    signs = np.where(normals[members] @ normals[best] < 0, -1.0, 1.0)
    m = (normals[members] * signs[:, None]).sum(axis=0)
    m /= np.linalg.norm(m)
    sax = [g for g, n in zip(groups, normals) if abs(n @ m) >= cos_max]
    if n_positions(np.array([abs(n @ m) >= cos_max for n in normals])) < 2:
        return []
    return sax


def _drop_repeats(sax: list[_Group], skipped: list[tuple[str, str]]) -> tuple[list[_Group], list[_Group]]:
    """Keep one slice per plane: the later series (higher SeriesNumber) wins. Returns (kept, dropped)."""
    m = _mean_group_normal(sax)
    kept: list[_Group] = []
    for g in sorted(sax, key=lambda g: -(g.first.series_number or 0)):
        d = g.first.position @ m
        twin = next((k for k in kept if abs(k.first.position @ m - d) < 0.5), None)
        if twin is None:
            kept.append(g)
        else:
            skipped.append((g.first.rel, f"same plane as {twin.where()}; the later series is used"))
            log.warning("%s repeats the plane of %s; using the later series", g.where(), twin.where())
    return [g for g in sax if g in kept], [g for g in sax if g not in kept]


def _mean_group_normal(groups: list[_Group]) -> NDArray[np.float64]:
    normals = np.array([g.normal for g in groups])
    signs = np.where(normals @ normals[0] < 0, -1.0, 1.0)
    m = (normals * signs[:, None]).sum(axis=0)
    return m / np.linalg.norm(m)


# ---------------------------------------------------------------- pixel pass


def _read_pixels(im: _Image, g: _Group) -> tuple[object, NDArray[np.float32]]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # see _scan
        return _read_pixels_quietly(im, g)


def _read_pixels_quietly(im: _Image, g: _Group) -> tuple[object, NDArray[np.float32]]:
    pydicom = _pydicom()
    try:
        ds = pydicom.dcmread(im.path)
    except (OSError, EOFError) as exc:
        raise InputError(f"{im.rel}: cannot read {g.where()} ({type(exc).__name__})") from None
    except Exception as exc:
        raise InputError(f"{im.rel}: corrupt DICOM file in {g.where()} ({type(exc).__name__})") from None
    if "PixelData" not in ds:
        raise InputError(f"{im.rel}: no pixel data (file truncated?) in {g.where()}")
    try:
        data = ds.pixel_array
    except Exception as exc:
        msg = str(exc).lower()
        if any(w in msg for w in ("length", "truncat", "buffer", "expected")):
            reason = "pixel data truncated or of the wrong length"
        else:
            ts = getattr(getattr(ds, "file_meta", None), "TransferSyntaxUID", "unknown")
            reason = f"cannot decode pixel data (transfer syntax {ts}; {type(exc).__name__})"
        raise InputError(f"{im.rel}: {reason} in {g.where()}") from None
    if int(ds.get("SamplesPerPixel", 1) or 1) != 1:
        raise InputError(f"{im.rel}: colour images are not supported ({g.where()})")
    data = np.asarray(data, np.float32)
    slope = _opt_float(ds.get("RescaleSlope"))
    intercept = _opt_float(ds.get("RescaleIntercept"))
    if im.frame_index is not None and "PerFrameFunctionalGroupsSequence" in ds:
        pf = ds.PerFrameFunctionalGroupsSequence[0]
        shared = _item(ds, "SharedFunctionalGroupsSequence")
        s2 = _opt_float(_frame_value(pf, shared, "PixelValueTransformationSequence", "RescaleSlope"))
        i2 = _opt_float(_frame_value(pf, shared, "PixelValueTransformationSequence", "RescaleIntercept"))
        slope = s2 if s2 is not None else slope
        intercept = i2 if i2 is not None else intercept
    if slope is not None and slope != 1.0:
        data = data * np.float32(slope)
    if intercept:
        data = data + np.float32(intercept)
    if str(ds.get("PhotometricInterpretation", "MONOCHROME2")).upper() == "MONOCHROME1":
        data = data.max() + data.min() - data
    return ds, data


def _load_pixels(g: _Group, cache: dict) -> NDArray[np.float32]:
    frames = []
    for im in g.images:
        arr = cache.get(im.path)
        if arr is None:
            _, arr = _read_pixels(im, g)
            if im.frame_index is not None:
                cache[im.path] = arr  # a multi-frame file serves several slices
        frame = arr[im.frame_index] if im.frame_index is not None and arr.ndim == 3 else arr
        if frame.shape != (im.rows, im.cols):
            raise InputError(
                f"{im.rel}: pixel data has shape {frame.shape}, header says {im.rows}x{im.cols} ({g.where()})"
            )
        frames.append(frame)
    return np.stack(frames).astype(np.float32, copy=False)


def _frame_times(g: _Group, cardiac_period: float) -> tuple[NDArray[np.float64], str]:
    tts = [im.trigger_time for im in g.images]
    if all(t is not None for t in tts):
        return np.array(tts, float) / 1000.0, "TriggerTime"
    period = g.first.nominal_interval / 1000.0 if g.first.nominal_interval else cardiac_period
    n = len(g.images)
    return np.arange(n) * (period / n), "NominalInterval" if g.first.nominal_interval else "cardiac_period"


def _to_slice(g: _Group, view: str, cardiac_period: float, cache: dict) -> Slice:
    if g.problem:
        raise InputError(f"{g.where()}: {g.problem}")
    images = _load_pixels(g, cache)
    times, time_source = _frame_times(g, cardiac_period)
    im = g.first
    return Slice(
        slice_id=g.slice_id,
        images=images,
        position=im.position,
        orientation=im.orientation,
        pixel_spacing=im.spacing,
        frame_times=times,
        source=im.rel,
        thickness=im.thickness if im.thickness and im.thickness > 0 else None,
        meta={
            "image_file": Path(im.rel.split("#")[0]).name,
            "series_number": im.series_number,
            "view": view,
            "frame_files": [x.rel for x in g.images],
            "frame_time_source": time_source,
            # the R-R interval the frames were acquired over (NominalInterval, s): a study of a few
            # frames (ED and ES only) cannot tell its cycle otherwise
            **({"cycle_s": im.nominal_interval / 1000.0} if im.nominal_interval else {}),
        },
    )


def _unique_image_files(slices: list[Slice]) -> None:
    """SliceInfoFile names an image per slice: the file name, or the relative path when names repeat."""
    names = [s.meta["image_file"] for s in slices]
    if len(set(names)) < len(names):
        for s in slices:
            s.meta["image_file"] = s.meta["frame_files"][0].split("#")[0]


# ---------------------------------------------------------------- public readers


def read_study(
    path: str | os.PathLike[str],
    *,
    patient_id: str,
    cardiac_period: float = 1.0,
    sax_angle: float = 30.0,
    long_axis: bool = True,
) -> DicomStudy:
    """Read every cine slice of a DICOM folder.

    Parameters
    ----------
    path : path-like
        Folder searched recursively (or a single file).
    patient_id : str
        The configured id stored in the stack; header ids are never used.
    cardiac_period : float, default 1.0
        s; spreads frames evenly when a series has no TriggerTime and no
        NominalInterval.
    sax_angle : float, default 30.0
        Degrees: largest angle between a short-axis normal and the stack's mean normal.
    long_axis : bool, default True
        Also load the pixel data of the long-axis slices.

    Returns
    -------
    DicomStudy

    Raises
    ------
    InputError
        Unreadable or truncated file, images without geometry, mixed matrix
        sizes within a slice, no cine slice (e.g. single frames only), no
        short-axis stack, or short-axis slices with different frame counts.
        The message names the file and slice.
    """
    if not isinstance(patient_id, str) or not patient_id.strip():
        raise ValueError(f"patient_id must be a non-empty string, got {patient_id!r}")
    if not (np.isfinite(cardiac_period) and cardiac_period > 0):
        raise ValueError(f"cardiac_period must be a positive number of seconds, got {cardiac_period!r}")
    if not 0 < sax_angle < 90:
        raise ValueError(f"sax_angle must be in (0, 90) degrees, got {sax_angle!r}")
    root = Path(path)
    images, skipped = _scan(root)
    groups = _group(images)
    cine, others = [], []
    for g in groups:
        reason = _cine_reason(g)
        (others if reason else cine).append((g, reason))
    for g, reason in others:
        skipped.append((g.first.rel, f"{g.where()}: {reason}"))
    cine_groups = [g for g, _ in cine]
    if not cine_groups:
        g, reason = others[0]
        raise InputError(f"{root}: no cine slice found; e.g. {g.where()} has {reason}")
    _assign_ids(cine_groups)
    sax = _short_axis(cine_groups, float(np.cos(np.radians(sax_angle))))
    if not sax:
        raise InputError(
            f"{root}: no short-axis stack: the {len(cine_groups)} cine slice(s) have no two parallel slice "
            f"positions (long-axis series have one position each)"
        )
    sax, dropped = _drop_repeats(sax, skipped)
    counts = {g.slice_id: len(g.images) for g in sax}
    if len(set(counts.values())) > 1:
        common = max(set(counts.values()), key=list(counts.values()).count)
        odd = [g for g in sax if len(g.images) != common][0]
        raise InputError(
            f"{odd.where()}: {len(odd.images)} frames where the other short-axis slices have {common}; "
            f"frames per slice: {dict(sorted(counts.items()))}"
        )
    cache: dict = {}
    sax_slices = order_base_to_apex([_to_slice(g, "SAX", cardiac_period, cache) for g in sax])
    cache.clear()
    lax_groups = [g for g in cine_groups if g not in sax and g not in dropped]
    lax_slices = []
    if long_axis:
        lax_slices = [_to_slice(g, "LAX", cardiac_period, cache) for g in sorted(lax_groups, key=lambda g: g.slice_id)]
    _unique_image_files([*sax_slices, *lax_slices])
    stack = SliceStack(sax_slices, patient_id=patient_id, ed_frame=0, es_frame=None,
                       extra={"format": "dicom", "sax_normal": mean_normal(sax_slices).tolist()})
    return DicomStudy(stack, lax_slices, skipped)


def read(path: str | os.PathLike[str], *, patient_id: str, cardiac_period: float = 1.0) -> SliceStack:
    """Read the short-axis cine stack of a DICOM folder.

    Parameters
    ----------
    path : path-like
        Folder searched recursively; any file names.
    patient_id : str
        The configured id; no identifying header field is read into the stack.
    cardiac_period : float, default 1.0
        s; used only when a series has neither TriggerTime nor NominalInterval.

    Returns
    -------
    SliceStack
        Base → apex; ``ed_frame`` 0 (the first trigger time), ``es_frame`` None.

    Raises
    ------
    InputError
        See :func:`read_study`.
    """
    return read_study(path, patient_id=patient_id, cardiac_period=cardiac_period, long_axis=False).short_axis


# ---------------------------------------------------------------- writer


_UID_NAMESPACE = uuid.UUID("5b0f5d1e-3c51-4d8a-9a59-6f1e2b7c9d10")  # heartsteer's namespace for name-based UUIDs


def _uid(patient_id: str, *parts: object) -> str:
    """A UUID-derived UID (``2.25.<decimal UUID>``, DICOM PS3.5 B.2), the same for the same inputs."""
    name = "\x1f".join(["heartsteer", patient_id, *map(str, parts)])
    return f"2.25.{uuid.uuid5(_UID_NAMESPACE, name).int}"


def _ds(value: float) -> str:
    """A DICOM DS string (at most 16 characters)."""
    for digits in range(10, 3, -1):
        s = f"{value:.{digits}g}"
        if len(s) <= 16:
            return s
    return f"{value:.3e}"


def write(
    stack: SliceStack,
    out_dir: str | os.PathLike[str],
    *,
    patient_id: str,
    long_axis: Iterable[Slice] = (),
    compress: bool = True,
    nominal_interval: float | None = None,
) -> Path:
    """Write a stack as DICOM MR images, one series per slice, one file per frame.

    Parameters
    ----------
    stack : SliceStack
    out_dir : path-like
        Replaced as a whole, atomically.
    patient_id : str
        PatientName and PatientID; seeds the deterministic UIDs.
    long_axis : iterable of Slice, optional
        More slices to write the same way (e.g. long-axis views).
    compress : bool, default True
        Deflated Explicit VR Little Endian (lossless, much smaller for
        phantoms); False writes Explicit VR Little Endian.
    nominal_interval : float, optional
        s: the cardiac cycle written as NominalInterval. Default: each slice's
        :attr:`~heartsteer.imaging.stack.Slice.cycle` (the source's, else the frames' count
        times their interval, right for frames spread evenly over one cycle only: a study of
        end-diastole and end-systole needs the cycle given).

    Returns
    -------
    Path
        ``out_dir``.

    Notes
    -----
    Intensities are stored as uint16: unchanged when they are integers in
    0 ... 65535, else mapped linearly to 0 ... 4095 with RescaleSlope and
    RescaleIntercept (which :func:`read` applies).
    """
    _pydicom()  # a clear error when pydicom is missing
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import DeflatedExplicitVRLittleEndian, ExplicitVRLittleEndian

    if not isinstance(patient_id, str) or not patient_id.strip():
        raise ValueError(f"patient_id must be a non-empty string, got {patient_id!r}")
    if nominal_interval is not None and not (np.isfinite(nominal_interval) and nominal_interval > 0):
        raise ValueError(f"nominal_interval must be a positive number of seconds, got {nominal_interval!r}")
    slices = [*stack.slices, *long_axis]
    ids = [s.slice_id for s in slices]
    if len(set(ids)) != len(ids):
        raise ValueError(f"write: repeated slice ids {ids}")
    lo = min(float(s.images.min()) for s in slices)
    hi = max(float(s.images.max()) for s in slices)
    integral = all(np.all(np.equal(np.round(s.images), s.images)) for s in slices) and lo >= 0 and hi <= 65535
    slope, intercept = (1.0, 0.0) if integral else ((hi - lo) / 4095.0 or 1.0, lo)
    study_uid = _uid(patient_id, "study")
    for_uid = _uid(patient_id, "frame-of-reference")
    tsyntax = DeflatedExplicitVRLittleEndian if compress else ExplicitVRLittleEndian
    sax_ids = {s.slice_id for s in stack.slices}
    with atomic_dir(out_dir) as tmp:
        for s in slices:
            series_uid = _uid(patient_id, "series", s.slice_id)
            period = float(nominal_interval) if nominal_interval is not None else \
                (s.cycle if s.cycle is not None else 1.0)
            folder = tmp / f"slice_{s.slice_id:03d}"
            folder.mkdir()
            normal = s.normal
            for t in range(s.n_frames):
                sop_uid = _uid(patient_id, "image", s.slice_id, t)
                meta = FileMetaDataset()
                meta.MediaStorageSOPClassUID = _MR_IMAGE_STORAGE
                meta.MediaStorageSOPInstanceUID = sop_uid
                meta.TransferSyntaxUID = tsyntax
                ds = Dataset()
                ds.file_meta = meta
                ds.SpecificCharacterSet = "ISO_IR 100"
                ds.ImageType = ["DERIVED", "SECONDARY", "M"]
                ds.SOPClassUID = _MR_IMAGE_STORAGE
                ds.SOPInstanceUID = sop_uid
                ds.StudyDate = ""
                ds.StudyTime = ""
                ds.AccessionNumber = ""
                ds.Modality = "MR"
                ds.Manufacturer = "heartsteer"
                ds.ReferringPhysicianName = ""
                ds.SeriesDescription = "heartsteer cine " + ("SAX" if s.slice_id in sax_ids else "LAX")
                ds.PatientName = patient_id
                ds.PatientID = patient_id
                ds.PatientBirthDate = ""
                ds.PatientSex = ""
                ds.BodyPartExamined = "HEART"
                ds.ScanningSequence = "GR"
                ds.SequenceVariant = "SS"
                ds.ScanOptions = "CG"
                ds.MRAcquisitionType = "2D"
                ds.SequenceName = "bssfp_cine"
                ds.SliceThickness = _ds(s.thickness) if s.thickness else ""
                ds.RepetitionTime = "3.0"
                ds.EchoTime = "1.5"
                ds.EchoTrainLength = 1
                ds.ImagedNucleus = "1H"
                ds.MagneticFieldStrength = "1.5"
                ds.FlipAngle = "60"
                ds.TriggerTime = _ds(float(s.frame_times[t]) * 1000.0)
                ds.NominalInterval = int(round(period * 1000.0))
                ds.CardiacNumberOfImages = s.n_frames
                ds.PatientPosition = "HFS"
                ds.StudyInstanceUID = study_uid
                ds.SeriesInstanceUID = series_uid
                ds.StudyID = ""
                ds.SeriesNumber = int(s.slice_id)
                ds.InstanceNumber = t + 1
                ds.ImagePositionPatient = [_ds(v) for v in s.position]
                ds.ImageOrientationPatient = [_ds(v) for v in s.orientation]
                ds.FrameOfReferenceUID = for_uid
                ds.PositionReferenceIndicator = ""
                ds.SliceLocation = _ds(float(s.position @ normal))
                ds.TemporalPositionIdentifier = t + 1
                ds.NumberOfTemporalPositions = s.n_frames
                ds.SamplesPerPixel = 1
                ds.PhotometricInterpretation = "MONOCHROME2"
                ds.Rows, ds.Columns = s.shape
                ds.PixelSpacing = [_ds(v) for v in s.pixel_spacing]
                ds.BitsAllocated = 16
                ds.BitsStored = 16
                ds.HighBit = 15
                ds.PixelRepresentation = 0
                if not integral:
                    ds.RescaleSlope = _ds(slope)
                    ds.RescaleIntercept = _ds(intercept)
                    ds.RescaleType = "US"
                px = np.round((s.images[t].astype(np.float64) - intercept) / slope)
                ds.PixelData = np.clip(px, 0, 65535).astype("<u2").tobytes()
                ds.save_as(folder / f"frame_{t:03d}.dcm", enforce_file_format=True)
    return Path(out_dir)
