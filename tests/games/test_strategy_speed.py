"""The symbolic strategy: built from the solver's layers without recomputing them, ranks that
partition the winning region, the per-goal relation built on request, and the explicit size guard.

The closed-loop checks of the strategy itself (every output it allows, against the arena
and the explicit oracle) are in ``test_oracle.py``; here the relation BDD a user asks for is
model-checked the same way.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.errors import GameError
from mbds_formal.games.arena import build_game
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import parse_slugsin, read_slugsin
from mbds_formal.games.strategy import (
    SymbolicStrategy,
    check_strategy,
    enumerate_strategy,
    extract_strategy,
)
from tests.conftest import BACKENDS
from tests.games.conftest import corpus_dir
from tests.games.gamegen import game_specs

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))


def _states(game, u):
    names = game.env_vars + game.sys_vars
    return list(game.ctx.valuations(u, names))


@SETTINGS
@given(game_specs(moore=None, small=True), st.sampled_from(BACKENDS))
def test_ranks_partition_and_relation_agrees(spec, backend):
    """Ranks are disjoint and cover the winning region; the one-BDD relation of each goal
    offers exactly the outputs of the per-state product, and is itself winning."""
    game = build_game(spec, backend)
    res = solve_gr1(game)
    strat = extract_strategy(res)
    bdd, ctx = game.bdd, game.ctx
    for ranks in strat.ranks:
        union = bdd.false
        for u in ranks:
            assert u != bdd.false
            assert u & union == bdd.false  # disjoint
            union |= u
        assert union == res.winning
    for j in range(len(strat.ranks)):
        rel = strat.relation(j)
        assert strat.relation(j) == rel  # built once
        for val in _states(game, res.winning):
            assert strat.rank(j, val) is not None
            for xs in strat.env_moves(val):
                u = rel & ctx.cube(val) & ctx.cube(xs, primed=True)
                want = list(ctx.valuations(u, game.sys_vars, primed=True))
                got = strat.outputs(j, val, xs)
                assert sorted(map(sorted_items, got)) == sorted(map(sorted_items, want))
                first = strat.output(j, val, xs)
                assert first == (got[0] if got else None)
    # the materialized relations alone, as a strategy with one rank per goal, are winning
    whole = SymbolicStrategy(
        game,
        res.winning,
        [[res.winning] for _ in strat.ranks],
        [[strat.relation(j)] for j in range(len(strat.ranks))],
    )
    problems = check_strategy(whole)
    if res.realizable:
        assert problems == [], problems
    elif _states(game, res.winning):
        assert all("initial condition" in p for p in problems), problems


def sorted_items(d):
    return tuple(sorted(d.items()))


def _boom(name):
    def boom(*a, **k):
        raise AssertionError(f"{name} called during strategy extraction")

    return boom


def _forbid(monkeypatch, obj, name):
    monkeypatch.setattr(obj, name, _boom(name))


@pytest.mark.parametrize("instance", ["genbuf_2", "genbuf_5", "synt15_5"])
def test_mealy_extraction_quantifies_nothing(instance, monkeypatch):
    """The strategy comes from the kept layers: no cpre, no relational product, no
    conjunction with the transition relation (that is what made it slower than the
    winning set); the strategy is still winning in closed loop."""
    game = read_slugsin(corpus_dir() / f"{instance}.slugsin")
    res = solve_gr1(game)
    assert res.realizable
    with monkeypatch.context() as m:
        _forbid(m, type(game), "cpre")
        _forbid(m, game.sys_rel, "and_exists")
        _forbid(m, game.env_rel, "and_exists")
        m.setattr(type(game.sys_rel), "monolithic", property(_boom("monolithic")))
        strat = extract_strategy(res)
    assert sum(len(r) for r in strat.ranks) > len(strat.ranks)  # the layers are used
    for ranks in strat.ranks:
        union = game.bdd.false
        for u in ranks:
            union |= u
        assert union == res.winning
    if instance == "genbuf_2":  # the larger ones' closed loops are too large for a test
        assert enumerate_strategy(strat).number_of_nodes() > 0
        assert check_strategy(strat, max_nodes=20_000) == []


FREE = "[INPUT]\na\n[OUTPUT]\nb\n[SYS_LIVENESS]\nb'\n"
"""A free input and one output the system must set infinitely often: four initial states."""


def test_explicit_size_guard():
    game = parse_slugsin(FREE)
    strat = extract_strategy(solve_gr1(game))
    graph = enumerate_strategy(strat)
    n = graph.number_of_nodes()
    assert n >= 2
    with pytest.raises(GameError, match=f"more than {n - 1} nodes.*--max-nodes"):
        enumerate_strategy(strat, max_nodes=n - 1)
    assert enumerate_strategy(strat, max_nodes=n).number_of_nodes() == n


def test_incomplete_result_is_refused():
    game = parse_slugsin("[OUTPUT]\nb\n[SYS_TRANS]\n& b' ! b'\n")
    res = solve_gr1(game, early_unrealizable=True)
    assert not res.complete
    with pytest.raises(GameError, match="solve again without it"):
        extract_strategy(res)
