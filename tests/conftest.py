"""Shared pytest fixtures: the BDD backends every symbolic suite runs against, and where
the optional reference data in ``../shared/data`` lives (a cross-check only: the tests a
user's clone runs never need it)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mbds_formal.symbolic.backend import available_backends

BACKENDS = available_backends()
"""The BDD backends that import here, preferred first (``dd.cudd``, ``dd.autoref``)."""


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    """Each BDD backend in turn: a test that takes ``backend`` runs once per backend."""
    return str(request.param)


REPO = Path(__file__).resolve().parent.parent


def shared_data() -> Path:
    """``$MBDS_SHARED/data`` or ``../shared/data`` beside the checkout."""
    base = Path(os.environ.get("MBDS_SHARED", REPO.parent / "shared"))
    return base / "data"
