"""Global function from a cavity volume curve: EDV, ESV, SV, EF and the peak flow rates."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from heartsteer.errors import InputError

__all__ = ["choose_ed_es", "volume_indices"]


def choose_ed_es(lv_ml: ArrayLike, *, ed_frame: int | None = None, es_frame: int | None = None) -> tuple[int, int]:
    """End-diastolic and end-systolic frames: given ones (e.g. ACDC ``Info.cfg``), else the
    largest and the smallest LV volume (first of ties)."""
    v = np.asarray(lv_ml, float)
    if v.ndim != 1 or not len(v):
        raise InputError(f"a volume curve must be a non-empty 1-D array, got shape {v.shape}")
    for name, f in (("ed_frame", ed_frame), ("es_frame", es_frame)):
        if f is not None and not 0 <= int(f) < len(v):
            raise InputError(f"{name} {f} is outside the {len(v)} frames")
    finite = np.where(np.isfinite(v), v, np.nan)
    ed = int(ed_frame) if ed_frame is not None else int(np.nanargmax(finite))
    es = int(es_frame) if es_frame is not None else int(np.nanargmin(finite))
    return ed, es


def volume_indices(volume_ml: ArrayLike, frame_times: ArrayLike | None = None, *, ed_frame: int, es_frame: int,
                   rates: bool = True) -> dict:
    """The §12 indices of one cavity's volume curve.

    Parameters
    ----------
    volume_ml : array_like of shape (T,), mL
        Volume at each image frame over one cycle.
    frame_times : array_like of shape (T,), s, optional
        Needed for the rates; the cycle is taken as periodic (the step after the last
        frame is the mean frame interval).
    ed_frame, es_frame : int
        From :func:`choose_ed_es` (of the LV: both ventricles use the LV's frames).
    rates : bool, default True
        Add ``peak_ejection_ml_s`` (largest outflow, a positive number) and
        ``peak_filling_ml_s`` (largest inflow), from central differences over the
        periodic curve; None both with fewer than 3 frames (a study of ED and ES only).

    Returns
    -------
    dict
        ``edv_ml, esv_ml, sv_ml, ef_percent, ed_frame, es_frame, ml_per_frame`` (+ rates).
        A frame without a volume (NaN) is ``None`` in ``ml_per_frame``.
    """
    v = np.asarray(volume_ml, float)
    if v.ndim != 1 or not len(v):
        raise InputError(f"a volume curve must be a non-empty 1-D array, got shape {v.shape}")
    edv, esv = float(v[ed_frame]), float(v[es_frame])
    out = {
        "edv_ml": edv, "esv_ml": esv, "sv_ml": edv - esv,
        "ef_percent": 100.0 * (edv - esv) / edv if np.isfinite(edv) and edv > 0 else float("nan"),
        "ed_frame": int(ed_frame), "es_frame": int(es_frame),
        "ml_per_frame": [float(x) if np.isfinite(x) else None for x in v],
    }
    if rates:
        if frame_times is None:
            raise InputError("peak ejection and filling rates need the frame times")
        t = np.asarray(frame_times, float)
        if t.shape != v.shape or np.any(np.diff(t) <= 0):
            raise InputError(f"frame times must increase and match the {len(v)} volumes, got shape {t.shape}")
        if len(t) < 3:  # ED and ES only (ACDC's labelled frames): no curve to differentiate
            out["peak_ejection_ml_s"] = out["peak_filling_ml_s"] = None
            return out
        step = float(np.mean(np.diff(t)))
        t_ext = np.r_[t[0] - step, t, t[-1] + step]
        v_ext = np.r_[v[-1], v, v[0]]
        dvdt = (v_ext[2:] - v_ext[:-2]) / (t_ext[2:] - t_ext[:-2])
        out["peak_ejection_ml_s"] = float(np.nanmax(-dvdt)) if np.isfinite(dvdt).any() else float("nan")
        out["peak_filling_ml_s"] = float(np.nanmax(dvdt)) if np.isfinite(dvdt).any() else float("nan")
    return out
