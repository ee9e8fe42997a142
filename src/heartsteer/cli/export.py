"""``heartsteer export``: an HDF5 trajectory as a ParaView ``.pvd`` + ``.vtu`` series."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("export", help="write a ParaView series (.pvd + .vtu) from an HDF5 trajectory")
    p.add_argument("trajectory", type=Path, help="trajectory .h5")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--pilot", type=Path, help="pilot .h5, to add deviation_from_pilot")
    p.add_argument("--every", type=int, default=1, help="write every N-th sample")
    p.add_argument("--name", help="series name (default: the file's stem)")
    p.set_defaults(func=run)


def export_trajectory(path: Path, out: Path, *, pilot: Path | None = None, every: int = 1,
                      name: str | None = None) -> Path:
    from heartsteer.errors import InputError
    from heartsteer.io import hdf5, vtk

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
        idx = np.clip(np.searchsorted(ref.time, traj.time - 1e-9), 0, len(ref.time) - 1)
        point_data["deviation_from_pilot"] = np.linalg.norm(traj.positions - ref.positions[idx], axis=2)
    static = {"node_labels": traj.mesh["node_labels"].astype(np.int32), "mass": traj.mesh["mass"],
              "fixed": traj.mesh["fixed"].astype(np.int32)}
    return vtk.write_series(out, name=name or Path(path).stem, rest_points=traj.mesh["points"],
                            cells=traj.mesh["cells"], time=traj.time, positions=traj.positions,
                            point_data=point_data, static_point_data=static, every=every)


def run(args: argparse.Namespace) -> int:
    pvd = export_trajectory(args.trajectory, args.out, pilot=args.pilot, every=args.every, name=args.name)
    print(pvd)
    return 0
