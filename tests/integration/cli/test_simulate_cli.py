"""``heartsteer simulate`` / ``export`` as a user runs them, good input and bad."""

import subprocess
import sys

import numpy as np
import pytest

from heartsteer.cli.main import main
from heartsteer.io import hdf5, vtk


def _run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    return code, err


def test_thin_shell_simulate_and_export(tmp_path, capsys):
    out = tmp_path / "shell.h5"
    code, err = _run(capsys, "simulate", "--scene", "thin_shell", "--duration", "0.05",
                     "--dt", "0.001", "--output-dt", "0.01", "--quiet", "--out", str(out))
    assert code == 0, err
    traj = hdf5.read(out)
    assert traj.positions.shape == (6, 400, 3)
    np.testing.assert_allclose(traj.time, np.linspace(0, 0.05, 6), atol=1e-12)
    assert traj.attrs["integrator"] == "bdf2" and traj.attrs["dt"] == 0.001
    assert traj.attrs["wall_time_s"] > 0
    assert traj.config["scene"] == "thin_shell"
    # It fell.
    assert traj.positions[-1, :, 2].mean() < traj.positions[0, :, 2].mean() - 5.0
    code, err = _run(capsys, "export", str(out), "--out", str(tmp_path / "vtk"))
    assert code == 0, err
    entries = vtk.read_pvd(tmp_path / "vtk" / "shell.pvd")
    assert len(entries) == 6
    np.testing.assert_allclose(vtk.read_frame(entries[-1][1]).points, traj.positions[-1])


@pytest.mark.parametrize("argv,needle", [
    (["--dt", "0"], "--dt must be a number > 0, got 0"),
    (["--dt", "-0.001"], "--dt must be a number > 0, got -0.001"),
    (["--duration", "0"], "--duration must be a number > 0, got 0"),
    (["--duration", "nan"], "--duration must be a number > 0, got nan"),
])
def test_bad_time_arguments(tmp_path, capsys, argv, needle):
    out = tmp_path / "x.h5"
    code, err = _run(capsys, "simulate", "--scene", "thin_shell", "--quiet", *argv, "--out", str(out))
    assert code == 2
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("yaml_text,needle", [
    ("material:\n  density: 0\n", "config key material.density"),
    ("material:\n  density: -1.0e-3\n", "config key material.density"),
    ("material:\n  stiffness:\n    structural: 0\n", "config key material.stiffness.structural"),
    ("material:\n  stiffness:\n    shear: -5\n", "config key material.stiffness.shear"),
    ("simulation:\n  dt: -1\n", "config key simulation.dt"),
    ("simulation:\n  duraton: 1\n", "duraton"),
    ("simulation:\n  dt: fast\n", "config key simulation.dt"),
    ("[1, 2]\n", "must be a mapping"),
    ("a: [\n", "not valid YAML"),
])
def test_bad_config(tmp_path, capsys, yaml_text, needle):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml_text)
    out = tmp_path / "out" / "x.h5"
    code, err = _run(capsys, "simulate", "--scene", "thin_shell", "--config", str(cfg), "--quiet",
                     "--out", str(out))
    assert code == 2, err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_heart_bad_modulus(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("material:\n  youngs_modulus: 0\n")
    code, err = _run(capsys, "simulate", "--scene", "heart", "--config", str(cfg), "--quiet",
                     "--out", str(tmp_path / "h.h5"))
    assert code == 2 and "config key material.youngs_modulus" in err


@pytest.mark.parametrize("content,needle", [
    ("", "bad.obj"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "bad.obj"),                      # no cells
    ("v 0 0 0\nv 1 0 0\nv 1 0 0\nf 1 2 3\n", "bad.obj"),              # degenerate triangle
    ("this is not a mesh\n\x00\x01", "bad.obj"),
])
def test_bad_mesh_files(tmp_path, capsys, content, needle):
    path = tmp_path / "bad.obj"
    path.write_text(content)
    out = tmp_path / "out.h5"
    code, err = _run(capsys, "simulate", "--mesh", str(path), "--duration", "0.01", "--quiet",
                     "--out", str(out))
    assert code == 2, err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_mesh_file(tmp_path, capsys):
    code, err = _run(capsys, "simulate", "--mesh", str(tmp_path / "nope.vtu"), "--quiet",
                     "--out", str(tmp_path / "o.h5"))
    assert code == 2 and "nope.vtu" in err


def test_divergence_names_step_time_node(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    # The beating heart integrated explicitly far above its stability limit (~0.3 ms).
    cfg.write_text("simulation:\n  integrator: symplectic_euler\n  dt: 5.0e-3\n  duration: 0.4\n")
    out = tmp_path / "o.h5"
    code, err = _run(capsys, "simulate", "--scene", "heart", "--config", str(cfg), "--quiet",
                     "--out", str(out))
    assert code == 2, err
    assert "diverged" in err and "at step" in err and "node" in err and " s," in err
    assert not out.exists()


def test_console_script_no_traceback(tmp_path):
    exe = [sys.executable, "-m", "heartsteer.cli.main"]
    r = subprocess.run(exe + ["simulate", "--scene", "thin_shell", "--dt", "-1", "--out",
                              str(tmp_path / "o.h5")], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1
