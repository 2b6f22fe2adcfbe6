"""Printer: round trips (full and minimal parentheses) on generated formulas, quoting."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.ltl.ast import AP, Arith, BinOp, Cmp, Int, Not, UnOp, Var
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import atom_label, quote_name, to_string
from tests.strategies import formulas

names = st.sampled_from(["x", "y", "Fx", "a b", "U", "x.y"])
terms = st.recursive(
    st.one_of(st.builds(Var, names), st.builds(Int, st.integers(-5, 20))),
    lambda sub: st.builds(Arith, st.sampled_from(["+", "-"]), sub, sub),
    max_leaves=4,
)
cmps = st.builds(Cmp, st.sampled_from(["=", "!=", "<", "<=", ">", ">="]), terms, terms)
odd_aps = st.sampled_from(
    [AP("a"), AP("b"), AP("Fa"), AP("GFb"), AP("U"), AP("true"), AP("False"), AP("xor"),
     AP("a b"), AP('q"x'), AP("F1"), AP("aUb"), AP("forall"), AP("x.y"), AP("in")]
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(formulas())
def test_round_trip_full_parens(f) -> None:
    assert parse_formula(to_string(f)) == f


@settings(max_examples=300, deadline=None)
@given(formulas())
def test_round_trip_minimal_parens(f) -> None:
    assert parse_formula(to_string(f, full_parens=False)) == f


@settings(max_examples=200, deadline=None)
@given(formulas(st.one_of(cmps, odd_aps), max_leaves=6))
def test_round_trip_with_comparisons_and_odd_names(f) -> None:
    assert parse_formula(to_string(f)) == f
    assert parse_formula(to_string(f, full_parens=False)) == f


@settings(max_examples=100, deadline=None)
@given(formulas(st.one_of(cmps, odd_aps), max_leaves=6))
def test_full_parens_text_is_a_fixpoint(f) -> None:
    s = to_string(f)
    assert to_string(parse_formula(s)) == s


def test_full_parens_parenthesise_every_binary_subformula() -> None:
    f = parse_formula("a & b | c U d -> e")
    assert to_string(f) == "((a & b) | (c U d)) -> e"
    assert to_string(f, full_parens=False) == "a & b | c U d -> e"
    assert to_string(parse_formula("G(x + 1 <= y & a)")) == "G((x + 1 <= y) & a)"


def test_quoting() -> None:
    assert quote_name("a") == "a"
    assert quote_name("Fa") == '"Fa"'
    assert quote_name("F1") == "F1"
    assert quote_name("U") == '"U"'
    assert quote_name("true") == '"true"'
    assert quote_name("a b") == '"a b"'
    assert quote_name('q"x') == '"q\\"x"'
    assert to_string(BinOp("U", AP("Xa"), Not(AP("b")))) == '"Xa" U !b'


def test_atom_label_and_quote_cmp() -> None:
    c = Cmp("<=", Arith("+", Var("x"), Int(1)), Var("y"))
    assert atom_label(c) == "x + 1 <= y"
    assert atom_label(AP("a b")) == "a b"
    f = UnOp("G", BinOp("|", c, AP("a")))
    assert to_string(f, quote_cmp=True) == 'G("x + 1 <= y" | a)'
    assert parse_formula(to_string(f, quote_cmp=True)) == UnOp(
        "G", BinOp("|", AP("x + 1 <= y"), AP("a"))
    )


def test_printing_a_non_formula_is_a_typed_error() -> None:
    """The printer refuses what is not a formula, a term or an atom with NotAFormulaError
    (a SpecError, and still a TypeError), naming what it got and how to build one."""
    import pytest

    from mbds_formal.errors import NotAFormulaError, SpecError
    from mbds_formal.ltl.ast import AP, Not, Var
    from mbds_formal.ltl.printer import atom_label, term_to_string, to_string

    with pytest.raises(NotAFormulaError, match=r"cannot print 3 \(a int\) as a formula") as e:
        to_string(3)  # type: ignore[arg-type]
    assert isinstance(e.value, SpecError) and isinstance(e.value, TypeError)
    assert "parse_formula" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(NotAFormulaError, match="as a formula"):
        to_string(Not("a"))  # type: ignore[arg-type]
    with pytest.raises(NotAFormulaError, match="as a term"):
        term_to_string(AP("a"))  # type: ignore[arg-type]
    with pytest.raises(NotAFormulaError, match="as an? atom"):
        atom_label(Var("x"))  # type: ignore[arg-type]
