"""What a patient report reads: the results folder of ARCHITECTURE §1, loaded once.

:func:`load_results` reads whatever stages have run (a missing stage leaves its
fields ``None``, so a report of a half-finished patient still shows what exists):

    segment/guidepoints/GPFile_NNN.txt + SliceInfoFile.txt   image contours and slice geometry
    segment/segment.json, segment/overlays/slice_NNN.png      per-slice status, overlay pictures
    register/mesh_ed.vtu, register/targets.h5, registration.json
    simulate/pilot.h5, control/controlled.h5
    metrics.json                                              (ARCHITECTURE §8)

The images themselves come from the patient folder (``images=``) when given, else
from ``segment.json``'s ``input``/``format`` keys when it has them, else the label
maps of ``segment/labels.nii.gz`` stand in for them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from heartsteer.errors import InputError

__all__ = ["PatientResults", "contour_distance_per_frame", "control_nodes", "load_metrics", "load_results",
           "positions_at"]

#: Contour types the report compares, in order (ARCHITECTURE §8 metrics keys).
REPORT_TYPES = ("lv_endo", "lv_epi", "rv_endo")


def positions_at(sample_time: ArrayLike, positions: ArrayLike, time: ArrayLike) -> NDArray[np.float64]:
    """Positions at ``time``, linear in time between samples, held beyond the ends.

    Parameters
    ----------
    sample_time : array_like of shape (P,), s, increasing
    positions : array_like of shape (P, n, 3), mm
    time : array_like of shape (T,), s

    Returns
    -------
    ndarray of shape (T, n, 3), mm
        Exactly the stored sample where ``time`` is within 1e-9 s of one.
    """
    pt = np.asarray(sample_time, float).reshape(-1)
    q = np.asarray(positions, float)
    t_in = np.asarray(time, float).reshape(-1)
    if q.ndim != 3 or q.shape[0] != len(pt) or len(pt) == 0:
        raise InputError(f"positions_at: positions of shape {q.shape} do not match {len(pt)} sample times")
    if len(pt) == 1:
        return np.repeat(q[:1], len(t_in), axis=0)
    t = np.clip(t_in, pt[0], pt[-1])
    hi = np.clip(np.searchsorted(pt, t, side="right"), 1, len(pt) - 1)
    lo = hi - 1
    span = pt[hi] - pt[lo]
    w = (t - pt[lo]) / np.where(span > 0, span, 1.0)
    w = np.where(np.abs(t - pt[lo]) <= 1e-9, 0.0, np.where(np.abs(pt[hi] - t) <= 1e-9, 1.0, w))
    return (1 - w)[:, None, None] * q[lo] + w[:, None, None] * q[hi]


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not readable JSON ({type(exc).__name__})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data


def load_metrics(results_dir: str | os.PathLike[str]) -> tuple[dict | None, str]:
    """``(metrics, note)`` of a results folder.

    ``metrics.json`` when present; else :func:`heartsteer.report.metrics.write_metrics`
    computes and writes it (the report stage's output, ARCHITECTURE §1); else None with a
    note saying why (a stage's output is missing).
    """
    root = Path(results_dir)
    data = _read_json(root / "metrics.json")
    if data is not None:
        return data, ""
    from heartsteer.report.metrics import write_metrics

    try:
        return write_metrics(root), "computed by this report from the stages' outputs and written to metrics.json"
    except InputError as exc:
        return None, f"metrics.json is missing and could not be computed: {exc}"


@dataclass(eq=False)
class PatientResults:
    """Everything a patient report shows, as read from the results folder.

    Attributes
    ----------
    root : Path
    patient_id : str
    metrics : dict or None
        ARCHITECTURE §8 keys (plus ``contour_distance_mm_per_frame`` when given).
    contours : ContourSet or None
        The image contours (``segment/guidepoints``).
    planes : list of ImagePlane or None
        The images (or label maps) per slice.
    image_kind : str
        ``"intensity"``, ``"label"`` or ``""`` (no images).
    image_source : str
        Where the images came from, for the page.
    mesh : Mesh or None
        The adapted rest mesh (``register/mesh_ed.vtu``).
    surfaces : dict or None
        :func:`heartsteer.registration.contour_surfaces` of ``mesh``.
    pilot, controlled : TrajectoryFile or None
    frame_times : ndarray of shape (F,), s, or None
        Simulation time of every image frame.
    notes : list of str
        What could not be read, for the page.
    """

    root: Path
    patient_id: str
    metrics: dict | None = None
    metrics_note: str = ""
    segment: dict | None = None
    registration: dict | None = None
    contours: object | None = None
    planes: list | None = None
    image_kind: str = ""
    image_source: str = ""
    mesh: object | None = None
    surfaces: dict | None = None
    pilot: object | None = None
    controlled: object | None = None
    frame_times: NDArray[np.float64] | None = None
    ed_frame: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        if self.contours is not None:
            return int(self.contours.n_frames)
        return 0 if self.frame_times is None else len(self.frame_times)

    @property
    def overlay_files(self) -> list[Path]:
        """``segment/overlays/slice_NNN.png``, sorted."""
        return sorted((self.root / "segment" / "overlays").glob("slice_*.png"))

    def plane(self, slice_id: int):
        for p in self.planes or []:
            if p.slice_id == slice_id:
                return p
        return None

    def frame_positions(self, run: str) -> NDArray[np.float64] | None:
        """Positions (F, n, 3) of ``run`` ("pilot" or "controlled") at the image frames' times."""
        traj = getattr(self, run)
        if traj is None or self.frame_times is None:
            return None
        return positions_at(traj.time, traj.positions, self.frame_times)


def _trajectory(path: Path, notes: list[str]):
    from heartsteer.io import hdf5

    if not path.is_file():
        return None
    try:
        return hdf5.read(path)
    except InputError as exc:
        notes.append(str(exc))
        return None


def _frame_times(root: Path, controlled, pilot, n_frames: int, registration: dict | None) -> NDArray | None:
    from heartsteer.io.targets import read_frame_times

    targets = root / "register" / "targets.h5"
    if targets.is_file():
        try:
            times = read_frame_times(targets)
        except InputError:
            times = None
        if times is not None:
            return times
    if controlled is not None and "frames/time" in controlled.extra:
        return np.asarray(controlled.extra["frames/time"], float)
    if n_frames and pilot is not None:
        period = float((registration or {}).get("period_s") or (pilot.time[-1] - pilot.time[0]) or 1.0)
        return np.arange(n_frames) * period / n_frames
    return None


def load_results(results_dir: str | os.PathLike[str], *, images: str | os.PathLike[str] | None = None,
                 image_format: str | None = None, metrics: dict | None = None) -> PatientResults:
    """Read a patient's results folder (see the module docstring).

    Parameters
    ----------
    results_dir : path-like
    images : path-like, optional
        Patient image folder (DICOM, NIfTI, PNG) or a segment folder.
    image_format : str, optional
        Its format (default: detected).
    metrics : dict, optional
        Use these metrics instead of ``metrics.json``.

    Raises
    ------
    InputError
        ``results_dir`` is not a folder, or a file that exists is unreadable.
    """
    from heartsteer.io import gpfile, imageplanes

    root = Path(results_dir)
    if not root.is_dir():
        raise InputError(f"{root}: results folder not found")
    notes: list[str] = []
    if metrics is None:
        metrics, metrics_note = load_metrics(root)
    else:
        metrics_note = ""
    segment = _read_json(root / "segment" / "segment.json")
    registration = _read_json(root / "register" / "registration.json")
    patient_id = str((metrics or {}).get("patient_id") or (segment or {}).get("patient") or root.name)
    res = PatientResults(root=root, patient_id=patient_id, metrics=metrics, metrics_note=metrics_note,
                         segment=segment, registration=registration, notes=notes)

    gp = root / "segment" / "guidepoints"
    infos = None
    if (gp / "SliceInfoFile.txt").is_file():
        from heartsteer.registration import contour_set

        infos = gpfile.read_slice_info(gp / "SliceInfoFile.txt")
        try:
            res.contours = contour_set(gpfile.read_gpfiles(gp), infos)
        except InputError as exc:
            notes.append(f"contours not shown: {exc}")
    else:
        notes.append("no segment/guidepoints: image contours not shown")

    source = images
    fmt = image_format
    if source is None and segment and segment.get("input"):
        source, fmt = segment["input"], segment.get("format")
        if not Path(source).exists():
            notes.append(f"segment.json names images at {source}, which is not there")
            source = None
    if source is not None:
        res.planes = imageplanes.read_planes(source, format=fmt, patient_id=patient_id)
        res.image_kind = res.planes[0].kind if res.planes else ""
        res.image_source = str(source)
    elif (root / "segment" / "labels.nii.gz").is_file() and infos is not None:
        try:
            res.planes = imageplanes.planes_from_segment(root / "segment")
            res.image_kind = "label"
            res.image_source = "label maps of segment/labels.nii.gz"
            notes.append("images: the label maps of segment/labels.nii.gz (give --images for the MR images)")
        except InputError as exc:
            notes.append(f"no images: {exc}")

    mesh_path = root / "register" / "mesh_ed.vtu"
    if mesh_path.is_file():
        from heartsteer.io import meshvtu
        from heartsteer.registration import contour_surfaces

        res.mesh = meshvtu.read(mesh_path)
        try:
            res.surfaces = contour_surfaces(res.mesh)
        except InputError as exc:
            notes.append(f"model contours not shown: {exc}")
    res.pilot = _trajectory(root / "simulate" / "pilot.h5", notes)
    res.controlled = _trajectory(root / "control" / "controlled.h5", notes)
    if res.mesh is not None:
        for name in ("pilot", "controlled"):
            traj = getattr(res, name)
            if traj is not None and traj.positions.shape[1] != res.mesh.n_nodes:
                notes.append(f"{name}: {traj.positions.shape[1]} nodes but mesh_ed.vtu has {res.mesh.n_nodes}; not "
                             f"shown")
                setattr(res, name, None)
    res.frame_times = _frame_times(root, res.controlled, res.pilot, res.n_frames, registration)
    targets = root / "register" / "targets.h5"
    if targets.is_file():
        import h5py

        with h5py.File(targets, "r") as f:
            res.ed_frame = int(f.attrs.get("ed_frame", 0))
    if res.contours is not None and res.frame_times is not None and len(res.frame_times) < res.contours.n_frames:
        notes.append(f"{len(res.frame_times)} frame times for {res.contours.n_frames} image frames")
        res.frame_times = None
    return res


def contour_distance_per_frame(res: PatientResults, run: str, *, types: tuple[str, ...] = REPORT_TYPES) -> dict:
    """``{type: {"<slice>": [mm per frame, None where not compared]}}`` of one run.

    The symmetric in-plane distance of :func:`heartsteer.registration.compare_frame`
    (image contour as reference), the layout of ``contour_distance_mm_per_frame`` in
    ``metrics.json``. Empty when the run, the mesh or the contours are missing.
    """
    from heartsteer.registration import compare_frame

    q = res.frame_positions(run)
    if q is None or res.surfaces is None or res.contours is None:
        return {}
    n_f = res.contours.n_frames
    out: dict[str, dict[str, list]] = {t: {} for t in types}
    for f in range(n_f):
        for (sid, typ), d in compare_frame(q[f], res.surfaces, res.contours, f, types=types).items():
            row = out[typ].setdefault(str(sid), [None] * n_f)
            row[f] = None if d is None else float(d["symmetric"])
    return {t: dict(sorted(v.items(), key=lambda i: int(i[0]))) for t, v in out.items() if v}


def control_nodes(controlled, *, count: int = 4, chosen: list[int] | None = None) -> list[int]:
    """Control nodes whose paths the report draws.

    ``chosen`` when given (checked against the targets); else up to ``count`` target
    nodes with the largest applied force (Σ |u| over the samples), one per slice first
    so that the pictures cover the stack.
    """
    table = controlled.targets
    if table is None or len(table) == 0:
        return []
    nodes = np.asarray(table["node"], int)
    if chosen:
        unknown = sorted(set(int(c) for c in chosen) - set(nodes.tolist()))
        if unknown:
            raise InputError(f"report nodes {unknown} are not control nodes of this run")
        return [int(c) for c in chosen]
    unique = np.unique(nodes)
    if controlled.control_forces is not None:
        push = np.linalg.norm(controlled.control_forces[:, unique], axis=2).sum(axis=0)
    else:
        push = np.zeros(len(unique))
    order = unique[np.argsort(-push, kind="stable")]
    slice_of = {int(n): int(table["slice"][np.flatnonzero(nodes == n)[0]]) for n in order}
    picked, seen = [], set()
    for n in order:
        if slice_of[int(n)] not in seen:
            picked.append(int(n))
            seen.add(slice_of[int(n)])
        if len(picked) == count:
            return picked
    for n in order:
        if int(n) not in picked:
            picked.append(int(n))
        if len(picked) == count:
            break
    return picked
