"""Fixtures of the game tests: every suite runs against each BDD backend that imports."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mbds_formal.symbolic.backend import available_backends

BACKENDS = available_backends()


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


def shared_gr1_dir() -> Path:
    """``$MBDS_SHARED/data/gr1`` or ``../shared/data/gr1`` relative to the repository."""
    env = os.environ.get("MBDS_SHARED")
    base = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"
    return base / "data" / "gr1"
