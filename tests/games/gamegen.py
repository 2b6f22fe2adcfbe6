"""Hypothesis strategies for small random games (a few bool and small-int variables)."""

from __future__ import annotations

from hypothesis import strategies as st

from mbds_formal.games.arena import GameSpec
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Cmp,
    Const,
    Int,
    IntRange,
    Not,
    UnOp,
    Var,
)

__all__ = ["game_specs"]

# env: e (bool), n in 0..2 ; sys: s (bool), k in 0..4 (3 bits: 5, 6, 7 must never appear)
VARS_FULL = [
    ("e", BoolDomain(), "env"),
    ("n", IntRange(0, 2), "env"),
    ("s", BoolDomain(), "sys"),
    ("k", IntRange(0, 4), "sys"),
]
VARS_SMALL = [("e", BoolDomain(), "env"), ("s", BoolDomain(), "sys"), ("k", IntRange(1, 3), "sys")]


def _atoms(variables, allow_next_env: bool, allow_next_sys: bool):
    parts = []
    for name, dom, owner in variables:
        names = [name]
        if (owner == "env" and allow_next_env) or (owner == "sys" and allow_next_sys):
            names.append(name + "'")
        for nm in names:
            if isinstance(dom, BoolDomain):
                parts.append(st.just(AP(nm)))
            else:
                term = st.one_of(
                    st.just(Var(nm)),
                    st.builds(lambda c, nm=nm: Arith("+", Var(nm), Int(c)), st.integers(-1, 1)),
                )
                parts.append(
                    st.builds(
                        Cmp,
                        st.sampled_from(["=", "!=", "<", "<=", ">", ">="]),
                        term,
                        st.one_of(st.integers(dom.lo - 1, dom.hi + 1).map(Int), st.just(Var(nm))),
                    )
                )
    return st.one_of(*parts)


def _formulas(atoms, max_leaves=5):
    leaves = st.one_of(atoms, atoms, st.builds(Const, st.booleans()))

    def ext(sub):
        return st.one_of(
            st.builds(Not, sub),
            st.builds(BinOp, st.sampled_from(["&", "|", "->", "<->", "xor"]), sub, sub),
        )

    return st.recursive(leaves, ext, max_leaves=max_leaves)


@st.composite
def game_specs(
    draw,
    *,
    moore: bool | None = False,
    liveness: bool = True,
    small: bool = False,
    state_goals: bool = False,
    init: str | None = None,
):
    """Random games; ``state_goals`` keeps liveness over current variables only,
    ``init`` fixes the initial-state quantification (else it is drawn)."""
    variables = VARS_SMALL if small else VARS_FULL
    cur = _atoms(variables, False, False)
    env_next = _atoms(variables, True, False)
    all_next = _atoms(variables, True, True)
    env_trans = draw(st.lists(_formulas(env_next), max_size=2))
    sys_trans = draw(st.lists(_formulas(all_next), max_size=3))
    if liveness:
        # slugs lets assumptions read next outputs too: they hold on transitions
        env_goal_atoms = cur if state_goals else st.one_of(cur, env_next, all_next)
        sys_goal_atoms = cur if state_goals else st.one_of(cur, all_next)
        env_j = draw(st.lists(_formulas(env_goal_atoms, 3), max_size=2))
        sys_j = draw(st.lists(_formulas(sys_goal_atoms, 3), max_size=2))
    else:
        env_j, sys_j = [], []
    env_init = draw(_formulas(_atoms([v for v in variables if v[2] == "env"], False, False), 3))
    sys_init = draw(_formulas(cur, 3))
    if moore is None:
        moore = draw(st.booleans())
    if init is None:
        init = draw(st.sampled_from(["forall_exists", "forall", "exists"]))
    # X applied to a whole formula is another way to write next values
    if draw(st.booleans()) and sys_trans:
        sys_trans[0] = BinOp("|", sys_trans[0], UnOp("X", draw(_formulas(cur, 2))))
    return GameSpec(
        variables,
        env_init=env_init,
        sys_init=sys_init,
        env_trans=env_trans,
        sys_trans=sys_trans,
        env_justice=env_j,
        sys_justice=sys_j,
        moore=moore,
        init=init,
    )
