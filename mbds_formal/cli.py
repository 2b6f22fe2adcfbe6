"""The ``mbds`` command line.

Each sub-command lives in :mod:`mbds_formal.commands` as a module with
``add_parser(subparsers)`` and ``run(args) -> int``. Errors from
:mod:`mbds_formal.errors` become one line on stderr and exit status 2; no
traceback reaches the user. Output files are written atomically (see
:func:`mbds_formal.commands.common.write_output`), so a failure never leaves a
half-written file.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from mbds_formal import __version__
from mbds_formal.commands.common import HelpFormatter, document_defaults
from mbds_formal.errors import MbdsError

__all__ = ["main", "COMMANDS"]

COMMANDS = (
    "demo",
    "compile",
    "solve",
    "synth",
    "inspect",
    "check",
    "simulate",
    "experiment",
    "report",
    "bench",
    "model",
)
"""Sub-command modules under :mod:`mbds_formal.commands`, in help order."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kw: Any) -> None:
        # every command's help alike: no reST markup, defaults shown (a command's own
        # formatter_class is replaced; HelpFormatter keeps numbered lists and literal blocks)
        kw["formatter_class"] = HelpFormatter
        super().__init__(*args, **kw)

    def error(self, message: str) -> NoReturn:  # one line, exit 2, like every other error
        self.exit(2, f"mbds: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mbds", description="mbds-formal: specs, games and shields for safe MARL")
    parser.add_argument("--version", action="version", version=f"mbds-formal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"mbds_formal.commands.{name}")
        except ImportError as e:
            # Never drop a command silently: it stays listed, and running it says why it
            # cannot load (a missing optional dependency, a broken install), in one line.
            p = sub.add_parser(name, help=f"(unavailable: {e})", add_help=False)
            p.add_argument("rest", nargs=argparse.REMAINDER)
            p.set_defaults(_run=_unavailable(name, e))
            continue
        p = mod.add_parser(sub)
        p.set_defaults(_run=mod.run)
    document_defaults(parser)
    return parser


def _unavailable(name: str, error: ImportError) -> Callable[[argparse.Namespace], int]:
    """The runner of a command whose module failed to import: one line, exit 2."""
    missing = f" (the module {error.name} is missing)" if error.name else ""

    def run(args: argparse.Namespace) -> int:
        raise MbdsError(
            f"the command '{name}' cannot load: {error}{missing}; "
            "reinstall mbds-formal (pip install -e .) or install the missing package"
        )

    return run


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args))
    except MbdsError as e:
        print(f"mbds: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mbds: interrupted", file=sys.stderr)
        return 130
    except RecursionError:  # a traversal that should not recurse still does: one line anyway
        print(
            "mbds: error: the input is nested too deeply for Python's recursion limit "
            "(please report this input)",
            file=sys.stderr,
        )
        return 2
    except OSError as e:
        name = getattr(e, "filename", None)
        where = f"{name}: " if name else ""
        print(f"mbds: {where}{e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
