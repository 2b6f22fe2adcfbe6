"""HOA label expressions, read into BDDs: the one parser of guards for every reader.

The grammar is HOA v1's label syntax (``[0&!1 | 2]``), which the JSON automaton
format also uses for its guards::

    or  := and ('|' and)*
    and := not ('&' not)*
    not := '!' not | '(' or ')' | atom

Atoms (``t``, ``f``, an AP number, an HOA alias ``@name``) are the reader's
business: :func:`parse_label` asks its :class:`LabelTokens` for the current
punctuation and for one atom at a time. The parse runs on an explicit stack (one
frame per open parenthesis), so a label may nest as deeply as it likes.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

from mbds_formal.symbolic.backend import BDDManager, BDDNode

__all__ = ["LabelTokens", "parse_label", "conjoin", "disjoin"]


class LabelTokens(Protocol):
    """The token stream a label is read from (a reader's cursor)."""

    def punct(self) -> str | None:
        """The current token when it is one of ``! & | ( )``, else ``None`` (not consumed)."""
        ...

    def advance(self) -> None:
        """Consume the current token (a punctuation :meth:`punct` returned)."""
        ...

    def atom(self) -> BDDNode:
        """Consume one atom and return its BDD; raise the reader's error if there is none."""
        ...

    def unclosed(self) -> Exception:
        """The reader's error for a missing ``)`` (raised at the current token)."""
        ...


def conjoin(mgr: BDDManager, us: Iterable[BDDNode]) -> BDDNode:
    """The conjunction of ``us`` (``true`` when empty)."""
    u = mgr.true
    for w in us:
        u = u & w
    return u


def disjoin(mgr: BDDManager, us: Iterable[BDDNode]) -> BDDNode:
    """The disjunction of ``us`` (``false`` when empty)."""
    u = mgr.false
    for w in us:
        u = u | w
    return u


def parse_label(mgr: BDDManager, toks: LabelTokens) -> BDDNode:
    """Read one label expression from ``toks``; stops before the first token that cannot
    continue it (``]`` in HOA, the end of a JSON guard), which the caller checks.

    Raises:
        whatever ``toks.atom()`` and ``toks.unclosed()`` raise: the reader's own error type.
    """
    stack: list[tuple[list[BDDNode], list[BDDNode], int]] = []
    ors: list[BDDNode] = []
    ands: list[BDDNode] = []
    negs = 0
    while True:
        p = toks.punct()
        if p == "!":
            toks.advance()
            negs += 1
            continue
        if p == "(":
            toks.advance()
            stack.append((ors, ands, negs))
            ors, ands, negs = [], [], 0
            continue
        u = toks.atom()
        while True:
            ands.append(~u if negs % 2 else u)
            negs = 0
            p = toks.punct()
            if p in ("&", "|"):
                toks.advance()
                if p == "|":
                    ors.append(conjoin(mgr, ands))
                    ands = []
                break
            u = disjoin(mgr, [*ors, conjoin(mgr, ands)])
            if not stack:
                return u
            if p != ")":
                raise toks.unclosed()
            toks.advance()
            ors, ands, negs = stack.pop()
