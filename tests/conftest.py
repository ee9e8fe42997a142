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
