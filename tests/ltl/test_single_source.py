"""What is defined once in ``ltl.classify`` and used by the other stages: the NNF, the
first-unsafe search, and the GR(1) one-step shape (which the shields read too)."""

from __future__ import annotations

import pytest

from mbds_formal.automata.progression import unfold_safety
from mbds_formal.errors import NotSafetyError
from mbds_formal.ltl.ast import AP, BinOp, Bounded, UnOp, subformulas
from mbds_formal.ltl.classify import check_safety, first_unsafe, gr1_kind, nnf
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import to_string
from mbds_formal.ltl.spec import parse_spec

ONE_STEP_SPEC = """
output pos[2] : 0..11
guarantee rest: G(pos[0] = 3 -> X[1] pos[0] != 3)
"""


def test_x1_guarantee_is_a_gr1_transition_to_classify_and_a_step_to_the_shields() -> None:
    spec = parse_spec(ONE_STEP_SPEC, "one_step.ltl")
    (g,) = spec.guarantees()
    assert gr1_kind(g.formula) == "transition"
    assert gr1_kind(parse_formula("G(a -> X[1] b)")) == "transition"
    assert gr1_kind(parse_formula("G(a -> X[2] b)")) is None  # two steps: not GR(1)
    # the shields split a spec with classify's kinds: the same guarantee is a one-step
    # obligation there, not refused and not a general monitor
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.envs.gridworld_maps import parse_map
    from mbds_formal.shields.obligations import compile_spec

    ab = GridworldAbstraction(parse_map("grid\n....\n.#..\n....\n"), 2)
    compiled = compile_spec(spec, ab)
    assert [(o.name, o.kind) for o in compiled.obligations] == [("rest[0]", "step")]


@pytest.mark.parametrize(
    ("text", "bad"),
    [
        ("G(a -> F b)", "F b"),
        ("G a & (b U c)", "b U c"),
        ("!(a W b)", "!a M !b"),
        ("X[!] a", None),  # X[!] is X on infinite words (issue 17)
        ("G(a -> X b) & G(c W d)", None),
        ("!X[!] a", None),
    ],
)
def test_first_unsafe_is_the_search_check_safety_reports(text: str, bad: str | None) -> None:
    f = parse_formula(text)
    hit = first_unsafe(nnf(f))
    if bad is None:
        assert hit is None
        check_safety(f)
        return
    assert hit is not None and to_string(hit, full_parens=False) == bad
    with pytest.raises(NotSafetyError) as e:
        check_safety(f)
    assert e.value.subformula == to_string(hit)


def test_the_translator_unfolds_classify_nnf() -> None:
    """The translator's normal form is classify's NNF with the bounded forms unfolded:
    without bounded operators the two are the same formula."""
    f = parse_formula("!(a U !b) & (c <-> X d) & !F(e & X[!] f)")
    g, chains = unfold_safety(f)
    assert g == nnf(f) and chains == []
    h, chains = unfold_safety(parse_formula("G(r -> F[0..3] a) & !X[2] b"))
    assert not any(isinstance(x, Bounded) for x in subformulas(h))
    assert len(chains) == 3  # F[0..1] => F[0..2] => F[0..3]: one implication per step
    with pytest.raises(NotSafetyError, match="F b"):
        unfold_safety(BinOp("->", AP("a"), UnOp("F", AP("b"))))
