"""Deep and wide formulas: nothing recurses on the depth a user's input sets (issue 18)."""

from __future__ import annotations

import pickle
import time

import pytest

from mbds_formal.errors import SpecError
from mbds_formal.ltl import classify, nnf, parse_formula, parse_spec, to_string
from mbds_formal.ltl.ast import AP, BinOp, Not, fold, subformulas

DEPTH = 5000


@pytest.mark.parametrize(
    "text",
    [
        "(" * DEPTH + "a" + ")" * DEPTH,
        "X " * DEPTH + "a",
        "!" * DEPTH + "a",
        " U ".join(f"p{i}" for i in range(DEPTH)),
        " -> ".join(f"p{i}" for i in range(DEPTH)),
        " & ".join(f"p{i}" for i in range(DEPTH)),
        "G(" * DEPTH + "a" + ")" * DEPTH,
    ],
    ids=["parens", "next", "not", "until", "implies", "and", "G"],
)
def test_deep_formulas_parse_print_hash_and_classify(text):
    f = parse_formula(text)
    g = parse_formula(to_string(f))
    assert f == g and hash(f) == hash(g)
    assert parse_formula(to_string(f, full_parens=False)) == f
    c = classify(f)
    assert c.temporal_depth >= 0 and c.next_depth >= 0
    assert len(subformulas(nnf(f))) >= 1


def test_pickled_nodes_rebuild_their_hash():
    f = parse_formula("G(a -> X b) & F[0..3] c")
    g = pickle.loads(pickle.dumps(f))
    assert g == f and hash(g) == hash(f) and {f: 1}[g] == 1


def test_equality_and_hash_ignore_positions_and_do_not_recurse():
    a, b = AP("p"), AP("p")
    for i in range(100_000):
        a, b = BinOp("&", a, Not(AP(f"q{i % 3}"))), BinOp("&", b, Not(AP(f"q{i % 3}")))
    assert a == b and hash(a) == hash(b) and a != AP("p")
    assert (
        fold(a, lambda g: [g.lhs, g.rhs] if isinstance(g, BinOp) else [], lambda g, xs: 1 + sum(xs))
        > 100_000
    )


def test_forall_over_thousands_of_indices():
    spec = parse_spec(
        "param N = 4000\noutput p[N] : bool\nguarantee g: forall i in 0..N-1: G(p[i] | p[0])\n"
    )
    f = spec.guarantees()[0].formula
    assert to_string(f).count("p3999") == 1


def test_nested_iff_is_not_exponential():
    t0 = time.perf_counter()
    f = parse_formula("G(" + " <-> ".join(f"p{i}" for i in range(200)) + ")")
    classify(f)
    assert time.perf_counter() - t0 < 5


@pytest.mark.parametrize(
    "text, needle",
    [
        ("G(r -> F[0..100000] a)", "MBDS_MAX_BOUND"),
        ("X[5000] a", "MBDS_MAX_BOUND"),
        ("G[0..1" + "0" * 30 + "] a", "64-bit"),
    ],
)
def test_bounds_past_the_limit(text, needle):
    with pytest.raises(SpecError, match=needle) as e:
        parse_formula(text)
    assert e.value.line == 1 and e.value.column is not None


def test_bound_limit_is_overridable(monkeypatch):
    monkeypatch.setenv("MBDS_MAX_BOUND", "6000")
    assert parse_formula("X[5000] a").hi == 5000  # type: ignore[union-attr]
