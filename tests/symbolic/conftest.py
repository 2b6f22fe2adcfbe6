"""Fixtures of the game tests: every suite runs against each BDD backend that imports."""

from __future__ import annotations

import pytest

from mbds_formal.symbolic.backend import available_backends

BACKENDS = available_backends()


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param
