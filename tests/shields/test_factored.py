"""Factored shielding: the state machine (with its weaker pass-through property), the
closed-loop checker, region layout, capacity, and the border-waiting behaviour."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import assume, settings
from hypothesis import strategies as st
from hypothesis.stateful import initialize, rule

from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import load_map, parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.factored import FactoredShielding
from tests.shields.helpers import ShieldMachine, one_step_safe


def _fits(sh: FactoredShielding, state) -> bool:
    regions = [sh.region(s[0]) for s in state]
    return all(regions.count(r) <= sh.capacity for r in regions)


class FactoredMachine(ShieldMachine):
    @initialize(data=st.data())
    def setup(self, data):
        k = self.draw_world(data)
        self.shield = FactoredShielding(self.ab, k, terminal=data.draw(st.booleans()))
        assume(_fits(self.shield, self.state))
        self.shield.reset(self.state)

    @rule(data=st.data())
    def propose(self, data):
        proposal, out, _flags = self.checked_step(data)
        # (2, weaker) a safe proposal that crosses no region border passes unchanged
        crosses = any(
            self.shield.region(self.ab.move(s[0], a)) != self.shield.region(s[0])
            for s, a in zip(self.state, proposal, strict=True)
        )
        if one_step_safe(self.ab, self.state, proposal) and not crosses:
            assert out == proposal, (self.state, proposal, out)
        self.advance(out)
        assert _fits(self.shield, self.state), self.state  # at most 2 per region


TestFactoredMachine = FactoredMachine.TestCase
TestFactoredMachine.settings = settings(max_examples=100, stateful_step_count=12, deadline=None)


def test_checker_accepts_factored_shields():
    grid = parse_map("grid\n.....\n.#...\n.....\n.....\n")
    for n, k in [(2, 1), (2, 2), (3, 1)]:
        ab = GridworldAbstraction(grid, n)
        sh = FactoredShielding(ab, k)
        inits = []
        for cells in itertools.permutations(grid.free_cells, n):
            s = ab.state_of_cells(cells)
            if _fits(sh, s):
                inits.append(s)
        inits = inits[:: max(1, len(inits) // 3)][:3]
        assert check_shielding(sh, ab, inits, 3 if (n, k) == (2, 1) else 2) is None, (n, k)


def test_regions_of_the_benchmark_maps():
    counts = {"ISR": 12, "MIT": 18, "Pentagon": 12, "SUNY": 32}
    for name, want in counts.items():
        ab = GridworldAbstraction(load_map(name), 2)
        assert FactoredShielding(ab, 1).n_regions == want, name


def test_border_waiting_factored_stops_dynamic_and_central_pass():
    """Agent 0 follows agent 1 across the border between regions (0..2) and (3..5) while
    agent 1 steps aside: safe, but region 1 sees its agent on the entry cell and refuses."""
    grid = parse_map("grid\n......\n......\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 2), (0, 3)])
    proposal = (RIGHT, DOWN)
    assert one_step_safe(ab, s, proposal)
    fac = FactoredShielding(ab, 2)
    fac.reset(s)
    assert fac.step(s, proposal) == ((STAY, DOWN), (True, False))
    assert fac.refused_entries == 1
    for other in (DynamicShielding(ab, 2), CentralizedShielding(ab, 2)):
        other.reset(s)
        assert other.step(s, proposal) == (proposal, (False, False))
    # head-on at the border, one empty cell between them on each side: both wait only
    # where needed — here the entry cells are free, so both cross
    s2 = ab.state_of_cells([(0, 2), (1, 3)])
    fac.reset(s2)
    assert fac.step(s2, (RIGHT, LEFT)) == ((RIGHT, LEFT), (False, False))


def test_full_region_stops_an_entering_agent():
    grid = parse_map("grid\n......\n......\n......\n")
    ab = GridworldAbstraction(grid, 3)
    s = ab.state_of_cells([(0, 2), (0, 4), (2, 4)])  # region 1 holds agents 1 and 2
    fac = FactoredShielding(ab, 1)
    fac.reset(s)
    out, flags = fac.step(s, (RIGHT, STAY, STAY))
    assert out == (STAY, STAY, STAY) and flags == (True, False, False)
    with pytest.raises(ShieldError, match="more than 2"):
        fac.reset(ab.state_of_cells([(0, 3), (0, 4), (2, 4)]))


def test_leaving_agent_is_robust_to_refusal():
    """Agent 1 may not step into agent 0's cell while agent 0 tries to leave the region:
    region 0 cannot know whether the crossing will be granted."""
    grid = parse_map("grid\n......\n......\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 2), (0, 1)])
    fac = FactoredShielding(ab, 1)
    fac.reset(s)
    # (right, right) is safe centrally, but agent 1 would hit agent 0 if its crossing were
    # refused; the nearest robust answer stops agent 1, and agent 0's entry is granted
    assert fac.step(s, (RIGHT, RIGHT)) == ((RIGHT, STAY), (False, True))
