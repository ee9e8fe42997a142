"""The engine demo scenes stay available as the `demo_scenes` target: planned, and the thin
shell run to its ParaView series."""

from __future__ import annotations

from .conftest import copy_workflow, job_counts, output, snakemake


def test_dry_run_plans_every_scene(checkout):
    r = snakemake("-n", "demo_scenes", cwd=checkout)
    assert r.returncode == 0, output(r)
    counts = job_counts(r.stdout)
    assert counts["simulate_scene"] == 3 and counts["export_scene"] == 3


def test_thin_shell_demo_runs(tmp_path):
    work = copy_workflow(tmp_path / "wf")
    r = snakemake("--cores", "1", "demo_scenes", "--config", 'demo_scenes=["thin_shell"]', cwd=work)
    assert r.returncode == 0, output(r)[-2000:]
    pvd = work / "results/demo/thin_shell/thin_shell.pvd"
    from heartsteer.io import vtk

    assert len(vtk.read_pvd(pvd)) == 51  # 0.5 s at 10 ms
    assert (work / "logs/demo/simulate/thin_shell.log").is_file()
    again = snakemake("--cores", "1", "-n", "demo_scenes", "--config", 'demo_scenes=["thin_shell"]', cwd=work)
    assert "Nothing to be done" in output(again)
