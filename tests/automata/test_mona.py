"""Our automata against MONA's minimal DFAs (through ltlf2dfa).

The exact correspondence tested, for a safety formula f in negation normal form
(``& | X G W R`` over literals, bounded operators; tests/strategies.py
``safety_formulas``):

1. f_w is the LTLf formula with weak operators only (``X`` read as weak next
   ``WX``, ``ψ W χ`` as ``χ R (χ | ψ)``, bounded operators expanded with ``WX``).
   MONA's minimal DFA D for f_w accepts the non-empty finite traces u with
   u ⊨ f_w, i.e. the traces that are *not informative bad prefixes* of f.
   MONA numbers an extra initial state 0 that reads a dummy letter; the state
   for the empty trace is q1 = δ(0, ·). We test that this language is prefix
   closed (a rejecting state reached by a non-empty trace only leads to
   rejecting states).
2. D' is D from q1 with the empty trace accepted (a fresh initial state ι with
   q1's edges). Pruned: the *live* states are those with an infinite path
   through accepting states. Since every violation of a syntactic safety
   formula has an informative bad prefix, u stays live iff u has an infinite
   extension satisfying f, i.e. u is not a bad prefix.
3. We test: on the product of our automaton and D' (explored over all letters),
   "our state is not the sink" ⟺ "the D' state is live" (language equality);
   our state count equals the minimal DFA of pruned D' (an explicit Moore
   minimisation in the test folder); and our state count never exceeds the
   states of MONA's DFA reachable from q1 (MONA's count minus its dummy state 0,
   its reject sink included). When no accepting state is pruned (the two
   readings coincide: every bad prefix is informative) the counts are equal if
   MONA accepts the empty trace; if it does not (``a & G a``), q1 exists only to
   reject the empty trace and ours may have one state fewer.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.automata import translate
from mbds_formal.ltl.ast import AP, BinOp, Bounded, Const, Formula, Not, UnOp
from tests.strategies import safety_formulas

from .mona import mona_available, mona_dfa
from .oracle import explicit_minimal_size, transition_table

pytestmark = pytest.mark.skipif(
    not mona_available(), reason="mona is not on PATH (apt-get install mona)"
)

a, b, c = AP("a"), AP("b"), AP("c")


def compare_with_mona(f: Formula) -> tuple[int, int]:
    aut = translate(f)
    props = list(aut.atoms)
    names = [p.name for p in props]  # type: ignore[union-attr]
    d = mona_dfa(f, names)
    q1 = d.delta[d.initial][0]
    n = d.num_states
    iota = n
    delta = [*d.delta, list(d.delta[q1])]
    accepting = set(d.accepting) | {iota}
    # reachable from q1 (MONA's states without its dummy initial state)
    reach = {q1}
    stack = [q1]
    while stack:
        q = stack.pop()
        for r in delta[q]:
            if r not in reach:
                reach.add(r)
                stack.append(r)
    # 1. prefix closed on non-empty traces
    for q in reach:
        if q not in d.accepting and q != q1:
            assert all(r not in d.accepting for r in delta[q]), (f, q)
    # 2. live states: an infinite path through accepting states
    live = {q for q in range(n + 1) if q in accepting}
    changed = True
    while changed:
        changed = False
        for q in list(live):
            if not any(r in live for r in delta[q]):
                live.discard(q)
                changed = True
    # 3a. language equality on the product
    ours = transition_table(aut, props)
    seen = {(aut.initial, iota)}
    stack2 = [(aut.initial, iota)]
    while stack2:
        s, q = stack2.pop()
        assert (s != aut.sink) == (q in live), (f, s, q)
        for letter in range(2 ** len(props)):
            p = (int(ours[s, letter]), delta[q][letter])
            if p not in seen:
                seen.add(p)
                stack2.append(p)
    # 3b. minimal sizes
    flags = [q in live for q in range(n + 1)]
    assert aut.num_states == explicit_minimal_size(_arr(delta), flags, iota), f
    mona_states = len(reach)
    assert aut.num_states <= mona_states, (f, aut.num_states, mona_states)
    if all(q in live for q in reach if q in d.accepting):
        # readings coincide; only MONA's empty-trace state q1 may differ from ours
        if q1 in d.accepting:
            assert aut.num_states == mona_states, (f, aut.num_states, mona_states)
        else:
            assert aut.num_states >= mona_states - 1, (f, aut.num_states, mona_states)
    return aut.num_states, mona_states


def _arr(delta: list[list[int]]):  # type: ignore[no-untyped-def]
    import numpy as np

    return np.array(delta, dtype=np.int64)


def G(x: Formula) -> Formula:
    return UnOp("G", x)


def X(x: Formula) -> Formula:
    return UnOp("X", x)


HAND_PICKED = [
    G(a),
    BinOp("W", a, b),
    BinOp("R", a, b),
    G(BinOp("|", Not(a), X(b))),
    G(BinOp("|", Not(a), Bounded("F", 0, 3, b))),
    BinOp("&", G(a), X(G(Not(a)))),  # bad prefix "a" is not informative: 1 state vs 3
    Bounded("G", 1, 3, BinOp("W", a, b)),
    Const(True),
    Const(False),
    X(X(a)),
]


@pytest.mark.parametrize("f", HAND_PICKED, ids=[str(i) for i in range(len(HAND_PICKED))])
def test_hand_picked_against_mona(f: Formula) -> None:
    compare_with_mona(f)


def test_non_informative_prefix_is_smaller_than_mona() -> None:
    ours, mona = compare_with_mona(BinOp("&", G(a), X(G(Not(a)))))
    assert (ours, mona) == (1, 3)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_formulas(st.sampled_from([a, b]), max_leaves=7))
def test_two_props_against_mona(f: Formula) -> None:
    compare_with_mona(f)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(safety_formulas(max_leaves=6))
def test_three_props_against_mona(f: Formula) -> None:
    compare_with_mona(f)


# Issue 17: Spot's strong and open bounds (item 8), the strong next in safety (item 10)
# and the safety rewrites suggested by check_safety (item 11), against MONA.
SPOT_FORMS = [
    "G[2..3!] a",
    "G[2..!] a",
    "G[2..] a",
    "G[1:$] (a | b)",
    "X[3!] a",
    "F[2:3!] a",
    "G(a -> X[!] b)",
    "X[!] a & G(b -> X[!] X[!] a)",
]


@pytest.mark.parametrize("text", SPOT_FORMS)
def test_spot_forms_against_mona(text: str) -> None:
    from mbds_formal.ltl.classify import nnf
    from mbds_formal.ltl.parser import parse_formula

    compare_with_mona(nnf(parse_formula(text)))


@pytest.mark.parametrize(
    "text", ["F r -> (!p U r)", "G(q -> (F r -> (!p U (s | r))))", "(a U b) | G a"]
)
def test_suggested_safety_rewrites_against_mona(text: str) -> None:
    from mbds_formal.ltl.classify import nnf, safety_rewrite
    from mbds_formal.ltl.parser import parse_formula

    better = safety_rewrite(parse_formula(text))
    assert better is not None
    compare_with_mona(nnf(better))
