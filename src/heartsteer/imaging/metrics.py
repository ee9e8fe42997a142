"""Segmentation accuracy: Dice overlap, contour distances and coverage.

Contours are ordered point sequences, shape (n, d) with d = 2 (pixel
``(row, col)``) or 3 (patient mm). Distances are measured from points to the
*polyline* through the other contour's points (point-to-segment), so a
sparsely sampled reference (biv-me's contours step about two pixels) is not
penalized for its sampling.

Definitions
-----------
directed distance ``d(A → B)``
    Mean over the points of ``A`` of the distance to the polyline ``B``.
symmetric (mean) contour distance
    ``(d(A → B) + d(B → A)) / 2``: the average of the two directed means, so
    that the result does not depend on which contour is sampled more densely.
coverage
    The fraction of reference contours for which a contour of the same kind
    was produced.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: ACDC label codes.
LABELS = {"rv_cavity": 1, "lv_myocardium": 2, "lv_cavity": 3}


def dice(a: ArrayLike, b: ArrayLike, label: int) -> float:
    """Dice overlap ``2|A∩B| / (|A|+|B|)`` of one label in two label maps.

    Parameters
    ----------
    a, b : array_like of int, same shape
        Label maps.
    label : int
        The label compared.

    Returns
    -------
    float in [0, 1]; ``nan`` when the label is absent from both maps.
    """
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"label maps differ in shape: {a.shape} vs {b.shape}")
    ma = a == label
    mb = b == label
    denom = int(ma.sum()) + int(mb.sum())
    if denom == 0:
        return float("nan")
    return 2.0 * float(np.logical_and(ma, mb).sum()) / denom


def dice_per_label(a: ArrayLike, b: ArrayLike, labels: dict[str, int] | None = None) -> dict[str, float]:
    """Dice of each named label (default :data:`LABELS`), see :func:`dice`."""
    labels = LABELS if labels is None else labels
    return {name: dice(a, b, code) for name, code in labels.items()}


def _as_points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"{name} must have shape (n, 2) or (n, 3), got {p.shape}")
    if len(p) == 0:
        raise ValueError(f"{name} is empty")
    return p


def point_to_polyline(
    points: ArrayLike, polyline: ArrayLike, *, closed: bool = True
) -> NDArray[np.float64]:
    """Distance of each point to a polyline.

    Parameters
    ----------
    points : array_like of shape (n, d)
    polyline : array_like of shape (m, d)
        Vertices in order; one vertex is treated as a point.
    closed : bool
        Whether the last vertex joins the first.

    Returns
    -------
    ndarray of shape (n,), in the units of the coordinates.
    """
    p = _as_points(points, "points")
    q = _as_points(polyline, "polyline")
    if p.shape[1] != q.shape[1]:
        raise ValueError(f"points are {p.shape[1]}-D but the polyline is {q.shape[1]}-D")
    if len(q) == 1:
        return np.linalg.norm(p - q[0], axis=1)
    a = q
    b = np.roll(q, -1, axis=0) if closed else q[1:]
    a = a if closed else q[:-1]
    ab = b - a  # (s, d)
    l2 = np.einsum("sd,sd->s", ab, ab)
    l2 = np.where(l2 > 0, l2, 1.0)
    ap = p[:, None, :] - a[None, :, :]  # (n, s, d)
    t = np.clip(np.einsum("nsd,sd->ns", ap, ab) / l2, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(p[:, None, :] - closest, axis=2)
    return d.min(axis=1)


def directed_contour_distance(
    a: ArrayLike, b: ArrayLike, *, b_closed: bool = True, spacing: ArrayLike | None = None
) -> float:
    """Mean distance from the points of ``a`` to the polyline ``b``.

    Parameters
    ----------
    a, b : array_like of shape (n, d), (m, d)
    b_closed : bool
        Whether ``b`` is a closed contour.
    spacing : array_like of shape (d,), optional
        Scale per coordinate before measuring (pixel ``(Δr, Δc)`` to get mm).
    """
    a = _as_points(a, "a")
    b = _as_points(b, "b")
    if spacing is not None:
        sp = np.asarray(spacing, float)
        a, b = a * sp, b * sp
    return float(point_to_polyline(a, b, closed=b_closed).mean())


def mean_contour_distance(
    a: ArrayLike,
    b: ArrayLike,
    *,
    a_closed: bool = True,
    b_closed: bool = True,
    spacing: ArrayLike | None = None,
) -> float:
    """Symmetric mean contour distance ``(d(a→b) + d(b→a)) / 2``.

    Parameters
    ----------
    a, b : array_like of shape (n, d), (m, d)
        Ordered contours in the same coordinates.
    a_closed, b_closed : bool
        Whether each contour is closed.
    spacing : array_like of shape (d,), optional
        Scale per coordinate (pixel ``(Δr, Δc)`` gives mm).

    Returns
    -------
    float, in the units of the (scaled) coordinates.
    """
    return 0.5 * (
        directed_contour_distance(a, b, b_closed=b_closed, spacing=spacing)
        + directed_contour_distance(b, a, b_closed=a_closed, spacing=spacing)
    )


def angular_extent_mask(
    points: ArrayLike, reference: ArrayLike, centre: ArrayLike, *, margin: float = 0.0
) -> NDArray[np.bool_]:
    """Which ``points`` lie within the angular extent of an open ``reference`` about ``centre``.

    The extent is the smallest arc of directions (seen from ``centre``) that
    holds every reference point, found as the complement of the largest
    angular gap between them. Only the first two coordinates are used.

    Parameters
    ----------
    points : array_like of shape (n, d)
    reference : array_like of shape (m, d)
    centre : array_like of shape (d,) or (2,)
    margin : float
        Radians added on both sides of the arc.

    Returns
    -------
    ndarray of shape (n,), bool
    """
    p = _as_points(points, "points")
    r = _as_points(reference, "reference")
    c = np.asarray(centre, float).reshape(-1)[:2]
    tr = np.sort(np.arctan2(r[:, 0] - c[0], r[:, 1] - c[1]))
    if len(tr) < 2:
        start, width = tr[0], 0.0
    else:
        gaps = np.diff(np.concatenate([tr, tr[:1] + 2 * np.pi]))
        k = int(np.argmax(gaps))
        start = tr[(k + 1) % len(tr)]
        width = 2 * np.pi - gaps[k]
    tp = np.arctan2(p[:, 0] - c[0], p[:, 1] - c[1])
    rel = np.mod(tp - (start - margin), 2 * np.pi)
    return rel <= width + 2 * margin


def coverage(reference_keys: Iterable, produced_keys: Iterable) -> float:
    """Fraction of the reference contours (keys such as (slice, frame, kind)) that were produced."""
    ref = set(reference_keys)
    if not ref:
        return float("nan")
    return len(ref & set(produced_keys)) / len(ref)


def summarize(values: Sequence[float]) -> dict[str, float]:
    """Mean, median, max and count of a list of distances (ignoring NaN)."""
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return {"mean": float("nan"), "median": float("nan"), "max": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max()), "n": int(v.size)}


# --------------------------------------------------------------------------- reference comparison

#: Contour kinds compared with a reference, and whether ours are closed curves.
COMPARED_KINDS = ("lv_endocardium", "lv_epicardium", "rv_endocardium")


def is_closed_polyline(points: ArrayLike, *, factor: float = 3.0) -> bool:
    """Whether a sampled contour closes on itself: its end-to-start gap is at most
    ``factor`` times its median step."""
    p = np.asarray(points, float)
    if len(p) < 4:
        return False
    step = float(np.median(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    return float(np.linalg.norm(p[-1] - p[0])) <= factor * max(step, 1e-9)


def join_open_arcs(first: ArrayLike, second: ArrayLike) -> NDArray[np.float64]:
    """Join two open arcs (e.g. an RV free wall and its septum) into one loop.

    ``second`` is reversed when that makes the two joints shorter.
    """
    a = np.asarray(first, float)
    b = np.asarray(second, float)
    fwd = np.linalg.norm(a[-1] - b[0]) + np.linalg.norm(b[-1] - a[0])
    rev = np.linalg.norm(a[-1] - b[-1]) + np.linalg.norm(b[0] - a[0])
    return np.vstack([a, b if fwd <= rev else b[::-1]])


def compare_with_reference(
    reference: dict,
    produced: dict,
    *,
    spacing: dict,
    centres: dict,
) -> dict:
    """Distances between produced contours and reference contours of the same kind.

    Parameters
    ----------
    reference : dict
        ``{(slice_id, frame, kind): (n, 2) pixel points}``; kinds of
        :data:`COMPARED_KINDS`. A reference may be open (biv-me's LV
        epicardium leaves out the septum; some RV free walls start mid-way).
    produced : dict
        Same keys, our contours: closed, or open arcs (a basal slice's).
    spacing : dict
        ``{slice_id: (Δr, Δc)}`` mm, to measure in mm.
    centres : dict
        ``{(slice_id, frame): (2,)}`` pixel point (our LV centre) about which
        the angular extent of an open reference is taken.

    Returns
    -------
    dict
        Per compared key: ``ref_to_ours`` (mean distance of the reference
        points to our closed polyline, mm), ``ours_to_ref`` (mean distance of
        our points to the reference polyline, mm; for an open reference only
        our points within its angular extent about the centre count, and the
        reference is not closed), ``symmetric`` (the mean of the two), and
        ``reference_closed``.
    """
    out = {}
    for key, ref in reference.items():
        ours = produced.get(key)
        if ours is None or len(ours) < 2:
            continue
        sid, frame = key[0], key[1]
        sp = np.asarray(spacing[sid], float)
        closed = is_closed_polyline(ref)
        # ours is closed but for the open endocardial arcs of a basal slice that the valve plane cuts
        d_ro = directed_contour_distance(ref, ours, b_closed=is_closed_polyline(ours), spacing=sp)
        mine = np.asarray(ours, float)
        if not closed:
            c = centres.get((sid, frame), np.asarray(ours, float).mean(axis=0))
            m = angular_extent_mask(mine, ref, c)
            if m.sum() >= 2:
                mine = mine[m]
        d_or = directed_contour_distance(mine, ref, b_closed=closed, spacing=sp)
        out[key] = {"ref_to_ours": d_ro, "ours_to_ref": d_or, "symmetric": 0.5 * (d_ro + d_or),
                    "reference_closed": bool(closed)}
    return out


def summarize_comparison(reference: dict, produced: dict, results: dict) -> dict:
    """Per kind: mean symmetric and ref-to-ours distance (mm), coverage, and the same per slice."""
    summary = {}
    for kind in COMPARED_KINDS:
        keys = [k for k in reference if k[2] == kind]
        res = {k: v for k, v in results.items() if k[2] == kind}
        per_slice = {}
        for sid in sorted({k[0] for k in keys}):
            ks = [k for k in keys if k[0] == sid]
            rs = [res[k] for k in ks if k in res]
            per_slice[str(sid)] = {
                "symmetric_mm": float(np.mean([r["symmetric"] for r in rs])) if rs else None,
                "ref_to_ours_mm": float(np.mean([r["ref_to_ours"] for r in rs])) if rs else None,
                "coverage": len(rs) / len(ks),
                "n_reference": len(ks),
            }
        summary[kind] = {
            "symmetric_mm": float(np.mean([r["symmetric"] for r in res.values()])) if res else None,
            "ref_to_ours_mm": float(np.mean([r["ref_to_ours"] for r in res.values()])) if res else None,
            "coverage": coverage(keys, [k for k in produced if k[2] == kind]) if keys else None,
            "n_reference": len(keys),
            "n_compared": len(res),
            "per_slice": per_slice,
        }
    return summary
