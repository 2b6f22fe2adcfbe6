"""Reading users' text files and writing output files, with errors that name their path.

- :func:`read_text`: a binary file, or text in another encoding, fails with one
  line that points at the first byte that is not UTF-8 (``file:line:col: ...``),
  not with Python's ``UnicodeDecodeError``.
- :func:`read_json`: the same for JSON documents; a syntax error (a truncated file)
  is a :class:`~mbds_formal.errors.FormatError` at its line and column, an
  unreadable file one that says why.
- :func:`atomic_write`: the data go to a temporary sibling renamed into place, so
  a failure never leaves a half-written file; the file gets the mode the user's
  umask gives new files, and an error names the user's path, not the temporary;
  :func:`atomic_open` is the same as a ``with`` block, for output that is streamed.
  The one atomic-write helper of the library.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mbds_formal.errors import FormatError, MbdsError

__all__ = ["read_text", "read_json", "atomic_write", "atomic_open", "umask_mode"]


def read_text(
    path: str | Path, what: str = "the file", error: type[MbdsError] = FormatError
) -> str:
    """The UTF-8 text of ``path``.

    Args:
        path: the file.
        what: what the file should be, for the message ("a game file").
        error: the error class to raise (:class:`FormatError` by default).

    Raises:
        MbdsError: (of class ``error``) the file is not UTF-8 text, with the
            line and column of the first undecodable byte.
        OSError: the file cannot be read.
    """
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        start = data.rfind(b"\n", 0, e.start) + 1
        line = data.count(b"\n", 0, e.start) + 1
        column = len(data[start : e.start].decode("utf-8")) + 1
        raise error(
            f"{what} must be UTF-8 text, but byte 0x{data[e.start]:02x} is not "
            "(is it a binary file?)",
            file=str(path),
            line=line,
            column=column,
        ) from None


def read_json(path: str | Path, what: str = "the file") -> Any:
    """The JSON document in ``path`` (read with :func:`read_text`).

    Raises:
        FormatError: the file cannot be read ("cannot read {what}: why"), is not UTF-8,
            or is not valid JSON (at the error's line and column: a truncated file?).
    """
    file = str(path)
    try:
        text = read_text(path, what)
    except OSError as e:
        raise FormatError(f"cannot read {what}: {e.strerror or e}", file=file) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(
            f"not valid JSON ({e.msg}; a truncated file?)", file=file, line=e.lineno, column=e.colno
        ) from None


def umask_mode() -> int:
    """The mode a new file gets under the process's umask (``0o644`` under the usual 022)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_open(out: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """A file to write ``out`` through, atomically: ``with atomic_open(p) as fh: ...``.

    The data go to a temporary sibling that is renamed into place when the block
    ends without an error, so an error (or Ctrl-C) never leaves a half-written
    file. The temporary file is created with mode 0600; it gets the mode the
    user's umask gives new files before the rename. An error names ``out``, never
    the temporary file. ``mode`` is ``"w"`` (UTF-8 text) or ``"wb"``.

    Raises:
        OSError: with ``filename`` set to ``out`` (the folder does not exist, ...).
    """
    path = Path(out)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=folder)
    except OSError as e:
        why = "the folder does not exist" if not folder.is_dir() else (e.strerror or str(e))
        raise OSError(e.errno, f"cannot write here: {why}", str(out)) from None
    try:
        if hasattr(os, "fchmod"):  # POSIX
            os.fchmod(fd, umask_mode())
        encoding = None if "b" in mode else "utf-8"
        with os.fdopen(fd, mode, encoding=encoding) as fh:
            yield fh
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise OSError(e.errno, e.strerror or str(e), str(out)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write(data: str | bytes, out: str | Path) -> None:
    """Write ``data`` to ``out`` atomically (:func:`atomic_open`), with the mode of a newly
    created file.

    Raises:
        OSError: with ``filename`` set to ``out`` (the folder does not exist, ...).
    """
    with atomic_open(out, "wb" if isinstance(data, bytes) else "w") as fh:
        fh.write(data)
