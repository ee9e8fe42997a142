"""The images' own timing, as ``heartsteer segment`` records it in ``segment.json``.

``segment.json`` → ``cycle``: ``frame_times_s`` (each frame's time after the R wave, s) and,
when the images tell it, ``cycle_s`` (the R-R interval the frames lie in: DICOM
NominalInterval, else the frames' count times their interval). Guide-point files carry frame
numbers only, so registration reads the times from here to place a study of a few frames
(end-diastole and end-systole alone) at its real phases.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from heartsteer.errors import InputError

__all__ = ["read_cycle"]


def read_cycle(path: str | os.PathLike[str]) -> tuple[NDArray[np.float64], float | None]:
    """The frame times and image cycle of a ``segment.json``.

    Parameters
    ----------
    path : path-like
        ``segment.json`` (or any JSON file with that ``cycle`` mapping).

    Returns
    -------
    frame_times : ndarray of shape (F,), s
        Increasing.
    cycle : float or None, s
        Longer than the frames' span; None when the file does not give it.

    Raises
    ------
    InputError
        If the file is missing or unreadable, or its times are not increasing finite numbers.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{p}: not readable as JSON ({exc})") from None
    cycle = data.get("cycle") if isinstance(data, dict) else None
    if not isinstance(cycle, dict) or "frame_times_s" not in cycle:
        raise InputError(f"{p}: no cycle.frame_times_s (the images' frame times, as heartsteer segment writes them)")
    try:
        times = np.asarray(cycle["frame_times_s"], float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{p}: cycle.frame_times_s must be a list of numbers (s)") from None
    if len(times) < 1 or not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise InputError(f"{p}: cycle.frame_times_s must be increasing finite numbers (s), got {times.tolist()}")
    length = cycle.get("cycle_s")
    if length is not None:
        if isinstance(length, bool) or not isinstance(length, (int, float)) or not math.isfinite(length) \
                or length <= times[-1] - times[0]:
            raise InputError(f"{p}: cycle.cycle_s must be a number of seconds longer than the frames' span "
                             f"({times[-1] - times[0]:.3f} s), got {length!r}")
        length = float(length)
    return times, length
