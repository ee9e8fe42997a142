"""A real study: phantom01 under two spread radii, each a complete patient run under
results/study/<study>/<run>/phantom01/, compared on results/study/<study>/report.html."""

from __future__ import annotations

import pytest
import yaml

from .conftest import FAST_SETTINGS, copy_workflow, job_counts, output, snakemake

pytestmark = pytest.mark.slow

STUDY = {"name": "spread", "patients": ["phantom01"],
         "runs": {"narrow": {"control": {"spread": {"radius": 2.0}}},
                  "wide": {"control": {"spread": {"radius": 8.0}}}}}


def test_study_runs_every_run_and_compares_them(tmp_path):
    work = copy_workflow(tmp_path / "wf", settings={**FAST_SETTINGS, "study": STUDY})
    r = snakemake("--cores", "2", "--configfile", "test.yaml", cwd=work, timeout=3000)
    assert r.returncode == 0, output(r)[-4000:]
    counts = job_counts(r.stdout)
    assert counts["study_control"] == 2 and counts["study_report"] == 1
    root = work / "results/study/spread"
    for run, radius in (("narrow", 2.0), ("wide", 8.0)):
        written = yaml.safe_load((root / run / "phantom01/config.yaml").read_text())
        assert written == {"mesh": {"resolution": 0.5}, "control": {"spread": {"radius": radius}}}
        for name in ("metrics.json", "report.html", "control/controlled.h5", "control/controlled.pvd"):
            assert (root / run / "phantom01" / name).is_file(), (run, name)
        assert (work / f"logs/study/spread/{run}/control/phantom01.log").is_file()
    page = (root / "report.html").read_text()
    assert "narrow/phantom01" in page and "wide/phantom01" in page
    assert not (work / "results/phantom01").exists()  # a study runs only its own runs
