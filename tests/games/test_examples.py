"""The example games in solvers/examples/ (used by the README) have the verdicts their names say."""

from __future__ import annotations

import pytest

from mbds_formal.cli import main
from tests.conftest import REPO

EXAMPLES = sorted((REPO / "solvers" / "examples").glob("*.*slugs*"))


def test_examples_exist():
    assert len(EXAMPLES) >= 2


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_verdict(path, capsys):
    unrealizable = "unrealizable" in path.stem
    assert main(["solve", str(path), "--counter-strategy"]) == (1 if unrealizable else 0)
    out = capsys.readouterr().out
    assert out.splitlines()[0] == ("unrealizable" if unrealizable else "realizable")
    if unrealizable:
        assert "repeat forever" in out or "no legal move" in out
