"""Sizes of a patient's results and the write/read times of its trajectories (issue #19); prints JSON.

    .venv/bin/python bench/sizes.py RESULTS/PATIENT [RESULTS/PATIENT ...] [--repeat N] [--no-timing]

For each results folder (the §1 layout of ``heartsteer run`` or the workflow):

- ``sizes_mb``: bytes on disk (``du``'s block count, MB = 10^6 bytes) per kind of file:
  ``h5_pilot``, ``h5_controlled``, ``h5_targets``, ``vtu_pilot`` and ``vtu_controlled``
  (the ParaView series: ``.pvd`` and frames), ``images`` (the image planes' series),
  ``mesh_ed``, ``segment_overlays``, ``segment_guidepoints``, ``segment_other``,
  ``report_html``, ``other``, and ``total`` (what ``du -s`` says of the folder);
- ``budget``: issue #19's limits (folder ≤ 15 MB, report.html ≤ 3 MB) and whether they hold;
- ``timing_s`` (unless ``--no-timing``): the best of ``--repeat`` runs of

  * writing ``control/controlled.h5``'s content with :func:`heartsteer.io.hdf5.write`
    (``h5_write``), reading it all back (``h5_read``), reading one sample's positions
    with h5py (``h5_read_frame``), and the same three for the layout before issue #19
    (``h5_*_uncompressed``: the same datasets, one sample per chunk, no filter);
  * writing the controlled ParaView series with :func:`heartsteer.cli.export.export_trajectory`
    (``vtu_write``), reading every frame back with meshio (``vtu_read``), and the same
    for meshio's inline-base64 zlib frames the series used before (``vtu_*_meshio``);
    their sizes are in ``timing_sizes_mb``.

The timed files go to a temporary folder; the results folder is only read. The last line
is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

BUDGET_MB = {"total": 15.0, "report_html": 3.0}


def _disk(path: Path) -> int:
    """Bytes on disk of a file (its blocks, as du counts them)."""
    return path.lstat().st_blocks * 512


def _kind(rel: Path) -> str:
    parts = rel.parts
    name = rel.as_posix()
    if name == "simulate/pilot.h5":
        return "h5_pilot"
    if name == "control/controlled.h5":
        return "h5_controlled"
    if name == "register/targets.h5":
        return "h5_targets"
    if name == "register/mesh_ed.vtu":
        return "mesh_ed"
    if name == "report.html":
        return "report_html"
    if parts[0] == "simulate" and (name == "simulate/pilot.pvd" or parts[1:2] == ("pilot",)):
        return "vtu_pilot"
    if parts[0] == "control" and (name == "control/controlled.pvd" or parts[1:2] == ("controlled",)):
        return "vtu_controlled"
    if parts[0] == "images":
        return "images"
    if parts[0] == "segment":
        return {"overlays": "segment_overlays", "guidepoints": "segment_guidepoints"}.get(
            parts[1] if len(parts) > 2 else "", "segment_other")
    return "other"


def sizes(root: Path) -> dict:
    """MB on disk per kind of file, and the folder's total (files and folders, as du -s)."""
    out: dict[str, float] = {}
    total = _disk(root)
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            total += _disk(Path(dirpath) / d)
        for f in filenames:
            p = Path(dirpath) / f
            b = _disk(p)
            total += b
            k = _kind(p.relative_to(root))
            out[k] = out.get(k, 0) + b
    mb = {k: round(v / 1e6, 3) for k, v in sorted(out.items())}
    mb["total"] = round(total / 1e6, 3)
    return mb


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return round(float(best), 4)


def _tree_mb(path: Path) -> float:
    if path.is_file():
        return round(_disk(path) / 1e6, 3)
    return round(sum(_disk(p) for p in path.rglob("*") if p.is_file()) / 1e6, 3)


def _write_uncompressed(path: Path, traj) -> None:
    """The datasets of ``traj`` as heartsteer wrote them before issue #19: motion one sample
    per chunk without a filter, everything else contiguous."""
    import h5py

    with h5py.File(path, "w") as f:
        for group, arrays in (("mesh", traj.mesh), ("springs", traj.springs)):
            for key, value in arrays.items():
                f.create_dataset(f"{group}/{key}", data=value)
        f.create_dataset("time", data=traj.time)
        chunks = (1, *traj.positions.shape[1:])
        f.create_dataset("positions", data=traj.positions, chunks=chunks)
        f.create_dataset("velocities", data=traj.velocities, chunks=chunks)
        if traj.control_forces is not None:
            f.create_dataset("control/forces", data=traj.control_forces, chunks=chunks)
        if traj.targets is not None:
            f.create_dataset("control/targets", data=traj.targets)
        for key, value in traj.extra.items():
            f.create_dataset(key, data=value)
        f.attrs["complete"] = True


def _read_all(path: Path) -> None:
    import h5py

    def load(name, obj):  # visititems stops at the first callback that returns something
        if isinstance(obj, h5py.Dataset):
            obj[()]

    with h5py.File(path, "r") as f:
        f.visititems(load)


def _read_frame(path: Path, k: int) -> None:
    import h5py

    with h5py.File(path, "r") as f:
        f["positions"][k]


def _meshio_series(folder: Path, *, name, rest_points, cells, time, positions, point_data, static_point_data,
                   every=1) -> None:
    """The frames as heartsteer wrote them before issue #19: meshio, inline base64, zlib,
    64-bit connectivity (io/vtk.py's loop of then, less the .pvd)."""
    import meshio

    kind = {2: "line", 3: "triangle", 4: "tetra"}[np.asarray(cells).shape[1]]
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(0, len(time), every):
        data = {"displacement": positions[k] - rest_points}
        data.update({key: np.asarray(v[k]) for key, v in point_data.items()})
        data.update(static_point_data)
        meshio.Mesh(positions[k], [(kind, np.asarray(cells, np.int64))], point_data=data).write(
            folder / f"{name}_{k:04d}.vtu", file_format="vtu", binary=True, compression="zlib")


def _read_series(files: list[Path]) -> None:
    import meshio

    for f in files:
        meshio.read(f)


def _read_series_vtk(files: list[Path]) -> None:
    import pyvista as pv

    for f in files:
        pv.read(f)


def timing(root: Path, repeat: int) -> tuple[dict, dict]:
    from heartsteer.cli.export import export_trajectory
    from heartsteer.io import hdf5, vtk

    ctl_path = root / "control" / "controlled.h5"
    pilot_path = root / "simulate" / "pilot.h5"
    traj = hdf5.read(ctl_path)
    t: dict[str, float] = {}
    mb: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="sizes_") as tmp:
        tmp = Path(tmp)
        new, old = tmp / "new.h5", tmp / "old.h5"

        def write_new():
            hdf5.write(new, mesh=traj.mesh, springs=traj.springs, time=traj.time, positions=traj.positions,
                       velocities=traj.velocities, dt=traj.attrs.get("dt", 1e-3), integrator="bdf2",
                       wall_time_s=0.0, config=traj.config, control_forces=traj.control_forces,
                       targets=traj.targets, extra=traj.extra)

        t["h5_write"] = _best(write_new, repeat)
        t["h5_write_uncompressed"] = _best(lambda: _write_uncompressed(old, traj), repeat)
        t["h5_read"] = _best(lambda: _read_all(new), repeat)
        t["h5_read_uncompressed"] = _best(lambda: _read_all(old), repeat)
        k = len(traj.time) // 2
        t["h5_read_frame"] = _best(lambda: _read_frame(new, k), repeat)
        t["h5_read_frame_uncompressed"] = _best(lambda: _read_frame(old, k), repeat)
        back = hdf5.read(new)
        assert np.array_equal(back.positions, traj.positions) and np.array_equal(back.velocities, traj.velocities)
        mb["h5_controlled"], mb["h5_controlled_uncompressed"] = _tree_mb(new), _tree_mb(old)

        out = tmp / "vtk"
        pvd = out / "controlled.pvd"
        captured: dict = {}
        real = vtk.write_series

        def capture(folder, **kw):
            captured.update(kw)
            return real(folder, **kw)

        vtk.write_series = capture
        try:  # the series heartsteer control --vtk writes; its arrays kept for the timings
            export_trajectory(ctl_path, out, pilot=pilot_path, at_pilot_samples=True)
        finally:
            vtk.write_series = real
        t["vtu_write"] = _best(lambda: vtk.write_series(out, **captured), repeat)
        files = [f for _, f in vtk.read_pvd(pvd)]
        t["vtu_read"] = _best(lambda: _read_series(files), repeat)
        t["vtu_read_pyvista"] = _best(lambda: _read_series_vtk(files), repeat)
        t["vtu_write_meshio"] = _best(lambda: _meshio_series(tmp / "meshio", **captured), repeat)
        old_files = sorted((tmp / "meshio").glob("*.vtu"))
        t["vtu_read_meshio"] = _best(lambda: _read_series(old_files), repeat)
        t["vtu_read_pyvista_meshio"] = _best(lambda: _read_series_vtk(old_files), repeat)
        t["vtu_frames"] = len(files)
        mb["vtu_controlled"], mb["vtu_controlled_meshio"] = _tree_mb(out / "controlled"), _tree_mb(tmp / "meshio")
    return t, mb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, nargs="+", help="patient results folder(s)")
    parser.add_argument("--repeat", type=int, default=3, help="timed runs; the best is reported")
    parser.add_argument("--no-timing", action="store_true", help="sizes only")
    args = parser.parse_args()
    rows = []
    for root in args.results:
        row: dict = {"results": str(root), "sizes_mb": sizes(root)}
        s = row["sizes_mb"]
        row["budget"] = {"limits_mb": BUDGET_MB,
                         "met": {k: s.get(k, 0.0) <= v for k, v in BUDGET_MB.items()}}
        if not args.no_timing and (root / "control" / "controlled.h5").is_file():
            row["timing_s"], row["timing_sizes_mb"] = timing(root, args.repeat)
        print(f"{root}: {json.dumps(row)}", file=sys.stderr)
        rows.append(row)
    print(json.dumps({"benchmark": "sizes", "patients": rows,
                      "machine": {"load_average_1min": round(os.getloadavg()[0], 2)}}))


if __name__ == "__main__":
    main()
