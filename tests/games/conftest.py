"""Where the game tests find the GR(1) corpus (the ``backend`` fixture is the suite-wide
one in ``tests/conftest.py``)."""

from __future__ import annotations

import os
from pathlib import Path

CORPUS_DIR = Path(__file__).resolve().parents[2] / "solvers" / "corpus"
"""The GR(1) corpus kept in the repository (``solvers/corpus``, provenance in its README)."""


def corpus_dir() -> Path:
    """The in-repo corpus; the tests that use it never skip for want of it."""
    assert CORPUS_DIR.is_dir(), CORPUS_DIR
    return CORPUS_DIR


def shared_gr1_dir() -> Path:
    """``$MBDS_SHARED/data/gr1`` or ``../shared/data/gr1``: an optional reference copy that
    a test may cross-check the in-repo corpus against (absent in a user's clone)."""
    env = os.environ.get("MBDS_SHARED")
    base = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared"
    return base / "data" / "gr1"
