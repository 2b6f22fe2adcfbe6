"""Helpers the CLI tests share: run ``mbds`` in-process, read a JSONL trace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mbds_formal.cli import main


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    """``main(argv)`` in-process: (exit status, stdout, stderr); argparse's usage errors
    (``SystemExit``) give their status too."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = int(e.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def lines(path: Path) -> list[dict]:
    """The records of a JSONL file."""
    return [json.loads(x) for x in path.read_text().splitlines()]
