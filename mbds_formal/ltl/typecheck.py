"""Type checks of a spec's atoms against the domains of its variables.

A spec declares every variable with a finite domain (``bool``, ``lo..hi``, an enum
``{A, B}``). The parser builds comparisons and arithmetic terms and hands them here
(:class:`TypeChecker`) to be checked, and folded when both sides are constant:

- enums compare only with ``=``/``!=``, with values of their own domain, and with
  variables of the same enum domain; they have no arithmetic;
- an integer compared for (in)equality with a constant must be able to reach it
  (``x = 9`` with ``x : 0..7`` is refused);
- ``+``/``-`` terms get the interval their operands span.

The shared printing helpers for domains and terms in error messages are here too.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import (
    Arith,
    BoolDomain,
    Cmp,
    Const,
    Domain,
    EnumDomain,
    EnumLit,
    Formula,
    Int,
    IntRange,
    Pos,
    Term,
    Var,
)
from mbds_formal.ltl.lexer import Token
from mbds_formal.ltl.printer import term_to_string

__all__ = ["TypeChecker", "compare", "show_domain", "example_value", "show_term"]


class Fail(Protocol):
    """How the checker reports: the error for a message at a token or position (the
    parser's ``err``)."""

    def __call__(
        self, message: str, where: Token | Pos | None, hint: str | None = None
    ) -> SpecError: ...


def compare(op: str, x: int, y: int) -> bool:
    """``x op y`` for a comparison operator ``= != < <= > >=``."""
    return {
        "=": x == y, "!=": x != y, "<": x < y, "<=": x <= y, ">": x > y, ">=": x >= y,
    }[op]  # fmt: skip


def show_domain(d: Domain | None) -> str:
    """A domain as a spec writes it: ``0..7``, ``{A, B}``, ``bool``."""
    if isinstance(d, IntRange):
        return f"{d.lo}..{d.hi}"
    if isinstance(d, EnumDomain):
        return "{" + ", ".join(d.values) + "}"
    if isinstance(d, BoolDomain):
        return "bool"
    return "int"


def example_value(d: Domain | None) -> str:
    """A value of ``d``, for hints."""
    if isinstance(d, IntRange):
        return str(d.lo)
    if isinstance(d, EnumDomain) and d.values:
        return d.values[0]
    return "0"


def show_term(t: Term) -> str:
    """A term as printed: ``x + 1``."""
    return term_to_string(t)


class TypeChecker:
    """Checks atoms against the declared ``variables`` of a spec.

    Args:
        variables: the declared variables and their domains.
        fail: builds the error for a message at a token or position.
    """

    def __init__(self, variables: Mapping[str, Domain], fail: Fail) -> None:
        self.variables = variables
        self.fail = fail

    def domain(self, v: Var) -> Domain | None:
        """The declared domain of ``v`` (``None`` when it is not declared)."""
        return self.variables.get(v.name)

    def check_arith(self, a: Term, b: Term) -> None:
        """Refuse arithmetic on an enum operand."""
        for side in (a, b):
            if isinstance(side, EnumLit) or (
                isinstance(side, Var) and isinstance(self.domain(side), EnumDomain)
            ):
                raise self.fail(
                    f"arithmetic on enum '{side.name}': enums have no arithmetic", side.pos
                )

    def check_cmp(self, op: str, a: Term, b: Term, t: Token) -> Formula:
        """The comparison ``a op b`` (``t`` is the operator's token), checked, or folded to
        a constant when both sides are."""
        ta, tb = self.term_type(a), self.term_type(b)
        p = a.pos
        if ta[0] == "enum" or tb[0] == "enum":
            if ta[0] == "int" or tb[0] == "int":
                e, i = (a, b) if ta[0] == "enum" else (b, a)
                raise self.fail(
                    f"type mismatch: {show_term(e)} is an enum but {show_term(i)} is an integer",
                    i.pos,
                )
            if op not in ("=", "!="):
                raise self.fail(
                    f"enum values are unordered: '{t.text}' is not defined", t, hint="use = or !="
                )
            if isinstance(a, EnumLit) and isinstance(b, EnumLit):
                return Const((a.name == b.name) == (op == "="), pos=p)
            for x, y in ((a, b), (b, a)):
                if isinstance(x, Var) and isinstance(y, EnumLit):
                    dom = self.domain(x)
                    assert isinstance(dom, EnumDomain)
                    if y.name not in dom.values:
                        raise self.fail(
                            f"'{y.name}' is not a value of {x.name} : {show_domain(dom)}", y.pos
                        )
            if isinstance(a, Var) and isinstance(b, Var) and self.domain(a) != self.domain(b):
                raise self.fail(
                    f"type mismatch: {a.name} : {show_domain(self.domain(a))} and "
                    f"{b.name} : {show_domain(self.domain(b))} have different enum domains",
                    b.pos,
                )
            return Cmp(op, a, b, pos=p)  # type: ignore[arg-type]
        # both integer
        if isinstance(a, Int) and isinstance(b, Int):
            return Const(compare(op, a.value, b.value), pos=p)
        if op in ("=", "!="):
            for x, y in ((a, b), (b, a)):
                if isinstance(y, Int) and not isinstance(x, Int):
                    lo, hi = self.term_type(x)[1:]
                    if not lo <= y.value <= hi:
                        what = (
                            f"the domain of {x.name} ({lo}..{hi})"
                            if isinstance(x, Var)
                            else f"the range {lo}..{hi} of {show_term(x)}"
                        )
                        raise self.fail(f"value {y.value} is out of {what}", y.pos)
        return Cmp(op, a, b, pos=p)  # type: ignore[arg-type]

    def term_type(self, a: Term) -> tuple:
        """The type of a term: ``("int", lo, hi)``, or ``("enum", domain)`` (``None`` for
        an enum literal)."""
        if isinstance(a, Int):
            return ("int", a.value, a.value)
        if isinstance(a, EnumLit):
            return ("enum", None)
        if isinstance(a, Var):
            dom = self.domain(a)
            if isinstance(dom, IntRange):
                return ("int", dom.lo, dom.hi)
            if isinstance(dom, EnumDomain):
                return ("enum", dom)
            raise self.fail(f"'{a.name}' cannot be used as a term", a.pos)
        assert isinstance(a, Arith), a
        ta, tb = self.term_type(a.lhs), self.term_type(a.rhs)
        if a.op == "+":
            return ("int", ta[1] + tb[1], ta[2] + tb[2])
        return ("int", ta[1] - tb[2], ta[2] - tb[1])
