"""Binary masks and the polygons that bound them, in pixel (row, col) coordinates."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["fill_polygon", "mask_outline"]


def fill_polygon(shape: tuple[int, int], pts_rc: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Mask of the pixels whose centres lie inside a closed polygon given in (row, col).

    Even-odd scanline fill through the pixel centres, so that the area is
    unbiased (OpenCV's fillPoly also paints the pixels the outline crosses).
    """
    m = np.zeros(shape, np.uint8)
    p = np.asarray(pts_rc, float)
    if len(p) < 3:
        return m
    q = np.roll(p, -1, axis=0)
    r_lo = max(0, int(np.ceil(p[:, 0].min())))
    r_hi = min(shape[0] - 1, int(np.floor(p[:, 0].max())))
    if r_hi < r_lo:
        return m
    rows = np.arange(r_lo, r_hi + 1, dtype=float)[:, None]  # (R, 1)
    y0, y1 = p[None, :, 0], q[None, :, 0]
    x0, x1 = p[None, :, 1], q[None, :, 1]
    # half-open rule: an edge counts for rows in [min(y0, y1), max(y0, y1))
    crosses = (rows >= np.minimum(y0, y1)) & (rows < np.maximum(y0, y1))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = x0 + (rows - y0) * (x1 - x0) / (y1 - y0)
    x = np.where(crosses, x, np.inf)
    x.sort(axis=1)
    cols = np.arange(shape[1], dtype=float)
    for i, r in enumerate(range(r_lo, r_hi + 1)):
        xs = x[i][np.isfinite(x[i])]
        for a, b in zip(xs[0::2], xs[1::2]):
            c0 = max(0, int(np.ceil(a)))
            c1 = min(shape[1] - 1, int(np.ceil(b)) - 1)
            if c1 >= c0:
                m[r, c0 : c1 + 1] = 1
    del cols
    return m


def mask_outline(mask: NDArray, *, upsample: int = 4) -> NDArray[np.float64] | None:
    """Subpixel closed outline (row, col) of the largest region of a binary mask.

    The mask is bilinearly upsampled and cut at 0.5, so the outline runs along
    the region's edge (half a pixel outside its boundary pixels' centres).
    """
    m = (np.asarray(mask) > 0).astype(np.float32)
    if m.sum() == 0:
        return None
    big = cv2.resize(m, None, fx=upsample, fy=upsample, interpolation=cv2.INTER_LINEAR)
    # INTER_LINEAR maps destination pixel u to source (u + 0.5) / k - 0.5; the edge of
    # the unit-valued pixels is at 0.5 of the interpolated ramp, so threshold there.
    binary = (big >= 0.5).astype(np.uint8)
    cnts, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cnts:
        return None
    c = max(cnts, key=cv2.contourArea).reshape(-1, 2)[:, ::-1].astype(float)
    pts = (c + 0.5) / upsample - 0.5
    return pts
