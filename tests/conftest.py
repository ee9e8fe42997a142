"""Shared fixtures: where the real data lives, small models built in code, and the one
``heartsteer run`` of a sample patient that several tests only read."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PHANTOM01 = REPO / "sample_data" / "phantom01"

#: The stage config of :func:`phantom01_fast_run`: the coarser test heart (mesh resolution 0.5,
#: about 1700 nodes instead of 3355), as the workflow tests' FAST_SETTINGS, and the generic
#: pilot: the tests that share it (sizes, crash recovery, ParaView) are not about the pilot's fit,
#: which the run, workflow and rounding tests keep at its default.
FAST_RUN_SETTINGS = {"mesh": {"resolution": 0.5}, "register": {"tune_pilot": False}}


def shared_data() -> Path:
    """``$HEARTSTEER_DATA`` or ``../shared/data`` beside the repository."""
    return Path(os.environ.get("HEARTSTEER_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    path = shared_data()
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent (set HEARTSTEER_DATA)")
    return path


#: What ``make demo`` and a user's own runs leave in the checkout: no test reads or writes them.
USER_FOLDERS = ("results", "logs", ".snakemake")


def _user_state() -> dict[str, tuple[int, int]]:
    """(size, mtime in ns) of every file and folder under the checkout's USER_FOLDERS."""
    state: dict[str, tuple[int, int]] = {}
    for name in USER_FOLDERS:
        root = REPO / name
        if not root.exists():
            continue
        for path in (root, *root.rglob("*")):
            st = path.lstat()
            state[str(path.relative_to(REPO))] = (st.st_size, st.st_mtime_ns)
    return state


@pytest.fixture(scope="session", autouse=True)
def checkout_left_alone():
    """Fail the run if any test wrote to the checkout's results/, logs/ or .snakemake/."""
    before = _user_state()
    yield
    after = _user_state()
    changed = sorted(set(before.items()) ^ set(after.items()))
    if changed:
        names = sorted({name for name, _ in changed})
        pytest.fail(f"tests changed the checkout's own {', '.join(USER_FOLDERS)}: {names[:10]}", pytrace=False)


@pytest.fixture(scope="session")
def phantom01_fast_run(tmp_path_factory) -> Path:
    """The results folder of one ``heartsteer run`` of sample patient phantom01 (NIfTI, its own
    segmentation, with the report, no ``--truth``) under :data:`FAST_RUN_SETTINGS`, written once
    per session for every test that only reads it (the size budget, the crash-recovery
    reference, ``heartsteer report --paraview``). The session fails if any test changed a file
    in it."""
    import yaml

    from heartsteer.cli.main import main

    base = tmp_path_factory.mktemp("phantom01_fast_run")
    config = base / "config.yaml"
    config.write_text(yaml.safe_dump(FAST_RUN_SETTINGS, sort_keys=False, default_flow_style=False), encoding="utf-8")
    out = base / "phantom01"
    code = main(["run", "--patient", str(PHANTOM01 / "nifti"), "--format", "nifti", "--out", str(out),
                 "--patient-id", "phantom01", "--config", str(config), "--quiet"])
    assert code == 0
    before = _state(out)
    yield out
    if _state(out) != before:
        pytest.fail(f"a test changed the shared results folder {out}", pytrace=False)


def _state(root: Path) -> dict[str, tuple[int, int]]:
    """(size, mtime in ns) of every file and folder under ``root``."""
    return {str(p.relative_to(root)): (p.lstat().st_size, p.lstat().st_mtime_ns) for p in (root, *root.rglob("*"))}
