"""Parser of LTL formulas in Spot's syntax, extended with atoms over finite-domain terms.

A hand-written tokenizer and a precedence-climbing (Pratt) parser: exact
positions for every node and every error, and no parser-generator dependency.

Precedence and associativity are Spot's (``spot/parsetl/parsetl.yy``), from
loosest to tightest::

    ->  <->          right      (one level, as in Spot)
    |                left
    xor              left
    &                left
    U  R  W  M       right
    F G X X[..] F[..] G[..] !   prefix, bind tighter than every binary operator

so ``a U b U c`` is ``a U (b U c)``, ``a -> b <-> c`` is ``a -> (b <-> c)``,
``F a U b`` is ``(F a) U b`` and ``!a U b`` is ``(!a) U b``. Our extension adds,
tighter than all of these, the comparisons ``= == != < <= > >=`` (not
associative) and integer ``+ -`` on terms (``*`` only between constants), so
``!x = 3`` is ``!(x = 3)``.

Identifiers follow Spot's lexer: where an operand is expected, a word starting
with ``F``, ``G`` or ``X`` followed by a letter is that operator applied to the
rest (``GFa`` is ``G F a``, ``Foo`` is ``F oo``; ``F1`` is a proposition);
after an operand, a word starting with ``U R V W M`` (or ``F G X``) is that
operator followed by the rest (``a Ub`` is ``a U b``), while ``aUb`` is one
proposition. Differences from Spot (documented in ``docs/spec-language.md``):
identifiers cannot start with ``.`` nor contain ``..`` (quote such names);
``=``, ``+``, ``*`` are comparison and arithmetic, not Wring's ``=0``/``=1``,
``|``, ``&``; SERE/PSL operators are refused.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from dataclasses import dataclass

from mbds_formal import limits
from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Bounded,
    Cmp,
    Const,
    EnumLit,
    Formula,
    Int,
    Not,
    Pos,
    Term,
    UnOp,
    Var,
)
from mbds_formal.ltl.lexer import IDENT_RE, Token, _Source, tokenize
from mbds_formal.ltl.templates import Define, Scope, Templates
from mbds_formal.ltl.typecheck import TypeChecker, compare, example_value, show_domain

__all__ = [
    "parse_formula",
    "FormulaParser",
    "ADD_BP",
    # re-exported from their own modules, for old imports
    "Token",
    "tokenize",
    "IDENT_RE",
    "Scope",
    "Define",
]

# ----------------------------------------------------------- internal values


@dataclass(frozen=True, slots=True)
class _Name:
    """An identifier of a bare formula, before its position decides AP or Var."""

    name: str
    pos: Pos


@dataclass(frozen=True, slots=True)
class _Lit:
    """An integer literal: ``0``/``1`` are also ``false``/``true`` in formula position."""

    value: int
    pos: Pos


# binding powers
_BIN = {  # op -> (power, right associative)
    "->": (10, True),
    "<->": (10, True),
    "|": (20, False),
    "xor": (30, False),
    "&": (40, False),
    "U": (50, True),
    "R": (50, True),
    "W": (50, True),
    "M": (50, True),
}
_PREFIX_BP = 60  # operand of ! X F G and bounded forms
_CMP_BP = 90
_ADD_BP = 100
ADD_BP = _ADD_BP
"""The binding power of ``+``/``-``: ``expr(ADD_BP)`` reads one term (a bound, an index)."""
_MUL_BP = 110
_NEG_BP = 120
_CMPS = {"=", "!=", "<", "<=", ">", ">="}
_WORD_HINTS = {
    "until": "U", "and": "&", "or": "|", "implies": "->", "not": "!", "next": "X",
    "always": "G", "globally": "G", "eventually": "F", "finally": "F", "release": "R",
    "iff": "<->",
}  # fmt: skip


class FormulaParser:
    """Precedence-climbing parser over a token list (one formula, or a spec's pieces)."""

    def __init__(self, tokens: list[Token], scope: Scope, src: _Source) -> None:
        self.toks = tokens
        self.i = 0
        self.scope = scope
        self.src = src

    def fork(self, scope: Scope, tokens: list[Token] | None = None) -> FormulaParser:
        """A parser over ``tokens`` (default: the same tokens, from the start) under ``scope``."""
        return FormulaParser(self.toks if tokens is None else tokens, scope, self.src)

    def types(self) -> TypeChecker:
        """The type checks of a spec's atoms against its declared variables."""
        return TypeChecker(self.scope.variables or {}, self.err)

    def constant(self, what: str) -> int:
        """An integer constant term (a bound, an index, a size): parsed and folded."""
        return self.const_int(self.expr(_ADD_BP), what)

    def literal_value(self, v: object) -> int | None:
        """The value of an integer literal or constant, else ``None``."""
        return v.value if isinstance(v, _Lit | Int) else None

    # ------------------------------------------------------------ helpers
    def peek(self, k: int = 0) -> Token:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def next(self) -> Token:
        t = self.toks[self.i]
        if t.kind != "eof":
            self.i += 1
        return t

    def at(self, *ops: str) -> bool:
        t = self.peek()
        return t.kind == "op" and t.value in ops

    def pos(self, t: Token) -> Pos:
        return Pos(t.line, t.col, self.src.file)

    def err(self, message: str, where: Token | Pos | None, hint: str | None = None) -> SpecError:
        if where is None:
            where = self.peek()
        if isinstance(where, Token):
            return self.src.error(message, where.line, where.col, hint)
        return self.src.error(message, where.line, where.col, hint)

    def expect(self, op: str, context: str) -> Token:
        t = self.peek()
        if t.kind == "op" and t.value == op:
            return self.next()
        raise self.err(f"expected '{op}' {context}, found {t.show()}", t)

    def expect_ident(self, context: str) -> Token:
        t = self.peek()
        if t.kind != "ident":
            raise self.err(f"expected a name {context}, found {t.show()}", t)
        return self.next()

    # ------------------------------------------------------- entry points
    def parse_formula_to_end(self) -> Formula:
        """Parse one formula that must span all tokens."""
        v = self.expr(0)
        self.expect_end()
        return self.as_formula(v)

    def expect_end(self) -> None:
        t = self.peek()
        if t.kind == "eof":
            return
        if t.kind == "op" and t.value == ")":
            raise self.err(
                f"unbalanced parenthesis: ')' at {t.line}:{t.col} has no matching '('", t
            )
        raise self.unexpected_after_operand(t)

    def unexpected_after_operand(self, t: Token) -> SpecError:
        if t.kind == "ident" and str(t.value).lower() in _WORD_HINTS:
            op = _WORD_HINTS[str(t.value).lower()]
            return self.err(f"unknown operator '{t.value}'", t, hint=f"Spot writes it '{op}'")
        if t.kind == "op" and t.text == "<>":
            return self.err(
                "unexpected '<>' (Spot's 'eventually') between two operands", t,
                hint="for not-equal write !=",
            )  # fmt: skip
        if t.kind == "op" and t.value == "(":
            return self.err(
                "unexpected '(' after a complete operand", t,
                hint="only definitions declared with 'define name(params)' can be called",
            )  # fmt: skip
        return self.err(
            f"unexpected {t.show()} after a complete formula or term",
            t,
            hint="expected a binary operator: & | -> <-> xor U W R M, or a comparison",
        )

    # ------------------------------------------------------------ pratt loop
    # The loop keeps its pending operators on an explicit stack instead of recursing,
    # so that nesting depth (``((((a))))``, ``X X X ... a``, ``a U b U ... U z``) is
    # not limited by Python's recursion limit. A frame is (kind, token, outer
    # binding power, data): what to build once its operand is parsed.
    def expr(self, min_bp: int) -> object:
        frames: list[tuple[str, Token, int, object]] = []
        bp = min_bp
        while True:
            # descend through prefix operators and '(' to a primary
            while True:
                frame = self.prefix(bp)
                if frame is None:
                    break
                frames.append(frame[:4])
                bp = frame[4]
            left = self.primary()
            # ascend: infix operators (each pushes a frame for its right operand) and
            # completed frames
            while True:
                frame = self.infix(left, bp)
                if frame is not None:
                    frames.append(frame[:4])
                    bp = frame[4]
                    break
                if not frames:
                    return left
                kind, t, bp, data = frames.pop()
                left = self.finish(kind, t, data, left)

    def prefix(self, bp: int) -> tuple[str, Token, int, object, int] | None:
        """Consume a prefix operator or '(': (kind, token, bp, data, operand bp), or None."""
        t = self.peek()
        if t.kind != "op":
            return None
        op = t.value
        if op == "(":
            self.next()
            if self.at(")"):
                raise self.err("empty parentheses '()'", t)
            return ("paren", t, bp, None, 0)
        if op == "!":
            self.next()
            self.check_operand(t)
            return ("not", t, bp, None, _PREFIX_BP)
        if op in ("X", "F", "G"):
            self.next()
            data: object = op
            if self.at("[") and t.text in ("X", "F", "G"):
                data = self.bounded_head(t)
            self.check_operand(t)
            return ("unary", t, bp, data, _PREFIX_BP)
        if op == "-":
            self.next()
            self.check_operand(t)
            return ("neg", t, bp, None, _NEG_BP)
        return None

    def infix(self, left: object, min_bp: int) -> tuple[str, Token, int, object, int] | None:
        """Consume an infix operator binding at ``min_bp`` or tighter: its frame, or None."""
        t = self.peek()
        if t.kind != "op":
            return None
        op = t.value
        if op in _BIN:
            bp, right = _BIN[op]
            kind, rbp = "bin", (bp if right else bp + 1)
        elif op in _CMPS:
            bp, kind, rbp = _CMP_BP, "cmp", _CMP_BP + 1
        elif op in ("+", "-"):
            bp, kind, rbp = _ADD_BP, "arith", _ADD_BP + 1
        elif op == "*":
            bp, kind, rbp = _MUL_BP, "mul", _MUL_BP + 1
        else:
            return None
        if bp < min_bp:
            return None
        self.next()
        self.check_operand(t)
        return (kind, t, min_bp, left, rbp)

    def finish(self, kind: str, t: Token, data: object, v: object) -> object:
        """The value of a frame whose operand ``v`` is parsed."""
        if kind == "paren":
            c = self.peek()
            if c.kind == "op" and c.value == ")":
                self.next()
                return v
            if c.kind == "eof":
                raise self.err(
                    f"unbalanced parenthesis: '(' opened at {t.line}:{t.col} is never closed",
                    t,
                    hint="add the missing ')'",
                )
            if c.kind == "op" and c.value in ("]", "}"):
                raise self.err(
                    f"mismatched '{c.text}': '(' opened at {t.line}:{t.col} is still open", c
                )
            raise self.unexpected_after_operand(c)
        if kind == "not":
            return Not(self.as_formula(v), pos=self.pos(t))
        if kind == "unary":
            arg = self.as_formula(v)
            if isinstance(data, tuple):  # ("X[!]",), ("open", op, lo) or (op, lo, hi)
                if data[0] == "X[!]":
                    return UnOp("X[!]", arg, pos=self.pos(t))
                if data[0] == "open":  # F[a..] f is X[a] F f
                    g = UnOp(data[1], arg, pos=self.pos(t))
                    return Bounded("X", data[2], data[2], g, pos=self.pos(t)) if data[2] else g
                return Bounded(data[0], data[1], data[2], arg, pos=self.pos(t))
            return UnOp(data, arg, pos=self.pos(t))  # type: ignore[arg-type]
        if kind == "neg":
            if isinstance(v, _Lit):
                return _Lit(-v.value, self.pos(t))
            return self.make_arith("-", _Lit(0, self.pos(t)), v, t)
        if kind == "bin":
            return BinOp(t.value, self.as_formula(data), self.as_formula(v), pos=self.pos(t))  # type: ignore[arg-type]
        if kind == "cmp":
            out = self.make_cmp(t.value, data, v, t)  # type: ignore[arg-type]
            n = self.peek()
            if n.kind == "op" and n.value in _CMPS:
                raise self.err(
                    f"comparisons do not chain: unexpected '{n.text}'",
                    n,
                    hint="write x < y & y < z",
                )
            return out
        if kind == "arith":
            return self.make_arith(t.value, data, v, t)  # type: ignore[arg-type]
        assert kind == "mul", kind
        a, b = self.const_int(data, "'*'"), self.const_int(v, "'*'")
        return self.int_value(a * b, self.pos(t))

    def check_operand(self, op: Token) -> None:
        """Refuse a missing operand right after the operator ``op``."""
        t = self.peek()
        if t.kind == "eof" or (t.kind == "op" and t.value == ")"):
            raise self.err(
                f"missing right operand for '{op.text}' at {op.line}:{op.col}",
                op,
                hint=f"write a formula after '{op.text}'",
            )

    def primary(self) -> object:
        """A primary: a number, a name, a string, true/false (no prefix operator, no '(')."""
        t = self.peek()
        if t.kind == "num":
            self.next()
            return _Lit(t.value, self.pos(t))  # type: ignore[arg-type]
        if t.kind == "string":
            self.next()
            return self.resolve(t.value, t)  # type: ignore[arg-type]
        if t.kind == "ident":
            return self.ident()
        if t.kind == "eof":
            prev = self.toks[self.i - 1] if self.i > 0 else None
            if prev is None:
                raise self.err("empty formula", t, hint="write a formula such as G(a -> X b)")
            raise self.err(
                f"missing operand after '{prev.text}' at {prev.line}:{prev.col}",
                prev,
            )
        op = t.value
        if op in ("true", "false"):
            self.next()
            return Const(op == "true", pos=self.pos(t))
        if op in _BIN or op in _CMPS or op in ("+", "*"):
            raise self.err(
                f"missing left operand for '{t.text}'",
                t,
                hint=f"write a formula before '{t.text}'",
            )
        if op == ")":
            raise self.err(
                f"unbalanced parenthesis: ')' at {t.line}:{t.col} has no matching '('", t
            )
        if op == "{":
            raise self.err("SERE braces '{...}' are not supported", t, hint="write plain LTL")
        raise self.err(f"unexpected {t.show()}: expected a formula or a term", t)

    # ---------------------------------------------------------- sub-parsers
    def bounded_head(self, t: Token) -> tuple:
        """The bracket of ``X[n]``, ``X[!]``, ``F[a..b]``, ``G[a..b]`` (also Spot's ``[a:b]``),
        with Spot's strong ``!`` before ``]`` and open ranges ``[a..]``, ``[a:$]``:
        ``("X[!]",)``, ``(op, lo, hi)`` or ``("open", op, lo)``; the operand follows.

        On infinite words a strong form equals the weak one (``X[3!] f`` is ``X[3] f``,
        ``F[2:3!] f`` is ``F[2..3] f``), and an open range is ``X[a]`` of the unbounded
        operator (``G[2..] f`` is ``X[2] G f``)."""
        lb = self.next()  # '['
        if t.value == "X" and self.at("!"):
            self.next()
            self.expect("]", "to close X[!")
            return ("X[!]",)
        if self.at("]"):
            raise self.err(f"empty bound {t.text}[]", lb, hint=f"write {t.text}[n] or a range")
        lo_tok = self.peek()
        lo = self.bound_value()
        if t.value == "X":
            if self.at("..", ":", ","):
                raise self.err("X[n] takes one number, not a range", self.peek())
            self.check_bound(f"X[{lo}]", lo, lo_tok)
            self.strong_close(lb, t)
            return ("X", lo, lo)
        if not self.at("..", ":", ","):
            raise self.err(
                f"{t.text}[a..b] expects two bounds", self.peek(), hint=f"write {t.text}[0..{lo}]"
            )
        self.next()
        if self.at("]", "!", "$"):
            if self.at("$"):
                self.next()
            self.check_bound(f"X[{lo}]", lo, lo_tok)
            self.strong_close(lb, t)
            return ("open", t.value, lo)
        hi_tok = self.peek()
        hi = self.bound_value()
        if hi < lo:
            raise self.err(
                f"reversed range {t.text}[{lo}..{hi}]: the lower bound is above the upper one; "
                f"Spot swaps the bounds and reads {t.text}[{hi}..{lo}], this parser does not "
                "guess",
                hi_tok,
                hint=f"write {t.text}[{hi}..{lo}]",
            )
        self.check_bound(f"{t.text}[{lo}..{hi}]", hi, hi_tok)
        self.strong_close(lb, t)
        return (t.value, lo, hi)

    def strong_close(self, lb: Token, t: Token) -> None:
        """``]`` or Spot's strong ``!]`` (the same on infinite words)."""
        if self.at("!"):
            self.next()
        self.bracket_close(lb, t)

    def check_bound(self, shown: str, n: int, where: Token) -> None:
        if limits.MAX_BOUND.exceeded(n):
            raise self.err(
                limits.MAX_BOUND.message(f"the bound {n} of {shown}"),
                where,
                hint=limits.MAX_BOUND.hint,
            )

    def bracket_close(self, lb: Token, t: Token) -> None:
        c = self.peek()
        if c.kind == "op" and c.value == "]":
            self.next()
            return
        if c.kind == "eof":
            raise self.err(
                f"unbalanced bracket: '[' opened at {lb.line}:{lb.col} is never closed", lb
            )
        raise self.err(
            f"expected ']' to close {t.text}[ at {lb.line}:{lb.col}, found {c.show()}", c
        )

    def bound_value(self) -> int:
        t = self.peek()
        v = self.const_int(self.expr(_ADD_BP), "a bound")
        if v < 0:
            raise self.err(f"negative bound {v}", t)
        return v

    def ident(self) -> object:
        t = self.next()
        name: str = t.value  # type: ignore[assignment]
        if name in ("forall", "exists") and self.peek().kind == "ident":
            return Templates(self).quantifier(t)
        if self.at("(") and name in self.scope.defines:
            return Templates(self).call(t)
        if self.at("["):
            lb = self.next()
            it = self.peek()
            if it.kind == "op" and it.value == "]":
                raise self.err(f"missing index in {name}[]", it)
            k = self.const_int(self.expr(_ADD_BP), "an index")
            self.bracket_close(lb, t)
            if name in self.scope.lists:
                vals = self.scope.lists[name]
                if not 0 <= k < len(vals):
                    raise self.err(f"index {k} out of range for {name} (length {len(vals)})", it)
                return self.int_value(vals[k], self.pos(t))
            if self.scope.is_spec and name not in self.scope.arrays:
                known = self.scope.known_names()
                if name in known:
                    raise self.err(f"'{name}' is not an array", t)
                close = difflib.get_close_matches(name, list(self.scope.arrays), n=1)
                raise self.err(
                    f"undeclared array '{name}'",
                    t,
                    hint=f"did you mean '{close[0]}'?"
                    if close
                    else f"declare it first, e.g. 'output {name}[N] : bool'",
                )
            if self.scope.is_spec and not 0 <= k < self.scope.arrays[name]:
                raise self.err(
                    f"index {k} out of range for array {name}[{self.scope.arrays[name]}]", it
                )
            return self.resolve(f"{name}{k}", t)
        return self.resolve(name, t)

    # --------------------------------------------------------- conversion
    def resolve(self, name: str, t: Token) -> object:
        s = self.scope
        p = self.pos(t)
        if name in s.subst:
            return s.subst[name]
        if name in s.locals:
            return Int(s.locals[name], pos=p)
        if name in s.ints:
            return Int(s.ints[name], pos=p)
        if not s.is_spec:
            return _Name(name, p)
        if name in s.defines:
            d = s.defines[name]
            if d.params:
                raise self.err(
                    f"{name} takes {len(d.params)} argument(s): "
                    f"call it as {name}({', '.join(d.params)})",
                    t,
                )
            return Templates(self).expand(d, [], t)
        assert s.variables is not None
        if name in s.variables:
            dom = s.variables[name]
            return AP(name, pos=p) if isinstance(dom, BoolDomain) else Var(name, pos=p)
        if name in s.enum_values:
            return EnumLit(name, pos=p)
        if name in s.arrays:
            raise self.err(
                f"'{name}' is an array of {s.arrays[name]}; index it", t,
                hint=f"write {name}[0] (or {name}0)",
            )  # fmt: skip
        if name in s.lists:
            raise self.err(f"'{name}' is a list parameter; index it ({name}[0]) or loop over it", t)
        close = difflib.get_close_matches(name, s.known_names(), n=1)
        hint = (
            f"did you mean '{close[0]}'?" if close else f"declare it, e.g. 'output {name} : bool'"
        )
        raise self.err(f"unknown variable '{name}'", t, hint=hint)

    def as_formula(self, v: object) -> Formula:
        if isinstance(v, _Name):
            return AP(v.name, pos=v.pos)
        if isinstance(v, _Lit):
            if v.value in (0, 1):
                return Const(bool(v.value), pos=v.pos)
            raise self.err(
                f"integer {v.value} is not a formula", v.pos, hint=f"compare it: x = {v.value}"
            )
        if isinstance(v, Var):
            dom = self.scope.variables.get(v.name) if self.scope.variables else None
            raise self.err(
                f"'{v.name}' is a variable of domain {show_domain(dom)}, not a formula",
                v.pos,
                hint=f"compare it, e.g. {v.name} = {example_value(dom)}",
            )
        if isinstance(v, Int):
            raise self.err(f"integer {v.value} is not a formula", v.pos)
        if isinstance(v, EnumLit):
            raise self.err(
                f"enum value '{v.name}' is not a formula", v.pos, hint=f"compare it: c = {v.name}"
            )
        if isinstance(v, Arith):
            raise self.err(
                "an arithmetic term is not a formula", v.pos, hint="compare it: x + 1 <= y"
            )
        return v  # type: ignore[return-value]

    def as_term(self, v: object) -> Term:
        if isinstance(v, _Name):
            return Var(v.name, pos=v.pos)
        if isinstance(v, _Lit):
            return Int(v.value, pos=v.pos)
        if isinstance(v, Var | Int | EnumLit | Arith):
            return v
        if isinstance(v, AP) and self.scope.is_spec:
            raise self.err(
                f"'{v.name}' is a boolean variable: it cannot be compared or used in arithmetic",
                v.pos,
                hint=f"use {v.name} or !{v.name} (and <-> between booleans)",
            )
        if isinstance(v, Const):
            raise self.err("true/false cannot be compared or used in arithmetic", v.pos)
        p = getattr(v, "pos", None)
        raise self.err("expected a term (a variable or an integer), found a formula", p)

    def const_int(self, v: object, what: str) -> int:
        if isinstance(v, _Lit | Int):
            return v.value
        if isinstance(v, Arith):
            a, b = self.const_int(v.lhs, what), self.const_int(v.rhs, what)
            return a + b if v.op == "+" else a - b
        p = getattr(v, "pos", None)
        if isinstance(v, _Name):
            raise self.err(
                f"unknown parameter '{v.name}' in {what}", p, hint="declare it: param N = 4"
            )
        if isinstance(v, Var | AP):
            raise self.err(f"'{v.name}' is a variable; {what} must be a constant", p)
        raise self.err(f"{what} must be an integer constant", p)

    def int_value(self, value: int, p: Pos) -> object:
        return Int(value, pos=p) if self.scope.is_spec else _Lit(value, p)

    def foldable(self, lhs: object, rhs: object) -> bool:
        """Constant operands fold, except two literals of a bare formula (kept for printing)."""
        if not (isinstance(lhs, Int | _Lit) and isinstance(rhs, Int | _Lit)):
            return False
        return self.scope.is_spec or not (isinstance(lhs, _Lit) and isinstance(rhs, _Lit))

    def make_arith(self, op: str, lhs: object, rhs: object, t: Token) -> object:
        fold = self.foldable(lhs, rhs)
        a, b = self.as_term(lhs), self.as_term(rhs)
        if fold:
            return Int(a.value + b.value if op == "+" else a.value - b.value, pos=a.pos)  # type: ignore[union-attr]
        if self.scope.is_spec:
            self.types().check_arith(a, b)
        return Arith(op, a, b, pos=a.pos)  # type: ignore[arg-type]

    def make_cmp(self, op: str, lhs: object, rhs: object, t: Token) -> Formula:
        fold = self.foldable(lhs, rhs)
        a, b = self.as_term(lhs), self.as_term(rhs)
        if fold:
            return Const(compare(op, a.value, b.value), pos=a.pos)  # type: ignore[union-attr]
        if self.scope.is_spec:
            return self.types().check_cmp(op, a, b, t)
        return Cmp(op, a, b, pos=a.pos)  # type: ignore[arg-type]


def parse_formula(
    text: str, *, file: str = "<formula>", line_offset: int = 0, col_offset: int = 0
) -> Formula:
    """Parse one LTL formula in Spot's syntax (with comparison atoms).

    Every identifier is an atomic proposition in formula position and a
    variable (:class:`Var`) in term position (``x + 1 <= y``); no declarations
    are needed. ``name[k]`` with a constant index reads as ``namek``.

    Args:
        text: the formula (may span lines).
        file: the file name used in error positions.
        line_offset: lines before the formula's first line in ``file``.
        col_offset: columns before the formula on its first line.

    Returns:
        The formula AST; every node carries its :class:`Pos`.

    Raises:
        SpecError: on any syntax error, with file, line, column and source line.
    """
    src = _Source(file, text.splitlines() or [""], line_offset, col_offset)
    toks = tokenize(text, src=src, line_offset=line_offset, col_offset=col_offset)
    return FormulaParser(toks, Scope(), src).parse_formula_to_end()


def parse_with(
    tokens: list[Token],
    scope: Scope,
    src: _Source,
    *,
    check: Callable[[Formula], None] | None = None,
) -> Formula:
    """Parse a token list (from :func:`tokenize`) as one formula under ``scope``."""
    f = FormulaParser(tokens, scope, src).parse_formula_to_end()
    if check is not None:
        check(f)
    return f
