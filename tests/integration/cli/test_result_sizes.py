"""Issue #19: what one patient's ``heartsteer run`` leaves on disk stays within a budget.

The run is sample patient phantom01 on the coarser test heart (mesh resolution 0.5, as
the workflow tests' FAST_SETTINGS; about 1700 nodes instead of 3355), with its report.
Measured when the budget was set (MB = 10^6 bytes on disk), before issue #19 → after:
trajectories (.h5) 25.7 → 18.7 (their float64 motion hardly compresses losslessly),
ParaView series 38.8 → 29.0, segmentation overlays 16.5 → 2.9, report 10.7 → 1.8, image
planes 4.0 → 2.7; in all 98.3 → 57.6. The budgets leave about 10 % for drift (the
report its hard 3 MB); what they guard is the storage: compressed HDF5, raw appended
zlib VTU, replicated-pixel PNG overlays, WebP / palette pictures in the page.
"""

import os

import h5py
import pytest

#: MB on disk per part of the results folder, and of all of it.
BUDGET_MB = {"h5": 20.5, "vtu": 32.0, "overlays": 3.3, "report": 3.0, "total": 63.0}


def _mb(paths) -> float:
    return sum(p.lstat().st_blocks * 512 for p in paths if p.is_file()) / 1e6


@pytest.fixture(scope="module")
def run_dir(phantom01_fast_run):
    """The session's ``heartsteer run`` of phantom01 at mesh resolution 0.5 with its report
    (tests/conftest.py), which this module only reads."""
    return phantom01_fast_run


@pytest.mark.slow
def test_results_stay_within_the_size_budget(run_dir):
    files = [p for p in run_dir.rglob("*") if p.is_file()]
    got = {
        "h5": _mb([run_dir / "simulate" / "pilot.h5", run_dir / "control" / "controlled.h5",
                   run_dir / "register" / "targets.h5"]),
        "vtu": _mb(p for p in files if p.suffix in (".vtu", ".pvd") and p.parts[-3:-1] != ("register",)
                   and "images" not in p.relative_to(run_dir).parts),
        "overlays": _mb((run_dir / "segment" / "overlays").glob("*.png")),
        "report": _mb([run_dir / "report.html"]),
        "total": _mb(files),
    }
    over = {k: round(v, 2) for k, v in got.items() if v > BUDGET_MB[k]}
    assert not over, f"over budget (MB): {over}; budget {BUDGET_MB}; all {got}"


@pytest.mark.slow
def test_the_stored_files_are_compressed(run_dir):
    with h5py.File(run_dir / "control" / "controlled.h5", "r") as f:
        for name in ("positions", "velocities", "control/forces"):
            assert f[name].compression == "gzip" and f[name].shuffle, name
            assert f[name].chunks == (1, *f[name].shape[1:]), name
    frame = next((run_dir / "control" / "controlled").glob("*.vtu"))
    head = frame.read_bytes()[:2000]
    assert b"vtkZLibDataCompressor" in head and b'format="appended"' in head
    html = (run_dir / "report.html").read_text(encoding="utf-8")
    assert os.path.getsize(run_dir / "report.html") <= 3e6
    assert "data:image/webp;base64," in html and "data:image/png;base64," in html
