"""The slugs ``.structuredslugs`` format: integer variables and comparisons, infix formulas.

Variables are declared as ``name`` (boolean) or ``name:lo...hi`` (integer) in
``[INPUT]`` / ``[OUTPUT]``. Formulas are infix with (loosest first) ``<->``,
``->``, ``|``, ``^``, ``&``, ``!``, comparisons ``= != < <= > >=``, ``+ -``
over integer terms, constants ``TRUE FALSE`` (or ``1 0`` where a formula is
expected), and ``'`` for next values. Every line is compiled through
:meth:`SymbolicContext.compile`, so the integer encodings carry their domain
invariants.
"""

from __future__ import annotations

import re
from pathlib import Path

from mbds_formal.errors import FormatError, GameError
from mbds_formal.games.arena import GR1Game, InitMode
from mbds_formal.games.slugs import SECTIONS, game_from_sections, source_name
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Cmp,
    Const,
    Int,
    IntRange,
    Not,
    Pos,
    Var,
)
from mbds_formal.symbolic.backend import BackendName
from mbds_formal.symbolic.context import SymbolicContext

__all__ = ["read_structuredslugs", "parse_structuredslugs"]

_TOKEN = re.compile(r"\s*(<->|->|<=|>=|!=|[()!&|^=<>+\-]|[A-Za-z_][\w.@]*'?|\d+)")
_DECL = re.compile(r"^([A-Za-z_][\w.@]*)(?:\s*:\s*(-?\d+)\s*\.\.\.?\s*(-?\d+))?$")


def read_structuredslugs(
    path: str | Path,
    backend: BackendName | None = None,
    *,
    init: InitMode = "forall_exists",
    moore: bool = False,
) -> GR1Game:
    """Read a ``.structuredslugs`` file (raises FormatError with ``file:line:col``)."""
    path = Path(path)
    return parse_structuredslugs(
        path.read_text(encoding="utf-8"), backend, filename=str(path), init=init, moore=moore
    )


class _Parser:
    def __init__(self, raw: str, lineno: int, filename: str) -> None:
        self.raw, self.lineno, self.filename = raw, lineno, filename
        self.toks: list[tuple[str, int]] = []
        i = 0
        while i < len(raw):
            if raw[i].isspace():
                i += 1
                continue
            m = _TOKEN.match(raw, i)
            if not m:
                raise self.err(f"unexpected character {raw[i]!r}", i + 1)
            self.toks.append((m.group(1), m.start(1) + 1))
            i = m.end()
        self.k = 0

    def err(self, msg: str, col: int) -> FormatError:
        return FormatError(msg, file=self.filename, line=self.lineno, column=col, source=self.raw)

    def peek(self) -> str | None:
        return self.toks[self.k][0] if self.k < len(self.toks) else None

    def col(self) -> int:
        return self.toks[self.k][1] if self.k < len(self.toks) else len(self.raw.rstrip()) + 1

    def take(self) -> tuple[str, int]:
        if self.k >= len(self.toks):
            raise self.err("premature end of formula", self.col())
        t = self.toks[self.k]
        self.k += 1
        return t

    def pos(self, col: int) -> Pos:
        return Pos(self.lineno, col, self.filename)

    def parse(self):  # noqa: ANN201
        f = self.iff()
        if self.k < len(self.toks):
            raise self.err(f"unexpected {self.peek()!r}", self.col())
        return f

    def _binary(self, ops: tuple[str, ...], sub, right: bool = False):  # noqa: ANN001, ANN202
        lhs = sub()
        while self.peek() in ops:
            op, col = self.take()
            rhs = self._binary(ops, sub, right) if right else sub()
            lhs = BinOp({"^": "xor"}.get(op, op), lhs, rhs, self.pos(col))  # type: ignore[arg-type]
            if right:
                break
        return lhs

    def iff(self):  # noqa: ANN201
        return self._binary(("<->",), self.imp)

    def imp(self):  # noqa: ANN201
        return self._binary(("->",), self.disj, right=True)

    def disj(self):  # noqa: ANN201
        return self._binary(("|",), self.xor)

    def xor(self):  # noqa: ANN201
        return self._binary(("^",), self.conj)

    def conj(self):  # noqa: ANN201
        return self._binary(("&",), self.unary)

    def unary(self):  # noqa: ANN201
        if self.peek() == "!":
            _, col = self.take()
            return Not(self.unary(), self.pos(col))
        return self.cmp()

    def cmp(self):  # noqa: ANN201
        col = self.col()
        lhs = self.term()
        if self.peek() in ("=", "!=", "<", "<=", ">", ">="):
            op, ocol = self.take()
            rhs = self.term()
            return Cmp(op, lhs, rhs, self.pos(ocol))  # type: ignore[arg-type]
        if isinstance(lhs, Var):
            return AP(lhs.name, lhs.pos)
        if isinstance(lhs, Int) and lhs.value in (0, 1):
            return Const(bool(lhs.value), lhs.pos)
        if isinstance(lhs, Const | BinOp | Not | Cmp | AP):
            return lhs
        raise self.err("expected a formula, found an arithmetic term", col)

    def term(self):  # noqa: ANN201
        lhs = self.atom()
        while self.peek() in ("+", "-"):
            op, col = self.take()
            lhs = Arith(op, lhs, self.atom(), self.pos(col))  # type: ignore[arg-type]
        return lhs

    def atom(self):  # noqa: ANN201
        tok, col = self.take()
        if tok == "(":
            save = self.k
            try:  # a parenthesised arithmetic term, as in (x + 1) - y
                t = self.term()
                if self.peek() == ")" and isinstance(t, Arith):
                    self.take()
                    return t
            except FormatError:
                pass
            self.k = save
            f = self.iff()
            if self.peek() != ")":
                raise self.err("missing ')'", self.col())
            self.take()
            return f
        if tok.isdigit():
            return Int(int(tok), self.pos(col))
        if tok in ("TRUE", "FALSE"):
            return Const(tok == "TRUE", self.pos(col))
        if tok[0].isalpha() or tok[0] == "_":
            return Var(tok, self.pos(col))
        raise self.err(f"unexpected {tok!r}", col)


def parse_structuredslugs(
    text: str,
    backend: BackendName | None = None,
    *,
    filename: str = "<structuredslugs>",
    init: InitMode = "forall_exists",
    moore: bool = False,
) -> GR1Game:
    """Parse ``.structuredslugs`` text; see :func:`read_structuredslugs`."""
    ctx = SymbolicContext(backend)
    section: str | None = None
    env: list[str] = []
    sys_: list[str] = []
    out: dict[str, list] = {s: [] for s in SECTIONS[2:]}
    names: list[str] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        col = raw.index(line[0]) + 1

        def err(msg: str, c: int = col, raw: str = raw, lineno: int = lineno) -> FormatError:
            return FormatError(msg, file=filename, line=lineno, column=c, source=raw)

        if line.startswith("["):
            if line not in SECTIONS:
                raise err(f"unknown section {line}")
            section = line
            continue
        if section is None:
            raise err("text before the first section header")
        if section in ("[INPUT]", "[OUTPUT]"):
            m = _DECL.match(line)
            if not m:
                raise err(f"bad declaration {line!r} (expected name or name:lo...hi)")
            name, lo, hi = m.groups()
            dom = BoolDomain() if lo is None else IntRange(int(lo), int(hi))
            owner = "env" if section == "[INPUT]" else "sys"
            try:
                ctx.declare(name, dom, owner)  # type: ignore[arg-type]
            except GameError as e:
                raise err(e.message) from None
            (env if owner == "env" else sys_).append(name)
            continue
        f = _Parser(raw, lineno, filename).parse()
        try:
            u = ctx.compile(f)
        except GameError as e:
            raise FormatError(
                e.message,
                file=filename,
                line=e.line or lineno,
                column=e.column or col,
                source=raw,
            ) from None
        out[section].append(u)
        if section == "[SYS_LIVENESS]":
            names.append(source_name(filename, lineno, raw))
    try:
        return game_from_sections(ctx, env, sys_, out, moore=moore, init=init, goal_names=names)
    except GameError as e:
        raise FormatError(f"{e.message}", file=filename) from None
