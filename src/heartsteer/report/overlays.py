"""Overlay pictures of contours on cine images, for people to check a segmentation.

One montage per slice: every frame (or a chosen few) cropped to the heart,
enlarged, with the contours drawn on it and the slice id and frame in each
tile's title. Colours: LV endocardium red, LV epicardium green, RV free wall
cyan, RV septum magenta, RV insertion points yellow; reference contours (if
given) as small white dots.

Tiles are enlarged by pixel replication (nearest neighbour), so every image pixel shows
as the square it is, with no interpolation halo, while the contours are drawn on the
enlarged tile at sub-pixel precision. Replicated pixels also compress: the PNG of a real
study's slice is far smaller than the bicubic one (issue #19).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from heartsteer.io.atomic import atomic_path

#: BGR colours of the contour kinds drawn.
COLOURS = {
    "lv_endocardium": (60, 60, 255),
    "lv_epicardium": (60, 220, 60),
    "rv_freewall": (255, 220, 0),
    "rv_septum": (255, 80, 255),
}
_CLOSED = {"lv_endocardium", "lv_epicardium"}
#: zlib level of the overlay PNGs: 6 compresses them nearly as well as 9 in much less time.
PNG_LEVEL = 6


def _crop_box(
    contours: Sequence[Mapping[str, NDArray]], shape: tuple[int, int], margin: int
) -> tuple[int, int, int, int]:
    pts = [p for d in contours for k, p in d.items() if len(p)]
    if not pts:
        r0, c0 = shape[0] // 4, shape[1] // 4
        return r0, c0, shape[0] - r0, shape[1] - c0
    allp = np.vstack(pts)
    lo = np.floor(allp.min(axis=0)).astype(int) - margin
    hi = np.ceil(allp.max(axis=0)).astype(int) + margin
    size = int(max(hi - lo))
    mid = (lo + hi) // 2
    r0 = int(np.clip(mid[0] - size // 2, 0, max(0, shape[0] - size)))
    c0 = int(np.clip(mid[1] - size // 2, 0, max(0, shape[1] - size)))
    return r0, c0, min(shape[0], r0 + size), min(shape[1], c0 + size)


def _to_px(points: NDArray, r0: int, c0: int, scale: int) -> NDArray[np.int32]:
    # pixel centre (r, c) sits at ((c - c0 + 0.5) * scale, (r - r0 + 0.5) * scale); 4 fractional bits
    xy = np.stack([(points[:, 1] - c0 + 0.5) * scale, (points[:, 0] - r0 + 0.5) * scale], axis=1)
    return np.round(xy * 16).astype(np.int32)


def slice_montage(
    images: NDArray[np.floating],
    contours: Sequence[Mapping[str, NDArray]],
    *,
    slice_id: int,
    status: str = "",
    frames: Sequence[int] | None = None,
    reference: Sequence[Mapping[str, NDArray]] | None = None,
    scale: int = 4,
    columns: int = 5,
    margin: int = 12,
) -> NDArray[np.uint8]:
    """A montage of the frames of one slice with contours drawn on them.

    Parameters
    ----------
    images : ndarray of shape (F, rows, cols)
    contours : sequence of mapping, one per frame
        Contour kind to (n, 2) pixel (row, col) points (see
        :data:`heartsteer.imaging.segment.CONTOUR_KINDS`).
    slice_id : int
        Shown in every tile's title.
    status : str
        Appended to the title (e.g. why the slice was skipped).
    frames : sequence of int, optional
        Frames to show (default: all).
    reference : sequence of mapping, optional
        Reference contours per frame (any kinds), drawn as dots.
    scale : int
        Enlargement of the cropped tiles.
    columns : int
        Tiles per row.
    margin : int
        Pixels of context around the contours.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 (BGR)
    """
    images = np.asarray(images, np.float32)
    n_f = images.shape[0]
    frames = list(range(n_f)) if frames is None else [int(f) for f in frames]
    shown = [contours[f] for f in frames] + ([reference[f] for f in frames] if reference else [])
    r0, c0, r1, c1 = _crop_box(shown, images.shape[1:], margin)
    lo, hi = np.percentile(images[:, r0:r1, c0:c1], [0.5, 99.5])
    hi = hi if hi > lo else lo + 1
    title_h = 22
    tiles = []
    for f in frames:
        im = np.clip((images[f, r0:r1, c0:c1] - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
        im = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        im = cv2.cvtColor(im, cv2.COLOR_GRAY2BGR)
        if reference:
            for pts in reference[f].values():
                for x, y in _to_px(np.asarray(pts, float).reshape(-1, 2), r0, c0, scale) / 16.0:
                    cv2.circle(im, (int(round(x)), int(round(y))), 2, (255, 255, 255), -1, cv2.LINE_AA)
        for kind, colour in COLOURS.items():
            pts = contours[f].get(kind)
            if pts is None or len(pts) < 2:
                continue
            cv2.polylines(im, [_to_px(pts, r0, c0, scale)], kind in _CLOSED, colour, 1, cv2.LINE_AA, shift=4)
        ins = contours[f].get("rv_inserts")
        if ins is not None:
            for x, y in _to_px(ins, r0, c0, scale) / 16.0:
                cv2.circle(im, (int(round(x)), int(round(y))), 3, (0, 230, 255), 1, cv2.LINE_AA)
        head = np.zeros((title_h, im.shape[1], 3), np.uint8)
        text = f"slice {slice_id} frame {f}"
        if not contours[f]:
            text += " (none)"
        cv2.putText(head, text, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(np.vstack([head, im]))
    columns = max(1, min(columns, len(tiles)))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i : i + columns]) for i in range(0, len(tiles), columns)])
    banner = np.zeros((26, grid.shape[1], 3), np.uint8)
    label = f"slice {slice_id}" + (f": {status}" if status else "")
    cv2.putText(banner, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 230, 255), 1, cv2.LINE_AA)
    return np.vstack([banner, grid])


def write_png(path: str | os.PathLike[str], image: NDArray[np.uint8]) -> Path:
    """Write a BGR image as PNG atomically (zlib level 6: lossless)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
        if not ok:
            raise OSError(f"cannot encode {path.name} as PNG")
        tmp.write_bytes(buf.tobytes())
    return path


def write_segmentation_overlays(out_dir: str | os.PathLike[str], segmentation, *, reference=None, frames=None,
                                long_axis=()) -> list[Path]:
    """Write ``slice_{id:03d}.png`` for every slice of a :class:`~heartsteer.imaging.segment.Segmentation`.

    Parameters
    ----------
    out_dir : path-like
    segmentation : Segmentation
    reference : mapping, optional
        ``{slice_id: [per-frame mapping kind -> (n, 2) pixel points]}`` drawn as dots.
    frames : sequence of int, optional
        Frames to show (default all).
    long_axis : iterable of (Slice, SliceSegmentation), optional
        Long-axis views and their results (:func:`~heartsteer.imaging.segment.segment_long_axis`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    views = [(segmentation.stack.by_id(s.slice_id), s) for s in segmentation.slices] + list(long_axis)
    for sl, s in views:
        status = "" if s.ok else f"skipped: {s.reason}"
        img = slice_montage(sl.images, s.contours, slice_id=s.slice_id, status=status, frames=frames,
                            reference=None if reference is None else reference.get(s.slice_id))
        written.append(write_png(out / f"slice_{s.slice_id:03d}.png", img))
    return written
