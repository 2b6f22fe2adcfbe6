"""Shared pytest fixtures: where the reference data in ``../shared/data`` lives."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def shared_data() -> Path:
    """``$MBDS_SHARED/data`` or ``../shared/data`` beside the checkout."""
    base = Path(os.environ.get("MBDS_SHARED", REPO.parent / "shared"))
    return base / "data"


@pytest.fixture(scope="session")
def shared_data_dir() -> Path:
    d = shared_data()
    if not d.is_dir():
        pytest.skip(f"reference data not found at {d} (set MBDS_SHARED)")
    return d
