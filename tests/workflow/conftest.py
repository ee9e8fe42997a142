"""Helpers of the workflow tests: run snakemake, copy the workflow to a scratch folder.

The runs happen in a copy (Snakefile, workflow/, configs/ and the cluster test profile)
whose patients table points at the repository's sample_data/ by absolute path, so the
repository's own results/ and logs/ are never touched.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SAMPLE_DATA = REPO / "sample_data"
BIN = Path(sys.executable).parent

#: (patient id, image folder under sample_data/, format) of the sample patients.
SAMPLE_PATIENTS = {
    "phantom01": ("phantom01/nifti", "nifti"),
    "phantom02": ("phantom02/dicom", "dicom"),
}

#: Stage settings that keep a test run short: a coarser generic heart (about half the
#: default 3372 nodes) makes registration, pilot and control cheaper; the stages and their
#: file contracts are the same as at full resolution.
FAST_SETTINGS = {"settings": {"mesh": {"resolution": 0.5}}}


def snakemake(*args: str, cwd: Path = REPO, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run this environment's snakemake with its bin/ first on PATH (the rules call heartsteer)."""
    exe = BIN / "snakemake"
    if not exe.exists():
        pytest.fail(f"snakemake is not installed beside {sys.executable}")
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    env.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("NUMBA_CACHE_DIR", str(REPO / ".numba_cache"))
    env.pop("SNAKEMAKE_PROFILE", None)
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=timeout)


def output(result: subprocess.CompletedProcess) -> str:
    return result.stdout + result.stderr


def copy_workflow(dest: Path, patients=("phantom01",), settings: dict | None = None) -> Path:
    """A runnable copy of the workflow in ``dest`` for ``patients`` of sample_data/.

    ``settings`` (a config mapping) is written to ``dest/test.yaml`` for ``--configfile``.
    """
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO / "Snakefile", dest / "Snakefile")
    shutil.copytree(REPO / "workflow", dest / "workflow")
    shutil.copytree(REPO / "configs", dest / "configs")
    shutil.copytree(REPO / "tests" / "workflow" / "cluster", dest / "tests" / "workflow" / "cluster")
    rows = ["patient\tpath\tformat"]
    for patient in patients:
        folder, fmt = SAMPLE_PATIENTS[patient]
        rows.append(f"{patient}\t{SAMPLE_DATA / folder}\t{fmt}")
    (dest / "configs" / "patients.tsv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    if settings is not None:
        (dest / "test.yaml").write_text(yaml.safe_dump(settings), encoding="utf-8")
    return dest


def job_counts(text: str) -> dict[str, int]:
    """The 'Job stats' table of a snakemake run or dry run, as {rule: count}."""
    counts: dict[str, int] = {}
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip().startswith("job") and "count" in line:
            for row in lines[i + 2:]:
                parts = row.split()
                if len(parts) != 2 or not parts[1].isdigit():
                    break
                counts[parts[0]] = int(parts[1])
            break
    return counts


def shell_commands(text: str) -> list[str]:
    """The shell commands a ``-p`` (dry) run printed, one string each."""
    commands, lines = [], text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("Shell command:"):
            command = line[len("Shell command:"):].strip()
            if command and command != "None":
                commands.append(command)
    return commands
