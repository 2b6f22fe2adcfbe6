"""The gridworld's closed-form group tables (:class:`GridTables`) against the synthesized
k-step shield of the same group: the same states covered, the same safe joint actions,
the same per-agent options and the same decisions, at every state of the view and time."""

from __future__ import annotations

import itertools
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_local import GridTables
from mbds_formal.envs.gridworld_maps import GridMap
from mbds_formal.errors import ShieldError
from mbds_formal.shields.local import ExplicitGroupShield, GroupShield, GroupShieldFactory


@st.composite
def crowds(draw):
    """A small map with a group of 1-3 agents placed close together."""
    rows = draw(st.integers(3, 5))
    cols = draw(st.integers(3, 5))
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    obstacles = draw(st.sets(st.sampled_from(cells), max_size=len(cells) // 4))
    free = [c for c in cells if c not in obstacles]
    m = draw(st.integers(1, 3))
    if len(free) < m:
        obstacles, free = set(), cells
    grid = GridMap("random", rows, cols, frozenset(obstacles))
    start = draw(st.permutations(free))[:m]
    return grid, start, draw(st.integers(1, 3)), draw(st.booleans())


def _global_states(ab: GridworldAbstraction, gs: GroupShield, limit: int, rng: random.Random):
    """Global group states whose cells lie in the view (all of them, or a sample)."""
    view = gs.view
    r0, c0 = view.position
    per_agent = [
        [((r + r0) * ab.grid.cols + (c + c0),) for r, c in cs] for cs in view.abstraction.cells
    ]
    space = 1
    for p in per_agent:
        space *= len(p)
    if space <= limit:
        return [tuple(s) for s in itertools.product(*per_agent)]
    return [tuple(rng.choice(p) for p in per_agent) for _ in range(limit)]


@settings(max_examples=60, deadline=None)
@given(crowds(), st.randoms(use_true_random=False))
def test_grid_tables_equal_the_synthesized_shield(world, rng):
    grid, start, k, terminal = world
    m = len(start)
    ab = GridworldAbstraction(grid, m)
    state = ab.state_of_cells(start)
    group = tuple(range(m))
    factory = GroupShieldFactory(ab, k, terminal=terminal, cache=False)
    synth = factory.build(group, state)
    light = factory.build_free(group, state)
    assert isinstance(light, ExplicitGroupShield)
    assert isinstance(light.tables, GridTables)
    joints = list(itertools.product(range(5), repeat=m))
    for s in _global_states(ab, synth, 300, rng):
        for t in range(k):
            assert light.covers(t, s) == synth.covers(t, s), (s, t)
            try:
                want = synth.allowed(t, s)
            except ShieldError:
                continue
            got = frozenset(j for j in joints if light.tables.safe(t, synth.view.to_local(s), j))
            assert got == want, (s, t)
            assert light.allowed(t, s) == want
            assert light.safe_actions(t, s) == synth.safe_actions(t, s), (s, t)
            if not want:
                continue
            for _ in range(3):
                proposal = tuple(rng.randrange(5) for _ in range(m))
                assert light.decide(t, s, proposal) == synth.decide(t, s, proposal), (
                    s,
                    t,
                    proposal,
                )


def test_grid_tables_refuse_states_not_reachable_in_time():
    """At ``t = 0`` only the anchor is covered; an agent two moves out is covered from
    ``t = 2`` on, and no action is safe for it before."""
    grid = GridMap("open", 5, 5, frozenset())
    ab = GridworldAbstraction(grid, 2)
    state = ab.state_of_cells([(2, 1), (2, 3)])
    factory = GroupShieldFactory(ab, 3)
    light = factory.build_free((0, 1), state)
    assert isinstance(light, ExplicitGroupShield)
    assert light.covers(0, state)
    far = ab.state_of_cells([(0, 1), (2, 3)])
    assert not light.covers(0, far) and not light.covers(1, far) and light.covers(2, far)
    assert light.allowed(1, far) == frozenset()
    assert light.allowed(2, far)


def test_grid_tables_know_a_swap_leaves_no_safe_action():
    """Two neighbours that stand on each other's anchors at ``t = 1`` can only have
    swapped: the state is covered, but it is unsafe, so no joint action is safe (as in
    the synthesized shield)."""
    grid = GridMap("open", 3, 4, frozenset())
    ab = GridworldAbstraction(grid, 2)
    state = ab.state_of_cells([(1, 1), (1, 2)])
    factory = GroupShieldFactory(ab, 2, cache=False)
    light, synth = factory.build_free((0, 1), state), factory.build((0, 1), state)
    swapped = ab.state_of_cells([(1, 2), (1, 1)])
    assert light.covers(1, swapped) and synth.covers(1, swapped)
    assert light.allowed(1, swapped) == synth.allowed(1, swapped) == frozenset()
    assert light.allowed(2 - 1, state) == synth.allowed(1, state) != frozenset()
