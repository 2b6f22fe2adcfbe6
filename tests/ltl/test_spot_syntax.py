"""Issue 17, Spot syntax items: strong and open bounds, reversed ranges, the strong next in
safety, and the messages for semantic safety and for ``$``.

Meanings are checked on every lasso up to a size with the brute-force evaluator
(tests/ltl/lasso.py), against the definitions written with plain operators;
tests/automata/test_mona.py checks the safety forms against MONA.
"""

from __future__ import annotations

import pytest

from mbds_formal.errors import NotSafetyError, SpecError
from mbds_formal.ltl.ast import AP, Bounded, UnOp
from mbds_formal.ltl.classify import check_safety, is_syntactic_safety, safety_rewrite
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import to_string
from tests.ltl.lasso import holds, lassos

WORDS = list(lassos(["a", "b"], max_u=3, max_v=3))
WORDS3 = list(lassos(["p", "q", "r", "s"], max_u=2, max_v=2))


def same_on_lassos(f_text: str, g_text: str, words=WORDS) -> None:  # noqa: ANN001
    f, g = parse_formula(f_text), parse_formula(g_text)
    for u, v in words:
        assert holds(f, u, v) == holds(g, u, v), (f_text, g_text, u, v)


# ---------------------------------------------------------------- item 8

SPOT_BOUNDS = [
    # (Spot's form, its definition on infinite words, with plain or strong nexts)
    ("F[2:3!] a", "X[!] X[!] (a | X[!] a)"),
    ("F[2:3!] a", "X X (a | X a)"),
    ("G[2..3!] a", "X[!] X[!] (a & X[!] a)"),
    ("G[2..!] a", "X[!] X[!] G a"),
    ("X[3!] a", "X[!] X[!] X[!] a"),
    ("X[3!] a", "X X X a"),
    ("G[2..] a", "X X G a"),
    ("F[2..] a", "X X F a"),
    ("F[2:$] a", "X X F a"),
    ("G[0..$] (a -> b)", "G(a -> b)"),
    ("G[1,$!] a", "X G a"),
]


@pytest.mark.parametrize("spot, plain", SPOT_BOUNDS)
def test_strong_and_open_bounds_mean_what_spot_says(spot: str, plain: str) -> None:
    same_on_lassos(spot, plain)


def test_open_bounds_parse_to_x_of_the_unbounded_operator() -> None:
    a = AP("a")
    assert parse_formula("G[2..] a") == Bounded("X", 2, 2, UnOp("G", a))
    assert parse_formula("F[0:$] a") == UnOp("F", a)
    assert parse_formula("X[2!] a") == Bounded("X", 2, 2, a)
    for text in ("G[2..] a", "F[2:$!] a", "G[2..3!] a"):  # the printed form reads back
        f = parse_formula(text)
        assert parse_formula(to_string(f)) == f
    assert is_syntactic_safety(parse_formula("G[3..!] a"))
    assert not is_syntactic_safety(parse_formula("F[3..] a"))


# ---------------------------------------------------------------- item 9


@pytest.mark.parametrize("text", ["G[4:2] a", "F[4..2] a", "G[4,2!] a"])
def test_reversed_range_is_refused_saying_what_spot_does(text: str) -> None:
    with pytest.raises(SpecError, match="reversed range") as e:
        parse_formula(text, file="r.ltl")
    op = text[0]
    assert f"Spot swaps the bounds and reads {op}[2..4]" in e.value.message
    assert e.value.hint == f"write {op}[2..4]"
    assert (e.value.line, e.value.column) == (1, text.index("2") + 1)


# ---------------------------------------------------------------- item 10


@pytest.mark.parametrize("text", ["X[!] a", "G(a -> X[!] b)", "a W X[!] b", "!X[!] !a"])
def test_strong_next_is_safety(text: str) -> None:
    f = parse_formula(text)
    assert is_syntactic_safety(f)
    check_safety(f)
    same_on_lassos(text, text.replace("X[!]", "X"))


# ---------------------------------------------------------------- item 11

SEMANTIC_SAFETY = [
    ("F r -> (!p U r)", "(!p | G !r) W r"),
    ("F r -> (!p U (s | r))", "(!p | G !r) W (s | r)"),
    ("G(q -> (F r -> (!p U r)))", "G(!q | (!p | G !r) W r)"),
    ("(p U q) | G p", "p W q"),
]


@pytest.mark.parametrize("text, rewritten", SEMANTIC_SAFETY)
def test_semantic_safety_is_named_and_its_rewrite_is_equivalent(text: str, rewritten: str) -> None:
    f = parse_formula(text, file="s.ltl")
    assert not is_syntactic_safety(f)
    better = safety_rewrite(f)
    assert better is not None and is_syntactic_safety(better)
    assert to_string(better, full_parens=False) == rewritten
    same_on_lassos(text, rewritten, WORDS3)
    with pytest.raises(NotSafetyError) as e:
        check_safety(f)
    assert "is a safety property semantically but not syntactically" in e.value.message
    assert e.value.hint == f"rewrite it as the equivalent syntactic safety formula {rewritten}"
    assert e.value.file == "s.ltl" and e.value.line == 1


@pytest.mark.parametrize("text", ["F r -> (!p U s)", "G F a", "a U b", "F r -> (!p U X r)"])
def test_no_semantic_safety_claim_without_a_proof(text: str) -> None:
    """Where no rewrite applies (``F r -> (!p U s)`` is not safety at all), the message
    stays the plain one."""
    f = parse_formula(text)
    assert safety_rewrite(f) is None
    with pytest.raises(NotSafetyError, match="not a safety formula") as e:
        check_safety(f)
    assert "semantically" not in str(e.value)


def test_not_safety_at_all_is_really_not_safety() -> None:
    """``F r -> (!p U s)`` (no rewrite above) is not a safety property: the word r, then
    nothing forever, violates it, yet every prefix r, nothing^k extends to a model (s next)."""
    f = parse_formula("F r -> (!p U s)")
    R, S, E = frozenset({"r"}), frozenset({"s"}), frozenset()
    assert not holds(f, [R], [E])
    for k in range(5):
        assert holds(f, [R] + [E] * k + [S], [E])


@pytest.mark.parametrize("text, col", [("a $ b", 3), ("F[2..3] $", 9), ("p[$]", 3)])
def test_dollar_outside_a_bound_is_explained(text: str, col: int) -> None:
    with pytest.raises(SpecError, match="'\\$' outside a range bound") as e:
        parse_formula(text)
    assert e.value.hint is not None and "quote" not in e.value.hint
    assert "F[2:$]" in e.value.hint
    assert e.value.column == col
