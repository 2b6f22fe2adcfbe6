"""Helpers shared by the CLI sub-commands: output files and numeric flag types."""

from __future__ import annotations

import argparse
import re
import sys
import textwrap

from mbds_formal.fileio import atomic_write, umask_mode

__all__ = [
    "write_output",
    "atomic_write",
    "umask_mode",
    "positive_int",
    "nonnegative_int",
    "positive_float",
    "HelpFormatter",
    "plain_text",
    "document_defaults",
    "refuse_particle_flags",
]


def write_output(text: str, out: str | None) -> None:
    """Write ``text`` to stdout (``out`` is ``None`` or ``"-"``) or atomically to ``out``
    (see :func:`atomic_write`)."""
    if out is None or out == "-":
        sys.stdout.write(text)
        return
    atomic_write(text, out)


def refuse_particle_flags(args: argparse.Namespace, *, steps: bool = False) -> None:
    """Refuse the particle-world options on a gridworld command line (``steps``: also
    ``--steps``, where the command has no use for it there).

    Raises:
        ShieldError: the first such option given, and what to add.
    """
    from mbds_formal.errors import ShieldError

    for flag, given in (
        ("--no-brake", args.no_brake),
        ("--no-terminal", args.no_terminal),
        ("--steps", steps and args.steps is not None),
        ("--position-resolution", args.position_resolution is not None),
        ("--velocity-resolution", args.velocity_resolution is not None),
        ("--model", args.model is not None),
    ):
        if given:
            raise ShieldError(f"{flag} is for the particle worlds: add --env spread|adversary")


def _number(text: str, kind: type, low: float, strict: bool) -> int | float:
    try:
        v = kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if v != v or (v <= low if strict else v < low):  # NaN, or out of range
        raise argparse.ArgumentTypeError(f"{text} must be {'>' if strict else '>='} {low:g}")
    return v


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1."""
    return int(_number(text, int, 1, strict=False))


def nonnegative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return int(_number(text, int, 0, strict=False))


def positive_float(text: str) -> float:
    """An argparse type: a number > 0 (seconds, say)."""
    return float(_number(text, float, 0, strict=True))


# ---------------------------------------------------------------- help text

_ROLE = re.compile(r":[a-z]+:`~?\.?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")
_ITEM = re.compile(r"\s*(?:\d+\.|[-*])\s+")


def plain_text(text: str) -> str:
    """Docstring text as a terminal shows it: ``x`` and :func:`x` become x."""
    return _LITERAL.sub(r"\1", _ROLE.sub(r"\1", text))


class HelpFormatter(argparse.HelpFormatter):
    """``--help`` as command-line tools write it.

    Descriptions are docstrings without their reST markup, reflowed to the
    terminal paragraph by paragraph, numbered and bulleted items kept apart;
    every option shows its default (:func:`document_defaults` fills in options
    that have no help of their own).
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out: list[str] = []
        for para in re.split(r"\n\s*\n", plain_text(text).strip("\n")):
            lines = para.splitlines()
            if all(ln.startswith("    ") for ln in lines):  # a literal block: as written
                out.append("\n".join(indent + ln for ln in lines))
                continue
            items: list[list[str]] = []
            for ln in lines:
                if not items or _ITEM.match(ln):
                    items.append([ln.strip()])
                else:
                    items[-1].append(ln.strip())
            filled = []
            for item in items:
                text1 = " ".join(item)
                m = _ITEM.match(text1)
                hang = " " * (len(m.group()) if m else 0)
                filled.append(
                    textwrap.fill(
                        text1, width, initial_indent=indent, subsequent_indent=indent + hang
                    )
                )
            out.append("\n".join(filled))
        return "\n\n".join(out)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = plain_text(action.help or "")
        if "default" in text.lower() or not _shows_default(action):
            return text
        return f"{text} (default: %(default)s)"


def _shows_default(action: argparse.Action) -> bool:
    d = action.default
    if d is None or d is False or d is argparse.SUPPRESS or d == []:
        return False
    return bool(action.option_strings) or action.nargs in ("?", "*")


def document_defaults(parser: argparse.ArgumentParser) -> None:
    """Give every option with a default but no help a help line that shows the default,
    in ``parser`` and all its sub-command parsers."""
    todo = [parser]
    while todo:
        p = todo.pop()
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                todo.extend(a.choices.values())
            elif a.help is None and _shows_default(a):
                a.help = "default: %(default)s"
