"""Helpers shared by the CLI sub-commands."""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

__all__ = ["write_output"]


def write_output(text: str, out: str | None) -> None:
    """Write ``text`` to stdout (``out`` is ``None`` or ``"-"``) or atomically to ``out``.

    The file is written to a temporary sibling and renamed into place, so an
    error never leaves a half-written output file.
    """
    if out is None or out == "-":
        sys.stdout.write(text)
        return
    path = Path(out)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent or Path("."))
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
