"""One real results folder per test session (segment → register → pilot, synthetic control)."""

from __future__ import annotations

import os

import pytest

from tests.unit.report._results import session_results

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def results(tmp_path_factory):
    """(results folder, facts about the synthetic controlled run)."""
    return session_results(tmp_path_factory)
