"""Helpers of the workflow tests: run snakemake, copy the workflow to a scratch folder.

Every run, dry runs and lint included, happens in a copy (Snakefile, workflow/, configs/
and the cluster test profile), so the checkout's own results/, logs/ and .snakemake/ are
neither read nor written: the tests pass the same before and after ``make demo``.
:func:`checkout_copy` keeps the repository's patients table as it is (relative paths,
sample_data/ linked beside it); :func:`copy_workflow` points a table of chosen patients
at the repository's sample_data/ by absolute path.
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


def snakemake(*args: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run this environment's snakemake in ``cwd`` (a copy, never the checkout) with its
    bin/ first on PATH (the rules call heartsteer)."""
    if Path(cwd).resolve() == REPO:
        raise AssertionError("workflow tests run snakemake in a copy (checkout_copy, copy_workflow), "
                             "never in the checkout, whose results/ and .snakemake/ are the user's")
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


def checkout_copy(dest: Path) -> Path:
    """The workflow as the checkout has it (its own patients table, sample_data/ linked
    beside it), in ``dest``, with none of the checkout's results/, logs/ or .snakemake/."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO / "Snakefile", dest / "Snakefile")
    shutil.copytree(REPO / "workflow", dest / "workflow")
    shutil.copytree(REPO / "configs", dest / "configs")
    shutil.copytree(REPO / "tests" / "workflow" / "cluster", dest / "tests" / "workflow" / "cluster")
    (dest / "sample_data").symlink_to(SAMPLE_DATA, target_is_directory=True)
    return dest


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> Path:
    """One :func:`checkout_copy` for a module's dry runs."""
    return checkout_copy(tmp_path_factory.mktemp("checkout"))


def copy_workflow(dest: Path, patients=("phantom01",), settings: dict | None = None) -> Path:
    """A runnable copy of the workflow in ``dest`` for ``patients`` of sample_data/.

    ``settings`` (a config mapping) is written to ``dest/test.yaml`` for ``--configfile``.
    """
    checkout_copy(dest)
    (dest / "sample_data").unlink()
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
    for line in lines:
        if line.startswith("Shell command:"):
            command = line[len("Shell command:"):].strip()
            if command and command != "None":
                commands.append(command)
    return commands
