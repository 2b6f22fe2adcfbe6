"""Translation against the brute-force oracle written from the LTL definition.

Correspondence tested (``tests/automata/oracle.py`` evaluates LTL on lassos):

    for every lasso u·v^ω with |u| + |v| <= L over the formula's atoms:
        the automaton's run on u·v^ω never reaches the sink  <=>  u·v^ω ⊨ f

Two safety languages that agree on all ultimately periodic words are equal, so
this is the language of the monitor, tested up to the bound L (6 over two
atoms; 4 over three atoms in the property tests, 6 for the hand-picked ones).
Together with the structural check that every non-sink state has an infinite
sink-free path, the rejected finite words are exactly the bad prefixes of f.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.automata import translate
from mbds_formal.errors import AutomatonError, NotSafetyError
from mbds_formal.ltl.ast import AP, BinOp, Bounded, Cmp, Const, Formula, Int, Not, UnOp, Var
from tests.strategies import formulas, safety_formulas

from .oracle import all_lassos, dead_states, lasso_rejects, lasso_sat, transition_table

a, b, c = AP("a"), AP("b"), AP("c")


def G(x: Formula) -> Formula:
    return UnOp("G", x)


def X(x: Formula) -> Formula:
    return UnOp("X", x)


def imp(x: Formula, y: Formula) -> Formula:
    return BinOp("->", x, y)


def conj(x: Formula, y: Formula) -> Formula:
    return BinOp("&", x, y)


HAND_PICKED: list[Formula] = [
    G(a),
    BinOp("W", a, b),
    BinOp("R", a, b),
    G(imp(a, X(b))),
    G(imp(a, Bounded("F", 0, 3, b))),
    conj(G(a), X(G(Not(a)))),
    conj(G(a), Bounded("F", 1, 2, Not(a))),
    G(BinOp("|", a, X(G(b)))),
    X(X(a)),
    Bounded("X", 3, 3, a),
    Bounded("G", 1, 3, BinOp("W", a, b)),
    G(imp(a, BinOp("W", b, c))),
    G(BinOp("<->", a, X(b))),
    G(BinOp("xor", a, X(a))),
    Not(BinOp("U", a, b)),
    Not(UnOp("F", conj(a, b))),
    Not(BinOp("M", Not(a), b)),
    BinOp("R", BinOp("W", a, b), G(BinOp("|", c, X(a)))),
    G(imp(a, X(BinOp("W", Not(a), b)))),
    Const(True),
    Const(False),
    conj(a, Not(a)),
    G(imp(conj(a, X(a)), Bounded("F", 0, 2, BinOp("|", b, c)))),
]


def check_against_oracle(f: Formula, max_len: int = 6) -> None:
    aut = translate(f)
    aut.check()
    props = list(aut.atoms)
    k = len(props)
    delta = transition_table(aut, props)
    # every non-sink state has an infinite sink-free path: rejected = bad prefixes
    assert not dead_states(delta, aut.sink), (f, dead_states(delta, aut.sink))
    if aut.sink is not None:
        assert all(delta[aut.sink] == aut.sink), f
    for n in range(1, max_len + 1):
        letters = all_lassos(k, n)
        for loop in range(n):
            sat = lasso_sat(f, props, letters, loop)
            rej = lasso_rejects(aut, delta, letters, loop)
            bad = np.nonzero(sat == rej)[0]
            assert bad.size == 0, (f, n, loop, letters[bad[0]].tolist(), bool(sat[bad[0]]))


@pytest.mark.parametrize("f", HAND_PICKED, ids=[str(i) for i in range(len(HAND_PICKED))])
def test_hand_picked_against_oracle(f: Formula) -> None:
    check_against_oracle(f, max_len=6)


def _bound(f: Formula) -> int:
    k = len(translate(f).atoms)
    return 6 if k <= 2 else 4


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_formulas(st.sampled_from([a, b]), max_leaves=7))
def test_safety_two_props_against_oracle(f: Formula) -> None:
    check_against_oracle(f, max_len=6)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_formulas(max_leaves=6))
def test_safety_three_props_against_oracle(f: Formula) -> None:
    check_against_oracle(f, max_len=_bound(f))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(st.sampled_from([a, b]), max_leaves=6))
def test_arbitrary_formulas_translate_or_refuse(f: Formula) -> None:
    """Negations, ->, <->, U, M ...: either NotSafetyError or the oracle agrees."""
    try:
        translate(f)
    except NotSafetyError as e:
        assert e.subformula
        return
    check_against_oracle(f, max_len=5)


def test_not_safety_names_subformula() -> None:
    with pytest.raises(NotSafetyError) as ei:
        translate(G(imp(a, UnOp("F", b))))
    assert "F" in ei.value.subformula
    with pytest.raises(NotSafetyError):
        translate(BinOp("U", a, b))
    with pytest.raises(NotSafetyError):
        translate(Not(G(a)))


def test_state_counts_of_known_formulas() -> None:
    assert translate(G(a)).num_states == 2
    assert translate(conj(G(a), X(G(Not(a))))).num_states == 1  # every word is bad after 1 letter
    assert translate(Const(True)).sink is None
    for k in range(1, 11):
        aut = translate(G(imp(AP("req"), Bounded("F", 0, k, AP("ack")))))
        assert aut.num_states == k + 2, (k, aut.num_states)
    for n in range(1, 6):
        aut = translate(G(imp(a, Bounded("X", n, n, b))))
        assert aut.num_states == 2**n + 1, (n, aut.num_states)


def test_collision_spec_never_enumerates_letters() -> None:
    n = 12
    atoms = [Cmp("!=", Var(f"pos{i}"), Var(f"pos{j}")) for i in range(n) for j in range(i + 1, n)]
    body: Formula = atoms[0]
    for x in atoms[1:]:
        body = conj(body, x)
    aut = translate(G(body))
    assert len(aut.atoms) == 66
    assert aut.num_states == 2 and aut.num_edges == 2
    ok = {x: True for x in atoms}
    assert aut.step(aut.initial, ok) == aut.initial
    assert aut.step(aut.initial, {**ok, atoms[17]: False}) == aut.sink
    assert aut.step(aut.initial, {**ok, "pos3 != pos4": False}) == aut.sink


def test_step_rejects_and_valuation_keys() -> None:
    aut = translate(G(imp(a, X(b))))
    assert not aut.rejects([{a: True}, {"a": False, "b": True}])
    assert aut.rejects([{a: True, b: False}, {"a": False, "b": False}])
    assert aut.rejects([(True, False), (False, False)])
    with pytest.raises(AutomatonError, match="no value to the atom a"):
        aut.step(aut.initial, {})


def test_step_on_a_bad_letter_is_a_typed_error() -> None:
    """A key that names no atom, a positional letter of the wrong length, a missing value,
    and a letter outside the care set: each one AutomatonError, one line, saying what."""
    from mbds_formal.symbolic.backend import new_manager

    aut = translate(G(imp(a, X(b))))
    with pytest.raises(AutomatonError, match=r"gives a value to 'c', which is not an atom") as e:
        aut.step(aut.initial, {"a": True, "b": True, "c": True})
    assert "its atoms: a, b" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(AutomatonError, match="not an atom"):
        aut.step(aut.initial, {AP("c"): True, "a": False, "b": False})
    with pytest.raises(AutomatonError, match="has 2 values, one per atom .*got 3"):
        aut.step(aut.initial, (True, False, True))
    with pytest.raises(AutomatonError, match="no value to the atom b"):
        list(aut.run([{"a": True}, {"a": True}]))  # the second letter: b is tested
    assert isinstance(AutomatonError("x"), ValueError)  # what these were before
    # a care set: x = 0 and x = 1 exclude each other
    x0, x1 = Cmp("=", Var("x"), Int(0)), Cmp("=", Var("x"), Int(1))
    mgr = new_manager()
    mgr.declare("p0", "p1")
    care = ~(mgr.var("p0") & mgr.var("p1"))
    two = translate(G(BinOp("|", x0, x1)), manager=mgr, care=care)
    assert two.step(two.initial, (True, False)) == two.initial
    with pytest.raises(AutomatonError, match="outside the care set"):
        two.step(two.initial, (True, True))
    mgr.declare("q")
    with pytest.raises(AutomatonError, match="not atoms of the formula"):
        translate(G(x0), manager=mgr, care=mgr.var("q"))


def test_care_set_restricts_guards() -> None:
    from mbds_formal.symbolic.backend import new_manager

    mgr = new_manager()
    x1, x2 = Cmp("=", Var("x"), Int(1)), Cmp("=", Var("x"), Int(2))
    mgr.declare("p0", "p1")
    care = ~(mgr.var("p0") & mgr.var("p1"))  # x = 1 and x = 2 exclude each other
    f = G(BinOp("|", Not(x1), Not(x2)))  # valid under the care set
    aut = translate(f, manager=mgr, care=care)
    assert aut.manager is mgr
    assert aut.sink is None and aut.num_states == 1
    aut2 = translate(f, manager=mgr)
    assert aut2.num_states == 2
