"""``heartsteer export``: ParaView series of a trajectory and of the patient's image slices.

    heartsteer export RUN.h5 --out DIR [--pilot PILOT.h5]           # DIR/RUN.pvd + DIR/RUN/*.vtu
    heartsteer export --images PATH --out DIR [--frame-times T.h5]  # DIR/images.pvd + DIR/images/*.vtm
    heartsteer export CONTROLLED.h5 --pilot PILOT.h5 --images PATH --out DIR   # both

Trajectory frames carry point data ``displacement`` (from the rest mesh), ``velocity``,
``control_force`` (controlled runs) and ``deviation_from_pilot`` (with ``--pilot``: the
distance, mm, from the pilot at the same time; the pilot is interpolated linearly in
time between its samples, exact where the samples coincide).

``--images`` takes a patient folder (DICOM, NIfTI, PNG; the format is detected or given
with ``--image-format``) or a ``heartsteer segment`` folder (its label maps): every slice
becomes a plane at its patient position (:mod:`heartsteer.io.imageplanes`), one
multiblock per image frame. The frames are placed at their simulation times, from
``--frame-times`` (a ``register/targets.h5`` or a controlled run), else the trajectory's
own ``frames/time``, else the images' acquisition times.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

IMAGE_FORMATS = ("dicom", "nifti", "png", "segment")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export", help="write ParaView series (.pvd) of a trajectory and/or the image slices",
        description="ParaView series of an HDF5 trajectory (.vtu frames) and of the patient's "
                    "image slices as planes in 3D (.vtm frames).")
    p.add_argument("trajectory", type=Path, nargs="?", help="trajectory .h5 (optional with --images)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--pilot", type=Path, help="pilot .h5, to add deviation_from_pilot")
    p.add_argument("--every", type=int, default=1, help="write every N-th sample")
    p.add_argument("--name", help="series name (default: the file's stem)")
    p.add_argument("--images", type=Path, metavar="PATH",
                   help="patient image folder or heartsteer segment folder: write DIR/images.pvd")
    p.add_argument("--image-format", choices=IMAGE_FORMATS, help="format of --images (default: detected)")
    p.add_argument("--frame-times", type=Path, metavar="FILE.h5",
                   help="file with /frames/time (targets.h5 or a controlled run): simulation time of each image frame")
    p.set_defaults(func=run)


def export_trajectory(path: Path, out: Path, *, pilot: Path | None = None, every: int = 1,
                      name: str | None = None, at_pilot_samples: bool = False, heart_mesh: Path | None = None) -> Path:
    """Write ``out/{name}.pvd`` for a trajectory file; returns its path.

    ``at_pilot_samples`` keeps only the samples at the pilot's sample times (a
    controlled run stores every controlled step; its series then steps with the
    pilot's in ParaView and stays much smaller). ``heart_mesh`` (the run's
    ``register/mesh_ed.vtu``, whose layers the trajectory file lacks) adds the clinical
    point data: ``aha_segment`` (0 outside the LV wall) and ``strain_circumferential``,
    ``strain_radial``, ``strain_longitudinal`` (Green-Lagrange, percent, against the first
    sample, end-diastole; NaN outside the LV wall)."""
    from heartsteer.errors import InputError
    from heartsteer.io import hdf5, vtk
    from heartsteer.report.data import positions_at

    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    traj = hdf5.read(path)
    point_data = {"velocity": traj.velocities}
    if traj.control_forces is not None:
        point_data["control_force"] = traj.control_forces
    if pilot is not None:
        ref = hdf5.read(pilot)
        if ref.positions.shape[1:] != traj.positions.shape[1:]:
            raise InputError(f"{pilot}: pilot has {ref.positions.shape[1]} nodes, "
                             f"{path} has {traj.positions.shape[1]}")
        point_data["deviation_from_pilot"] = np.linalg.norm(
            traj.positions - positions_at(ref.time, ref.positions, traj.time), axis=2)
        if at_pilot_samples:
            h = float(traj.attrs.get("dt", 0.0)) or float(np.min(np.diff(traj.time), initial=1.0))
            k = np.clip(np.searchsorted(traj.time, ref.time), 0, len(traj.time) - 1)
            k = np.unique(k[np.abs(traj.time[k] - ref.time) <= 0.5 * h])
            traj.time, traj.positions = traj.time[k], traj.positions[k]
            point_data = {key: v[k] for key, v in point_data.items()}
    static = {"node_labels": traj.mesh["node_labels"].astype(np.int32), "mass": traj.mesh["mass"],
              "fixed": traj.mesh["fixed"].astype(np.int32)}
    if heart_mesh is not None:
        from heartsteer.clinical import COMPONENTS, heart_parts, strain_field
        from heartsteer.io import meshvtu

        mesh = meshvtu.read(heart_mesh, name="heart")
        if mesh.n_nodes != traj.positions.shape[1]:
            raise InputError(f"{heart_mesh}: {mesh.n_nodes} nodes, {path} has {traj.positions.shape[1]}")
        chosen = sorted(set(range(0, len(traj.time), max(1, every))) | {len(traj.time) - 1})
        field = strain_field(heart_parts(mesh), traj.positions[0], traj.positions[chosen])
        static["aha_segment"] = field.node_segments.astype(np.int32)
        for i, c in enumerate(COMPONENTS):
            series = np.full(traj.positions.shape[:2], np.nan, np.float32)  # percent: float32 is plenty
            series[chosen] = field.per_node[:, :, i] * 100.0
            point_data[f"strain_{c}"] = series
    return vtk.write_series(out, name=name or Path(path).stem, rest_points=traj.mesh["points"],
                            cells=traj.mesh["cells"], time=traj.time, positions=traj.positions,
                            point_data=point_data, static_point_data=static, every=every)


def export_images(images: Path, out: Path, *, image_format: str | None = None,
                  frame_times: np.ndarray | None = None, every: int = 1, name: str = "images") -> Path:
    """Write ``out/{name}.pvd`` with the slices of ``images`` as planes; returns its path."""
    from heartsteer.errors import InputError
    from heartsteer.io import imageplanes

    planes = imageplanes.read_planes(images, format=image_format)
    if frame_times is not None and len(frame_times) != planes[0].n_frames:
        raise InputError(f"--frame-times gives {len(frame_times)} frames but {images} has {planes[0].n_frames}")
    return imageplanes.write(out, planes, name=name, times=frame_times, every=every)


def _frame_times(args: argparse.Namespace) -> np.ndarray | None:
    from heartsteer.io.targets import read_frame_times

    for source in (args.frame_times, args.trajectory):
        if source is not None:
            times = read_frame_times(source)
            if times is not None:
                return times
            if source is args.frame_times:
                from heartsteer.errors import InputError

                raise InputError(f"{source}: no /frames/time in this file")
    return None


def run(args: argparse.Namespace) -> int:
    from heartsteer.errors import InputError

    if args.trajectory is None and args.images is None:
        raise InputError("give a trajectory .h5, --images PATH, or both")
    if args.trajectory is not None:
        pvd = export_trajectory(args.trajectory, args.out, pilot=args.pilot, every=args.every, name=args.name)
        print(pvd)
        if args.pilot is None:
            from heartsteer.io import hdf5

            with hdf5.open_complete(args.trajectory) as f:
                controlled = "control/forces" in f
            if controlled:
                print("heartsteer export: no --pilot given: deviation_from_pilot not written", file=sys.stderr)
    if args.images is not None:
        pvd = export_images(args.images, args.out, image_format=args.image_format,
                            frame_times=_frame_times(args), every=1)
        print(pvd)
    return 0
