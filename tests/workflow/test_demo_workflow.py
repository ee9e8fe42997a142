"""The Snakefile lints clean, plans the demo, and runs the thin-shell demo to its ParaView series."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _snakemake(*args, cwd=REPO):
    exe = Path(sys.executable).with_name("snakemake")
    if not exe.exists():
        pytest.skip("snakemake is not installed in this environment")
    env = dict(os.environ, PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, env=env, timeout=600)


def test_lint():
    r = _snakemake("--lint")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Congratulations" in r.stdout + r.stderr


def test_dry_run_plans_every_scene():
    r = _snakemake("-n", "--quiet", "rules")
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    for rule in ("simulate_scene", "export_scene"):
        assert rule in out


def test_thin_shell_demo_runs(tmp_path):
    work = tmp_path / "wf"
    shutil.copytree(REPO / "workflow", work / "workflow")
    shutil.copytree(REPO / "configs", work / "configs")
    shutil.copy(REPO / "Snakefile", work / "Snakefile")
    r = _snakemake("--cores", "1", "--config", 'demo_scenes=["thin_shell"]', cwd=work)
    assert r.returncode == 0, r.stderr[-2000:]
    pvd = work / "results/demo/thin_shell/thin_shell.pvd"
    assert pvd.is_file()
    from heartsteer.io import vtk

    assert len(vtk.read_pvd(pvd)) == 51  # 0.5 s at 10 ms
    assert (work / "logs/simulate/thin_shell.log").is_file()
    again = _snakemake("--cores", "1", "-n", "--config", 'demo_scenes=["thin_shell"]', cwd=work)
    assert "Nothing to be done" in again.stdout + again.stderr
