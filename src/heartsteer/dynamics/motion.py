"""A stored trajectory at any time: cubic Hermite between its samples.

This is the one interpolant of a sampled trajectory (positions and velocities at
increasing times). The controlled run's pilot motion
(:class:`heartsteer.control.targets.PilotMotion`), the registration's pilot at the
image frames (:class:`heartsteer.registration.PilotSampler`) and the report's model
at the frames all evaluate it, with the same arithmetic:

    q(t) = h00(s) q_i + h10(s) v_i + h01(s) q_{i+1} + h11(s) v_{i+1},  s = (t - t_i) / (t_{i+1} - t_i),

with the cubic Hermite basis of :func:`hermite_weights` (h10 and h11 already scaled by
the span). It is exact at the samples and C¹. Without velocities it is linear.

Times are in s, positions in mm, velocities in mm/s.
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.dynamics import _kernels as K

__all__ = ["combine", "hermite_weights", "interpolate", "weights_at"]

_F = NDArray[np.float64]


def hermite_weights(s, span):
    """(h00, h10, h01, h11) at relative position ``s`` in [0, 1] of a span of ``span`` s.

    h10 and h11 include the span, so they multiply velocities directly. ``s`` and
    ``span`` may be floats or arrays (the same arithmetic either way)."""
    s2, s3 = s * s, s * s * s
    return 2 * s3 - 3 * s2 + 1, (s3 - 2 * s2 + s) * span, -2 * s3 + 3 * s2, (s3 - s2) * span


def combine(p0: _F, v0: _F, p1: _F, v1: _F, weights, out: _F | None = None) -> _F:
    """``h00 p0 + h10 v0 + h01 p1 + h11 v1`` for (n, 3) arrays, in that order (``weights``
    from :func:`hermite_weights`)."""
    if out is None:
        out = np.empty(p0.shape)
    K.hermite(p0, v0, p1, v1, *(float(w) for w in weights), out)
    return out


def interpolate(time: ArrayLike, positions: _F, velocities: _F | None, times: ArrayLike,
                nodes: ArrayLike | None = None, *, snap: float = 0.0) -> _F:
    """Positions of ``nodes`` at ``times``, (len(times), len(nodes), 3), mm.

    Parameters
    ----------
    time : array_like of shape (T,), s
        Sample times, increasing, T ≥ 2.
    positions : ndarray of shape (T, n, 3), mm
    velocities : ndarray of shape (T, n, 3), mm/s, or None
        Cubic Hermite with them, linear without.
    times : array_like, s
        Where to evaluate; clamped to the samples' span.
    nodes : array_like of int, optional
        Which nodes (default all).
    snap : float, s
        A time within ``snap`` of a sample is that sample, exactly (an integration
        step's time accumulates rounding; 0: only an exact hit).
    """
    t = np.asarray(time, float)
    times = np.atleast_1d(np.asarray(times, float))
    nodes = np.arange(positions.shape[1]) if nodes is None else np.asarray(nodes, np.int64)
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    span = t[i + 1] - t[i]
    s = np.clip((times - t[i]) / span, 0.0, 1.0)
    tol = snap / span
    s = np.where(s < tol, 0.0, np.where(s > 1.0 - tol, 1.0, s))
    exact = np.where(s == 0.0, 0, np.where(s == 1.0, 1, -1))
    if velocities is None:  # linear: the velocity terms weigh nothing
        weights, velocities = (1 - s, 0.0 * s, s, 0.0 * s), positions
    else:
        weights = hermite_weights(s, span)
    out = np.empty((len(times), len(nodes), 3))
    K.hermite_rows(positions, velocities, i, *weights, exact, nodes, out)
    return out


def weights_at(times: list[float], time: float, *, snap: float = 0.0) -> tuple[int, tuple | None]:
    """Where one ``time`` lies among sample ``times`` (a list of floats), as :func:`interpolate`
    puts it, in plain floats (the same numbers, without numpy's per-call cost): ``(i, None)``
    if it is sample ``i`` (within ``snap``), else ``(i, (h00, h10, h01, h11))``, the Hermite
    weights of sample ``i`` and ``i + 1`` (:func:`combine` applies them)."""
    i = min(max(bisect.bisect_right(times, time) - 1, 0), len(times) - 2)
    span = times[i + 1] - times[i]
    s = min(max((time - times[i]) / span, 0.0), 1.0)
    tol = snap / span
    if s < tol:
        return i, None
    if s > 1.0 - tol:
        return i + 1, None
    return i, hermite_weights(s, span)
