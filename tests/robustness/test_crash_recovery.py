"""A patient run killed mid-stage recovers with ``snakemake --rerun-incomplete`` and gives the
same numbers as an uninterrupted ``heartsteer run`` of the same settings (issue #7 §2, §3).
After the kill, as a user would: ``snakemake --unlock``, then ``snakemake --rerun-incomplete``.

The workflow is started on phantom01 (mesh resolution 0.5 to keep it short) and its whole
process group is killed with SIGKILL while the controlled run steps. No file at a final
path may look complete; the rerun must finish, and its pilot, targets, controlled run and
metrics must equal, bit for bit (timings aside), those of ``heartsteer run`` with a config
file that holds the workflow's own per-run settings: the session's shared run of phantom01
(``phantom01_fast_run`` in tests/conftest.py), which the size-budget test reads too.
"""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from tests.conftest import FAST_RUN_SETTINGS
from tests.workflow.conftest import BIN, copy_workflow, output, snakemake

#: The settings of the session's shared `heartsteer run` of phantom01, the uninterrupted reference.
SETTINGS = {"settings": FAST_RUN_SETTINGS}


def _datasets(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def _same_metrics(a: Path, b: Path) -> None:
    ma, mb = (json.loads(p.read_text()) for p in (a, b))
    for m in (ma, mb):
        m.pop("timing_s")
    assert ma == mb


@pytest.fixture(scope="module")
def crashed_and_recovered(tmp_path_factory):
    wf = copy_workflow(tmp_path_factory.mktemp("crash") / "wf", settings=SETTINGS)
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.setdefault("NUMBA_CACHE_DIR", str(Path(__file__).resolve().parents[2] / ".numba_cache"))
    proc = subprocess.Popen([str(BIN / "snakemake"), "--cores", "1", "--configfile", "test.yaml"], cwd=wf,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    log = wf / "logs" / "control" / "phantom01.log"
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and proc.poll() is None:
        if log.is_file() and log.stat().st_size > 0:   # the controlled run is stepping
            # its first progress line comes a few steps in; the whole beat takes about 3 s
            # at this resolution on an idle 2-core machine, so the kill comes well within it
            time.sleep(0.5)
            break
        time.sleep(0.1)
    assert proc.poll() is None, "the workflow ended before the control stage could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert "100%" not in log.read_text(), "the control stage ended before the kill: the test tests nothing"
    controlled = wf / "results" / "phantom01" / "control" / "controlled.h5"
    killed_state = controlled.exists()
    # A killed snakemake leaves its lock: a user unlocks, then reruns what was incomplete.
    unlock = snakemake("--unlock", "--configfile", "test.yaml", cwd=wf)
    assert unlock.returncode == 0, output(unlock)
    rerun = snakemake("--cores", "2", "--configfile", "test.yaml", "--rerun-incomplete", cwd=wf, timeout=900)
    return wf, killed_state, rerun


def test_kill_leaves_no_complete_looking_file_and_rerun_finishes(crashed_and_recovered):
    wf, killed_state, rerun = crashed_and_recovered
    assert not killed_state          # the control stage writes to a temporary name until complete
    assert rerun.returncode == 0, output(rerun)[-3000:]
    assert (wf / "results" / "phantom01" / "report.html").is_file()
    again = snakemake("--cores", "1", "--configfile", "test.yaml", "-n", cwd=wf)
    assert "Nothing to be done" in output(again)


def test_rerun_after_a_crash_equals_an_uninterrupted_run(crashed_and_recovered, phantom01_fast_run):
    wf, _, rerun = crashed_and_recovered
    assert rerun.returncode == 0
    R = wf / "results" / "phantom01"
    # The uninterrupted run is the session's `heartsteer run` of phantom01 (tests/conftest.py),
    # whose config file holds exactly the settings of the workflow's own per-run config file.
    ref = phantom01_fast_run
    assert yaml.safe_load((R / "config.yaml").read_text()) == FAST_RUN_SETTINGS
    for rel in ("simulate/pilot.h5", "register/targets.h5", "control/controlled.h5"):
        a, b = _datasets(R / rel), _datasets(ref / rel)
        assert a.keys() == b.keys(), rel
        for name in a:
            assert np.array_equal(a[name], b[name]), (rel, name)
    _same_metrics(R / "metrics.json", ref / "metrics.json")
