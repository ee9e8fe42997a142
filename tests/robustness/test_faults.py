"""Writers that die: nothing at the final path may look complete, and readers refuse what is left.

* ``heartsteer simulate`` in a subprocess, SIGKILLed while h5py writes ``/positions``;
* writers made to raise halfway in-process (HDF5 trajectory, segment's output folder);
* the HDF5 reader refuses a file without the ``complete`` marker (exit 2 on the CLI).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import pytest

from heartsteer.errors import InputError
from heartsteer.io import hdf5

from .conftest import REPO, assert_refused, leftovers, run_cli, snapshot

#: Runs ``heartsteer simulate`` with h5py's dataset creation slowed down at ``/positions``:
#: the marker file says the writer is inside the HDF5 file, then it sleeps until killed.
_SLOW_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    import h5py

    marker = Path(sys.argv[1])
    create = h5py.Group.create_dataset

    def slow(self, name, *args, **kwargs):
        ds = create(self, name, *args, **kwargs)
        if name == "positions":
            self.file.flush()
            marker.write_text("writing")
            time.sleep(60)
        return ds

    h5py.Group.create_dataset = slow
    from heartsteer.cli.main import main
    sys.exit(main(sys.argv[2:]))
""")


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))
    env.setdefault("MPLBACKEND", "Agg")
    return env


def test_sigkill_during_the_hdf5_write_leaves_nothing_that_looks_complete(tmp_path, capsys, tiny_shell_config):
    out = tmp_path / "run.h5"
    marker = tmp_path / "marker"
    script = tmp_path / "slow_writer.py"
    script.write_text(_SLOW_WRITER)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(marker), "simulate", "--scene", "thin_shell", "--config",
         str(tiny_shell_config), "--duration", "0.05", "--quiet", "--out", str(out)],
        env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90
        while not marker.exists():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the writer never reached /positions"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()                     # the final name is only ever a complete file
    parts = leftovers(out)
    assert len(parts) == 1 and parts[0].name.endswith(".part")  # the killed writer's temporary file
    with pytest.raises(InputError, match="incomplete|not a readable HDF5"):
        hdf5.read(parts[0])
    # ... and a user who points a stage at it gets exit 2, not a half-read trajectory
    edits = tmp_path / "e.yaml"
    edits.write_text("edits:\n  - {node: 3, time: 0.01, offset: [0, 0, 1]}\n")
    result = run_cli(capsys, "control", "--pilot", parts[0], "--edits", edits, "--quiet", "--out",
                     tmp_path / "c.h5")
    assert_refused(result, parts[0].name, tmp_path / "c.h5")


class _Boom(RuntimeError):
    pass


def test_a_trajectory_writer_failing_halfway_leaves_the_old_file(tmp_path, capsys, monkeypatch,
                                                                 tiny_shell_config):
    out = tmp_path / "run.h5"
    def argv(duration):
        return ["simulate", "--scene", "thin_shell", "--config", tiny_shell_config, "--duration", duration,
                "--quiet", "--out", out]

    assert run_cli(capsys, *argv("0.02"))[0] == 0
    before = snapshot(out)
    create = h5py.Group.create_dataset

    def failing(self, name, *args, **kwargs):
        if name == "velocities":
            raise _Boom("disk full")
        return create(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    code, _, err = run_cli(capsys, *argv("0.03"))
    assert code == 1 and "disk full" in err     # an internal error, with its traceback for the report
    assert snapshot(out) == before and leftovers(out) == []
    monkeypatch.undo()
    assert hdf5.read(out).time[-1] == pytest.approx(0.02)


def test_segment_failing_halfway_leaves_no_output_folder(phantom_patient, segmented, copy_of, tmp_path, capsys,
                                                         monkeypatch):
    from heartsteer.io import gpfile

    write = gpfile.write_slice_info
    calls = []

    def failing(path, slices):
        calls.append(path)
        write(path, slices)          # the GP files and SliceInfoFile are already in the temporary folder
        raise _Boom("killed while writing labels")

    monkeypatch.setattr(gpfile, "write_slice_info", failing)
    fresh = tmp_path / "fresh"
    args = ["segment", "--input", phantom_patient / "png", "--format", "png", "--patient-id", "rb01",
            "--quiet", "--no-overlays", "--out"]
    code, _, err = run_cli(capsys, *args, fresh)
    assert code == 1 and "killed while writing labels" in err and calls
    assert not fresh.exists() and leftovers(fresh) == []
    old = copy_of(segmented, "old")
    before = snapshot(old)
    code, _, err = run_cli(capsys, *args, old)
    assert code == 1
    assert snapshot(old) == before and leftovers(old) == []


def test_the_completion_marker_is_what_the_reader_checks(shell_pilot, copy_of, tmp_path, capsys):
    p = copy_of(shell_pilot, "pilot.h5")
    assert hdf5.read(p).positions.shape[0] == 21
    with h5py.File(p, "a") as f:
        del f.attrs["complete"]
    with pytest.raises(InputError, match="incomplete trajectory file"):
        hdf5.read(p)
    with pytest.raises(InputError, match="incomplete"):
        hdf5.open_complete(p)
    out = tmp_path / "vtk"
    assert_refused(run_cli(capsys, "export", p, "--out", out), ["pilot.h5", "incomplete"], out)
    with h5py.File(p, "a") as f:
        f.attrs["complete"] = True
    assert hdf5.read(p).positions.shape[0] == 21
