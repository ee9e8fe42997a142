"""Fixtures of the registration tests (the inputs themselves are in :mod:`._phantoms`)."""

from __future__ import annotations

import pytest

from ._phantoms import PHANTOMS


@pytest.fixture(params=PHANTOMS)
def phantom_name(request) -> str:
    return request.param
