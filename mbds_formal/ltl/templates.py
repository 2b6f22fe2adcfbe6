"""Scopes, definitions and ``forall``/``exists`` templates of spec formulas.

A :class:`Scope` says what names mean while parsing (parameters, index variables,
definitions, declared variables, enum values). :class:`Templates` expands the
template forms of a spec's formulas on behalf of the parser:

- calls of definitions ``define name(params) := body``, with lexical scoping (the
  body sees the globals and its own arguments only) and a refusal of recursion;
- quantifiers ``forall i, j in lo..hi, i < j: body`` (a conjunction over the
  bindings that satisfy the conditions) and ``exists`` (a disjunction), over
  integer ranges, list parameters and ``[a, b, c]`` lists, with the number of
  instances bounded by :data:`mbds_formal.limits.MAX_INSTANCES`.

The parser itself is :mod:`mbds_formal.ltl.parser`; this module sees it only
through :class:`ParserCore`, so the two do not import each other.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

from mbds_formal import limits
from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import BinOp, Const, Domain, EnumDomain, Formula, Pos
from mbds_formal.ltl.lexer import Token, _Source

__all__ = ["Scope", "Define", "Templates", "ParserCore"]


@dataclass
class Define:
    """A named definition of a spec file: ``define name(params) := body``."""

    name: str
    params: tuple[str, ...]
    tokens: list[Token]
    pos: Pos
    value: object = None  # parsed body of a parameterless definition


@dataclass
class Scope:
    """What names mean while parsing. ``variables is None`` means a bare formula.

    In a bare formula every identifier is an atomic proposition (formula
    position) or a variable (term position). In a spec, names resolve to
    parameters and index variables (integers), definitions, declared
    variables (boolean ones become :class:`AP`), and enum values.
    """

    ints: dict[str, int] = field(default_factory=dict)
    lists: dict[str, tuple[int, ...]] = field(default_factory=dict)
    variables: dict[str, Domain] | None = None
    arrays: dict[str, int] = field(default_factory=dict)
    enum_values: dict[str, EnumDomain] = field(default_factory=dict)
    defines: dict[str, Define] = field(default_factory=dict)
    subst: dict[str, object] = field(default_factory=dict)
    locals: dict[str, int] = field(default_factory=dict)
    expanding: tuple[str, ...] = ()

    @property
    def is_spec(self) -> bool:
        return self.variables is not None

    def child(self, **kw: object) -> Scope:
        s = Scope(
            ints=dict(self.ints),
            lists=self.lists,
            variables=self.variables,
            arrays=self.arrays,
            enum_values=self.enum_values,
            defines=self.defines,
            subst=dict(self.subst),
            locals=dict(self.locals),
            expanding=self.expanding,
        )
        for k, v in kw.items():
            setattr(s, k, v)
        return s

    def known_names(self) -> list[str]:
        names = (
            list(self.ints)
            + list(self.locals)
            + list(self.lists)
            + list(self.defines)
            + list(self.arrays)
        )
        names += list(self.variables or ()) + list(self.enum_values)
        return names


class ParserCore(Protocol):
    """The part of :class:`~mbds_formal.ltl.parser.FormulaParser` the templates use."""

    toks: list[Token]
    i: int
    scope: Scope
    src: _Source

    def fork(self, scope: Scope, tokens: list[Token] | None = None) -> ParserCore:
        """A parser over ``tokens`` (default: the same tokens) under ``scope``."""
        ...

    def peek(self, k: int = 0) -> Token: ...
    def next(self) -> Token: ...
    def at(self, *ops: str) -> bool: ...
    def pos(self, t: Token) -> Pos: ...
    def err(
        self, message: str, where: Token | Pos | None, hint: str | None = None
    ) -> SpecError: ...
    def expect(self, op: str, context: str) -> Token: ...
    def expect_ident(self, context: str) -> Token: ...
    def expect_end(self) -> None: ...
    def unexpected_after_operand(self, t: Token) -> SpecError: ...
    def expr(self, min_bp: int) -> object: ...
    def as_formula(self, v: object) -> Formula: ...
    def constant(self, what: str) -> int:
        """An integer constant expression (a term, folded), e.g. a range bound."""
        ...

    def literal_value(self, v: object) -> int | None:
        """The value of an integer literal or constant, else ``None``."""
        ...


class Templates:
    """Definition calls and quantifiers, parsed and expanded for the parser ``p``."""

    def __init__(self, p: ParserCore) -> None:
        self.p = p

    def call(self, t: Token) -> object:
        d = self.p.scope.defines[t.value]  # type: ignore[index]
        lp = self.p.next()
        args: list[object] = []
        if not self.p.at(")"):
            while True:
                args.append(self.p.expr(0))
                if self.p.at(","):
                    self.p.next()
                    continue
                break
        c = self.p.peek()
        if not (c.kind == "op" and c.value == ")"):
            if c.kind == "eof":
                raise self.p.err(
                    f"unbalanced parenthesis: '(' opened at {lp.line}:{lp.col} is never closed", lp
                )
            raise self.p.err(f"expected ',' or ')' in the call of {d.name}, found {c.show()}", c)
        self.p.next()
        if len(args) != len(d.params):
            raise self.p.err(
                f"{d.name} takes {len(d.params)} argument(s), given {len(args)}",
                t,
                hint=f"defined at {d.pos.line}:{d.pos.col} as {d.name}({', '.join(d.params)})",
            )
        return self.expand(d, args, t)

    def expand(self, d: Define, args: list[object], t: Token) -> object:
        if d.name in self.p.scope.expanding:
            raise self.p.err(f"definition {d.name} is recursive", t)
        ints: dict[str, int] = {}
        subst: dict[str, object] = {}
        for p, a in zip(d.params, args, strict=True):
            k = self.p.literal_value(a)
            if k is not None:
                ints[p] = k
            else:
                subst[p] = a
        # lexical scoping: the body sees the globals and its own arguments only
        base = self.p.scope.child(
            locals=ints, subst=subst, expanding=self.p.scope.expanding + (d.name,)
        )
        sub = self.p.fork(base, d.tokens)
        v = sub.expr(0)
        sub.expect_end()
        return v

    def quantifier(self, t: Token) -> object:
        """``forall i, j in lo..hi, i < j: body`` -> conjunction (``exists``: disjunction)."""
        kind = t.value
        items: list[tuple[str, object]] = []
        while True:
            names = [self.p.expect_ident(f"after '{kind}'")]
            while self.p.at(","):
                self.p.next()
                names.append(self.p.expect_ident("in the index list"))
            w = self.p.peek()
            if not (w.kind == "ident" and w.value == "in"):
                raise self.p.err(
                    f"expected 'in' after the index names of '{kind}', found {w.show()}", w
                )
            self.p.next()
            for nt in names:
                if nt.value in self.p.scope.known_names():
                    raise self.p.err(f"index variable '{nt.value}' shadows a declared name", nt)
            items.append(("bind", ([n.value for n in names], self.p.i)))
            self.skip_until(",", ":")
            more = False
            while self.p.at(","):
                self.p.next()
                if self.looks_like_binder():
                    more = True
                    break
                items.append(("cond", self.p.i))
                self.skip_until(",", ":")
            if not more:
                break
        self.p.expect(":", f"after the index ranges of '{kind}'")
        body_start = self.p.i
        body_end = self.scan_body_end()
        results: list[Formula] = []
        count = [0]  # index combinations enumerated, including those a condition drops
        for scope in self.bindings(items, 0, self.p.scope, count, t):
            sub = self.p.fork(scope)
            sub.i = body_start
            v = sub.as_formula(sub.expr(0))
            if sub.i != body_end:
                raise sub.unexpected_after_operand(sub.peek())
            results.append(v)
        self.p.i = body_end
        p = self.p.pos(t)
        if not results:
            return Const(kind == "forall", pos=p)
        out = results[0]
        for r in results[1:]:
            out = BinOp("&" if kind == "forall" else "|", out, r, pos=p)
        return out

    def looks_like_binder(self) -> bool:
        k = 0
        while True:
            t = self.p.peek(k)
            if t.kind != "ident":
                return False
            n = self.p.peek(k + 1)
            if n.kind == "ident" and n.value == "in":
                return True
            if n.kind == "op" and n.value == ",":
                k += 2
                continue
            return False

    def skip_until(self, *stops: str) -> None:
        depth = 0
        while True:
            t = self.p.peek()
            if t.kind == "eof":
                raise self.p.err("expected ':' before the body of the quantifier", t)
            if t.kind == "op":
                if t.value in ("(", "["):
                    depth += 1
                elif t.value in (")", "]"):
                    depth -= 1
                    if depth < 0:
                        raise self.p.err("expected ':' before the body of the quantifier", t)
                elif depth == 0 and t.value in stops:
                    return
            self.p.next()

    def scan_body_end(self) -> int:
        depth, j = 0, self.p.i
        while True:
            t = self.p.toks[j]
            if t.kind == "eof":
                return j
            if t.kind == "op":
                if t.value in ("(", "["):
                    depth += 1
                elif t.value in (")", "]"):
                    if depth == 0:
                        return j
                    depth -= 1
            j += 1

    def bindings(
        self,
        items: list[tuple[str, object]],
        k: int,
        scope: Scope,
        count: list[int],
        quant: Token,
    ) -> Iterator[Scope]:
        if k == len(items):
            yield scope
            return
        kind, data = items[k]
        if kind == "cond":
            sub = self.p.fork(scope)
            sub.i = data  # type: ignore[assignment]
            start = sub.peek()
            v = sub.as_formula(sub.expr(0))
            if not isinstance(v, Const):
                raise self.p.err(
                    "a quantifier condition must compare indices and parameters", start
                )
            if v.value:
                yield from self.bindings(items, k + 1, scope, count, quant)
            return
        names: list[str]
        at: int
        names, at = data  # type: ignore[misc]
        sub = self.p.fork(scope)
        sub.i = at
        values = Templates(sub).range_values()
        if not (sub.at(",", ":")):
            raise sub.err(f"unexpected {sub.peek().show()} after the range", sub.peek())

        def rec(j: int, sc: Scope) -> Iterator[Scope]:
            if j == len(names):
                yield from self.bindings(items, k + 1, sc, count, quant)
                return
            for v in values:
                count[0] += 1
                if limits.MAX_INSTANCES.exceeded(count[0]):
                    raise self.p.err(
                        limits.MAX_INSTANCES.message(f"'{quant.value}' over these ranges"),
                        quant,
                        hint=limits.MAX_INSTANCES.hint,
                    )
                child = sc.child()
                child.locals[names[j]] = v
                yield from rec(j + 1, child)

        yield from rec(0, scope)

    def range_values(self) -> Sequence[int]:
        """``lo..hi`` (inclusive) or the name of a list parameter, or ``[a, b, c]``."""
        t = self.p.peek()
        if t.kind == "ident" and t.value in self.p.scope.lists and self.p.peek(1).value != "[":
            self.p.next()
            return list(self.p.scope.lists[t.value])
        lo = self.p.constant("a range bound")
        if not self.p.at(".."):
            raise self.p.err(
                f"expected '..' in the range, found {self.p.peek().show()}", self.p.peek()
            )
        self.p.next()
        hi = self.p.constant("a range bound")
        if limits.MAX_INSTANCES.exceeded(hi - lo + 1):
            raise self.p.err(
                limits.MAX_INSTANCES.message(f"the range {lo}..{hi} ({hi - lo + 1} values)"),
                t,
                hint=limits.MAX_INSTANCES.hint,
            )
        return range(lo, hi + 1)
