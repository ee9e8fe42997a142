"""Image targets ``register/targets.h5`` with the image frames' simulation times.

The layout of ``/targets`` (and its reader, :func:`heartsteer.io.edits.read_target_table`) is
:mod:`heartsteer.io.edits`'s;
:func:`write_image_targets` writes the file through :func:`heartsteer.io.edits.write_target_table`
and adds

    /frames/time   (F,) float64   s: simulation time of every image frame (0 = end-diastole)
    attrs: frames_time (the same, as an attribute), period_s, n_frames, ed_frame,
           heartsteer_version

so that control can copy the frame times into the controlled trajectory. The file is
written to a temporary name and renamed when complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer import __version__
from heartsteer.errors import InputError
from heartsteer.io import edits
from heartsteer.io.atomic import atomic_path

__all__ = ["read_frame_times", "write_image_targets"]


def write_image_targets(path: str | os.PathLike[str], table: dict[str, ArrayLike], *, frame_times: ArrayLike,
                  period: float | None = None, ed_frame: int = 0, attrs: dict | None = None) -> Path:
    """Write image targets and the frames' simulation times.

    Parameters
    ----------
    table : dict
        Columns ``node``, ``time``, ``target``, ``frame``, ``slice``, ``weight``, ``normal``
        (and optionally ``radius``), as :func:`heartsteer.io.edits.write_target_table` takes them.
    frame_times : array_like of shape (F,), s
    period : float, s, optional
        The simulation's cardiac period.
    attrs : dict, optional
        More root attributes (numbers or strings).
    """
    import h5py

    ft = np.asarray(frame_times, float).reshape(-1)
    if not np.all(np.isfinite(ft)):
        raise InputError("write_image_targets: frame times are not finite")
    unknown = set(table) - set(edits.TARGET_COLUMNS) - {"radius"}
    if unknown:
        raise InputError(f"write_image_targets: unknown column {sorted(unknown)[0]!r}")
    path = Path(path)
    with atomic_path(path) as tmp:
        edits.write_target_table(tmp, **table)
        with h5py.File(tmp, "a") as f:
            f.create_dataset("frames/time", data=ft)
            f.attrs["frames_time"] = ft
            f.attrs["n_frames"] = len(ft)
            f.attrs["ed_frame"] = int(ed_frame)
            f.attrs["heartsteer_version"] = __version__
            if period is not None:
                f.attrs["period_s"] = float(period)
            for key, value in (attrs or {}).items():
                f.attrs[key] = value
    return path


def read_frame_times(path: str | os.PathLike[str]) -> NDArray[np.float64] | None:
    """``/frames/time`` of a targets file, or None when it has none."""
    from heartsteer.io.hdf5 import open_complete

    with open_complete(path, "targets") as f:
        if "frames/time" in f:
            return np.asarray(f["frames/time"][()], float)
    return None
