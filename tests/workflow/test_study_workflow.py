"""A real study: phantom01 under two spread radii, each a complete patient run under
results/study/<study>/<run>/phantom01/, compared on results/study/<study>/report.html,
and `snakemake --report` of the study with its captions.

One run (module fixture) serves every test here; FAST_SETTINGS keep it short.
"""

from __future__ import annotations

import pytest
import yaml

from .conftest import FAST_SETTINGS, copy_workflow, job_counts, output, snakemake

pytestmark = pytest.mark.slow

STUDY = {"name": "spread", "patients": ["phantom01"],
         "runs": {"narrow": {"control": {"spread": {"radius": 2.0}}},
                  "wide": {"control": {"spread": {"radius": 8.0}}}}}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    work = copy_workflow(tmp_path_factory.mktemp("study") / "wf", settings={**FAST_SETTINGS, "study": STUDY})
    result = snakemake("--cores", "2", "--configfile", "test.yaml", cwd=work, timeout=3000)
    assert result.returncode == 0, output(result)[-4000:]
    return work, result


def test_study_runs_every_run_and_compares_them(study):
    work, r = study
    counts = job_counts(output(r))  # a real run prints its job stats to stderr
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


def test_snakemake_report_of_the_study_has_its_page_with_caption(study):
    work, _ = study
    r = snakemake("--report", "study_report.html", "--configfile", "test.yaml", cwd=work)
    assert r.returncode == 0, output(r)
    page = (work / "study_report.html").read_text(errors="replace")
    # the Study category and its comparison page, with study.rst rendered for this study
    # (the report embeds captions as JSON strings: no raw non-ASCII, lines kept)
    for needle in ("Study", "report.html", "comparison page", "patient of spread"):
        assert needle in page, needle
