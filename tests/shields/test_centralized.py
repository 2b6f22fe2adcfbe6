"""Centralized shielding as a state machine: rules are environment steps, invariants are the
shield's theorems; and the closed-loop checker on good and bad shields."""

from __future__ import annotations

import itertools

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import initialize, rule

from mbds_formal.envs.abstraction import joint_actions
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding
from tests.shields.helpers import ShieldMachine, one_step_safe


class CentralizedMachine(ShieldMachine):
    @initialize(data=st.data())
    def setup(self, data):
        k = self.draw_world(data)
        self.shield = CentralizedShielding(self.ab, k, terminal=data.draw(st.booleans()))
        self.shield.reset(self.state)

    @rule(data=st.data())
    def propose(self, data):
        proposal, out, flags = self.checked_step(data)
        # (2) a safe proposal passes unchanged
        if one_step_safe(self.ab, self.state, proposal):
            assert out == proposal, (self.state, proposal, out)
        else:  # ... and an unsafe one is replaced by a nearest safe one
            fewest = min(
                sum(p != a for p, a in zip(proposal, b, strict=True))
                for b in joint_actions(self.ab)
                if one_step_safe(self.ab, self.state, b)
            )
            assert sum(flags) == fewest, (self.state, proposal, out)
        self.advance(out)


TestCentralizedMachine = CentralizedMachine.TestCase
TestCentralizedMachine.settings = settings(max_examples=100, stateful_step_count=15, deadline=None)


class PassThrough:
    """A "shield" that executes every proposal: the checker must find a collision."""

    def reset(self, state):
        pass

    def step(self, state, proposed):
        return tuple(proposed), (False,) * len(proposed)


def test_checker_finds_a_collision_of_an_unshielded_loop():
    ab = GridworldAbstraction(parse_map("grid\n...\n"), 2)
    start = ab.state_of_cells([(0, 0), (0, 2)])
    trace = check_shielding(PassThrough(), ab, [start], 2)
    assert trace is not None
    last = trace[-1]
    assert (
        last.proposal is None
        and not ab.is_safe(last.state)
        or not ab.is_safe_transition(trace[-2].state, trace[-2].executed, last.state)
    )
    # the trace is a real run of the abstraction
    for a, b in itertools.pairwise(trace):
        assert b.state in ab.successors(a.state, a.executed)


def test_checker_accepts_centralized_shields():
    grid = parse_map("grid\n...\n.#.\n...\n")
    for n, k in [(2, 1), (2, 3), (3, 2)]:
        ab = GridworldAbstraction(grid, n)
        inits = [ab.state_of_cells(c) for c in itertools.permutations(grid.free_cells, n)][:4]
        for terminal in (False, True):
            sh = CentralizedShielding(ab, k, terminal=terminal)
            assert check_shielding(sh, ab, inits, 3) is None


def test_checker_reports_unsafe_initial_state():
    ab = GridworldAbstraction(parse_map("grid\n...\n"), 2)
    bad = ab.state_of_cells([(0, 1), (0, 1)])
    assert check_shielding(PassThrough(), ab, [bad], 3) == [(bad, None, None)]


def test_recompute_on_expiry_and_counters():
    ab = GridworldAbstraction(parse_map("grid\n....\n....\n"), 2)
    s = ab.state_of_cells([(0, 0), (1, 3)])
    sh = CentralizedShielding(ab, 2)
    sh.reset(s)
    for _ in range(5):
        out, _ = sh.step(s, (4, 3))
        (s,) = ab.successors(s, out)
    assert sh.recomputations == 3  # reset, then after steps 2 and 4
    assert ab.is_safe(s)
