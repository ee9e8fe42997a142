"""The real template heart (GHDHeart's Standard_BiV.obj, which meshio refuses) loads and simulates."""

import numpy as np

from heartsteer.cli.main import main
from heartsteer.io import hdf5


def test_standard_biv_simulates(data_dir, tmp_path, capsys):
    obj = data_dir / "templates" / "Standard_BiV.obj"
    cfg = tmp_path / "biv.yaml"
    # The template is normalized (-1..1 spans 200 mm): scale 100 gives mm.
    cfg.write_text("mesh:\n  scale: 100.0\n  thickness: 3.0\n"
                   "material:\n  stiffness:\n    structural: 2.0e3\n    shear: 5.0e2\n    bending: 1.0e2\n"
                   "simulation:\n  dt: 1.0e-3\n  duration: 0.05\n  output_dt: 0.01\n")
    out = tmp_path / "biv.h5"
    code = main(["simulate", "--mesh", str(obj), "--config", str(cfg), "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    traj = hdf5.read(out)
    assert traj.positions.shape == (6, 3561, 3)
    assert len(traj.mesh["cells"]) == 7118
    assert np.all(np.isfinite(traj.positions))
    # Under gravity the free surface falls by g t²/2 = 12.3 mm at its centre of mass.
    m = traj.mesh["mass"]
    dz = (traj.positions[-1, :, 2] - traj.positions[0, :, 2]) @ m / m.sum()
    assert abs(dz + 0.5 * 9810.0 * 0.05**2) < 1e-3 * 12.3
