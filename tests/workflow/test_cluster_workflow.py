"""The workflow through the cluster-generic executor: every job submitted by a script that
runs it in the background and prints a job id, its state polled by a status script, as
sbatch/squeue would (tests/workflow/cluster/). Segment → register → simulate of phantom01."""

from __future__ import annotations

import pytest

from .conftest import FAST_SETTINGS, copy_workflow, output, snakemake

pytestmark = pytest.mark.slow

TARGET = "results/phantom01/simulate/pilot.pvd"


def test_cluster_generic_run(tmp_path):
    work = copy_workflow(tmp_path / "wf", settings=FAST_SETTINGS)
    r = snakemake(TARGET, "--profile", "tests/workflow/cluster", "--configfile", "test.yaml",
                  cwd=work, timeout=1800)
    assert r.returncode == 0, output(r)[-4000:]
    text = output(r)
    # segment, register and simulate went through the submit script; the run's config file
    # is a local rule and did not
    submitted = sorted(p.name.split(".")[0] for p in (work / "logs/cluster").glob("*.rc"))
    assert submitted == ["register", "segment", "simulate"], submitted
    for rc in (work / "logs/cluster").glob("*.rc"):
        assert rc.read_text().strip() == "0", rc.name
    assert text.count("with external jobid") == 3
    from heartsteer.io import hdf5, vtk

    pilot = hdf5.read(work / "results/phantom01/simulate/pilot.h5")
    assert len(vtk.read_pvd(work / TARGET)) == len(pilot.time)
    for stage in ("segment", "register", "simulate"):
        assert (work / f"logs/{stage}/phantom01.log").is_file()
    again = snakemake(TARGET, "--profile", "tests/workflow/cluster", "--configfile", "test.yaml", cwd=work)
    assert again.returncode == 0 and "Nothing to be done" in output(again), output(again)
