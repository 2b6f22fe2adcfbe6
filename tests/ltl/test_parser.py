"""Parser: precedence table, Spot lexing, positions, every error kind."""

from __future__ import annotations

import pytest

from mbds_formal.errors import SpecError
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    Bounded,
    Cmp,
    Const,
    Int,
    Not,
    UnOp,
    Var,
)
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import to_string

a, b, c, d = AP("a"), AP("b"), AP("c"), AP("d")


def B(op, x, y):  # noqa: N802
    return BinOp(op, x, y)


# text -> expected AST; each line is a precedence or associativity fact of Spot's grammar
PRECEDENCE = [
    ("a U b U c", B("U", a, B("U", b, c))),
    ("a W b R c", B("W", a, B("R", b, c))),
    ("a M b U c", B("M", a, B("U", b, c))),
    ("a -> b -> c", B("->", a, B("->", b, c))),
    ("a <-> b <-> c", B("<->", a, B("<->", b, c))),
    ("a -> b <-> c", B("->", a, B("<->", b, c))),
    ("a <-> b -> c", B("<->", a, B("->", b, c))),
    ("a & b & c", B("&", B("&", a, b), c)),
    ("a | b | c", B("|", B("|", a, b), c)),
    ("a xor b xor c", B("xor", B("xor", a, b), c)),
    ("a & b | c", B("|", B("&", a, b), c)),
    ("a | b & c", B("|", a, B("&", b, c))),
    ("a xor b & c", B("xor", a, B("&", b, c))),
    ("a | b xor c", B("|", a, B("xor", b, c))),
    ("a xor b | c", B("|", B("xor", a, b), c)),
    ("a | b -> c", B("->", B("|", a, b), c)),
    ("a -> b | c", B("->", a, B("|", b, c))),
    ("a & b U c", B("&", a, B("U", b, c))),
    ("a U b & c", B("&", B("U", a, b), c)),
    ("a U b -> c", B("->", B("U", a, b), c)),
    ("!a U b", B("U", Not(a), b)),
    ("!a & b", B("&", Not(a), b)),
    ("F a U b", B("U", UnOp("F", a), b)),
    ("a U F b", B("U", a, UnOp("F", b))),
    ("G a & b", B("&", UnOp("G", a), b)),
    ("X a U b", B("U", UnOp("X", a), b)),
    ("X[2] a U b", B("U", Bounded("X", 2, 2, a), b)),
    ("F[0..3] a | b", B("|", Bounded("F", 0, 3, a), b)),
    ("!F a", Not(UnOp("F", a))),
    ("F !a", UnOp("F", Not(a))),
    ("G F a", UnOp("G", UnOp("F", a))),
    ("(a -> b) -> c", B("->", B("->", a, b), c)),
    ("(a U b) U c", B("U", B("U", a, b), c)),
    ("a & (b | c)", B("&", a, B("|", b, c))),
    ("a && b || c", B("|", B("&", a, b), c)),
    ("a /\\ b \\/ c", B("|", B("&", a, b), c)),
    ("a => b <=> c", B("->", a, B("<->", b, c))),
    ("a --> b <--> c", B("->", a, B("<->", b, c))),
    ("a ^ b", B("xor", a, b)),
    ("~a", Not(a)),
    ("a V b", B("R", a, b)),
    ("[] a", UnOp("G", a)),
    ("<> a", UnOp("F", a)),
    ("[]<>a", UnOp("G", UnOp("F", a))),
    ("X[!] a", UnOp("X[!]", a)),
    ("X[3] a", Bounded("X", 3, 3, a)),
    ("F[1..4] a", Bounded("F", 1, 4, a)),
    ("F[1:4] a", Bounded("F", 1, 4, a)),
    ("G[0,2] a", Bounded("G", 0, 2, a)),
    ("X [2] a", Bounded("X", 2, 2, a)),
    (
        "true & 1 | false & 0",
        B("|", B("&", Const(True), Const(True)), B("&", Const(False), Const(False))),
    ),
    ("TRUE", Const(True)),
    ("trueish", AP("trueish")),
    # comparisons bind tighter than every LTL operator, arithmetic tighter still
    ("x = 3", Cmp("=", Var("x"), Int(3))),
    ("x == 3", Cmp("=", Var("x"), Int(3))),
    ("x + 1 <= y", Cmp("<=", Arith("+", Var("x"), Int(1)), Var("y"))),
    ("x - 1 - y > 0", Cmp(">", Arith("-", Arith("-", Var("x"), Int(1)), Var("y")), Int(0))),
    ("x - (1 - y) >= 0", Cmp(">=", Arith("-", Var("x"), Arith("-", Int(1), Var("y"))), Int(0))),
    ("!x = 3", Not(Cmp("=", Var("x"), Int(3)))),
    ("G x != y", UnOp("G", Cmp("!=", Var("x"), Var("y")))),
    ("x < 2 & a", B("&", Cmp("<", Var("x"), Int(2)), a)),
    ("x = -3", Cmp("=", Var("x"), Int(-3))),
    ("(x + 1) = y", Cmp("=", Arith("+", Var("x"), Int(1)), Var("y"))),
    ("x = 2 * 3", Cmp("=", Var("x"), Int(6))),
    ("pos[1] != pos[2]", Cmp("!=", Var("pos1"), Var("pos2"))),
]


@pytest.mark.parametrize("text,expected", PRECEDENCE, ids=[t for t, _ in PRECEDENCE])
def test_precedence_table(text, expected) -> None:
    assert parse_formula(text) == expected
    # and the minimal-parentheses printer prints something that reads back the same
    assert parse_formula(to_string(expected, full_parens=False)) == expected


SPOT_LEXING = [
    ("GFa", UnOp("G", UnOp("F", a))),
    ("Foo", UnOp("F", AP("oo"))),
    ("XFGb", UnOp("X", UnOp("F", UnOp("G", b)))),
    ("F1", AP("F1")),
    ("X0a", AP("X0a")),
    ("aUb", AP("aUb")),
    ("a Ub", B("U", a, b)),
    ("a Wb", B("W", a, b)),
    ("Ua", AP("Ua")),  # where an operand is expected, only F, G, X split
    ("Wa & Ma", B("&", AP("Wa"), AP("Ma"))),
    ("a xor b", B("xor", a, b)),
    ("axorb", AP("axorb")),
    ("Ftrue", UnOp("F", Const(True))),
    ('"a b" U "Fa"', B("U", AP("a b"), AP("Fa"))),
    ('"q\\"x"', AP('q"x')),
    ("a.b & c_1", B("&", AP("a.b"), AP("c_1"))),
    ("a /* comment */ & b", B("&", a, b)),
    ("X[]a", UnOp("X", UnOp("G", a))),
    ("forall & b", B("&", AP("forall"), b)),
]


@pytest.mark.parametrize("text,expected", SPOT_LEXING, ids=[t for t, _ in SPOT_LEXING])
def test_spot_lexing(text, expected) -> None:
    assert parse_formula(text) == expected


def test_positions() -> None:
    f = parse_formula("G(req ->\n  F[0..3] ack)", file="s.ltl", line_offset=4, col_offset=10)
    assert f.pos.line == 5 and f.pos.col == 11 and f.pos.file == "s.ltl"
    imp = f.arg
    assert (imp.pos.line, imp.pos.col) == (5, 17)
    assert (imp.lhs.pos.line, imp.lhs.pos.col) == (5, 13)
    assert (imp.rhs.pos.line, imp.rhs.pos.col) == (6, 3)
    assert (imp.rhs.arg.pos.line, imp.rhs.arg.pos.col) == (6, 11)


def test_forall_in_bare_formula() -> None:
    f = parse_formula("forall i, j in 0..2, i < j: G !(p[i] & p[j])")
    assert to_string(f, full_parens=False) == ("G !(p0 & p1) & G !(p0 & p2) & G !(p1 & p2)")
    assert parse_formula("exists i in 1..3: q[i]") == B("|", B("|", AP("q1"), AP("q2")), AP("q3"))
    assert parse_formula("forall i in 1..0: q[i]") == Const(True)
    nested = parse_formula("forall i in 0..1: forall j in i+1..2: r[i] | r[j]")
    assert to_string(nested, full_parens=False) == "(r0 | r1) & (r0 | r2) & (r1 | r2)"


# (text, line, column, fragment of the message)
ERRORS = [
    ("(a & b", 1, 1, "'(' opened at 1:1 is never closed"),
    ("G(a & (b | c)", 1, 2, "'(' opened at 1:2 is never closed"),
    ("a & b)", 1, 6, "')' at 1:6 has no matching '('"),
    ("a &", 1, 3, "missing right operand for '&'"),
    ("a U", 1, 3, "missing right operand for 'U'"),
    ("& a", 1, 1, "missing left operand for '&'"),
    ("", 1, 1, "empty formula"),
    ("a b", 1, 3, "unexpected 'b'"),
    ("a until b", 1, 3, "unknown operator 'until'"),
    ("a % b", 1, 3, "unknown character '%'"),
    ("a ## b", 1, 3, "unknown character '#'"),
    ("a ; b", 1, 3, "SERE concatenation"),
    ("()", 1, 1, "empty parentheses"),
    ("G(a\n  & (b", 2, 5, "'(' opened at 2:5 is never closed"),
    ('"abc', 1, 1, "unclosed string"),
    ("F[3..1] a", 1, 6, "reversed range F[3..1]"),
    ("a $ b", 1, 3, "'$' outside a range bound"),
    ("G[4:2] a", 1, 5, "Spot swaps the bounds and reads G[2..4]"),
    ("F[2] a", 1, 4, "F[a..b] expects two bounds"),
    ("X[1..2] a", 1, 4, "X[n] takes one number"),
    ("F[0..2 a", 1, 8, "expected ']'"),
    ("x < y < z", 1, 7, "comparisons do not chain"),
    ("x + 1", 1, 1, "not a formula"),
    ("G 5", 1, 3, "integer 5 is not a formula"),
    ("(a & b) = 3", 1, 4, "expected a term"),  # a binary node sits at its operator
    ("true + 1 = 2", 1, 1, "true/false cannot be compared"),
    ("a /* b", 1, 3, "unclosed comment"),
    ("a <> b", 1, 3, "'<>'"),
    ("p[x] & a", 1, 3, "unknown parameter 'x'"),
    ("{a} & b", 1, 1, "SERE braces"),
]


@pytest.mark.parametrize("text,line,col,msg", ERRORS, ids=[e[0] or "<empty>" for e in ERRORS])
def test_errors(text, line, col, msg) -> None:
    with pytest.raises(SpecError) as ei:
        parse_formula(text, file="f.ltl")
    e = ei.value
    assert msg in e.message, e.message
    assert (e.file, e.line, e.column) == ("f.ltl", line, col), str(e)
    assert str(e).startswith(f"f.ltl:{line}:{col}: ")
    if text:
        caret = e.caret().splitlines()
        assert caret[0] == text.splitlines()[line - 1]
        assert caret[1] == " " * (col - 1) + "^"


def test_error_with_offsets_keeps_caret_aligned() -> None:
    with pytest.raises(SpecError) as ei:
        parse_formula("a & (b", file="spec", line_offset=2, col_offset=12)
    e = ei.value
    assert (e.line, e.column) == (3, 17)
    assert e.caret().splitlines()[1].index("^") == 16
