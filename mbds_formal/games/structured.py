"""The slugs ``.structuredslugs`` format: integer variables and comparisons, infix formulas.

Variables are declared as ``name`` (boolean) or ``name:lo...hi`` (integer) in
``[INPUT]`` / ``[OUTPUT]``. Formulas are infix with (loosest first) ``<->``,
``->``, ``|``, ``^``, ``&``, ``!``, comparisons ``= != < <= > >=``, ``+ -``
over integer terms, constants ``TRUE FALSE`` (or ``1 0`` where a formula is
expected), and ``'`` for next values. As slugs' ``compiler.py`` does, a line that
is already a slugsin prefix formula over the boolean variables (``| ! a ! a'``:
tokens ``& | ^ !``, ``0 1`` and boolean variables, one complete formula) is read
as prefix notation. Every line is compiled through
:meth:`SymbolicContext.compile`, so the integer encodings carry their domain
invariants.
"""

from __future__ import annotations

import re
from pathlib import Path

from mbds_formal.errors import FormatError, GameError
from mbds_formal.fileio import read_text
from mbds_formal.games.arena import GR1Game, InitMode
from mbds_formal.games.slugs import (
    SECTIONS,
    empty_game_message,
    game_from_sections,
    source_name,
    unknown_section_message,
)
from mbds_formal.limits import MAX_INT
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
from mbds_formal.symbolic.backend import BackendName, drops_frames_on_error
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
        read_text(path, "a .structuredslugs game file"),
        backend,
        filename=str(path),
        init=init,
        moore=moore,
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

    # Operator precedence, loosest first: <-> (left), -> (right), |, ^, & (left), prefix !,
    # comparisons (not chaining), + - (left). The loop keeps pending operators on a
    # stack instead of recursing, so a line may nest as deep as it likes, and a
    # parenthesis holds a formula or a term alike (``(x + 1) - y``), decided by use.
    _BIN = {
        "<->": (10, False),
        "->": (20, True),
        "|": (30, False),
        "^": (40, False),
        "&": (50, False),
    }
    _NOT_BP = 60
    _CMP_BP = 70
    _ADD_BP = 80

    def parse(self):  # noqa: ANN201
        v, col = self.expr()
        if self.k < len(self.toks):
            raise self.err(f"unexpected {self.peek()!r}", self.col())
        return self.as_formula(v, col)

    def expr(self) -> tuple[object, int]:
        """One expression and the column where it starts."""
        frames: list[tuple] = []  # (kind, op, col, lhs, lhs col, outer bp)
        bp = 0
        while True:
            while self.peek() in ("(", "!"):  # prefix: descend
                tok, col = self.take()
                frames.append(("paren" if tok == "(" else "not", tok, col, None, col, bp))
                bp = 0 if tok == "(" else self._NOT_BP
            left = self.primary()
            while True:  # infix: ascend
                frame = self.infix(left, bp)
                if frame is not None:
                    frames.append(frame)
                    bp = self.rbp(frame)
                    break
                if not frames:
                    return left
                kind, op, col, lhs, lcol, bp = frames.pop()
                left = self.finish(kind, op, col, lhs, lcol, left)

    def rbp(self, frame: tuple) -> int:
        kind, op = frame[0], frame[1]
        if kind == "bin":
            power, right = self._BIN[op]
            return power if right else power + 1
        return self._CMP_BP + 1 if kind == "cmp" else self._ADD_BP + 1

    def infix(self, left: tuple[object, int], min_bp: int) -> tuple | None:
        tok = self.peek()
        if tok in self._BIN:
            kind, power = "bin", self._BIN[tok][0]
        elif tok in ("=", "!=", "<", "<=", ">", ">="):
            kind, power = "cmp", self._CMP_BP
        elif tok in ("+", "-"):
            kind, power = "arith", self._ADD_BP
        else:
            return None
        if power < min_bp:
            return None
        op, col = self.take()
        return (kind, op, col, left[0], left[1], min_bp)

    def finish(self, kind, op, col, lhs, lcol, right):  # noqa: ANN001, ANN201
        v, vcol = right
        if kind == "paren":
            if self.peek() != ")":
                if isinstance(v, Arith | Int | Var) and not self.is_formula(v):
                    self.as_formula(v, vcol)  # `(x + 1` at the end: what is wrong is the term
                raise self.err("missing ')'", self.col())
            self.take()
            return (v, col)
        if kind == "not":
            return (Not(self.as_formula(v, vcol), self.pos(col)), col)
        if kind == "bin":
            a, b = self.as_formula(lhs, lcol), self.as_formula(v, vcol)
            return (BinOp({"^": "xor"}.get(op, op), a, b, self.pos(col)), lcol)
        if kind == "cmp":
            nxt = self.peek()
            if nxt in ("=", "!=", "<", "<=", ">", ">="):
                raise self.err(f"unexpected {nxt!r}", self.col())
            a, b = self.as_term(lhs, lcol), self.as_term(v, vcol)
            return (Cmp(op, a, b, self.pos(col)), lcol)
        a, b = self.as_term(lhs, lcol), self.as_term(v, vcol)
        return (Arith(op, a, b, self.pos(col)), lcol)

    @staticmethod
    def is_formula(v: object) -> bool:
        return isinstance(v, Const | BinOp | Not | Cmp | AP) or (
            isinstance(v, Int) and v.value in (0, 1)
        )

    def as_formula(self, v: object, col: int):  # noqa: ANN201
        if isinstance(v, Var):
            return AP(v.name, v.pos)
        if isinstance(v, Int) and v.value in (0, 1):
            return Const(bool(v.value), v.pos)
        if isinstance(v, Const | BinOp | Not | Cmp | AP):
            return v
        raise self.err("expected a formula, found an arithmetic term", col)

    def as_term(self, v: object, col: int):  # noqa: ANN201
        if isinstance(v, Var | Int | Arith):
            return v
        raise self.err("expected a term (a variable or a number), found a formula", col)

    def primary(self) -> tuple[object, int]:
        tok, col = self.take()
        if tok.isdigit():
            return (Int(_int(tok, self.err, col), self.pos(col)), col)
        if tok in ("TRUE", "FALSE"):
            return (Const(tok == "TRUE", self.pos(col)), col)
        if tok[0].isalpha() or tok[0] == "_":
            return (Var(tok, self.pos(col)), col)
        raise self.err(f"unexpected {tok!r}", col)


_PREFIX_OPS = {"&": 2, "|": 2, "^": 2, "!": 1}


def _prefix_formula(raw: str, lineno: int, filename: str, booleans: set[str]):  # noqa: ANN201
    """The formula of a slugsin-style prefix line, or ``None`` when the line is not one.

    A line is a prefix line when every blank-separated token is an operator
    ``& | ^ !``, a constant ``0 1`` or a boolean variable (primed or not), and
    read right to left they leave exactly one formula: the check slugs'
    ``compiler.py`` makes before it passes a line through unchanged.
    """
    toks: list[tuple[str, int]] = [(m.group(0), m.start() + 1) for m in re.finditer(r"\S+", raw)]
    if not toks:
        return None
    for tok, _ in toks:
        if tok not in _PREFIX_OPS and tok not in ("0", "1"):
            if (tok[:-1] if tok.endswith("'") else tok) not in booleans:
                return None
    stack: list = []
    for tok, col in reversed(toks):
        pos = Pos(lineno, col, filename)
        arity = _PREFIX_OPS.get(tok)
        if arity is None:
            stack.append(Const(tok == "1", pos) if tok in ("0", "1") else AP(tok, pos))
        elif len(stack) < arity:
            return None
        elif arity == 1:
            stack.append(Not(stack.pop(), pos))
        else:
            a = stack.pop()
            b = stack.pop()
            stack.append(BinOp("xor" if tok == "^" else "&" if tok == "&" else "|", a, b, pos))
    return stack[0] if len(stack) == 1 else None


def _int(text: str, err, col: int) -> int:  # noqa: ANN001
    """A decimal integer of a game file, at most 64-bit."""
    digits = text.lstrip("-")
    if len(digits) > 19 or int(digits) > MAX_INT:
        raise err(f"integer {text[:30]} is too large: integers are 64-bit", col)
    return int(text)


@drops_frames_on_error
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
    booleans: set[str] = set()
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        col = raw.index(line[0]) + 1

        def err(msg: str, c: int = col, raw: str = raw, lineno: int = lineno) -> FormatError:
            return FormatError(msg, file=filename, line=lineno, column=c, source=raw)

        if line.startswith("["):
            if line not in SECTIONS:
                raise err(unknown_section_message(line))
            section = line
            continue
        if section is None:
            raise err("text before the first section header")
        if section in ("[INPUT]", "[OUTPUT]"):
            m = _DECL.match(line)
            if not m:
                raise err(f"bad declaration {line!r} (expected name or name:lo...hi)")
            name, lo, hi = m.groups()
            if lo is None:
                dom: BoolDomain | IntRange = BoolDomain()
            else:
                dom = IntRange(_int(lo, err, m.start(2) + col), _int(hi, err, m.start(3) + col))
            owner = "env" if section == "[INPUT]" else "sys"
            try:
                ctx.declare(name, dom, owner)  # type: ignore[arg-type]
            except GameError as e:
                raise err(e.message) from None
            (env if owner == "env" else sys_).append(name)
            if lo is None:
                booleans.add(name)
            continue
        f = _prefix_formula(raw, lineno, filename, booleans)
        if f is None:
            try:
                f = _Parser(raw, lineno, filename).parse()
            except FormatError as e:
                if line[0] not in "&|^" or e.hint is not None:
                    raise
                raise FormatError(
                    e.message,
                    file=e.file,
                    line=e.line,
                    column=e.column,
                    source=e.source,
                    hint="read as infix, since as a slugsin prefix line it is not one complete "
                    "formula over & | ^ !, 0 1 and boolean variables",
                ) from None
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
    if not env and not sys_:
        raise FormatError(empty_game_message(out), file=filename)
    try:
        return game_from_sections(ctx, env, sys_, out, moore=moore, init=init, goal_names=names)
    except GameError as e:
        raise FormatError(f"{e.message}", file=filename) from None
