"""biv-me guide-point files: ``GPFile_NNN.txt`` and ``SliceInfoFile.txt`` (ARCHITECTURE §5).

``GPFile_NNN.txt`` holds the contours of frame NNN (0-based), one point a line,
tab-separated, under the header ``x y z contour type frameID weight time frame``:
patient coordinates in mm (LPS), the contour type, the slice id of
SliceInfoFile.txt, a fitting weight and the frame number.
``SliceInfoFile.txt`` has one line per slice (fields separated by tabs, ``\\t``)::

    {image file}  sliceID:  {id}  ImagePositionPatient  x  y  z
        ImageOrientationPatient  (6 numbers)  PixelSpacing  Δr  Δc

Records are :class:`~heartsteer.imaging.stack.SliceContour`: one per run of
consecutive lines with the same slice id and contour type, so the order of the
points along a contour is kept. A file may hold two runs of the same type on
the same slice (the reference study does, e.g. two pieces of an open RV
epicardium); :func:`group_contours` joins them when one record per type is wanted.

Quirks of real files that the readers accept:

- the frame of a file is the number in its name; the ``time frame`` column is
  ignored there (some biv-me long-axis rows say ``1.0`` whatever the frame).
  Only a single combined ``GPFile.txt`` (older biv-me) uses that column.
- numbers may be written as ``2`` or ``2.0``; the ``time frame`` column may be absent;
- SliceInfoFile lines may be separated by tabs or spaces, and may say ``frameID:``
  instead of ``sliceID:``.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceContour
from heartsteer.io.atomic import atomic_path

__all__ = [
    "GP_HEADER",
    "SliceContour",
    "SliceInfo",
    "group_contours",
    "read_gpfile",
    "read_gpfiles",
    "read_slice_info",
    "translate_gpfiles",
    "write_gpfile",
    "write_gpfiles",
    "write_slice_info",
]

#: Column names of a GP file, in order.
GP_HEADER = ("x", "y", "z", "contour type", "frameID", "weight", "time frame")

_GP_NAME = re.compile(r"^GPFile_(\d+)\.txt$", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class SliceInfo:
    """One line of SliceInfoFile.txt.

    Attributes
    ----------
    image_file : str
        Name of an image of the slice (biv-me writes a DICOM file name).
    slice_id : int
        The id used in the ``frameID`` column of the GP files.
    position : ndarray of shape (3,), mm
        ImagePositionPatient (LPS) of pixel (0, 0).
    orientation : ndarray of shape (6,)
        ImageOrientationPatient: row direction then column direction.
    pixel_spacing : ndarray of shape (2,), mm
        PixelSpacing (Δr, Δc).
    """

    image_file: str
    slice_id: int
    position: NDArray[np.float64]
    orientation: NDArray[np.float64]
    pixel_spacing: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name, n in (("position", 3), ("orientation", 6), ("pixel_spacing", 2)):
            v = np.asarray(getattr(self, name), float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise InputError(f"slice {self.slice_id}: {name} must be {n} finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "slice_id", int(self.slice_id))
        object.__setattr__(self, "image_file", str(self.image_file))

    @classmethod
    def from_slice(cls, s: Slice) -> SliceInfo:
        """The SliceInfoFile line of a :class:`~heartsteer.imaging.stack.Slice`.

        The image file is ``s.meta["image_file"]`` when the reader recorded one,
        else the last part of ``s.source``, else ``slice_{id}``.
        """
        name = str(s.meta.get("image_file") or "") or Path(s.source).name or f"slice_{s.slice_id}"
        return cls(name, s.slice_id, s.position, s.orientation, s.pixel_spacing)


# ---------------------------------------------------------------- GP files


def _shown(line: str, limit: int = 160) -> str:
    """A line as quoted in a message: at most ``limit`` characters (garbage can be long)."""
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _frame_of_name(path: Path) -> int | None:
    m = _GP_NAME.match(path.name)
    return int(m.group(1)) if m else None


def read_gpfile(path: str | os.PathLike[str], *, frame: int | None = None) -> list[SliceContour]:
    """Read one guide-point file.

    Parameters
    ----------
    path : path-like
        A ``GPFile_NNN.txt`` (or any file in that format).
    frame : int, optional
        Frame of every record. Default: the NNN of the file name; for a file
        not named ``GPFile_NNN.txt``, the ``time frame`` column of each line.

    Returns
    -------
    list of SliceContour
        In file order, one per run of lines with the same slice id and type.

    Raises
    ------
    InputError
        The file cannot be read or a line is malformed (the message names the
        file and line).
    """
    path = Path(path)
    if frame is None:
        frame = _frame_of_name(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot read guide-point file ({exc.strerror or exc})") from None

    records: list[SliceContour] = []
    run_key: tuple[int, int, str] | None = None
    run_pts: list[tuple[float, float, float]] = []
    run_w: list[float] = []

    def flush() -> None:
        if run_key is not None and run_pts:
            records.append(SliceContour(run_key[0], run_key[1], run_key[2], np.array(run_pts), np.array(run_w)))

    seen_data = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        cols = [c.strip() for c in raw.rstrip("\r\n").split("\t")]
        if len(cols) not in (6, 7):
            cols = line.split()
        if not seen_data and cols and cols[0].lower() == "x":
            continue  # the header
        if len(cols) not in (6, 7):
            raise InputError(
                f"{path} line {lineno}: expected 7 tab-separated columns "
                f"(x y z contour type frameID weight time frame), got {len(cols)}"
            )
        seen_data = True
        try:
            x, y, z = (float(c) for c in cols[:3])
            kind = cols[3]
            slice_id = int(float(cols[4]))
            weight = float(cols[5])
            if frame is not None:
                row_frame = frame
            elif len(cols) == 7:
                row_frame = int(float(cols[6]))
            else:
                raise InputError(f"{path} line {lineno}: no frame in the file name or the time frame column")
        except (ValueError, OverflowError):  # OverflowError: int(float("inf"))
            raise InputError(f"{path} line {lineno}: cannot parse {_shown(line)!r}") from None
        if not all(math.isfinite(v) for v in (x, y, z, weight)) or not kind:
            raise InputError(f"{path} line {lineno}: non-finite value or empty contour type in {_shown(line)!r}")
        key = (row_frame, slice_id, kind)
        if key != run_key:
            flush()
            run_key, run_pts, run_w = key, [], []
        run_pts.append((x, y, z))
        run_w.append(weight)
    flush()
    return records


def read_gpfiles(folder: str | os.PathLike[str]) -> list[SliceContour]:
    """Read every ``GPFile_NNN.txt`` of a folder.

    Parameters
    ----------
    folder : path-like
        Folder with ``GPFile_000.txt``, ``GPFile_001.txt``, ... A folder with
        only one combined ``GPFile.txt`` is read using its ``time frame`` column.

    Returns
    -------
    list of SliceContour
        Sorted by frame, then in file order.

    Raises
    ------
    InputError
        The folder has no GP file, or one of them is malformed.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: guide-point folder not found")
    files = sorted(
        ((_frame_of_name(p), p) for p in folder.iterdir() if p.is_file() and _frame_of_name(p) is not None),
        key=lambda fp: fp[0],
    )
    frames = [f for f, _ in files]
    if len(set(frames)) != len(frames):
        dup = sorted({f for f in frames if frames.count(f) > 1})
        raise InputError(f"{folder}: more than one GP file for frame(s) {dup}")
    if not files:
        combined = folder / "GPFile.txt"
        if combined.is_file():
            records = read_gpfile(combined)
            return sorted(records, key=lambda r: r.frame)  # stable: keeps file order within a frame
        raise InputError(f"{folder}: no GPFile_NNN.txt files")
    out: list[SliceContour] = []
    for f, p in files:
        out.extend(read_gpfile(p, frame=f))
    return out


def group_contours(contours: Iterable[SliceContour]) -> dict[tuple[int, int, str], SliceContour]:
    """One record per (frame, slice id, contour type); runs are joined in order.

    Parameters
    ----------
    contours : iterable of SliceContour

    Returns
    -------
    dict
        ``{(frame, slice_id, kind): SliceContour}`` in order of first appearance.
    """
    parts: dict[tuple[int, int, str], list[SliceContour]] = {}
    for c in contours:
        parts.setdefault((c.frame, c.slice_id, c.kind), []).append(c)
    out = {}
    for key, cs in parts.items():
        if len(cs) == 1:
            out[key] = cs[0]
        else:
            out[key] = SliceContour(
                key[0], key[1], key[2],
                np.concatenate([c.points for c in cs]), np.concatenate([c.weights for c in cs]),
            )
    return out


def _fmt_weight(w: float) -> str:
    return f"{w:.1f}" if abs(w - round(w, 1)) < 1e-12 else f"{w:.6g}"


def _gp_lines(contours: Iterable[SliceContour], frame: int, decimals: int) -> list[str]:
    lines = ["\t".join(GP_HEADER)]
    for c in contours:
        for (x, y, z), w in zip(c.points, c.weights):
            lines.append(
                f"{x:.{decimals}f}\t{y:.{decimals}f}\t{z:.{decimals}f}\t{c.kind}\t{c.slice_id}\t"
                f"{_fmt_weight(float(w))}\t{frame}"
            )
    return lines


def write_gpfile(
    path: str | os.PathLike[str], contours: Iterable[SliceContour], *, frame: int, decimals: int = 5
) -> Path:
    """Write the contours of one frame to one GP file (atomically).

    Parameters
    ----------
    path : path-like
        Destination, normally ``.../GPFile_{frame:03d}.txt``.
    contours : iterable of SliceContour
        Records of this frame; their ``frame`` must equal ``frame``.
    frame : int
        Written to the ``time frame`` column.
    decimals : int, default 5
        Decimals of the coordinates (mm); 5 is what biv-me writes.

    Returns
    -------
    Path
    """
    contours = list(contours)
    bad = sorted({c.frame for c in contours if c.frame != frame})
    if bad:
        raise ValueError(f"write_gpfile: contours of frame(s) {bad} given for frame {frame}")
    if not isinstance(decimals, int) or not 0 <= decimals <= 12:
        raise ValueError(f"write_gpfile: decimals must be an integer in 0..12, got {decimals!r}")
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(_gp_lines(contours, frame, decimals)) + "\n", encoding="utf-8")
    return path


def write_gpfiles(
    folder: str | os.PathLike[str],
    contours: Iterable[SliceContour],
    *,
    n_frames: int | None = None,
    decimals: int = 5,
) -> list[Path]:
    """Write ``GPFile_NNN.txt`` for every frame.

    Parameters
    ----------
    folder : path-like
        Created if needed. ``GPFile_NNN.txt`` files already there whose frame
        is not written now are removed, so the folder holds one consistent set.
    contours : iterable of SliceContour
        Records of any frames, written in the given order within each frame.
    n_frames : int, optional
        Write frames ``0 .. n_frames-1``, a header-only file for a frame
        without contours (biv-me expects one file per frame). Default: the
        frames present.
    decimals : int, default 5
        Decimals of the coordinates, mm.

    Returns
    -------
    list of Path
        The files written, by frame.
    """
    folder = Path(folder)
    by_frame: dict[int, list[SliceContour]] = {}
    for c in contours:
        if c.frame < 0:
            raise ValueError(f"write_gpfiles: negative frame {c.frame} (slice {c.slice_id}, {c.kind})")
        by_frame.setdefault(c.frame, []).append(c)
    if n_frames is not None:
        if int(n_frames) < 0:
            raise ValueError(f"write_gpfiles: n_frames must be >= 0, got {n_frames}")
        extra = sorted(f for f in by_frame if f >= n_frames)
        if extra:
            raise ValueError(f"write_gpfiles: contours of frame(s) {extra} but n_frames = {n_frames}")
        frames = list(range(int(n_frames)))
    else:
        frames = sorted(by_frame)
    folder.mkdir(parents=True, exist_ok=True)
    written = [
        write_gpfile(folder / f"GPFile_{f:03d}.txt", by_frame.get(f, []), frame=f, decimals=decimals) for f in frames
    ]
    keep = {p.name for p in written}
    for p in folder.iterdir():
        if p.is_file() and _frame_of_name(p) is not None and p.name not in keep:
            p.unlink()
    return written


def translate_gpfiles(source: str | os.PathLike[str], dest: str | os.PathLike[str], offset_mm) -> Path:
    """Copy a guide-point folder with every contour point moved by ``offset_mm`` (3,).

    The slices' geometry (SliceInfoFile.txt) is copied as it is. Points are written with
    six decimals (1 nm), so a micrometre's move survives the text: this is how the
    figures' sensitivity to their inputs is measured (``bench/rounding.py``).

    Returns
    -------
    Path
        ``dest``.
    """
    source, dest = Path(source), Path(dest)
    offset = np.asarray(offset_mm, float).reshape(3)
    records = read_gpfiles(source)
    moved = [SliceContour(r.frame, r.slice_id, r.kind, r.points + offset, r.weights) for r in records]
    write_gpfiles(dest, moved, n_frames=max(r.frame for r in records) + 1, decimals=6)
    info = source / "SliceInfoFile.txt"
    (dest / info.name).write_bytes(info.read_bytes())
    return dest


# ---------------------------------------------------------------- SliceInfoFile

_ID_WORDS = ("sliceid", "frameid")


def _parse_slice_info_line(path: Path, lineno: int, raw: str) -> SliceInfo:
    for tokens in ([t.strip() for t in raw.split("\t") if t.strip()], raw.split()):
        low = [t.lower() for t in tokens]
        try:
            i_pos = low.index("imagepositionpatient")
            i_ori = low.index("imageorientationpatient")
            i_sp = low.index("pixelspacing")
        except ValueError:
            continue
        i_id = next((i for i, t in enumerate(low) if t.rstrip(":") in _ID_WORDS), None)
        if i_id is None:
            continue
        try:
            slice_id = int(float(tokens[i_id + 1]))
            pos = [float(v) for v in tokens[i_pos + 1 : i_pos + 4]]
            ori = [float(v) for v in tokens[i_ori + 1 : i_ori + 7]]
            sp = [float(v) for v in tokens[i_sp + 1 : i_sp + 3]]
        except (ValueError, IndexError, OverflowError):  # OverflowError: int(float("inf"))
            raise InputError(f"{path} line {lineno}: cannot parse numbers in {_shown(raw.strip())!r}") from None
        if len(pos) != 3 or len(ori) != 6 or len(sp) != 2:
            raise InputError(f"{path} line {lineno}: missing numbers in {_shown(raw.strip())!r}")
        image_file = " ".join(tokens[:i_id]) if i_id > 0 else ""
        return SliceInfo(image_file, slice_id, np.array(pos), np.array(ori), np.array(sp))
    raise InputError(
        f"{path} line {lineno}: expected 'sliceID:', 'ImagePositionPatient', "
        f"'ImageOrientationPatient' and 'PixelSpacing' fields"
    )


#: Two SliceInfoFile lines of one slice id describe the same slice when their positions
#: and pixel spacings agree to this (mm) and their orientations to this over a 1 mm pixel:
#: twice the last digit biv-me prints (6 significant digits, 1 µm at 100 mm).
SAME_GEOMETRY_MM = 2e-3


def _geometry_difference(a: SliceInfo, b: SliceInfo) -> str:
    """'' when ``a`` and ``b`` have the same geometry, else what differs and by how much."""
    for name in ("position", "orientation", "pixel_spacing"):
        gap = float(np.max(np.abs(getattr(a, name) - getattr(b, name))))
        if gap > SAME_GEOMETRY_MM:
            return f"{name} ({gap:.4g} apart: {getattr(a, name).tolist()} against {getattr(b, name).tolist()})"
    return ""


def read_slice_info(path: str | os.PathLike[str]) -> list[SliceInfo]:
    """Read SliceInfoFile.txt.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    list of SliceInfo
        In file order.

    Raises
    ------
    InputError
        Unreadable file, malformed line, or a slice id given again with another geometry.

    Notes
    -----
    biv-me's own files may list every slice once per frame, each line naming that
    frame's image file: a repeated id with the same position, orientation and pixel
    spacing (to :data:`SAME_GEOMETRY_MM` mm, and that over the pixel's length for the
    orientation) is the same slice, and its first line is kept (ARCHITECTURE §5).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"{path}: cannot read slice info file ({exc.strerror or exc})") from None
    out: list[SliceInfo] = []
    seen: dict[int, tuple[int, SliceInfo]] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        if not raw.strip():
            continue
        info = _parse_slice_info_line(path, lineno, raw)
        if info.slice_id in seen:
            first_line, first = seen[info.slice_id]
            differs = _geometry_difference(first, info)
            if differs:
                raise InputError(f"{path} line {lineno}: slice id {info.slice_id} given on line {first_line} "
                                 f"with another {differs}")
            continue
        seen[info.slice_id] = (lineno, info)
        out.append(info)
    if not out:
        raise InputError(f"{path}: no slices")
    return out


def _num(v: float) -> str:
    return f"{float(v):.10g}"


def write_slice_info(path: str | os.PathLike[str], slices: Iterable[SliceInfo | Slice]) -> Path:
    """Write SliceInfoFile.txt (atomically) in biv-me's layout.

    Parameters
    ----------
    path : path-like
    slices : iterable of SliceInfo or Slice
        Slices are converted with :meth:`SliceInfo.from_slice`. Whitespace in
        image file names becomes ``_`` (biv-me splits lines on whitespace).

    Returns
    -------
    Path
    """
    infos = [s if isinstance(s, SliceInfo) else SliceInfo.from_slice(s) for s in slices]
    ids = [i.slice_id for i in infos]
    if len(set(ids)) != len(ids):
        raise ValueError(f"write_slice_info: repeated slice ids in {ids}")
    lines = []
    for i in infos:
        name = re.sub(r"\s+", "_", i.image_file.strip()) or f"slice_{i.slice_id}"
        lines.append(
            "\t".join(
                [name, "sliceID: ", str(i.slice_id), "ImagePositionPatient", *map(_num, i.position),
                 "ImageOrientationPatient", *map(_num, i.orientation), "PixelSpacing", *map(_num, i.pixel_spacing)]
            )
        )
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
