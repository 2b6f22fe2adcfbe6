"""Dynamic shielding (Algorithm 1) as a state machine, the closed-loop checker, clustering,
merge/split counters, the relative-configuration cache and the local group abstraction."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.stateful import initialize, rule

from mbds_formal.envs.abstraction import joint_actions
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP, GridworldAbstraction
from mbds_formal.envs.gridworld_local import LocalGridAbstraction
from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding
from mbds_formal.shields.dynamic import DynamicShielding, cluster_agents
from mbds_formal.shields.kstep import ShieldGame
from tests.shields.helpers import (
    ShieldMachine,
    explicit_shield_game,
    one_step_safe,
)


class DynamicMachine(ShieldMachine):
    @initialize(data=st.data())
    def setup(self, data):
        k = self.draw_world(data)
        radius = data.draw(st.sampled_from([None, 2, 3]), label="radius")
        self.shield = DynamicShielding(self.ab, k, radius=radius, terminal=data.draw(st.booleans()))
        self.shield.reset(self.state)

    @rule(data=st.data())
    def propose(self, data):
        proposal, out, _flags = self.checked_step(data)
        n = self.ab.n_agents
        # (2) a safe proposal passes unchanged (groups are far enough apart for one step)
        if one_step_safe(self.ab, self.state, proposal):
            assert out == proposal, (self.state, proposal, out)
        # every agent is in exactly one group, every shield is alive
        groups = [g for g, _left in self.shield.shield_set()]
        assert sorted(a for g in groups for a in g) == list(range(n)), groups
        assert all(left >= 0 for _g, left in self.shield.shield_set())
        self.advance(out)


TestDynamicMachine = DynamicMachine.TestCase
TestDynamicMachine.settings = settings(max_examples=100, stateful_step_count=12, deadline=None)


def test_checker_accepts_dynamic_shields():
    grid = parse_map("grid\n....\n.#..\n....\n")
    for n, k, radius in [(2, 1, 2), (2, 3, None), (3, 1, 2), (3, 2, 2)]:
        ab = GridworldAbstraction(grid, n)
        inits = [ab.state_of_cells(c) for c in itertools.permutations(grid.free_cells, n)]
        inits = inits[:: max(1, len(inits) // 3)][:3]
        sh = DynamicShielding(ab, k, radius=radius)
        assert check_shielding(sh, ab, inits, 3 if n == 2 else 2) is None, (n, k)


def test_radius_below_two_is_refused():
    ab = GridworldAbstraction(parse_map("grid\n....\n"), 2)
    with pytest.raises(ShieldError, match="radius"):
        DynamicShielding(ab, 1, radius=1)
    with pytest.raises(ShieldError, match="k must"):
        DynamicShielding(ab, 0)


def test_clustering_uses_moves_around_obstacles():
    # (0,0) and (0,2) are 2 apart in the open, but 6 moves apart around the wall
    grid = parse_map("grid\n.#.\n.#.\n...\n")
    ab = GridworldAbstraction(grid, 3)
    cells = [(ab.cell_index(c),) for c in [(0, 0), (0, 2), (2, 2)]]
    assert cluster_agents(ab, cells, 2) == [(0,), (1, 2)]
    assert cluster_agents(ab, cells, 6) == [(0, 1, 2)]
    assert cluster_agents(ab, cells, 3) == [(0,), (1, 2)]


def test_merge_split_and_reuse_counters():
    grid = parse_map("grid\n........\n")
    ab = GridworldAbstraction(grid, 2)
    sh = DynamicShielding(ab, 2, radius=2)
    s = ab.state_of_cells([(0, 0), (0, 7)])
    sh.reset(s)
    assert [g for g, _ in sh.shield_set()] == [(0,), (1,)]
    for _ in range(3):  # approach: 7, 5, 3 apart: still two groups
        out, _ = sh.step(s, (RIGHT, LEFT))
        (s,) = ab.successors(s, out)
    assert sh.merges == 0
    out, flags = sh.step(s, (RIGHT, LEFT))  # 1 apart: merged into one group
    assert sh.merges == 1 and [g for g, _ in sh.shield_set()] == [(0, 1)]
    (s,) = ab.successors(s, out)
    # walk apart: split when more than 2 apart
    for _ in range(3):
        out, _ = sh.step(s, (LEFT, RIGHT))
        (s,) = ab.successors(s, out)
    assert sh.splits >= 1 and [g for g, _ in sh.shield_set()] == [(0,), (1,)]
    c = sh.counters()
    assert set(c) >= {"merges", "splits", "recomputes", "cache_hits", "interventions"}


def test_reuse_until_expiry_and_cache_by_relative_configuration():
    from mbds_formal.shields.local import GroupShieldFactory

    grid = parse_map("grid\n.........\n.........\n.........\n")
    ab = GridworldAbstraction(grid, 1)
    sh = DynamicShielding(ab, 2)
    s = ab.state_of_cells([(1, 2)])
    sh.reset(s)
    first = sh.free[(0,)][0]  # no obligation: the closed-form tables, nothing synthesized
    sh.step(s, (STAY,))
    assert sh.free[(0,)][0] is first  # reused while not expired
    sh.step(s, (STAY,))
    sh.step(s, (STAY,))  # expired after k = 2 steps: rebuilt
    assert sh.recomputes == 2 and sh.synthesized == 0
    # the tables are shared by the views of one neighbourhood, one cell to the right too
    t = ab.state_of_cells([(1, 3)])
    sh.reset(t)
    assert sh.free[(0,)][0].tables is first.tables
    # synthesized shields are cached on the same key: same neighbourhood, same k-step shield
    f = GroupShieldFactory(ab, 2)
    a = f.build((0,), s)
    assert f.build((0,), t).shield is a.shield and f.cache_hits == 1 and f.synthesized == 1
    # the edge of the map looks different: a new shield
    f.build((0,), ab.state_of_cells([(0, 0)]))
    assert f.synthesized == 2


def test_border_pair_passes_under_dynamic_shielding():
    """The factored scheme's border case (tests/shields/test_factored.py): both move safely."""
    grid = parse_map("grid\n......\n......\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 2), (0, 3)])
    sh = DynamicShielding(ab, 2)
    sh.reset(s)
    assert sh.step(s, (RIGHT, DOWN)) == ((RIGHT, DOWN), (False, False))


def test_local_abstraction_matches_explicit_solver():
    """The local game (domains = the cells reachable in k moves, plus each agent's last move)
    against the reference solver, and against the global gridworld shield."""
    from mbds_formal.envs.gridworld_local import reachable_cells
    from mbds_formal.games.explicit import explicit_bounded_safety

    grid = parse_map("grid\n....\n.#..\n....\n")
    base = GridworldAbstraction(grid, 2)
    k = 1
    anchors = [base.cell_index((0, 0)), base.cell_index((0, 2))]
    cells = [sorted(base.cell_of(c) for c in reachable_cells(base, a, k)) for a in anchors]
    local = LocalGridAbstraction(cells)
    origin = local.abstract([base.cell_of(a) for a in anchors])
    states = [
        tuple(s)
        for s in itertools.product(
            *[[(p, d) for p in range(len(cs)) for d in range(5)] for cs in cells]
        )
    ]
    explicit, safe = explicit_shield_game(local, (0, 1), states=states)
    layers = explicit_bounded_safety(explicit, k, safe, None)
    sh = ShieldGame(local).kstep(origin, k)
    want = {g[2:4] for g in layers[k] if g[:2] == origin and not g[4]}
    assert sh.allowed(0, origin) == want
    assert (RIGHT, LEFT) not in want and (RIGHT, STAY) in want
    glob = base.state_of_cells([base.cell_of(a) for a in anchors])
    assert want == ShieldGame(base).kstep(glob, k).allowed(0, glob)
    assert {(UP, LEFT)} <= set(joint_actions(base))


def test_swap_is_refused_by_the_local_shield():
    grid = parse_map("grid\n....\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 1), (0, 2)])
    sh = DynamicShielding(ab, 3)
    sh.reset(s)
    out, flags = sh.step(s, (RIGHT, LEFT))
    assert out != (RIGHT, LEFT) and one_step_safe(ab, s, out) and sum(flags) == 1


def test_bdd_decide_equals_nearest_over_enumeration(monkeypatch):
    """Large groups decide by testing candidates against the BDD: same answer as ``nearest``."""
    import mbds_formal.shields.local as dyn

    grid = parse_map("grid\n.....\n.#...\n.....\n")
    base = GridworldAbstraction(grid, 3)
    cells = [base.cell_index(c) for c in [(0, 0), (0, 1), (1, 0)]]
    state = tuple((c,) for c in cells)
    gs = dyn.GroupShieldFactory(base, 2).build((0, 1, 2), state)
    ok = gs.allowed(0, state)
    for p in joint_actions(base)[::7]:
        want = gs.decide(0, state, p)
        monkeypatch.setattr(dyn, "ENUMERATE_UP_TO", 0)
        assert gs.decide(0, state, p) == want, p
        monkeypatch.setattr(dyn, "ENUMERATE_UP_TO", 4)
        assert want in ok


@settings(max_examples=100, deadline=None)
@given(data=st.data())
def test_dynamic_decides_as_centralized(data):
    """With the default radius 2k, a dynamic group holds every agent that can interact with
    its members within the horizon, so dynamic and centralized shielding execute the same
    joint actions (the gridworld experiment's CQ+DS and CQ+CS runs coincide)."""
    grid = parse_map("grid\n......\n.#..#.\n......\n..#...\n")
    n = data.draw(st.integers(2, 3), label="agents")
    k = data.draw(st.integers(1, 2), label="k")
    ab = GridworldAbstraction(grid, n)
    cells = data.draw(st.permutations(list(grid.free_cells)).map(lambda c: c[:n]), label="cells")
    state = ab.state_of_cells(cells)
    dyn, cen = DynamicShielding(ab, k), CentralizedShielding(ab, k)
    dyn.reset(state)
    cen.reset(state)
    for _ in range(8):
        proposal = tuple(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
        out_d, flags_d = dyn.step(state, proposal)
        out_c, flags_c = cen.step(state, proposal)
        assert (out_d, flags_d) == (out_c, flags_c), (state, proposal)
        state = next(iter(ab.successors(state, out_d)))
