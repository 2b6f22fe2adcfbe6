"""Classification: NNF (semantics checked on lassos), syntactic safety, errors, GR(1) shapes."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.errors import NotSafetyError
from mbds_formal.ltl.ast import AP, BinOp, Bounded, Cmp, Not, UnOp, subformulas
from mbds_formal.ltl.classify import (
    check_safety,
    classify,
    conjuncts,
    gr1_kind,
    is_syntactic_guarantee,
    is_syntactic_safety,
    nnf,
)
from mbds_formal.ltl.parser import parse_formula
from tests.ltl.lasso import holds, lassos
from tests.strategies import formulas, props, safety_formulas

two_props = st.sampled_from([AP("a"), AP("b")])
WORDS = list(lassos(["a", "b"], max_u=2, max_v=2))


def is_nnf(f) -> bool:
    for g in subformulas(f):
        if isinstance(g, Not) and not isinstance(g.arg, AP | Cmp):
            return False
        if isinstance(g, BinOp) and g.op in ("->", "<->", "xor"):
            return False
    return True


@settings(max_examples=150, deadline=None)
@given(formulas(two_props, max_leaves=5))
def test_nnf_preserves_semantics_on_lassos(f) -> None:
    g = nnf(f)
    assert is_nnf(g)
    for u, v in WORDS:
        assert holds(f, u, v) == holds(g, u, v), (f, g, u, v)


@settings(max_examples=150, deadline=None)
@given(formulas(props, max_leaves=8))
def test_negation_swaps_safety_and_guarantee(f) -> None:
    # X[!] is X on infinite words: safety and guarantee both, so this is an equivalence
    assert is_syntactic_safety(f) == is_syntactic_guarantee(Not(f))
    assert is_syntactic_guarantee(f) == is_syntactic_safety(Not(f))


@settings(max_examples=150, deadline=None)
@given(safety_formulas())
def test_generated_safety_formulas_are_safety(f) -> None:
    assert is_syntactic_safety(f)
    check_safety(f)


SAFETY = [
    ("G a", True), ("G(a -> X b)", True), ("a W b", True), ("a R b", True),
    ("G(req -> F[0..3] ack)", True), ("X[3] a", True), ("G[1..4] a", True),
    ("!F a", True), ("!(a U b)", True), ("!(a M b)", True), ("true", True),
    ("F a", False), ("a U b", False), ("a M b", False), ("X[!] a", True),
    ("G F a", False), ("!G a", False), ("!(a W b)", False), ("a <-> F b", False),
    ("F a -> G b", True), ("G a -> G b", False), ("!X[!] a", True),
]  # fmt: skip


@pytest.mark.parametrize("text,expected", SAFETY, ids=[t for t, _ in SAFETY])
def test_syntactic_safety(text, expected) -> None:
    assert is_syntactic_safety(parse_formula(text)) is expected


def test_guarantee() -> None:
    assert is_syntactic_guarantee(parse_formula("F a & (a U b) & X[!] c & G[0..2] d"))
    assert not is_syntactic_guarantee(parse_formula("G a"))


def test_not_safety_names_the_subformula_and_position() -> None:
    with pytest.raises(NotSafetyError) as ei:
        check_safety(parse_formula("G(req -> F ack)", file="r.ltl"))
    e = ei.value
    assert e.subformula == "F ack"
    assert (e.file, e.line, e.column) == ("r.ltl", 1, 10)
    assert "liveness" in e.hint and "F[0..k] ack" in e.hint

    with pytest.raises(NotSafetyError) as ei:
        check_safety(parse_formula("G a & (b\n U c)"), file="x.ltl")
    e = ei.value
    assert e.subformula == "b U c" and (e.line, e.column) == (2, 2)
    assert "W" in e.hint

    with pytest.raises(NotSafetyError) as ei:
        check_safety(parse_formula("a & !G b"))
    e = ei.value
    assert e.subformula == "F !b" and (e.line, e.column) == (1, 6)
    assert "negation" in e.message

    check_safety(parse_formula("X[!] a"))  # X[!] is X on infinite words (issue 17)


def test_nnf_keeps_bounded_and_positions() -> None:
    f = parse_formula("!F[1..3] a")
    g = nnf(f)
    assert g == Bounded("G", 1, 3, Not(AP("a")))
    assert g.pos == f.arg.pos
    assert nnf(parse_formula("!X[2] a")) == Bounded("X", 2, 2, Not(AP("a")))
    assert nnf(parse_formula("!X a")) == UnOp("X", Not(AP("a")))


GR1 = [
    ("a & !b", "init"), ("x = 3 | a", "init"), ("G(a -> b)", "invariant"),
    ("G(a -> X b)", "transition"), ("G(X a <-> X[1] b)", "transition"),
    ("G(a -> X X b)", None), ("G(a -> X F b)", None), ("G F a", "justice"),
    ("G F (a & x < 2)", "justice"), ("G F X a", None), ("F a", None),
    ("G a & G b", None), ("a U b", None),
]  # fmt: skip


@pytest.mark.parametrize("text,kind", GR1, ids=[t for t, _ in GR1])
def test_gr1_kind(text, kind) -> None:
    assert gr1_kind(parse_formula(text)) == kind


def test_classify_and_conjuncts() -> None:
    c = classify(parse_formula("G(req -> F[0..3] ack)"))
    assert c.safety and not c.guarantee and c.gr1 is None
    assert c.temporal_depth == 2 and c.next_depth == 3 and c.n_atoms == 2
    assert [gr1_kind(g) for g in conjuncts(parse_formula("a & G b & G(b -> X a) & G F a"))] == [
        "init", "invariant", "transition", "justice"
    ]  # fmt: skip
