"""Symbolic solvers against the explicit reference solver on random small games.

The oracle (``mbds_formal.games.explicit``) shares only the AST with the
symbolic engine: its own formula interpreter, enumerated moves, and GR(1) by a
parity-game reduction solved with Zielonka's algorithm.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.games.arena import GameSpec, build_game
from mbds_formal.games.explicit import (
    eval_formula,
    explicit_attractor,
    explicit_bounded_safety,
    explicit_game,
    explicit_gr1,
    explicit_realizable,
    explicit_safety,
)
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.safety import attractor, bounded_safety, safety_winning
from mbds_formal.games.strategy import check_strategy, enumerate_strategy, extract_strategy
from mbds_formal.ltl.ast import AP, BoolDomain, Cmp, Const, Int, IntRange, Not, Var
from tests.conftest import BACKENDS
from tests.games.gamegen import game_specs

# 200 random games per property (about 800 in this file): the oracle suite CI runs
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
SAFE = Cmp("<=", Var("k"), Int(3))


def states(game, u, names):
    return {tuple(v[n] for n in names) for v in game.ctx.valuations(u, names)}


@SETTINGS
@given(game_specs(moore=None), st.sampled_from(BACKENDS), st.booleans())
def test_gr1_matches_explicit(spec, backend, recycle):
    """Same winning region and verdict; every strategy passes the closed-loop check."""
    game = build_game(spec, backend)
    res = solve_gr1(game, recycle=recycle)
    eg = explicit_game(spec)
    want = explicit_gr1(eg)
    names = [n for n, _, _ in spec.variables]
    got = states(game, res.winning, names)
    assert got == want, got ^ want
    assert res.realizable == explicit_realizable(eg, want)
    strat = extract_strategy(res)
    problems = check_strategy(strat)
    if res.realizable:
        assert not problems, problems
        enumerate_strategy(strat)  # the determinised machine exists from every initial state
    elif got:
        # the strategy is winning from every state of the winning region
        assert all("initial condition" in p for p in problems), problems


@SETTINGS
@given(game_specs(moore=None), st.sampled_from(BACKENDS))
def test_early_unrealizable_keeps_verdict(spec, backend):
    game = build_game(spec, backend)
    full = solve_gr1(game)
    early = solve_gr1(game, early_unrealizable=True)
    assert early.realizable == full.realizable
    assert full.winning <= early.winning


@SETTINGS
@given(
    game_specs(moore=None, liveness=False),
    st.sampled_from(BACKENDS),
    st.integers(0, 4),
    st.booleans(),
)
def test_safety_and_bounded_safety_match_explicit(spec, backend, k, with_terminal):
    game = build_game(spec, backend)
    eg = explicit_game(spec)
    names = [n for n, _, _ in spec.variables]
    safe = game.ctx.compile(SAFE)
    esafe = {s for s in eg.states if eval_formula(SAFE, eg.valuation(s))}
    win = safety_winning(game, safe)
    ewin = explicit_safety(eg, esafe)
    assert states(game, win, names) == ewin
    layers = bounded_safety(game, k, safe, win if with_terminal else None)
    elayers = explicit_bounded_safety(eg, k, esafe, ewin if with_terminal else None)
    assert len(layers) == k + 1
    assert [states(game, u, names) for u in layers] == elayers
    for a, b in zip(layers, layers[1:], strict=False):  # W_0 ⊇ W_1 ⊇ ... ⊇ W_k
        assert b <= a
    # the safety region is where the bounded layers converge, and it is inside each layer
    for u in layers:
        assert win <= u
    # GR(1) without goals is the safety game
    assert solve_gr1(game).winning == safety_winning(game)


@SETTINGS
@given(game_specs(moore=None, liveness=False), st.sampled_from(BACKENDS))
def test_attractor_matches_explicit(spec, backend):
    game = build_game(spec, backend)
    eg = explicit_game(spec)
    names = [n for n, _, _ in spec.variables]
    target = game.ctx.compile(SAFE)
    etarget = {s for s in eg.states if eval_formula(SAFE, eg.valuation(s))}
    assert states(game, attractor(game, ~target), names) == explicit_attractor(
        eg, set(eg.states) - etarget
    )


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("goal", [Const(False), Not(Cmp("=", Var("n"), Var("n")))])
@pytest.mark.parametrize("recycle", [True, False])
def test_env_deadlock_with_unreachable_goal(backend, goal, recycle):
    """Regression (found by Hypothesis): where the environment has no legal move the
    system wins, even when its goal is empty, because cpre(false) is not empty."""
    spec = GameSpec(
        variables=[
            ("e", BoolDomain(), "env"),
            ("n", IntRange(0, 2), "env"),
            ("s", BoolDomain(), "sys"),
            ("k", IntRange(0, 4), "sys"),
        ],
        env_init=AP("e"),
        sys_init=AP("e"),
        env_trans=[AP("e")],  # the environment must keep e true; from e = false it cannot move
        sys_trans=[],
        env_justice=[],
        sys_justice=[goal],
        moore=False,
        init="forall_exists",
    )
    game = build_game(spec, backend)
    res = solve_gr1(game, recycle=recycle)
    want = explicit_gr1(explicit_game(spec))
    assert len(want) == 30  # the e = false states
    assert states(game, res.winning, [n for n, _, _ in spec.variables]) == want
    assert not res.realizable
