"""Shared fixtures: where the real data lives, and small models built in code."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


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
