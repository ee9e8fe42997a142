"""``metrics.json`` of a patient's results folder (ARCHITECTURE §8 keys, and more).

:func:`patient_metrics` reads the §1 layout under a results folder ``R``::

    R/segment/guidepoints/   the patient's contours (the reference of contour_distance_mm)
    R/segment/segment.json   patient id, segmentation seconds
    R/register/              mesh_ed.vtu, targets.h5 (/frames/time), registration.json
    R/simulate/pilot.h5      R/control/controlled.h5
    R/timing.json            stage wall seconds, when ``heartsteer run`` made the folder

and returns::

    patient_id
    contour_distance_mm            {pilot, controlled}: {lv_endo, lv_epi, rv_endo} mean mm over frames × slices
    contour_distance_mm_per_frame  {pilot, controlled}: {type: {slice: [mm or null per frame]}}
    contour_distance_mm_per_slice  {pilot, controlled}: {type: {slice: mm}}
    contour_distance_mm_truth      as contour_distance_mm, against known true contours (``truth``)
    contour_distance_missed_truth  {pilot, controlled}: {type: true contours (frame × slice) the model's
                                   cut does not reach at all, left out of the means above}
    targets                        {count, reached_fraction, error_mm_median, error_mm_max,
                                   steered, steered_reached_fraction}
    targets_per_frame              {frame: {count, reached_fraction, error_mm_median}}
    effort                         {sum_u2_h, max_u}   (µN² s, µN)
    pattern                        {step_length_correlation, jerk_ratio} (median over paths; min/max too)
    smoothness                     {laplacian_mm_near_planes, laplacian_mm_between_planes, kink_ratio}
    mesh                           controlled run: {inverted, min_volume_ratio, max_stretch,
                                   max_spring_strain}, and the pilot's min_volume_ratio_pilot,
                                   max_spring_strain_pilot (samples every 10 ms)
    windows                        control windows: {count, as_planned, and per fallback (max_deviation_x0.5,
                                   _x0.25, _x0.15, _x0.1, _x0.05, steered_to_the_pilot, uncontrolled,
                                   pulled_onto_the_pilot, pulled_onto_the_pilot_past_the_volume_guard) how many ran it;
                                   redone_with_margin} (from the controlled file's attributes)
    timing_s                       {segment, register, simulate, control, report}
    clinical                       ARCHITECTURE §12: volumes, EF, mass, strain, thickness, twist of the
                                   controlled heart, the pilot and the images (heartsteer.clinical)
    frame_times_s

:func:`write_metrics` also writes ``indices.csv``: the clinical indices as one row.

Contour distances are in-plane symmetric mean distances (mm) between the model's cut
and the image contour of each slice at every image frame
(:func:`heartsteer.registration.contour_distances_over_time`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from heartsteer.errors import InputError

__all__ = ["patient_metrics", "write_indices", "write_metrics"]

_TYPES = ("lv_endo", "lv_epi", "rv_endo")


def _mean_by_type(summary: dict) -> dict:
    return {t: float(summary[t]["symmetric_mm"]) for t in _TYPES if t in summary and "symmetric_mm" in summary[t]}


def _per_slice(summary: dict) -> dict:
    return {t: summary[t].get("per_slice_mm", {}) for t in _TYPES if t in summary}


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg})") from None


def _mesh_health(traj, pilot) -> dict:
    from heartsteer.registration.fit import tet_quality

    rest = np.asarray(traj.mesh["points"], float)
    cells = np.asarray(traj.mesh["cells"], np.int64)
    idx = np.asarray(traj.springs["index"], np.int64)
    l0 = np.asarray(traj.springs["rest_length"], float)
    worst = {"inverted": 0, "min_volume_ratio": np.inf, "max_stretch": 0.0}
    strain = 0.0
    for q in traj.positions:
        if cells.shape[1] == 4:
            qual = tet_quality(rest, q, cells)
            worst["inverted"] = max(worst["inverted"], qual["inverted"])
            worst["min_volume_ratio"] = min(worst["min_volume_ratio"], qual["min_volume_ratio"])
            worst["max_stretch"] = max(worst["max_stretch"], qual["max_stretch"])
        length = np.linalg.norm(q[idx[:, 1]] - q[idx[:, 0]], axis=1)
        strain = max(strain, float(np.max(np.abs(length / l0 - 1.0))))
    pilot_strain, pilot_ratio = 0.0, np.inf
    for q in pilot.positions:
        length = np.linalg.norm(q[idx[:, 1]] - q[idx[:, 0]], axis=1)
        pilot_strain = max(pilot_strain, float(np.max(np.abs(length / l0 - 1.0))))
        if cells.shape[1] == 4:
            pilot_ratio = min(pilot_ratio, tet_quality(rest, q, cells)["min_volume_ratio"])
    return {**{k: float(v) if k != "inverted" else int(v) for k, v in worst.items()},
            "min_volume_ratio_pilot": float(pilot_ratio),
            "max_spring_strain": strain, "max_spring_strain_pilot": pilot_strain}


def _pattern(controlled, pilot, table, dt: float) -> dict:
    """Pattern preservation over each target's window, from the control nodes' positions at
    every step (``/control_track``), or from the steps the controlled file stores; and the
    jerk ratio at the pilot's output samples over the whole run (``jerk_ratio_sampled``,
    the median over the control nodes, and its largest)."""
    from heartsteer.control import PilotMotion
    from heartsteer.control.metrics import pattern_metrics, sampled_jerk_ratio

    extra = controlled.extra
    none = {"step_length_correlation": None, "jerk_ratio": None}
    if table is None or not len(table) or "control_paths/start" not in extra:
        return none
    start = np.asarray(extra["control_paths/start"], np.int64)
    end = np.asarray(extra["control_paths/end"], np.int64)
    nodes = np.asarray(table["node"], np.int64)
    if "control_track/positions" in extra:
        steps = np.asarray(extra["control_track/steps"], np.int64)
        track_nodes = np.asarray(extra["control_track/nodes"], np.int64)
        q = np.asarray(extra["control_track/positions"], float)
        columns = np.searchsorted(track_nodes, nodes)
    else:
        steps = np.asarray(extra.get("steps", np.zeros(0)), np.int64)
        track_nodes, q, columns = None, controlled.positions, nodes
    if not len(steps):
        return none
    rs = np.minimum(np.searchsorted(steps, start), len(steps) - 1)
    re = np.minimum(np.searchsorted(steps, end), len(steps) - 1)
    # only windows whose every step is there
    good = (steps[rs] == start) & (steps[re] == end) & (re - rs == end - start) & (end - start >= 4)
    if not good.any():
        return none
    motion = PilotMotion.from_trajectory(pilot)
    pilot_q = motion.at_steps(track_nodes if track_nodes is not None else np.arange(q.shape[1]), steps)
    pm = pattern_metrics(q, pilot_q, dt, columns[good], np.stack([rs, re], 1)[good])
    corr = np.asarray(pm["per_path"]["step_length_correlation"], float)
    ratio = np.asarray(pm["per_path"]["jerk_ratio"], float)
    ratio = ratio[np.isfinite(ratio)]
    out = {"step_length_correlation": float(np.median(corr)) if len(corr) else 1.0,
           "jerk_ratio": float(np.median(ratio)) if len(ratio) else 1.0,
           "step_length_correlation_min": float(corr.min()) if len(corr) else 1.0,
           "jerk_ratio_max": float(ratio.max()) if len(ratio) else 1.0,
           "paths": int(good.sum())}
    # the same at the pilot's output samples over the whole run, for the steered nodes
    steered = np.unique(nodes[np.asarray(table["weight"]) > 0])
    sampled = sampled_jerk_ratio(controlled.time, controlled.positions, pilot.time, pilot.positions, steered)
    if sampled is not None:
        out.update(jerk_ratio_sampled=sampled["median"], jerk_ratio_sampled_max=sampled["max"],
                   sampled_dt_s=sampled["dt"])
    return out


def _slice_smoothness(controlled, pilot_at, contours, frame_times, *, near: float = 1.5, far: float = 3.0) -> dict:
    """Kinks at the slice planes: the control's deviation field against its neighbours'.

    At every frame, the deviation ``d = q_controlled - q_pilot`` of each node minus the
    mean over its spring neighbours (a graph Laplacian, mm) is compared between nodes
    within ``near`` mm of a slice plane and nodes farther than ``far`` mm from every
    plane. A controller that moved only the slice nodes would leave a step there: a
    ratio of medians near 1 means the planes are not seen in the motion."""
    from heartsteer.registration import PilotSampler

    idx = np.asarray(controlled.springs["index"], np.int64)
    kind = np.asarray(controlled.springs["kind"])
    idx = idx[kind == 0] if np.any(kind == 0) else idx
    n = controlled.positions.shape[1]
    deg = np.bincount(idx.ravel(), minlength=n).astype(float)
    sampler = PilotSampler(controlled.time, controlled.positions, controlled.velocities)
    near_vals, far_vals = [], []
    planes = list(contours.planes.values())
    for t in frame_times:
        q = sampler(float(t))
        d = q - pilot_at(float(t))
        acc = np.zeros((n, 3))
        np.add.at(acc, idx[:, 0], d[idx[:, 1]])
        np.add.at(acc, idx[:, 1], d[idx[:, 0]])
        lap = np.linalg.norm(d - acc / np.maximum(deg, 1.0)[:, None], axis=1)
        dist = np.min(np.abs(np.stack([p.distance_to_plane(q) for p in planes])), axis=0)
        near_vals.append(lap[(dist <= near) & (deg > 0)])
        far_vals.append(lap[(dist >= far) & (deg > 0)])
    a, b = np.concatenate(near_vals), np.concatenate(far_vals)
    med_a, med_b = float(np.median(a)) if len(a) else 0.0, float(np.median(b)) if len(b) else 0.0
    return {"laplacian_mm_near_planes": med_a, "laplacian_mm_between_planes": med_b,
            "kink_ratio": med_a / med_b if med_b > 0 else 1.0}


def _sampled(traj, every: float):
    """Rows of a trajectory at least ``every`` seconds apart (for the per-sample health checks)."""
    t = traj.time
    keep = [0]
    for k in range(1, len(t)):
        if t[k] - t[keep[-1]] >= every - 1e-9:
            keep.append(k)
    if keep[-1] != len(t) - 1:
        keep.append(len(t) - 1)
    return traj.positions[keep]


def patient_metrics(results: str | os.PathLike[str], *, timing: dict | None = None,
                    truth: str | os.PathLike[str] | None = None) -> dict:
    """The metrics of a patient's results folder (see the module docstring).

    Parameters
    ----------
    results : path
        The patient's results folder (ARCHITECTURE §1 layout).
    timing : dict, optional
        Stage wall seconds; default ``timing.json`` of the folder, else what each
        stage's outputs record.
    truth : path, optional
        A guide-point folder of true contours (a phantom's ``truth/guidepoints``).

    Raises
    ------
    InputError
        If a stage's output is missing or unreadable.
    """
    from types import SimpleNamespace

    from heartsteer.control.metrics import target_metrics
    from heartsteer.io import gpfile, hdf5, meshvtu
    from heartsteer.io.targets import read_frame_times
    from heartsteer.registration import PilotSampler, contour_distances_over_time, contour_set, contour_surfaces

    R = Path(results)
    gp = R / "segment" / "guidepoints"
    files = {"contours": gp / "SliceInfoFile.txt", "mesh": R / "register" / "mesh_ed.vtu",
             "targets": R / "register" / "targets.h5", "pilot": R / "simulate" / "pilot.h5",
             "controlled": R / "control" / "controlled.h5"}
    for what, path in files.items():
        if not path.is_file():
            raise InputError(f"{R}: no {path.relative_to(R)} (the {what}); run the stages first")
    contours = contour_set(gpfile.read_gpfiles(gp), gpfile.read_slice_info(files["contours"]))
    mesh = meshvtu.read(files["mesh"], name="heart")
    surfaces = contour_surfaces(mesh)
    frame_times = read_frame_times(files["targets"])
    if frame_times is None:
        raise InputError(f"{files['targets']}: no /frames/time")
    pilot = hdf5.read(files["pilot"])
    controlled = hdf5.read(files["controlled"])
    if controlled.positions.shape[1] != mesh.n_nodes or pilot.positions.shape[1] != mesh.n_nodes:
        raise InputError(f"{R}: the pilot, the controlled run and mesh_ed.vtu have different node counts")
    runs = {"pilot": pilot, "controlled": controlled}
    samplers = {k: PilotSampler(v.time, v.positions, v.velocities) for k, v in runs.items()}

    out: dict = {"patient_id": _read_json(R / "segment" / "segment.json").get("patient"),
                 "frame_times_s": [float(t) for t in frame_times]}
    dist, per_frame, per_slice = {}, {}, {}
    for name, sampler in samplers.items():
        summary, table = contour_distances_over_time(sampler, surfaces, contours, frame_times, types=_TYPES)
        dist[name], per_frame[name], per_slice[name] = _mean_by_type(summary), table, _per_slice(summary)
        dist.setdefault("missed", {})[name] = {t: int(summary[t]["missed"]) for t in _TYPES if t in summary}
    out["contour_distance_mm"] = {k: dist[k] for k in ("pilot", "controlled")}
    out["contour_distance_missed"] = dist["missed"]
    out["contour_distance_mm_per_frame"] = per_frame
    out["contour_distance_mm_per_slice"] = per_slice
    if truth is not None:
        truth = Path(truth)
        true_contours = contour_set(gpfile.read_gpfiles(truth), gpfile.read_slice_info(truth / "SliceInfoFile.txt"))
        truth_summary = {name: contour_distances_over_time(s, surfaces, true_contours, frame_times, types=_TYPES)[0]
                         for name, s in samplers.items()}
        out["contour_distance_mm_truth"] = {name: _mean_by_type(v) for name, v in truth_summary.items()}
        # the means leave out the true contours the model does not reach at all: count them
        out["contour_distance_missed_truth"] = {name: {t: int(v[t]["missed"]) for t in _TYPES if t in v}
                                                for name, v in truth_summary.items()}

    out["clinical"] = _clinical(mesh, samplers, frame_times, contours, _read_json(R / "segment" / "segment.json"))

    table = controlled.targets
    if table is None or len(table) == 0:
        out["targets"] = target_metrics([], [])
        out["targets_per_frame"] = {}
    else:
        out["targets"] = target_metrics(table["error_mm"], table["reached"])
        steered = np.asarray(table["weight"]) > 0   # weight 0: measured, not steered (next to the anchors)
        out["targets"]["steered"] = int(steered.sum())
        out["targets"]["steered_reached_fraction"] = float(table["reached"][steered].mean()) if steered.any() else 1.0
        out["targets_per_frame"] = {
            str(int(f)): {"count": int(m.sum()), "reached_fraction": float(table["reached"][m].mean()),
                          "error_mm_median": float(np.median(table["error_mm"][m]))}
            for f in np.unique(table["frame"]) for m in [table["frame"] == f]}
    attrs = controlled.attrs
    out["effort"] = {
        "sum_u2_h": float(attrs.get("control_sum_u2_h", 0.0)),
        "max_u": float(attrs.get("control_max_u", 0.0)),
    }

    out["pattern"] = _pattern(controlled, pilot, table, float(attrs["dt"]))
    if "control_attempts" in attrs:
        out["windows"] = _windows(attrs)

    out["smoothness"] = _slice_smoothness(controlled, samplers["pilot"], contours, frame_times)
    out["mesh"] = _mesh_health(SimpleNamespace(mesh=controlled.mesh, springs=controlled.springs,
                                               positions=_sampled(controlled, 0.01)),
                               SimpleNamespace(positions=_sampled(pilot, 0.01)))

    if timing is None:
        timing = _read_json(R / "timing.json")
    if not timing:
        reg = _read_json(R / "register" / "registration.json").get("seconds", {})
        seg = _read_json(R / "segment" / "segment.json").get("seconds", {})
        timing = {"segment": float(sum(seg.values())) if isinstance(seg, dict) else float(seg or 0.0),
                  "register": float(sum(reg.values())),
                  "simulate": float(pilot.attrs.get("wall_time_s", 0.0)),
                  "control": float(attrs.get("wall_time_s", 0.0))}
    out["timing_s"] = {k: round(float(timing.get(k, 0.0)), 3) for k in ("segment", "register", "simulate",
                                                                          "control", "report")}
    return out


def _clinical(mesh, samplers, frame_times, contours, segment: dict) -> dict:
    """The §12 ``clinical`` block: the controlled and pilot hearts at the image frames, and the
    images' contours; ED and ES from the images when they give them (``segment.json``'s ``cycle``)."""
    from heartsteer.clinical import clinical_indices, heart_parts

    cycle = segment.get("cycle") or {}
    ed, es = cycle.get("ed_frame"), cycle.get("es_frame")
    n = len(frame_times)
    if ed is None or es is None or not (0 <= int(ed) < n and 0 <= int(es) < n):
        ed = es = None
    at = {k: np.stack([s(float(t)) for t in frame_times]) for k, s in samplers.items()}
    # rates in the patient's time: the images' frame times when segment.json gives one per frame
    image_times = cycle.get("frame_times_s")
    times = np.asarray(image_times if image_times is not None and len(image_times) == n else frame_times, float)
    return clinical_indices(heart_parts(mesh), at["controlled"], at["pilot"], times,
                            contours=contours, ed_frame=ed, es_frame=es)


def _windows(attrs) -> dict:
    """How the control windows ran, from the controlled file's attributes."""
    from heartsteer.control.fallbacks import FALLBACK_LABELS

    count = int(len(np.atleast_1d(attrs["control_attempts"])))
    fallbacks = list(json.loads(attrs.get("control_fallbacks_json", "{}")).values())
    out = {"count": count, "as_planned": count - len(fallbacks)}
    for label in FALLBACK_LABELS:
        out[label.replace(",", "").replace(" ", "_")] = fallbacks.count(label)
    out["redone_with_margin"] = int(len(np.atleast_1d(attrs.get("control_redone_with_margin", []))))
    return out


def write_metrics(results: str | os.PathLike[str], **kwargs) -> dict:
    """:func:`patient_metrics`, written to ``results/metrics.json`` (atomically); returns it."""
    from heartsteer.io.atomic import atomic_path

    metrics = patient_metrics(results, **kwargs)
    path = Path(results) / "metrics.json"
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2, allow_nan=False, default=float) + "\n", encoding="utf-8")
    write_indices(results, metrics)
    return metrics


def write_indices(results: str | os.PathLike[str], metrics: dict) -> Path | None:
    """``results/indices.csv``: the §12 clinical indices of ``metrics`` as one row (None without them)."""
    from heartsteer.clinical import indices_row
    from heartsteer.io import indices

    if "clinical" not in metrics:
        return None
    row = {"patient": metrics.get("patient_id") or Path(results).name, **indices_row(metrics["clinical"])}
    return indices.write(Path(results) / "indices.csv", [row])
