"""The data of the report's interactive 3D view (a self-contained canvas viewer).

pyvista 0.49's ``Plotter.export_html`` is deprecated and needs ``trame-pyvista``
(with trame, trame-vtk and their server stack), which the project does not pin; the
report carries its own small viewer instead (``templates/viewer.js.j2``): a 2D canvas,
painter's algorithm, orthographic camera, no network and no WebGL, so it opens offline
in any browser. This module packs what it draws: the heart's outer surface over the
image frames for each run, the deviation from the pilot, and the image contours.

Arrays travel as base64 of little-endian integers (issue #19): triangles as uint16 when
the surface has at most 65536 nodes (else uint32); positions, deviations and contour
points quantised to uint16 on their own range per coordinate, ``value = offset + q *
scale`` (:func:`decode_array`), a step of range / 65535: 1.5 µm across a 100 mm heart,
far below a screen pixel, in half the bytes of float32.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError

__all__ = ["decode", "decode_array", "viewer_payload"]

_Q = 65535  # uint16 steps


def _b64(a: NDArray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode("ascii")


def decode(text: str, dtype: str) -> NDArray:
    """Inverse of :func:`_b64` (``"float32"``, ``"uint16"`` or ``"uint32"``), flat."""
    return np.frombuffer(base64.b64decode(text), dtype=np.dtype(dtype).newbyteorder("<"))


def _indices(a: NDArray) -> dict:
    a = np.asarray(a, np.int64)
    dtype = "uint16" if a.size == 0 or a.max() <= 0xFFFF else "uint32"
    return {"b64": _b64(a, dtype), "dtype": dtype}


def _quantised(a: ArrayLike, components: int) -> dict:
    """``a`` (..., components) as uint16 steps over its own range per component."""
    v = np.asarray(a, float).reshape(-1, components)
    lo = v.min(axis=0) if len(v) else np.zeros(components)
    span = (v.max(axis=0) - lo) if len(v) else np.zeros(components)
    scale = np.where(span > 0, span / _Q, 1.0)
    q = np.clip(np.rint((v - lo) / scale), 0, _Q)
    return {"b64": _b64(q, "uint16"), "dtype": "uint16", "offset": [float(x) for x in lo],
            "scale": [float(x) for x in scale]}


def decode_array(entry: dict | str) -> NDArray:
    """A payload array as numbers, flat: a quantised entry as ``offset + q * scale``
    (float64), an index entry as its integers, a plain base64 string as float32."""
    if isinstance(entry, str):
        return decode(entry, "float32")
    raw = decode(entry["b64"], entry["dtype"])
    if "scale" not in entry:
        return raw
    k = len(entry["scale"])
    return (np.asarray(entry["offset"]) + raw.reshape(-1, k) * np.asarray(entry["scale"])).reshape(-1)


def viewer_payload(
    triangles: ArrayLike,
    runs: Mapping[str, ArrayLike],
    *,
    times: ArrayLike,
    deviation: ArrayLike | None = None,
    contours: Sequence[Sequence[ArrayLike]] | None = None,
    view: ArrayLike = (1.0, 0.0, 0.0),
    up: ArrayLike = (0.0, 0.0, 1.0),
    contour_step: int = 2,
) -> dict:
    """Pack a surface animation for the viewer.

    Parameters
    ----------
    triangles : array_like of shape (k, 3), int
        Surface triangles over the mesh nodes; only their nodes are sent.
    runs : mapping of name to array_like of shape (F, n, 3), mm
        Node positions per frame, e.g. ``{"pilot": ..., "controlled": ...}``.
    times : array_like of shape (F,), s
    deviation : array_like of shape (F, n), mm, optional
        Colours the surface (distance from the pilot).
    contours : sequence (per frame) of sequences of (m, 3) polylines, mm, optional
        Image contours drawn over the surface.
    view, up : array_like of shape (3,)
        Initial camera direction (from the heart toward the eye) and view-up.
    contour_step : int
        Keep every ``contour_step``-th contour point (the last one of each polyline kept).

    Returns
    -------
    dict
        JSON-ready: ``n_nodes``, ``triangles`` (index entry), ``runs`` (name → quantised
        (F, m, 3)), ``times``, ``deviation`` (quantised (F, m)), ``deviation_max``,
        ``contours`` (``points`` quantised (P, 3), ``lengths`` per frame), ``centre``,
        ``radius``, ``view``, ``up``; see :func:`decode_array`.
    """
    tri = np.asarray(triangles, np.int64)
    if tri.ndim != 2 or tri.shape[1] != 3 or len(tri) == 0:
        raise InputError(f"viewer: triangles must have shape (k, 3), got {tri.shape}")
    t = np.asarray(times, float).reshape(-1)
    if not runs:
        raise InputError("viewer: no run to show")
    used, local = np.unique(tri, return_inverse=True)
    local = local.reshape(tri.shape)
    packed = {}
    allpts = []
    for name, q in runs.items():
        q = np.asarray(q, float)
        if q.ndim != 3 or q.shape[0] != len(t) or q.shape[2] != 3 or q.shape[1] <= used.max():
            raise InputError(f"viewer: run {name!r} positions of shape {q.shape} do not fit {len(t)} frames")
        packed[str(name)] = _quantised(q[:, used], 3)
        allpts.append(q[:, used].reshape(-1, 3))
    allpts = np.vstack(allpts)
    centre = 0.5 * (allpts.min(axis=0) + allpts.max(axis=0))
    radius = float(np.linalg.norm(allpts - centre, axis=1).max()) or 1.0
    out = {
        "n_nodes": int(len(used)),
        "n_frames": int(len(t)),
        "triangles": _indices(local),
        "runs": packed,
        "run_names": list(packed),
        "times": [round(float(x), 6) for x in t],
        "centre": centre.round(4).tolist(),
        "radius": round(radius, 4),
        "view": np.asarray(view, float).tolist(),
        "up": np.asarray(up, float).tolist(),
        "deviation": None,
        "deviation_max": 0.0,
        "contours": None,
    }
    if deviation is not None:
        d = np.asarray(deviation, float)
        if d.shape[0] != len(t):
            raise InputError(f"viewer: deviation of shape {d.shape} does not fit {len(t)} frames")
        out["deviation"] = _quantised(d[:, used], 1)
        out["deviation_max"] = round(float(d[:, used].max()), 4) if d.size else 0.0
    if contours is not None:
        if len(contours) != len(t):
            raise InputError(f"viewer: contours for {len(contours)} frames, expected {len(t)}")
        pts, lengths = [], []
        step = max(1, int(contour_step))
        for frame_lines in contours:
            row = []
            for p in frame_lines:
                p = np.asarray(p, float).reshape(-1, 3)
                if len(p) < 2:
                    continue
                keep = np.unique(np.r_[np.arange(0, len(p), step), len(p) - 1])
                pts.append(p[keep])
                row.append(int(len(keep)))
            lengths.append(row)
        out["contours"] = {"points": _quantised(np.vstack(pts) if pts else np.zeros((0, 3)), 3),
                           "lengths": lengths}
    return out
