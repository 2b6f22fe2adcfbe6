"""The k-step shield against the explicit reference solver, its output function, specs, and
the terminal condition."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs.abstraction import joint_actions
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.games.explicit import eval_formula, explicit_bounded_safety, explicit_safety
from mbds_formal.ltl import parse_spec
from mbds_formal.shields.centralized import CentralizedShielding
from mbds_formal.shields.check import check_shielding
from mbds_formal.shields.kstep import ShieldGame, nearest
from tests.shields.helpers import ConveyorAbstraction, explicit_shield_game, small_maps, starts


def _reach(ab, group, origin, k):
    acts = joint_actions(ab, group)
    layers = [{origin}]
    for _ in range(k):
        layers.append({t for s in layers[-1] for a in acts for t in ab.successors(s, a, group)})
    return layers


def _compare(ab, game, origin, k, terminal, explicit, safe):
    """Every table of the shield equals the explicit layers on the reachable states."""
    n = len(game.group)
    term = explicit_safety(explicit, safe) if terminal else None
    layers = explicit_bounded_safety(explicit, k, safe, term)
    shield = game.kstep(origin, k, terminal=terminal)
    reach = _reach(ab, game.group, origin, k)
    for t in range(k):
        for s in reach[t]:
            assert shield.covers(t, s), (t, s)
            want = {g[n : 2 * n] for g in layers[k - t] if g[:n] == s and not g[2 * n]}
            assert shield.allowed(t, s) == want, (t, s)
    assert not shield.covers(k, origin)
    return shield


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_layers_match_explicit_solver_gridworld(data):
    grid = data.draw(small_maps())
    ab = GridworldAbstraction(grid, 2)
    origin = ab.state_of_cells(data.draw(starts(grid, 2)))
    k = data.draw(st.integers(1, 3))
    terminal = data.draw(st.booleans())
    explicit, safe = explicit_shield_game(ab, (0, 1))
    _compare(ab, ShieldGame(ab), origin, k, terminal, explicit, safe)


@pytest.mark.parametrize("terminal", [False, True])
@pytest.mark.parametrize("start", [0, 2, 3, 5])
def test_layers_match_explicit_solver_conveyor(terminal, start):
    ab = ConveyorAbstraction()
    explicit, safe = explicit_shield_game(ab, (0,))
    shield = _compare(ab, ShieldGame(ab), ((start,),), 3, terminal, explicit, safe)
    if terminal:  # from the belt nothing is safe forever
        assert shield.allowed(0, ((start,),)) == (
            {(0,), (1,), (2,)} if start < 2 else {(0,), (1,)} if start == 2 else set()
        )


def test_spec_file_invariants_match_explicit_solver():
    grid = parse_map("grid\n....\n.#..\n....\n")
    ab = GridworldAbstraction(grid, 2)
    spec = parse_spec(
        "output pos[2] : 0..11\n"
        "guarantee apart: G(pos[0] != pos[1] & pos[0] != 5 & pos[1] != 5)\n"
        "guarantee corner: G(pos[0] = 3 -> X(pos[0] != 3))\n"  # agent 0 cannot rest on 3
    )
    fs = [f.formula.arg for f in spec.guarantees()]

    def val(s):
        return {"pos0": s[0][0], "pos1": s[1][0]}

    explicit, safe = explicit_shield_game(
        ab,
        (0, 1),
        is_safe=lambda s: eval_formula(fs[0], val(s)),
        is_safe_transition=lambda s, a, t: eval_formula(fs[1], val(s), val(t)),
    )
    game = ShieldGame(ab, spec=spec)
    for origin in [((3,), (0,)), ((0,), (1,)), ((7,), (11,))]:
        for terminal in (False, True):
            _compare(ab, game, origin, 2, terminal, explicit, safe)
    sh = game.kstep(((3,), (0,)), 2)
    assert (STAY, STAY) not in sh.allowed(0, ((3,), (0,)))


def test_spec_errors():
    ab = GridworldAbstraction(parse_map("grid\n....\n.#..\n....\n"), 2)
    bad_domain = parse_spec("output pos[2] : 0..15\nguarantee G(pos[0] != pos[1])\n")
    with pytest.raises(ShieldError, match="domain"):
        ShieldGame(ab, spec=bad_domain)
    liveness = parse_spec("output pos[2] : 0..11\nguarantee G F(pos[0] = 1)\n")
    with pytest.raises(ShieldError, match="G"):
        ShieldGame(ab, spec=liveness)
    unknown = parse_spec("output q : 0..3\nguarantee G(q != 1)\n")
    with pytest.raises(ShieldError, match="state variable"):
        ShieldGame(ab, spec=unknown)


def test_nearest_tie_break():
    ranks = [{a: a for a in range(5)}] * 3
    allowed = {(0, 1, 4), (2, 1, 0), (1, 1, 1), (3, 3, 3)}
    # one change either way: agent 2 -> stay beats agent 0 -> 1 (stay is preferred) ...
    assert nearest((2, 1, 4), {(1, 1, 4), (2, 1, 0)}, ranks) == (2, 1, 0)
    # ... and between two changes to stay the lexicographically smaller joint action wins
    assert nearest((2, 1, 4), {(0, 1, 4), (2, 1, 0)}, ranks) == (0, 1, 4)
    assert nearest((4, 4, 4), {(4, 4, 1), (4, 2, 4), (0, 4, 4)}, ranks) == (0, 4, 4)
    assert nearest((4, 4, 4), {(4, 4, 1), (4, 2, 4)}, ranks) == (4, 2, 4)
    assert nearest((1, 1, 1), allowed, ranks) == (1, 1, 1)
    with pytest.raises(ShieldError):
        nearest((1, 1, 1), set(), ranks)
    with pytest.raises(ShieldError):
        nearest((1, 1, 1), lambda b: False, ranks)


def _brute_nearest(proposal, allowed, ranks):
    """The reference: every joint action of the agents' actions, the allowed ones sorted by
    (agents changed, changed agents not given their first action, ranks), the first."""

    def key(b):
        changed = [i for i, (p, a) in enumerate(zip(proposal, b, strict=True)) if p != a]
        return (
            len(changed),
            sum(1 for i in changed if ranks[i][b[i]] != 0),
            tuple(ranks[i][a] for i, a in enumerate(b)),
        )

    everything = itertools.product(*(sorted(r) for r in ranks))
    return min((b for b in everything if b in allowed), key=key)


@st.composite
def _nearest_cases(draw):
    m = draw(st.integers(1, 4))
    # per agent its actions and their ranks (a permutation: rank 0 is "stay")
    ranks = []
    for _ in range(m):
        acts = draw(st.lists(st.integers(0, 6), min_size=1, max_size=5, unique=True))
        ranks.append({a: r for r, a in enumerate(draw(st.permutations(acts)))})
    joint = st.tuples(*(st.sampled_from(sorted(r)) for r in ranks))
    allowed = draw(st.sets(joint, min_size=1, max_size=40))
    return draw(joint), allowed, ranks


@settings(max_examples=300, deadline=None)
@given(_nearest_cases(), st.booleans())
def test_nearest_equals_brute_force(case, as_test):
    """``nearest`` over a set and over a membership test, against the reference: sparse
    and dense sets, groups of 1..4 agents, actions of any ranks."""
    proposal, allowed, ranks = case
    given_ = (lambda b: b in allowed) if as_test else frozenset(allowed)
    assert nearest(proposal, given_, ranks) == _brute_nearest(proposal, allowed, ranks)


def test_decide_replaces_only_what_is_needed():
    grid = parse_map("grid\n...\n...\n")
    ab = GridworldAbstraction(grid, 2)
    s = ab.state_of_cells([(0, 0), (0, 2)])
    sh = ShieldGame(ab).kstep(s, 2)
    # both step into (0, 1): one of them is stopped; agent 0 (lexicographic tie-break)
    assert sh.decide(0, s, (RIGHT, LEFT)) == ((STAY, LEFT), (True, False))
    assert sh.decide(0, s, (DOWN, LEFT)) == ((DOWN, LEFT), (False, False))
    with pytest.raises(ShieldError, match="expired"):
        sh.decide(2, s, (STAY, STAY))
    assert sh.precompute() == 1 + len(_reach(ab, (0, 1), s, 1)[1])
    assert sh.region_size() == len(set().union(*_reach(ab, (0, 1), s, 2)))
    # a swap is refused too; stopping either agent collides, so one of them steps aside:
    # (down, left) is the smallest of the one-change answers (down,left) (right,down) (right,right)
    s2 = ab.state_of_cells([(0, 0), (0, 1)])
    assert ShieldGame(ab).kstep(s2, 1).decide(0, s2, (RIGHT, LEFT)) == ((DOWN, LEFT), (True, False))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_plain_kstep_walks_into_a_dead_end_terminal_does_not(k):
    """On a conveyor staying is not always safe: the plain shield lets the agent onto the belt
    (the hazard is beyond its horizon), and a later shield then has no safe action."""
    ab = ConveyorAbstraction()
    start = ((0,),)
    plain = CentralizedShielding(ab, k)
    plain.reset(start)
    state, failed = start, False
    for _ in range(12):
        try:
            out, _ = plain.step(state, (RIGHT_C,))
        except ShieldError as e:
            assert "no safe joint action" in str(e)
            failed = True
            break
        (state,) = ab.successors(state, out)
        assert ab.is_safe(state)
    assert failed and state[0][0] in ab.belt
    trace = check_shielding(CentralizedShielding(ab, k), ab, [start], 10)
    assert trace is not None and trace[-1].executed is None

    term = CentralizedShielding(ab, k, terminal=True)
    assert check_shielding(term, ab, [start], 10) is None
    term.reset(start)
    state = start
    for _ in range(12):
        out, flags = term.step(state, (RIGHT_C,))
        (state,) = ab.successors(state, out)
    assert state == ((2,),)  # it waits in front of the belt


RIGHT_C = 2  # the conveyor's "right"
