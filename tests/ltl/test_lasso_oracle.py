"""The lasso evaluator itself, on hand-checked cases (so the oracle can be trusted)."""

from mbds_formal.ltl.parser import parse_formula
from tests.ltl.lasso import holds

A, B, E = frozenset({"a"}), frozenset({"b"}), frozenset()
AB = frozenset({"a", "b"})


def h(text: str, u: list, v: list) -> bool:
    return holds(parse_formula(text), u, v)


def test_basic_operators() -> None:
    assert h("a", [A], [E]) and not h("a", [E], [A])
    assert h("X a", [E], [A]) and not h("X a", [A], [E])
    assert h("F a", [E, E], [A]) and not h("G F a", [A], [E])  # a only once, before the loop
    assert h("G F a", [], [E, A]) and not h("F G a", [], [E, A])
    assert h("a U b", [A, A], [B]) and not h("a U b", [A], [A])
    assert h("a W b", [], [A]) and not h("a U b", [], [A])
    assert h("a R b", [], [B]) and not h("a M b", [], [B])
    assert h("a M b", [B], [AB, E]) and h("a R b", [B, AB], [E])
    assert not h("a R b", [B], [E])


def test_bounded_operators() -> None:
    assert h("X[2] a", [E, E], [A]) and not h("X[2] a", [E, A], [E])
    assert h("F[1..2] a", [E, E], [A]) and not h("F[1..2] a", [A, E, E], [E])
    assert h("G[0..2] a", [A, A, A], [E]) and not h("G[0..2] a", [A, A], [E])
    # the loop wraps around: u = [], v = [a, e]: position 2 is position 0 again
    assert h("G[0..2] (a | X a)", [], [A, E])
