"""The patient report ``report.html`` (ARCHITECTURE §10): one self-contained page.

Sections, each shown when its inputs exist (a note says what is missing otherwise):

1. summary table from ``metrics.json`` (§8 keys), contour distance pilot vs controlled;
2. segmentation: per-slice status and the overlay pictures of ``segment/overlays``;
3. registration: the adapted mesh cut by every slice at end-diastole over the images;
4. pilot against controlled contours per slice over time: distance plots per slice and
   contour overlays at a few frames;
5. paths of chosen control nodes, pilot vs controlled, in their slice planes;
6. target error, control effort and deviation from the pilot over time;
7. 3D snapshots rendered off screen;
8. an interactive 3D view (:mod:`heartsteer.report.viewer`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from heartsteer.report import figures
from heartsteer.report.data import (
    REPORT_TYPES,
    PatientResults,
    contour_distance_per_frame,
    control_nodes,
    load_results,
    positions_at,
)
from heartsteer.report.figures import TYPE_NAMES, Picture
from heartsteer.report.options import ReportOptions

__all__ = ["build_context", "build_patient_page", "write_patient_report"]

#: Stages of the page, for the progress bar.
STAGES = ("summary", "segmentation", "registration", "contours", "paths", "effort", "snapshots", "viewer")

_UNITS = {"error_mm_median": "mm", "error_mm_max": "mm", "sum_u2_h": "µN²·s", "max_u": "µN",
          "reached_fraction": "", "count": ""}


def _number(value) -> float | None:
    """A metric as a float: numbers as they are, dicts by their mean entry, else None."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, dict):
        for key in ("symmetric_mm", "mean_mm", "mean", "value"):
            if key in value:
                return _number(value[key])
    return None


def fmt(value, digits: int = 4) -> str:
    """A number for a table: ints as they are, floats to ``digits`` significant digits, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not np.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}"
    return str(value)


def summary_rows(metrics: dict | None) -> tuple[list[dict], list[dict]]:
    """(distance rows, other rows) of the summary tables."""
    if not metrics:
        return [], []
    dist = metrics.get("contour_distance_mm") or {}
    types = [t for t in REPORT_TYPES if t in (dist.get("pilot") or {}) or t in (dist.get("controlled") or {})]
    types += sorted({t for run in dist.values() if isinstance(run, dict) for t in run} - set(types))
    distance_rows = []
    for t in types:
        p = _number((dist.get("pilot") or {}).get(t))
        c = _number((dist.get("controlled") or {}).get(t))
        change = None if p is None or c is None else c - p
        css = "" if change is None or abs(change) < 1e-12 else ("better" if change < 0 else "worse")
        distance_rows.append({"name": TYPE_NAMES.get(t, t), "pilot": fmt(p, 3), "controlled": fmt(c, 3),
                              "change": "–" if change is None else f"{change:+.3g}", "css": css})
    rows = []
    skip = {"contour_distance_mm", "contour_distance_mm_per_frame", "patient_id"}
    for group, values in metrics.items():
        if group in skip:
            continue
        if isinstance(values, dict):
            for name, v in values.items():
                if isinstance(v, (dict, list)):
                    continue
                if group == "timing_s" and name == "report" and not v:
                    # this page is the report stage: its time is known only once the page is
                    # written, and heartsteer run / report put it into metrics.json then
                    rows.append({"group": group, "name": name, "value": "this page", "unit": "(metrics.json)"})
                    continue
                unit = "s" if group == "timing_s" or name.endswith("_s") else \
                    _UNITS.get(name, "mm" if name.endswith("_mm") else "")
                shown = fmt(v)
                if name == "reached_fraction" and isinstance(v, (int, float)):
                    shown, unit = f"{100 * v:.1f}", "%"
                rows.append({"group": group, "name": name, "value": shown, "unit": unit})
        elif not isinstance(values, list):
            rows.append({"group": "", "name": group, "value": fmt(values), "unit": ""})
    return distance_rows, rows


def _downscaled_png(path: Path, width: int) -> Picture | None:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    if img.shape[1] > width:
        f = width / img.shape[1]
        img = cv2.resize(img, (width, max(1, round(img.shape[0] * f))), interpolation=cv2.INTER_AREA)
    name = path.stem.replace("_", " ")
    # photographs of MRI with thin contours: WebP, far smaller than the PNG (issue #19)
    return figures.encode_photo(img, f"segmentation overlay, {name}", quality=figures.MONTAGE_QUALITY)


def _grouped_notes(frame_notes: dict) -> list[str]:
    """``{"4": "no RV found", "5": "no RV found"}`` as ``["frames 4–5: no RV found"]``."""
    by_note: dict[str, list[int]] = {}
    for f, note in frame_notes.items():
        by_note.setdefault(str(note), []).append(int(f))
    out = []
    for note, frames in by_note.items():
        frames.sort()
        runs, start = [], frames[0]
        for a, b in zip(frames, frames[1:] + [None]):
            if b != a + 1:
                runs.append(f"{start}" if start == a else f"{start}–{a}")
                start = b
        out.append(f"frame{'s' if len(frames) > 1 else ''} {', '.join(runs)}: {note}")
    return out


def _es_frame(res: PatientResults) -> int | None:
    """The frame with the smallest summed LV cavity area over the slices (closed LV endo loops)."""
    from heartsteer.registration.frame import polygon_area_centroid

    cs = res.contours
    if cs is None:
        return None
    area = np.zeros(cs.n_frames)
    for (f, sid, typ), arcs in cs.arcs.items():
        if typ == "lv_endo":
            pl = cs.planes[sid]
            area[f] += sum(abs(polygon_area_centroid(pl.to_plane(a.points))[0]) for a in arcs if a.closed)
    return int(np.argmin(np.where(area > 0, area, np.inf))) if (area > 0).any() else None


def _image_pixels(res: PatientResults, frame: int, slice_id: int) -> dict[str, list[np.ndarray]]:
    cs = res.contours
    pl = cs.planes[slice_id]
    return {t: [pl.patient_to_pixel(a.polyline) for a in cs.get(frame, slice_id, t)] for t in REPORT_TYPES
            if cs.get(frame, slice_id, t)}


def _model_pixels(res: PatientResults, points: np.ndarray, slice_id: int) -> dict[str, list[np.ndarray]]:
    from heartsteer.registration import model_contours

    surf = {t: res.surfaces[t] for t in REPORT_TYPES if t in res.surfaces}
    return model_contours(points, surf, res.contours.planes[slice_id], pixel=True)


def _sax_slices(res: PatientResults) -> list[int]:
    cs = res.contours
    return cs.slices("SAX") or cs.slices()


def _overlay(res: PatientResults, runs: dict[str, np.ndarray], frames: list[int], title: str) -> Picture | None:
    slices = _sax_slices(res)
    image_arcs = {(f, s): _image_pixels(res, f, s) for f in frames for s in slices}
    model = {name: {(f, s): _model_pixels(res, q[i], s) for i, f in enumerate(frames) for s in slices}
             for name, q in runs.items()}
    planes = {p.slice_id: p for p in res.planes or []}
    return figures.contour_overlays(planes, image_arcs, model, frames=frames, slice_ids=slices, title=title,
                                    image_kind=res.image_kind or "intensity")


def _in_plane_error(q: np.ndarray, target: np.ndarray, normal: np.ndarray) -> np.ndarray:
    e = np.asarray(q, float) - np.asarray(target, float)
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return np.linalg.norm(e - np.sum(e * n, axis=-1, keepdims=True) * n, axis=-1)


def _target_normals(res: PatientResults) -> np.ndarray:
    table = res.controlled.targets
    stored = res.controlled.extra.get("control_paths/normal")
    if stored is not None and len(stored) == len(table) and np.all(np.linalg.norm(stored, axis=1) > 0):
        return np.asarray(stored, float)
    planes = res.contours.planes if res.contours is not None else {}
    return np.array([planes[int(s)].normal if int(s) in planes else (0.0, 0.0, 1.0) for s in table["slice"]])


def _target_radius(res: PatientResults) -> np.ndarray:
    table = res.controlled.targets
    stored = res.controlled.extra.get("control_paths/radius")
    if stored is not None and len(stored) == len(table):
        return np.asarray(stored, float)
    r = ((res.controlled.config.get("control") or {}).get("radius")) or 0.5
    return np.full(len(table), float(r))


def _node_path_data(res: PatientResults, nodes: list[int]) -> list[dict]:
    from heartsteer.registration import SlicePlane

    table = res.controlled.targets
    normals, radius = _target_normals(res), _target_radius(res)
    out = []
    for c in nodes:
        rows = np.flatnonzero(table["node"] == c)
        sid = int(table["slice"][rows[0]])
        if res.contours is not None and sid in res.contours.planes:
            plane = res.contours.planes[sid]
        else:  # a plane through the first target, normal to its stored normal
            n = normals[rows[0]] / np.linalg.norm(normals[rows[0]])
            x = np.cross(n, [0, 0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0, 0])
            x /= np.linalg.norm(x)
            plane = SlicePlane(sid, table["target"][rows[0]], np.r_[x, np.cross(n, x)], (1.0, 1.0))
        same = rows[table["slice"][rows] == sid]
        tgt = table["target"][same]
        ttime = table["time"][same]

        def dist(time, q, plane=plane, tgt=tgt, ttime=ttime):
            k = np.argmin(np.abs(time[:, None] - ttime[None, :]), axis=1)
            return np.linalg.norm(plane.to_plane(q) - plane.to_plane(tgt[k]), axis=1)

        pq, cq = res.pilot.positions[:, c], res.controlled.positions[:, c]
        out.append({"node": int(c), "slice": sid, "pilot_uv": plane.to_plane(pq), "pilot_time": res.pilot.time,
                    "controlled_uv": plane.to_plane(cq), "controlled_time": res.controlled.time,
                    "targets_uv": plane.to_plane(tgt), "target_times": ttime, "radius": float(radius[same[0]]),
                    "pilot_distance": dist(res.pilot.time, pq), "controlled_distance": dist(res.controlled.time, cq)})
    return out


def _effort(res: PatientResults) -> tuple[Picture | None, str]:
    ctl, pil = res.controlled, res.pilot
    table = ctl.targets
    kw = {"target_time": np.zeros(0), "error_controlled": np.zeros(0), "error_pilot": None, "radius": 0.5}
    if table is not None and len(table):
        nodes = np.asarray(table["node"], int)
        normals = _target_normals(res)
        kw["target_time"] = np.asarray(table["time"], float)
        kw["error_controlled"] = np.asarray(table["error_mm"], float)
        kw["radius"] = float(np.median(_target_radius(res)))
        if pil is not None:
            uniq, inv = np.unique(nodes, return_inverse=True)
            times = np.asarray(table["time"], float)
            q = np.empty((len(table), 3))
            for t in np.unique(times):
                sel = times == t
                q[sel] = positions_at(pil.time, pil.positions[:, uniq], [t])[0][inv[sel]]
            kw["error_pilot"] = _in_plane_error(q, table["target"], normals)
    total = ""
    if ctl.control_forces is not None:
        sq = np.einsum("tni,tni->tn", ctl.control_forces, ctl.control_forces)
        kw.update(force_time=ctl.time, force_sq_sum=sq.sum(axis=1), force_max=np.sqrt(sq.max(axis=1)))
        s = ctl.attrs.get("control_sum_u2_h")
        total = f"{float(s):.4g} µN²·s" if s is not None else ""
    else:
        kw.update(force_time=None, force_sq_sum=None, force_max=None)
    if pil is not None:
        d = np.linalg.norm(ctl.positions - positions_at(pil.time, pil.positions, ctl.time), axis=2)
        kw.update(deviation_time=ctl.time, deviation_max=d.max(axis=1), deviation_mean=d.mean(axis=1))
    return figures.error_effort(**kw), total


def _camera(res: PatientResults) -> tuple[np.ndarray, np.ndarray]:
    """(view, up): a side view of the stack, base up, from an in-plane direction slightly above."""
    planes = list(res.contours.planes.values()) if res.contours is not None else []
    if len(planes) < 2:
        return np.array([1.0, 0.0, 0.3]), np.array([0.0, 0.0, 1.0])
    n = planes[0].normal
    base = np.sign(n @ (planes[0].position - planes[-1].position)) * n
    if not np.any(base):
        base = n
    x, y = planes[0].row_direction, planes[0].col_direction
    return x + 0.6 * base + 0.3 * y, base


def _contour_lines(res: PatientResults, frame: int) -> list[np.ndarray]:
    if res.contours is None:
        return []
    return [a.polyline for (f, _, t), arcs in res.contours.arcs.items() if f == frame and t in REPORT_TYPES
            for a in arcs]


def _mid_plane(res: PatientResults):
    if not res.planes:
        return None
    ids = _sax_slices(res) if res.contours is not None else [p.slice_id for p in res.planes]
    return res.plane(ids[len(ids) // 2]) or res.planes[len(res.planes) // 2]


def build_context(res: PatientResults, options: ReportOptions | None = None, *,
                  progress: Callable[[int, int], None] | None = None,
                  image_source: str = "") -> dict:
    """Everything the page template needs (pictures rendered)."""
    options = options or ReportOptions()
    notes = list(res.notes)
    done = 0

    def step():
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, len(STAGES))

    ctx: dict = {"patient_id": res.patient_id, "results_dir": str(res.root), "notes": notes,
                 "metrics_note": res.metrics_note, "image_source": image_source or res.image_source or "none",
                 "ed_frame": res.ed_frame}
    # 1. summary
    ctx["distance_rows"], ctx["summary_rows"] = summary_rows(res.metrics)
    from heartsteer.report.clinical import clinical_context

    ctx["clinical"] = clinical_context(res.metrics)
    step()
    # 2. segmentation
    seg = res.segment or {}
    ctx["segment_method"] = seg.get("method", "unknown")
    ctx["segment_rows"] = [
        {"slice_id": s.get("slice_id"), "status": s.get("status", ""), "frames": s.get("frames_with_contours", ""),
         "remarks": "; ".join(filter(None, [s.get("reason", "")] + _grouped_notes(s.get("frame_notes") or {})))}
        for s in seg.get("slices", [])]
    ctx["segment_pictures"] = [p for p in (_downscaled_png(f, options.overlay_width) for f in res.overlay_files) if p]
    step()
    # 3. registration
    reg = (res.registration or {}).get("ed_contour_distance_mm") or {}
    ctx["registration_rows"] = [{"name": TYPE_NAMES.get(t, t), "n": v.get("n", ""), "missed": v.get("missed", ""),
                                 "mean": fmt(v.get("symmetric_mm"), 3), "max": fmt(v.get("max_mm"), 3)}
                                for t, v in reg.items() if isinstance(v, dict)]
    ctx["registration_picture"] = None
    if res.contours is not None and res.surfaces is not None:
        ctx["registration_picture"] = _overlay(res, {"adapted mesh": res.mesh.points[None]}, [res.ed_frame],
                                               "Adapted mesh over the end-diastolic images")
    step()
    # 4. contours over time
    per_frame = (res.metrics or {}).get("contour_distance_mm_per_frame")
    ctx["distance_source"] = "from metrics.json"
    if not per_frame:
        per_frame = {run: contour_distance_per_frame(res, run) for run in ("pilot", "controlled")}
        per_frame = {k: v for k, v in per_frame.items() if v}
        ctx["distance_source"] = "computed for this report (metrics.json has no per-frame distances)"
    ctx["distance_picture"] = figures.distance_per_slice(
        per_frame, frame_times=None if res.frame_times is None else list(res.frame_times)) if per_frame else None
    es = _es_frame(res)
    ctx["overlay_picture"], ctx["overlay_frames"] = None, []
    runs = {k: res.frame_positions(k) for k in ("pilot", "controlled")}
    runs = {k: v for k, v in runs.items() if v is not None}
    if res.contours is not None and res.surfaces is not None and runs:
        frames = list(options.frames) if options.frames else None
        if frames is None:
            target_frames = []
            if res.controlled is not None and res.controlled.targets is not None:
                target_frames = sorted({int(f) for f in res.controlled.targets["frame"]})
            frames = sorted(set([res.ed_frame] + ([es] if es is not None else []) + target_frames[:2]))[:4]
        bad = [f for f in frames if not 0 <= f < res.n_frames]
        if bad:
            notes.append(f"report.frames {bad} are not image frames (0 … {res.n_frames - 1}); left out")
            frames = [f for f in frames if f not in bad]
        if frames:
            ctx["overlay_picture"] = _overlay(res, {k: v[frames] for k, v in runs.items()}, frames,
                                              "Pilot (dashed) and controlled (solid) contours")
            ctx["overlay_frames"] = frames
    step()
    # 5. node paths
    ctx["paths_picture"], ctx["path_nodes"] = None, []
    if res.controlled is not None and res.pilot is not None:
        nodes = control_nodes(res.controlled, count=options.n_nodes, chosen=list(options.nodes or []))
        if nodes:
            ctx["paths_picture"] = figures.node_paths(_node_path_data(res, nodes))
            ctx["path_nodes"] = nodes
    step()
    # 6. error and effort
    ctx["effort_picture"], ctx["effort_total"] = (None, "")
    if res.controlled is not None:
        ctx["effort_picture"], ctx["effort_total"] = _effort(res)
    step()
    # 7. snapshots
    ctx["snapshots"], ctx["snapshot_note"] = [], ""
    view, up = _camera(res)
    if not options.snapshots:
        ctx["snapshot_note"] = "3D snapshots (turned off in the config)"
    elif res.surfaces is None or not runs:
        ctx["snapshot_note"] = "3D snapshots (need the mesh and a run)"
    else:
        from heartsteer.report.snapshots import heart_snapshot

        frames = list(options.snapshot_frames or sorted({res.ed_frame} | ({es} if es is not None else set())))
        frames = [f for f in frames if 0 <= f < len(res.frame_times)]
        plane = _mid_plane(res)
        for f in frames:
            shown = {k: v[f] for k, v in runs.items()}
            dev = (np.linalg.norm(runs["controlled"][f] - runs["pilot"][f], axis=1)
                   if {"pilot", "controlled"} <= set(runs) else None)
            ctx["snapshots"].append(heart_snapshot(
                shown, res.surfaces["epi"], deviation=dev, contour_lines=_contour_lines(res, f), plane=plane,
                frame=f, label_image=res.image_kind == "label", view=view, up=up,
                title=f"3D snapshot at frame {f} (t = {1000 * res.frame_times[f]:.0f} ms)"))
    step()
    # 8. interactive view
    ctx["viewer"], ctx["viewer_note"] = None, ""
    if not options.interactive:
        ctx["viewer_note"] = "interactive view (turned off in the config)"
    elif res.surfaces is not None and runs:
        from heartsteer.report.viewer import viewer_payload

        dev = (np.linalg.norm(runs["controlled"] - runs["pilot"], axis=2)
               if {"pilot", "controlled"} <= set(runs) else None)
        lines = [_contour_lines(res, f) for f in range(len(res.frame_times))]
        ctx["viewer"] = viewer_payload(res.surfaces["epi"], runs, times=res.frame_times, deviation=dev,
                                       contours=lines, view=view, up=up)
    step()
    return ctx


def build_patient_page(res: PatientResults, options: ReportOptions | None = None, *,
                       progress: Callable[[int, int], None] | None = None, image_source: str = "") -> str:
    """The page's HTML."""
    from heartsteer.report.html import render

    return render("patient.html.j2", **build_context(res, options, progress=progress, image_source=image_source))


def write_patient_report(results_dir: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *,
                         images: str | os.PathLike[str] | None = None, image_format: str | None = None,
                         options: ReportOptions | None = None, metrics: dict | None = None,
                         progress: Callable[[int, int], None] | None = None) -> Path:
    """Read ``results_dir`` and write its ``report.html`` (default ``results_dir/report.html``)."""
    from heartsteer.report.html import write_page

    res = load_results(results_dir, images=images, image_format=image_format, metrics=metrics)
    html = build_patient_page(res, options, progress=progress, image_source=res.image_source)
    return write_page(Path(out) if out is not None else Path(results_dir) / "report.html", html)
