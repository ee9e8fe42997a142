"""Shared inputs and checks of the robustness battery (issue #7).

Every bad input goes through the real command line, ``heartsteer.cli.main.main``,
in-process. A clean refusal is: exit status 2, exactly one line on stderr that
names the bad thing, no traceback, and nothing left at (or beside) the
``--out`` path, or the ``--out`` path exactly as it was before.

The inputs are small and built once per session: a 4-slice, 4-frame phantom
patient (``heartsteer phantom``), its segmentation, a 0.2 s pilot of the default
thin shell and a 0.3 s pilot of a 5 x 5 shell.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from heartsteer.cli.main import main

REPO = Path(__file__).resolve().parents[2]

#: A generic heart small enough for tests: about 300 nodes, two wall layers.
SMALL_HEART = "mesh: {resolution: 0.2, layers: 2}\n"


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of ``heartsteer ARGV`` run in this process."""
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def snapshot(path: Path) -> dict[str, str] | None:
    """Relative path -> sha256 of every file under ``path`` (None when it does not exist)."""
    path = Path(path)
    if not path.exists():
        return None
    if path.is_file():
        return {"": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list[Path]:
    """Temporary files or folders a writer of ``out`` left beside it."""
    out = Path(out)
    if not out.parent.exists():
        return []
    return sorted(p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def assert_refused(result: tuple[int, str, str], needles, out: Path, before: dict | None = None) -> str:
    """Exit 2, one stderr line naming every ``needles`` item, no traceback, no partial output.

    ``before`` is :func:`snapshot` of ``out`` taken before the run (None: it must not exist).
    Returns the stderr line.
    """
    code, stdout, err = result
    assert code == 2, f"exit {code}; stderr:\n{err}"
    assert "Traceback" not in err and "Traceback" not in stdout, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{err}"
    line = lines[0]
    assert line.startswith("heartsteer ") and ": error: " in line, line
    for needle in [needles] if isinstance(needles, str) else needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    if os.environ.get("HEARTSTEER_SHOW_REFUSALS"):
        print("\nREFUSAL:", line)
    assert snapshot(out) == before, f"{out} was changed by a refused run"
    assert leftovers(out) == [], f"temporary output left beside {out}: {leftovers(out)}"
    return line


@pytest.fixture(scope="session")
def phantom_patient(tmp_path_factory) -> Path:
    """``heartsteer phantom`` output: DIR/rb01/{nifti,dicom,png,truth} (4 slices x 4 frames)."""
    out = tmp_path_factory.mktemp("phantom")
    assert main(["phantom", "--out", str(out), "--id", "rb01", "--slices", "4", "--frames", "4",
                 "--format", "all", "--seed", "3"]) == 0
    return out / "rb01"


@pytest.fixture(scope="session")
def segmented(phantom_patient, tmp_path_factory) -> Path:
    """``heartsteer segment`` of the phantom's DICOM: the folder with guidepoints/."""
    out = tmp_path_factory.mktemp("segmented") / "seg"
    assert main(["segment", "--input", str(phantom_patient / "dicom"), "--format", "dicom", "--out", str(out),
                 "--patient-id", "rb01", "--quiet", "--no-overlays"]) == 0
    return out


@pytest.fixture
def copy_of(tmp_path):
    """``copy_of(src)``: a private copy of a folder or file under tmp_path."""

    def make(src: Path, name: str | None = None) -> Path:
        dst = tmp_path / (name or Path(src).name)
        if Path(src).is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy2(src, dst)
        return dst

    return make


@pytest.fixture(scope="session")
def shell_pilot(tmp_path_factory) -> Path:
    """0.2 s pilot of the default 20 x 20 thin shell (nodes 0 ... 399), samples every 10 ms."""
    out = tmp_path_factory.mktemp("pilot") / "pilot.h5"
    assert main(["simulate", "--scene", "thin_shell", "--duration", "0.2", "--dt", "0.001",
                 "--output-dt", "0.01", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def tiny_shell_config(tmp_path_factory) -> Path:
    """A 5 x 5 thin shell config (25 nodes): fast enough for property tests and subprocesses."""
    path = tmp_path_factory.mktemp("cfg") / "tiny_shell.yaml"
    path.write_text("mesh: {nx: 5, ny: 5, spacing: 10.0}\nsimulation: {dt: 0.002, output_dt: 0.01}\n")
    return path


@pytest.fixture(scope="session")
def small_heart_config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "small_heart.yaml"
    path.write_text(SMALL_HEART)
    return path
