"""Typed errors raised by every stage of mbds-formal.

Every public function either returns a correct result or raises one of these.
The CLI prints ``str(error)`` as one line on stderr and exits with status 2.
Errors that point into a user's file carry ``file``, ``line`` and ``column``
(1-based) and render as ``file:line:col: message``; :meth:`MbdsError.caret`
gives the offending source line with a caret under the column, for tools that
want a second line.
"""

from __future__ import annotations

__all__ = [
    "MbdsError",
    "SpecError",
    "NotSafetyError",
    "FormatError",
    "BackendError",
    "GameError",
    "ShieldError",
    "ExperimentError",
    "AutomatonError",
    "NotAFormulaError",
    "ModelError",
]


class MbdsError(Exception):
    """Base class of all errors raised by mbds-formal.

    Args:
        message: what is wrong, and when it helps, what to do about it.
        file: the file the error points into (``"<formula>"`` for a ``-f`` string).
        line: 1-based line number, or ``None``.
        column: 1-based column number, or ``None``.
        source: the text of the offending line, used by :meth:`caret`.
        hint: an optional suggestion appended to the message.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        column: int | None = None,
        source: str | None = None,
        hint: str | None = None,
    ) -> None:
        self.message = message
        self.file = file
        self.line = line
        self.column = column
        self.source = source
        self.hint = hint
        super().__init__(self.__str__())

    def location(self) -> str:
        """``file:line:col`` (as much of it as is known), or ``""``."""
        parts = []
        if self.file is not None:
            parts.append(self.file)
        if self.line is not None:
            parts.append(str(self.line))
            if self.column is not None:
                parts.append(str(self.column))
        return ":".join(parts)

    def __str__(self) -> str:
        loc = self.location()
        text = f"{loc}: {self.message}" if loc else self.message
        if self.hint:
            text = f"{text} (hint: {self.hint})"
        return text

    def caret(self) -> str:
        """The offending source line and a caret under the column (or ``""``)."""
        if self.source is None or self.column is None:
            return ""
        line = self.source.splitlines()[0] if self.source else ""
        return f"{line}\n{' ' * (self.column - 1)}^"


class SpecError(MbdsError):
    """A spec file or formula is malformed: syntax, unknown names, types, domains."""


class NotSafetyError(SpecError):
    """A safety automaton was asked for a formula that is not (syntactic) safety.

    Attributes:
        subformula: the printed offending sub-formula.
    """

    def __init__(self, message: str, *, subformula: str, **kw: object) -> None:
        self.subformula = subformula
        super().__init__(message, **kw)  # type: ignore[arg-type]


class FormatError(MbdsError):
    """A data file (HOA, JSON, slugsin, shield file, map) is malformed or of the wrong version."""


class BackendError(MbdsError):
    """A requested backend (``dd.cudd``, Spot, MONA, omega, slugs) is not available."""


class GameError(MbdsError):
    """A game is ill-formed (unknown variables, primed variables where not allowed, ...)."""


class ShieldError(MbdsError):
    """A shield cannot be built or used (no safe action, mismatched abstraction, ...)."""


class ExperimentError(MbdsError):
    """An experiment or environment is misconfigured (unknown method, bad placements, ...)."""


class AutomatonError(MbdsError, ValueError):
    """An automaton was handed letters it cannot read: a letter with an unknown atom, a
    missing value, the wrong number of values, or outside its care set; or a care set over
    variables that are not its atoms. (Also a ``ValueError``, which is what these were
    before they were typed.)"""


class NotAFormulaError(SpecError, TypeError):
    """An object handed where a formula, a term or an atom is expected is none of these
    (e.g. to the printer). (Also a ``TypeError``, which is what these were before.)"""


class ModelError(MbdsError):
    """A learned world model, its training data or its calibration is unusable: a
    malformed or mismatched ``.npz`` data set or model file, a model trained for another
    environment, a coverage level outside (0, 1), too few calibration points, or torch
    missing (the ``learn`` extra)."""
