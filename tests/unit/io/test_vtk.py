"""ParaView series round trip: meshio and pyvista read back what we wrote."""

import numpy as np

from heartsteer.io import vtk


def test_series_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    rest = rng.normal(size=(6, 3))
    cells = np.array([[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5]])
    T = 4
    pos = rest + rng.normal(scale=0.1, size=(T, 6, 3))
    force = rng.normal(size=(T, 6, 3))
    pvd = vtk.write_series(tmp_path, name="run", rest_points=rest, cells=cells,
                           time=np.arange(T) * 0.1, positions=pos,
                           point_data={"control_force": force},
                           static_point_data={"node_labels": np.arange(6, dtype=np.int32)})
    entries = vtk.read_pvd(pvd)
    assert [t for t, _ in entries] == [0.0, 0.1, 0.2, 0.30000000000000004]
    for k, (_, f) in enumerate(entries):
        m = vtk.read_frame(f)
        np.testing.assert_allclose(m.points, pos[k])
        np.testing.assert_allclose(m.point_data["displacement"], pos[k] - rest)
        np.testing.assert_allclose(m.point_data["control_force"], force[k])
        np.testing.assert_array_equal(m.cells_dict["tetra"], cells)

    import pyvista as pv

    reader = pv.get_reader(str(pvd))
    assert len(reader.time_values) == T
    reader.set_active_time_point(2)
    grid = reader.read()[0]
    np.testing.assert_allclose(grid.points, pos[2])
    assert "displacement" in grid.point_data


def _trajectory(path, time, positions, forces=None):
    from heartsteer.io import hdf5

    n = positions.shape[1]
    mesh = {"points": positions[0], "cells": np.array([[0, 1, 2, 3]]), "node_labels": np.zeros(n, np.int8),
            "mass": np.ones(n), "fixed": np.zeros(n, bool)}
    springs = {"index": np.array([[0, 1]]), "rest_length": np.ones(1), "stiffness": np.ones(1),
               "damping": np.zeros(1), "kind": np.zeros(1, np.int8)}
    return hdf5.write(path, mesh=mesh, springs=springs, time=time, positions=positions,
                      velocities=np.zeros_like(positions), dt=0.01, integrator="bdf2", wall_time_s=0.0,
                      control_forces=forces)


def test_export_controlled_with_pilot_deviation(tmp_path):
    """deviation_from_pilot is |q - q_pilot(t)|, the pilot linear in time between its samples."""
    from heartsteer.cli.export import export_trajectory

    rest = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    tp = np.array([0.0, 0.1, 0.2])
    pilot = rest + np.array([0.0, 1.0, 2.0])[:, None, None] * np.array([1.0, 0, 0])   # x moves 10 mm/s
    tc = np.array([0.0, 0.05, 0.1, 0.15, 0.2])
    ctl = rest + (10 * tc)[:, None, None] * np.array([1.0, 0, 0]) + np.array([0, 0, 0.5])
    ctl[0] = rest
    forces = np.ones((5, 4, 3))
    _trajectory(tmp_path / "pilot.h5", tp, pilot)
    _trajectory(tmp_path / "ctl.h5", tc, ctl, forces)
    pvd = export_trajectory(tmp_path / "ctl.h5", tmp_path / "vtk", pilot=tmp_path / "pilot.h5")
    entries = vtk.read_pvd(pvd)
    assert len(entries) == 5
    for k, (_, f) in enumerate(entries):
        m = vtk.read_frame(f)
        np.testing.assert_allclose(m.point_data["deviation_from_pilot"], 0.0 if k == 0 else 0.5, atol=1e-12)
        np.testing.assert_allclose(m.point_data["control_force"], 1.0)
        np.testing.assert_allclose(m.point_data["displacement"], ctl[k] - rest, atol=1e-12)


def test_series_frames_are_compressed_raw_and_exact(tmp_path):
    """Issue #19: frames are VTK XML with raw appended zlib data (no base64), float64 kept
    bit for bit, and much smaller than meshio's inline-base64 zlib file of the same frame."""
    import meshio
    import pyvista as pv

    from heartsteer.cli.export import export_trajectory

    rng = np.random.default_rng(5)
    n = 400
    rest = rng.normal(scale=20.0, size=(n, 3))
    cells = np.sort(rng.integers(0, n, size=(1500, 4)), axis=1)
    tp = np.linspace(0.0, 0.2, 3)
    pilot = rest + rng.normal(size=(3, n, 3))
    ctl = pilot + 0.1 * rng.normal(size=(3, n, 3))
    forces = np.zeros((3, n, 3))
    forces[1, :30] = rng.normal(size=(30, 3))
    _trajectory(tmp_path / "pilot.h5", tp, pilot)
    path = _trajectory(tmp_path / "ctl.h5", tp, ctl, forces)
    import h5py

    with h5py.File(path, "r+") as f:  # a real mesh: cells and rest points
        del f["mesh/cells"], f["mesh/points"]
        f["mesh/cells"], f["mesh/points"] = cells, rest
    pvd = export_trajectory(path, tmp_path / "vtk", pilot=tmp_path / "pilot.h5")
    entries = vtk.read_pvd(pvd)
    assert len(entries) == 3
    dev = np.linalg.norm(ctl - pilot, axis=2)
    for k, (_, f) in enumerate(entries):
        head = f.read_bytes()[:4000]
        assert b'compressor="vtkZLibDataCompressor"' in head and b'format="appended"' in head
        assert b'<AppendedData encoding="raw">' in f.read_bytes()
        for m in (vtk.read_frame(f), meshio.read(f)):
            assert m.points.dtype == np.float64
            np.testing.assert_array_equal(m.points, ctl[k])
            np.testing.assert_array_equal(m.point_data["displacement"], ctl[k] - rest)
            np.testing.assert_array_equal(m.point_data["control_force"], forces[k])
            np.testing.assert_array_equal(m.point_data["deviation_from_pilot"], dev[k])
            np.testing.assert_array_equal(m.cells_dict["tetra"], cells)
        grid = pv.read(f)
        np.testing.assert_array_equal(grid.points, ctl[k])
        np.testing.assert_array_equal(grid.point_data["control_force"], forces[k])
        assert {"displacement", "velocity", "control_force", "deviation_from_pilot", "node_labels", "mass",
                "fixed"} <= set(grid.point_data)
        m = vtk.read_frame(f)
        old = tmp_path / f"meshio_{k}.vtu"
        meshio.Mesh(m.points, [("tetra", cells)], point_data=m.point_data).write(
            old, file_format="vtu", binary=True, compression="zlib")
        assert f.stat().st_size < 0.8 * old.stat().st_size
