"""The gridworld abstraction: its explicit and symbolic views agree, and the moves are right."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs.abstraction import FiniteAbstraction, joint_actions
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap, load_map, parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.symbolic.context import SymbolicContext
from tests.shields.helpers import small_maps

MAP = parse_map("grid\n..#\n...\n")


def test_moves_walls_and_borders():
    ab = GridworldAbstraction(MAP, 1)
    c = ab.cell_index
    assert ab.move(c((0, 0)), RIGHT) == c((0, 1))
    assert ab.move(c((0, 1)), RIGHT) == c((0, 1))  # into the obstacle (0, 2)
    assert ab.move(c((0, 0)), UP) == c((0, 0))  # off the map
    assert ab.move(c((0, 0)), LEFT) == c((0, 0))
    assert ab.move(c((1, 2)), DOWN) == c((1, 2))
    assert ab.move(c((1, 2)), UP) == c((1, 2))  # into the obstacle
    assert ab.move(c((1, 1)), UP) == c((0, 1))
    assert ab.move(c((1, 1)), STAY) == c((1, 1))


def test_row_major_numbering_and_abstract():
    ab = GridworldAbstraction(MAP, 2)
    assert ab.cell_index((1, 2)) == 5 and ab.cell_of(5) == (1, 2)
    assert ab.abstract([(0, 0), (1, 2)]) == ((0,), (5,))
    assert ab.obstacle_cells == {2}
    with pytest.raises(ShieldError):
        ab.abstract([(0, 0)])
    with pytest.raises(ShieldError):
        ab.abstract([(0, 0), (5, 5)])
    with pytest.raises(ShieldError):
        GridworldAbstraction(MAP, 6)


def test_protocol():
    assert isinstance(GridworldAbstraction(load_map("ISR"), 2), FiniteAbstraction)


def test_safety_and_labels():
    ab = GridworldAbstraction(MAP, 3)
    s = ((0,), (0,), (2,))
    assert not ab.is_safe(s)
    assert ab.label(s) == {"collision", "collide0_1", "obstacle2"}
    assert ab.label(((0,), (1,), (3,))) == frozenset()
    # swap of agents 0 and 1 between cells 0 and 1
    assert not ab.is_safe_transition(((0,), (1,), (4,)), (RIGHT, LEFT, STAY), ((1,), (0,), (4,)))
    assert ab.is_safe_transition(((0,), (1,), (4,)), (RIGHT, RIGHT, STAY), ((1,), (1,), (4,)))
    assert ab.valuation(s) == {"pos0": 0, "pos1": 0, "pos2": 2}


def _views_agree(grid: GridMap, n: int, group) -> None:
    ab = GridworldAbstraction(grid, n)
    ctx = SymbolicContext()
    parts = ab.transition_relation(ctx, group)
    trans = ctx.bdd.true
    for p in parts:
        trans &= p
    safe = ab.safe_states(ctx, group)
    safe_tr = ctx.bdd.true
    for p in ab.safe_transitions(ctx, group):
        safe_tr &= p
    svars = [f"pos{i}" for i in group]
    avars = [f"act{i}" for i in group]
    cells = range(ab.n_cells)
    for cs in itertools.product(cells, repeat=len(group)):
        state = tuple((c,) for c in cs)
        cur = dict(zip(svars, cs, strict=True))
        assert (ctx.cube(cur) & safe != ctx.bdd.false) == ab.is_safe(state, group), state
        for name in ab.propositions(group):
            holds = ctx.cube(cur) & ab.proposition(ctx, name, group) != ctx.bdd.false
            assert holds == (name in ab.label(state, group)), (state, name)
        for a in joint_actions(ab, group):
            at = ctx.cube(cur) & ctx.cube(dict(zip(avars, a, strict=True)))
            nxt = {
                tuple((v[x],) for x in svars)
                for v in ctx.valuations(at & trans, svars, primed=True)
            }
            explicit = ab.successors(state, a, group)
            assert nxt == explicit, (state, a)
            (t,) = explicit
            assert (at & safe_tr != ctx.bdd.false) == ab.is_safe_transition(state, a, t, group)


@settings(max_examples=60, deadline=None)
@given(small_maps())
def test_explicit_and_symbolic_views_agree_two_agents(grid):
    _views_agree(grid, 2, (0, 1))


@settings(max_examples=60, deadline=None)
@given(small_maps(), st.sampled_from([(0, 2), (1, 2)]))
def test_views_agree_for_a_subgroup(grid, group):
    _views_agree(grid, 3, group)
