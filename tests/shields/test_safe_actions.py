"""``safe_actions`` (the action mask) of the three schemes against their own ``step``.

For every agent ``i``, ``safe_actions(state)[i]`` must be exactly the set of actions ``a``
such that some joint proposal with agent ``i`` proposing ``a`` is executed unchanged, and
asking must not change what the next ``step`` does.
"""

from __future__ import annotations

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mbds_formal.envs.abstraction import joint_actions
from mbds_formal.envs.gridworld_abstraction import DOWN, RIGHT, STAY, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.factored import FactoredShielding
from mbds_formal.shields.interface import MaskingShielding
from tests.shields.helpers import small_maps, starts


def _fits(sh: FactoredShielding, state) -> bool:
    regions = [sh.region(s[0]) for s in state]
    return all(regions.count(r) <= sh.capacity for r in regions)


def _clock(sh) -> object:
    """The ages of a scheme's shields (what "advancing the clock" changes)."""
    if isinstance(sh, CentralizedShielding):
        return sh.t
    if isinstance(sh, DynamicShielding):
        return sh.shield_set()
    return sorted((reg, g, t) for reg, (g, _gs, t) in sh.shields.items())


def _passing(sh, ab, state, snap) -> list[set[int]]:
    """Per agent, the actions of the joint proposals that ``step`` executes unchanged."""
    out: list[set[int]] = [set() for _ in range(ab.n_agents)]
    for p in joint_actions(ab):
        sh.restore(snap)
        executed, flags = sh.step(state, p)
        if tuple(executed) == p:
            assert not any(flags)
            for i, a in enumerate(p):
                out[i].add(a)
    return out


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_safe_actions_are_exactly_what_step_lets_through(data):
    grid = data.draw(small_maps(), label="map")
    scheme = data.draw(st.sampled_from(["dynamic", "factored", "central"]), label="scheme")
    n = data.draw(st.integers(2, 2 if scheme == "central" else 3), label="agents")
    k = data.draw(st.integers(1, 3), label="k")
    ab = GridworldAbstraction(grid, n)
    state = ab.state_of_cells(data.draw(starts(grid, n), label="starts"))
    if scheme == "dynamic":
        radius = data.draw(st.sampled_from([None, 2, 3]), label="radius")
        sh = DynamicShielding(ab, k, radius=radius)
    elif scheme == "factored":
        sh = FactoredShielding(ab, k)
        assume(_fits(sh, state))
    else:
        sh = CentralizedShielding(ab, k)
    assert isinstance(sh, MaskingShielding)
    sh.reset(state)
    for _ in range(data.draw(st.integers(1, 4), label="steps")):
        before = sh.snapshot()
        probe = tuple(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
        alone = sh.step(state, probe)  # what step does without asking first
        alone_clock = _clock(sh)
        sh.restore(before)
        sets = sh.safe_actions(state)
        assert len(sets) == n and all(isinstance(s, frozenset) for s in sets)
        asked = sh.snapshot()
        assert sh.safe_actions(state) == sets  # idempotent
        sh.restore(asked)
        assert sh.step(state, probe) == alone  # asking did not change the step ..
        assert _clock(sh) == alone_clock  # .. nor the shields' ages after it
        assert _passing(sh, ab, state, asked) == [set(s) for s in sets], (state, sets)
        # advance on a random proposal, from the state after asking
        sh.restore(asked)
        out, _ = sh.step(state, probe)
        (state,) = ab.successors(state, out)


def test_factored_mask_excludes_a_refused_border_crossing():
    """The border case of test_factored: agent 0 may not follow agent 1 into region 1 while
    agent 1 stands on the entry cell, whatever agent 1 proposes."""
    grid = parse_map("grid\n......\n......\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 2), (0, 3)])
    fac = FactoredShielding(ab, 2)
    fac.reset(s)
    sets = fac.safe_actions(s)
    assert RIGHT not in sets[0] and STAY in sets[0] and DOWN in sets[0]
    dyn = DynamicShielding(ab, 2)
    dyn.reset(s)
    assert RIGHT in dyn.safe_actions(s)[0]  # dynamic shielding lets it follow


def test_safe_actions_does_not_advance_the_clock():
    grid = parse_map("grid\n.........\n.........\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 0), (0, 8)])
    for sh in (DynamicShielding(ab, 2), FactoredShielding(ab, 2), CentralizedShielding(ab, 2)):
        sh.reset(s)
        for _ in range(5):
            sh.safe_actions(s)
        sh.step(s, (STAY, STAY))
        if isinstance(sh, CentralizedShielding):
            assert sh.t == 1 and sh.recomputations == 1
        elif isinstance(sh, DynamicShielding):
            assert [left for _g, left in sh.shield_set()] == [1, 1]
        else:
            assert [t for _g, _gs, t in sh.shields.values()] == [1, 1]
