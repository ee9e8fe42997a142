"""Metrics of a controlled run (ARCHITECTURE §8).

* :func:`target_metrics`: count, in-D fraction, median and max error.
* :func:`effort_metrics`: Σ |u|² h over every step and node (µN² s) and max |u| (µN).
* :func:`pattern_metrics`: per path, over its window, the Pearson correlation of
  the control node's step-length profile |q_{k+1} - q_k| with the pilot's, and
  the ratio of RMS jerks (third differences / h³, stencils inside the window),
  controlled over pilot. Also the RMS jerk over the minimum-jerk drag with the
  same end points (a scale that exists when the pilot's jerk is zero, as in a
  rigid free fall).
* :func:`sampled_jerk_ratio`: the same RMS jerk ratio at a coarser, uniform sampling
  (a patient run's 10 ms output), per node over the whole run: what the motion shows at
  the rate it is looked at, without the micrometre ringing of single steps.
* :func:`locality_metrics`: deviation from the pilot against geodesic distance from
  the nearest control node (in spread radii), at the window ends, and the largest
  deviation at samples before the first window.

Inputs are arrays sampled at integration steps (the controlled run stores every
controlled step; :meth:`PilotMotion.at_steps` gives the pilot at the same steps).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.control.spread import geodesic_distances

_F = NDArray[np.float64]


def target_metrics(error_mm: ArrayLike, reached: ArrayLike) -> dict:
    """``{count, reached_fraction, error_mm_median, error_mm_max}`` (§8 metrics.json keys)."""
    e = np.asarray(error_mm, float)
    r = np.asarray(reached, bool)
    if len(e) == 0:
        return {"count": 0, "reached_fraction": 1.0, "error_mm_median": 0.0, "error_mm_max": 0.0}
    return {"count": int(len(e)), "reached_fraction": float(r.mean()),
            "error_mm_median": float(np.median(e)), "error_mm_max": float(e.max())}


def effort_metrics(forces: ArrayLike, dt: float) -> dict:
    """``{sum_u2_h, max_u}`` from per-step forces (steps, n, 3), µN, step ``dt`` s."""
    f = np.asarray(forces, float)
    sq = np.einsum("...i,...i->...", f, f)
    return {"sum_u2_h": float(sq.sum() * dt), "max_u": float(np.sqrt(sq.max())) if sq.size else 0.0}


def _step_lengths(q: _F) -> _F:
    return np.linalg.norm(np.diff(q, axis=0), axis=-1)


def _rms_jerk(q: _F, h: float) -> float:
    if len(q) < 4:
        return 0.0
    j = np.diff(q, 3, axis=0) / h ** 3
    return float(np.sqrt(np.mean(np.einsum("ki,ki->k", j, j))))


def minimum_jerk_rms(q_start: _F, q_end: _F, v_start: _F, v_end: _F, a_start: _F, a_end: _F,
                     duration: float) -> float:
    """RMS jerk of the quintic (minimum-jerk) path with the given end states, mm/s³."""
    T = duration
    # q(t) = c0 + c1 t + ... + c5 t^5; solve the boundary conditions per axis.
    M = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, T, T ** 2, T ** 3, T ** 4, T ** 5], [0, 1, 2 * T, 3 * T ** 2, 4 * T ** 3, 5 * T ** 4],
                  [0, 0, 2, 6 * T, 12 * T ** 2, 20 * T ** 3]], float)
    rhs = np.stack([q_start, v_start, a_start, q_end, v_end, a_end])
    c = np.linalg.solve(M, rhs)
    # jerk(t) = A + B t + C t² per axis (A = 6 c3, B = 24 c4, C = 60 c5): its square
    # integrated over [0, T] exactly.
    A, B, C = 6.0 * c[3], 24.0 * c[4], 60.0 * c[5]
    total = np.sum(A * A * T + A * B * T ** 2 + (B * B + 2.0 * A * C) * T ** 3 / 3.0
                   + B * C * T ** 4 / 2.0 + C * C * T ** 5 / 5.0)
    return float(np.sqrt(total / T))


def pattern_metrics(controlled: ArrayLike, pilot: ArrayLike, dt: float, nodes: ArrayLike,
                    windows: ArrayLike) -> dict:
    """Pattern preservation of each path over its window.

    Parameters
    ----------
    controlled, pilot : ndarray of shape (steps + 1, n, 3), mm
        Positions at every integration step (same steps).
    dt : float
    nodes : array_like of shape (P,)
        Control node of each path.
    windows : array_like of shape (P, 2)
        ``[start, end]`` step of each path's window.

    Returns
    -------
    dict
        ``step_length_correlation`` (the smallest over paths), ``jerk_ratio`` (the
        largest), ``jerk_ratio_min_jerk`` (the largest), and per-path lists under
        ``per_path``.
    """
    q, p = np.asarray(controlled, float), np.asarray(pilot, float)
    corr, ratio, ratio_mj, jc_all, jp_all = [], [], [], [], []
    for c, (s, e) in zip(np.asarray(nodes, int), np.asarray(windows, int)):
        qc, qp = q[s:e + 1, c], p[s:e + 1, c]
        lc, lp = _step_lengths(qc), _step_lengths(qp)
        if len(lc) > 2 and np.std(lc) > 0 and np.std(lp) > 0:
            corr.append(float(np.corrcoef(lc, lp)[0, 1]))
        else:
            corr.append(1.0 if np.allclose(lc, lp) else 0.0)
        jc, jp = _rms_jerk(qc, dt), _rms_jerk(qp, dt)
        jc_all.append(jc)
        jp_all.append(jp)
        ratio.append(jc / jp if jp > 0 else float("inf"))
        lo, hi = max(s - 1, 0), min(e + 1, len(q) - 1)
        vel = (q[lo + 2:hi + 1, c] - q[lo:hi - 1, c]) / (2 * dt) if hi - lo >= 2 else None
        if vel is not None and len(vel) >= 3 and e - s >= 3:
            v0 = (q[s + 1, c] - q[max(s - 1, 0), c]) / ((s + 1 - max(s - 1, 0)) * dt)
            v1 = (q[min(e + 1, len(q) - 1), c] - q[e - 1, c]) / ((min(e + 1, len(q) - 1) - e + 1) * dt)
            a0 = (q[s + 2, c] - 2 * q[s + 1, c] + q[s, c]) / dt ** 2
            a1 = (q[e, c] - 2 * q[e - 1, c] + q[e - 2, c]) / dt ** 2
            ref = minimum_jerk_rms(qc[0], qc[-1], v0, v1, a0, a1, (e - s) * dt)
            ratio_mj.append(jc / ref if ref > 0 else float("inf"))
        else:
            ratio_mj.append(float("nan"))
    return {
        "step_length_correlation": float(min(corr)) if corr else 1.0,
        "jerk_ratio": float(max(ratio)) if ratio else 1.0,
        "jerk_ratio_min_jerk": float(np.nanmax(ratio_mj))
        if ratio_mj and not np.all(np.isnan(ratio_mj))
        else float("nan"),
        "per_path": {
            "step_length_correlation": corr,
            "jerk_ratio": ratio,
            "jerk_ratio_min_jerk": ratio_mj,
            "rms_jerk_controlled": jc_all,
            "rms_jerk_pilot": jp_all,
        },
    }


def sampled_jerk_ratio(t_controlled: ArrayLike, q_controlled: ArrayLike, t_pilot: ArrayLike,
                       q_pilot: ArrayLike, nodes: ArrayLike) -> dict | None:
    """RMS jerk of ``nodes`` at the pilot's sample times, controlled over pilot, per node.

    ``t_pilot`` must be uniform (the pilot's output_dt); the controlled run is taken at
    those times (it stores them among its samples, within 1e-9 s). Returns ``{median,
    max, nodes, dt}`` of the per-node ratios (nodes whose pilot jerk is zero left out), or
    None when the pilot has fewer than four samples, is not uniform, or the controlled
    run lacks one of its times."""
    tp, tc = np.asarray(t_pilot, float), np.asarray(t_controlled, float)
    if len(tp) < 4:
        return None
    h = float(np.median(np.diff(tp)))
    if h <= 0 or np.max(np.abs(np.diff(tp) - h)) > 1e-6 * h:
        return None
    at = np.clip(np.searchsorted(tc, tp - 1e-9), 0, len(tc) - 1)
    if np.max(np.abs(tc[at] - tp)) > 1e-9:
        return None
    sel = np.asarray(nodes, np.int64)
    qc = np.asarray(q_controlled, float)[at][:, sel]
    qp = np.asarray(q_pilot, float)[:, sel]
    jc = np.sqrt(np.mean(np.sum(np.diff(qc, 3, axis=0) ** 2, axis=2), axis=0)) / h ** 3
    jp = np.sqrt(np.mean(np.sum(np.diff(qp, 3, axis=0) ** 2, axis=2), axis=0)) / h ** 3
    ratio = jc[jp > 0] / jp[jp > 0]
    if not len(ratio):
        return None
    return {"median": float(np.median(ratio)), "max": float(ratio.max()), "nodes": int(len(ratio)), "dt": h}


def locality_metrics(model, controlled_q: ArrayLike, pilot_q: ArrayLike, nodes: ArrayLike,
                     spread_radius: float, *, bins: ArrayLike = (0, 1, 2, 3, 5, np.inf),
                     before_q: ArrayLike | None = None, before_pilot_q: ArrayLike | None = None) -> dict:
    """Deviation from the pilot against distance from the control nodes.

    Parameters
    ----------
    controlled_q, pilot_q : ndarray of shape (n, 3)
        One pose of the controlled run and the pilot at the same time (e.g. a window end).
    nodes : control nodes
    spread_radius : float, mm
        Distances are reported in units of it.
    bins : edges in spread radii.
    before_q, before_pilot_q : ndarray of shape (T, n, 3), optional
        Samples outside (before) every window: their largest deviation is reported.

    Returns
    -------
    dict
        ``distance_radii`` (per node), ``deviation_mm`` (per node), per-bin
        ``max_deviation_mm`` and ``median_deviation_mm``, ``outside_windows_max_mm``.
    """
    dev = np.linalg.norm(np.asarray(controlled_q) - np.asarray(pilot_q), axis=1)
    nodes = np.unique(np.asarray(nodes, np.int64))
    d = geodesic_distances(model, nodes, np.inf).toarray()
    d[d <= 1e-200] = 0.0
    d[~np.isfinite(d) | ((d == 0) & ~np.isin(np.arange(model.n_nodes)[None], nodes[:, None]))] = np.inf
    dist = d.min(axis=0) / spread_radius
    bins = np.asarray(bins, float)
    per_bin = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (dist >= lo) & (dist < hi)
        per_bin.append({"from_radii": float(lo), "to_radii": float(hi), "nodes": int(sel.sum()),
                        "max_deviation_mm": float(dev[sel].max()) if sel.any() else 0.0,
                        "median_deviation_mm": float(np.median(dev[sel])) if sel.any() else 0.0})
    out = {"distance_radii": dist, "deviation_mm": dev, "bins": per_bin}
    if before_q is not None and before_pilot_q is not None and len(before_q):
        out["outside_windows_max_mm"] = float(np.max(np.linalg.norm(
            np.asarray(before_q) - np.asarray(before_pilot_q), axis=-1)))
    return out


def run_metrics(run, pilot, model=None, *, spread_radius: float | None = None) -> dict:
    """Target, effort and pattern metrics of a :class:`ControlledRun` (§8 ``metrics.json`` keys).

    The pattern metrics use the control nodes' positions at every step (``track_*``)."""
    out = {"targets": target_metrics(run.error_mm, run.reached), "effort": dict(run.effort)}
    steps = run.track_steps
    if len(run.targets) and len(steps) and np.all(np.diff(steps) == 1):
        ts = run.targets
        nodes = run.track_nodes
        pilot_q = pilot.at_steps(nodes, steps)
        out["pattern"] = pattern_metrics(run.track_positions, pilot_q, run.dt,
                                         np.searchsorted(nodes, ts.node),
                                         np.stack([ts.start, ts.end], 1) - steps[0])
    return out
