"""The care set of finite-domain atoms, against brute-force enumeration of the domains."""

from __future__ import annotations

import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.automata import translate
from mbds_formal.ltl.ast import Cmp, Int, IntRange, Var
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.symbolic.care import care_set
from mbds_formal.symbolic.context import SymbolicContext

OPS = ["=", "!=", "<", "<=", ">", ">="]


@st.composite
def atom_lists(draw):
    names = ["x", "y", "z"]
    atoms = []
    for _ in range(draw(st.integers(1, 4))):
        lhs = Var(draw(st.sampled_from(names)))
        rhs = draw(
            st.one_of(st.builds(Var, st.sampled_from(names)), st.builds(Int, st.integers(0, 5)))
        )
        atoms.append(Cmp(draw(st.sampled_from(OPS)), lhs, rhs))
    return list(dict.fromkeys(atoms))


def _holds(a: Cmp, val: dict) -> bool:
    lv = val[a.lhs.name]
    rv = val[a.rhs.name] if isinstance(a.rhs, Var) else a.rhs.value
    return {
        "=": lv == rv,
        "!=": lv != rv,
        "<": lv < rv,
        "<=": lv <= rv,
        ">": lv > rv,
        ">=": lv >= rv,
    }[a.op]


@settings(max_examples=150, deadline=None)
@given(atom_lists(), st.integers(0, 4))
def test_care_set_is_exactly_the_realisable_letters(atoms, hi):
    domains = {"x": IntRange(0, hi), "y": IntRange(1, 3), "z": IntRange(0, 4)}
    ctx = SymbolicContext()
    care = care_set(atoms, domains, context=ctx)
    expect = set()
    for xs in itertools.product(*(range(d.lo, d.hi + 1) for d in domains.values())):
        val = dict(zip(domains, xs, strict=True))
        expect.add(tuple(_holds(a, val) for a in atoms))
    names = [f"p{i}" for i in range(len(atoms))]
    got = set()
    for letter in itertools.product([False, True], repeat=len(atoms)):
        u = ctx.bdd.let(dict(zip(names, letter, strict=True)), care)
        if u == ctx.bdd.true:
            got.add(letter)
        else:
            assert u == ctx.bdd.false
    assert got == expect


def test_care_set_shrinks_the_automaton():
    # x = 1 and x = 2 never hold together: "G !(x = 1 & x = 2)" needs no sink.
    f = parse_formula("G !(x = 1 & x = 2)")
    plain = translate(f)
    assert plain.sink is not None
    care = care_set([Cmp("=", Var("x"), Int(1)), Cmp("=", Var("x"), Int(2))], {"x": IntRange(0, 3)})
    aut = translate(f, care=care)
    assert (aut.num_states, aut.sink) == (1, None)


def test_no_care_set_without_finite_domain_atoms():
    assert care_set([Cmp("=", Var("u"), Int(1))], {"x": IntRange(0, 3)}) is None
