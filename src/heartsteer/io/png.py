"""Cine slices as PNG files plus ``geometry.json`` (ARCHITECTURE §4).

Layout of a patient folder::

    geometry.json
    slices/{slice id}/{frame}.png      frame = 0, 1, ... (any zero padding)

``geometry.json``::

    {
      "slices": {
        "1": {"position": [x, y, z],              # mm, LPS, centre of pixel (0, 0)
              "orientation": [6 numbers],          # row direction X, then column direction Y
              "pixel_spacing": [dr, dc],           # mm
              "frame_times": [t0, t1, ...],        # s, one per PNG
              "thickness": 8.0},                   # mm, optional
        ...
      },
      "ed_frame": 0, "es_frame": 7,                # optional, 0-based
      "intensity": {"slope": s, "intercept": b}    # optional: value = s * png + b
    }

The top level may also be the ``"slices"`` mapping itself. Slice folder names
are the slice ids (integers). PNGs are 8- or 16-bit grey (an RGB file with equal
channels is accepted). The writer keeps integer intensities in 0 ... 65535 exactly
(16-bit PNG) and maps other values linearly to 16 bits, recording the mapping
in ``"intensity"``. Slices are ordered base → apex by the stack normal.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError
from heartsteer.imaging.stack import Slice, SliceStack, order_base_to_apex
from heartsteer.io.atomic import atomic_dir

__all__ = ["read", "write"]


def _cv2():
    import cv2  # local: only this module needs OpenCV for I/O

    return cv2


def _load_geometry(path: Path) -> dict:
    try:
        geo = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(geo, dict):
        raise InputError(f"{path}: expected a JSON object")
    return geo


def _slice_table(geo: dict, path: Path) -> dict[int, dict]:
    table = geo.get("slices", geo)
    if isinstance(table, list):
        table = {str(item.get("slice", item.get("slice_id", ""))): item for item in table if isinstance(item, dict)}
    if not isinstance(table, dict):
        raise InputError(f"{path}: 'slices' must map slice ids to geometry")
    out = {}
    for key, entry in table.items():
        if key in ("ed_frame", "es_frame", "intensity", "format", "patient"):
            continue
        try:
            sid = int(key)
        except ValueError:
            raise InputError(f"{path}: slice id {key!r} is not an integer") from None
        if not isinstance(entry, dict):
            raise InputError(f"{path}: slice {sid}: expected an object with position, orientation, ...")
        for field in ("position", "orientation", "pixel_spacing", "frame_times"):
            if field not in entry:
                raise InputError(f"{path}: slice {sid}: missing '{field}'")
        out[sid] = entry
    if not out:
        raise InputError(f"{path}: no slices")
    return out


def _read_png(path: Path, where: str) -> NDArray[np.float32]:
    cv2 = _cv2()
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: cannot read PNG ({where})")
    if img.ndim == 3:
        chans = img[..., :3]
        if not (np.array_equal(chans[..., 0], chans[..., 1]) and np.array_equal(chans[..., 0], chans[..., 2])):
            raise InputError(f"{path}: colour PNG; expected grey images ({where})")
        img = chans[..., 0]
    return img.astype(np.float32)


def read(
    path: str | os.PathLike[str],
    *,
    patient_id: str = "patient",
) -> SliceStack:
    """Read a PNG + geometry.json patient folder.

    Parameters
    ----------
    path : path-like
        Folder with ``geometry.json`` and ``slices/``.
    patient_id : str, default "patient"
        Stored in the stack.

    Returns
    -------
    SliceStack
        Base → apex; slice ids from the folder names.

    Raises
    ------
    InputError
        Missing or malformed geometry, missing or unreadable PNGs, frame
        counts that differ from ``frame_times``, mixed image sizes in a slice.
    """
    root = Path(path)
    geo_path = root / "geometry.json"
    if not geo_path.is_file():
        raise InputError(f"{root}: no geometry.json")
    geo = _load_geometry(geo_path)
    table = _slice_table(geo, geo_path)
    slices_dir = root / "slices"
    if not slices_dir.is_dir():
        raise InputError(f"{root}: no slices/ folder")
    folders = {}
    for d in slices_dir.iterdir():
        if d.is_dir():
            try:
                folders[int(d.name)] = d
            except ValueError:
                raise InputError(f"{d}: slice folder names must be integer slice ids") from None
    missing = sorted(set(table) - set(folders))
    if missing:
        raise InputError(f"{slices_dir}: no folder for slice(s) {missing} of geometry.json")
    extra_dirs = sorted(set(folders) - set(table))
    if extra_dirs:
        raise InputError(f"{geo_path}: no geometry for slice folder(s) {extra_dirs}")
    inten = geo.get("intensity") or {}
    slope = float(inten.get("slope", 1.0))
    intercept = float(inten.get("intercept", 0.0))
    slices = []
    for sid in sorted(table):
        entry = table[sid]
        where = f"slice {sid}"
        pngs = []
        for p in folders[sid].iterdir():
            if p.suffix.lower() == ".png":
                m = re.fullmatch(r"(\d+)", p.stem)
                if not m:
                    raise InputError(f"{p}: frame PNGs must be named by frame number ({where})")
                pngs.append((int(m.group(1)), p))
        pngs.sort()
        if not pngs:
            raise InputError(f"{folders[sid]}: no PNG frames ({where})")
        frames = [f for f, _ in pngs]
        if frames != list(range(frames[0], frames[0] + len(frames))):
            raise InputError(f"{folders[sid]}: frame numbers {frames} are not consecutive ({where})")
        images = [_read_png(p, where) for _, p in pngs]
        shapes = {im.shape for im in images}
        if len(shapes) > 1:
            odd = next(p for (_, p), im in zip(pngs, images) if im.shape != images[0].shape)
            raise InputError(f"{odd}: image size {sorted(shapes)} differ within {where}")
        times = entry["frame_times"]
        if not isinstance(times, list) or len(times) != len(images):
            raise InputError(
                f"{geo_path}: {where} has {len(images)} PNG frames but "
                f"{len(times) if isinstance(times, list) else 'no list of'} frame_times"
            )
        arr = np.stack(images)
        if slope != 1.0 or intercept != 0.0:
            arr = arr * np.float32(slope) + np.float32(intercept)
        try:
            slices.append(
                Slice(
                    slice_id=sid,
                    images=arr,
                    position=np.asarray(entry["position"], float),
                    orientation=np.asarray(entry["orientation"], float),
                    pixel_spacing=np.asarray(entry["pixel_spacing"], float),
                    frame_times=np.asarray(times, float),
                    source=f"slices/{sid}",
                    thickness=entry.get("thickness"),
                    meta={"image_file": f"slices/{sid}/{pngs[0][1].name}", "view": "SAX"},
                )
            )
        except InputError as exc:  # already names the slice
            raise InputError(f"{geo_path}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"{geo_path}: {where}: {exc}") from None
    n = {s.n_frames for s in slices}
    if len(n) > 1:
        raise InputError(f"{root}: slices have different frame counts {sorted(n)}")
    ed, es = geo.get("ed_frame", 0), geo.get("es_frame")
    nf = slices[0].n_frames
    for name, f in (("ed_frame", ed), ("es_frame", es)):
        if f is not None and not (isinstance(f, int) and 0 <= f < nf):
            raise InputError(f"{geo_path}: {name} must be a frame number in 0..{nf - 1}, got {f!r}")
    return SliceStack(order_base_to_apex(slices), patient_id=patient_id, ed_frame=ed, es_frame=es,
                      extra={"format": "png"})


def write(
    stack: SliceStack,
    out_dir: str | os.PathLike[str],
    *,
    patient_id: str | None = None,
) -> Path:
    """Write a stack as ``slices/{id}/{frame:03d}.png`` plus ``geometry.json``.

    Parameters
    ----------
    stack : SliceStack
    out_dir : path-like
        Replaced as a whole, atomically.
    patient_id : str, optional
        Recorded as ``"patient"`` in geometry.json (the configured id only).

    Returns
    -------
    Path
        ``out_dir``.
    """
    cv2 = _cv2()
    lo = min(float(s.images.min()) for s in stack)
    hi = max(float(s.images.max()) for s in stack)
    integral = all(np.all(np.equal(np.round(s.images), s.images)) for s in stack) and lo >= 0 and hi <= 65535
    slope, intercept = (1.0, 0.0) if integral else ((hi - lo) / 65535.0 or 1.0, lo)
    geo: dict = {"format": "heartsteer-png-1", "slices": {}}
    if patient_id:
        geo["patient"] = patient_id
    geo["ed_frame"] = stack.ed_frame
    if stack.es_frame is not None:
        geo["es_frame"] = stack.es_frame
    if not integral:
        geo["intensity"] = {"slope": slope, "intercept": intercept}
    with atomic_dir(out_dir) as tmp:
        for s in stack:
            d = tmp / "slices" / str(s.slice_id)
            d.mkdir(parents=True)
            for t in range(s.n_frames):
                px = np.clip(np.round((s.images[t].astype(np.float64) - intercept) / slope), 0, 65535)
                if not cv2.imwrite(str(d / f"{t:03d}.png"), px.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
                    raise OSError(f"cannot write {d / f'{t:03d}.png'}")
            entry = {
                "position": s.position.tolist(),
                "orientation": s.orientation.tolist(),
                "pixel_spacing": s.pixel_spacing.tolist(),
                "frame_times": s.frame_times.tolist(),
            }
            if s.thickness:
                entry["thickness"] = s.thickness
            geo["slices"][str(s.slice_id)] = entry
        (tmp / "geometry.json").write_text(json.dumps(geo, indent=1) + "\n", encoding="utf-8")
    return Path(out_dir)
