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
