"""The environment's counter-strategy against the explicit reference solver.

On random small games (Mealy and Moore, goals over transitions): the dual
fixpoint gives exactly the complement of the system's winning region, and the
counter-strategy wins from every state of it against every system move, which
is model-checked on the explicit closed loop; the printed trace ends in a dead
end of the system or in a loop that misses the blocked goal.
"""

from __future__ import annotations

import networkx as nx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.games.arena import GameSpec, build_game
from mbds_formal.games.counter import (
    CounterStrategy,
    counter_trace,
    env_winning_layers,
    env_winning_region,
    extract_counter_strategy,
)
from mbds_formal.games.explicit import ExplicitGame, explicit_game, explicit_gr1
from mbds_formal.games.gr1 import solve_gr1
from mbds_formal.games.slugs import parse_slugsin
from mbds_formal.ltl.ast import AP, Arith, BinOp, BoolDomain, Cmp, Const, Int, IntRange, Not, Var
from tests.conftest import BACKENDS
from tests.games.gamegen import VARS_FULL, VARS_SMALL, _atoms, _formulas, game_specs

from .conftest import corpus_dir

SETTINGS = settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))


def states(game, u, names):
    return {tuple(v[n] for n in names) for v in game.ctx.valuations(u, names)}


# ---------------------------------------------------------------- the closed-loop check


def closed_loop_problems(spec: GameSpec, cs: CounterStrategy, eg: ExplicitGame) -> list[str]:
    """Model-check ``cs`` from every state it claims against every legal system move.

    The closed loop has nodes ``(state, memory)`` and explores every input the
    strategy allows; a system without a legal answer ends the play (the
    environment wins it). The environment wins every infinite play iff no
    cycle avoids some assumption ``i`` (then every assumption holds infinitely
    often) and no cycle meets every system goal (then some goal holds only
    finitely often); both are checked on the strongly connected components.
    Moves, successors and goals are taken from the explicit game, so only the
    strategy's choices and memory come from the symbolic side.
    """
    g, ctx = cs.game, cs.game.ctx
    names = eg.names
    env_names = [names[k] for k in eg.env_idx]
    sys_names = [names[k] for k in eg.sys_idx]
    outs = sorted({tuple(s[k] for k in eg.sys_idx) for s in eg.states}, key=repr)
    region = set(states(g, cs.winning, names))
    loop = nx.DiGraph()
    todo = []
    problems: list[str] = []

    def visit(s, mem) -> tuple:
        node = (s, mem)
        if node not in loop:
            loop.add_node(node)
            todo.append(node)
        return node

    def allowed(mem, s, ys) -> set[tuple]:
        val = eg.valuation(s)
        yv = dict(zip(sys_names, ys, strict=True)) if ys is not None else None
        got = {tuple(x[n] for n in env_names) for x in cs.inputs(mem, val, yv)}
        # the symbolic relation allows the same inputs
        rel = cs.relations[mem[0]][mem[1]] & ctx.cube(val)
        if yv is not None:
            rel &= ctx.cube(yv, primed=True)
        vals = ctx.valuations(ctx.exist(g.sys_vars, rel, primed=True), env_names, primed=True)
        if {tuple(x[n] for n in env_names) for x in vals} != got:
            problems.append(f"relation and inputs() differ at {val} with memory {mem}")
        if not got:
            problems.append(f"no move at {val} with memory {mem}")
        bad = got - set(eg.env_moves[s])
        if bad:
            problems.append(f"illegal inputs {bad} at {val}")
        return got

    for s in region:
        visit(s, cs.initial_memory(eg.valuation(s)))
    while todo and not problems:
        node = todo.pop()
        s, mem = node
        moves: list[tuple] = []  # (inputs, outputs) pairs that continue the play
        if not eg.moore:
            for xs in sorted(allowed(mem, s, None), key=repr):
                moves += [(xs, ys) for ys in eg.sys_moves[(s, xs)]]  # none: a dead end
        else:
            for ys in outs:
                for xs in sorted(allowed(mem, s, ys), key=repr):
                    if ys in eg.sys_moves[(s, xs)]:  # else the system's output is illegal
                        moves.append((xs, ys))
        for xs, ys in moves:
            t = eg.join(xs, ys)
            if t not in region:
                problems.append(f"move {s} -> {t} leaves the environment's region")
                continue
            nxt = visit(t, cs.next_memory(mem, eg.valuation(s), eg.valuation(t)))
            env_ok = frozenset(i for i, f in enumerate(eg.env_goals) if f(s, t))
            sys_ok = frozenset(j for j, f in enumerate(eg.sys_goals) if f(s, t))
            loop.add_edge(node, nxt, env=env_ok, sys=sys_ok)
    if problems:
        return problems

    def cyclic(sub: nx.DiGraph, comp: set) -> bool:
        return len(comp) > 1 or any(sub.has_edge(a, a) for a in comp)

    for i in range(len(eg.env_goals)):
        sub = nx.DiGraph((a, b) for a, b, d in loop.edges(data=True) if i not in d["env"])
        for comp in nx.strongly_connected_components(sub):
            if cyclic(sub, comp):
                problems.append(f"a cycle through {len(comp)} nodes avoids assumption {i}")
    for comp in nx.strongly_connected_components(loop):
        if not cyclic(loop, comp):
            continue
        met: set[int] = set()
        for _, _, d in loop.subgraph(comp).edges(data=True):
            met |= d["sys"]
        if len(met) == len(eg.sys_goals):
            problems.append(f"a cycle through {len(comp)} nodes meets every system goal")
    return problems


# ---------------------------------------------------------------- random games


def _slow(name):
    """``name`` moves by at most one per step."""
    nxt, cur = Var(name + "'"), Var(name)
    return BinOp(
        "&", Cmp("<=", nxt, Arith("+", cur, Int(1))), Cmp(">=", nxt, Arith("-", cur, Int(1)))
    )


@st.composite
def liveness_specs(draw):
    """Games with at least one system goal, fewer dead ends, and variables that move slowly
    (so that the environment needs several steps to reach its goals)."""
    variables = draw(st.sampled_from([VARS_FULL, VARS_FULL, VARS_SMALL]))
    names = {n for n, _, _ in variables}
    cur = _atoms(variables, False, False)
    env_next = _atoms(variables, True, False)
    all_next = _atoms(variables, True, True)
    env_trans = draw(st.lists(_formulas(env_next, 3), max_size=1))
    sys_trans = draw(st.lists(_formulas(all_next, 3), max_size=2))
    if "n" in names and draw(st.booleans()):
        env_trans.append(_slow("n"))
    if draw(st.booleans()):
        sys_trans.append(_slow("k"))
    return GameSpec(
        variables,
        env_init=Const(True),
        sys_init=draw(st.one_of(st.just(Const(True)), _formulas(cur, 2))),
        env_trans=env_trans,
        sys_trans=sys_trans,
        env_justice=draw(st.lists(_formulas(st.one_of(cur, env_next), 3), max_size=2)),
        sys_justice=draw(st.lists(_formulas(st.one_of(cur, all_next), 3), min_size=1, max_size=3)),
        moore=draw(st.booleans()),
        init=draw(st.sampled_from(["forall_exists", "forall", "exists"])),
    )


SPECS = st.one_of(game_specs(moore=None), liveness_specs())


@SETTINGS
@given(SPECS, st.sampled_from(BACKENDS))
def test_env_region_is_the_complement(spec, backend):
    """(a) The dual fixpoint is the complement of both GR(1) solvers' regions; the
    layers bounded by a known region are the same."""
    game = build_game(spec, backend)
    names = [n for n, _, _ in spec.variables]
    eg = explicit_game(spec)
    res = solve_gr1(game)
    layers = env_winning_layers(game)
    env = layers[-1].region if layers else game.bdd.false
    assert env == game.state_invariant & ~res.winning
    assert states(game, env, names) == set(eg.states) - explicit_gr1(eg)
    assert env_winning_region(game) == env
    bounded = env_winning_layers(game, region=env)
    assert [(lay.below, lay.region, lay.vs, lay.us) for lay in bounded] == [
        (lay.below, lay.region, lay.vs, lay.us) for lay in layers
    ]
    for lay in layers:
        assert lay.below <= lay.region
        for v, us in zip(lay.vs, lay.us, strict=True):
            for it in us:
                assert v <= (it[-1] if it else game.bdd.false)
                assert all(a <= b for a, b in zip(it, it[1:], strict=False))


@SETTINGS
@given(SPECS, st.sampled_from(BACKENDS))
def test_counter_strategy_wins_and_trace(spec, backend):
    """(b) The counter-strategy wins from its whole region against every system move;
    (c) on unrealizable games the trace ends in a dead end or a loop."""
    game = build_game(spec, backend)
    res = solve_gr1(game)
    cs = extract_counter_strategy(res)
    assert cs.winning == game.state_invariant & ~res.winning
    assert closed_loop_problems(spec, cs, explicit_game(spec)) == []
    text = counter_trace(res, max_steps=500)  # more than (state, memory) pairs: it must end
    if res.realizable:
        assert text == ""
        return
    lines = text.splitlines()
    assert lines[0] == "counter-strategy (environment wins):"
    assert len(lines) >= 2
    if len(lines) > 3:  # a play was printed
        last = lines[-1]
        assert "system has no legal move" in last or "forever; system goal" in last, text
    # early unrealizability detection leaves an incomplete region: the trace recomputes it
    early = solve_gr1(game, early_unrealizable=True)
    assert counter_trace(early, max_steps=500) == text


# ---------------------------------------------------------------- hand-made games

# the system may grant only when requested; it must grant and release infinitely
# often; the environment need only leave req false infinitely often, so it never requests
GRANT = GameSpec(
    variables=[("req", BoolDomain(), "env"), ("grant", BoolDomain(), "sys")],
    sys_trans=[BinOp("->", AP("grant'"), AP("req'"))],
    env_justice=[Not(AP("req"))],
    sys_justice=[Not(AP("grant")), AP("grant")],
)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("moore", [False, True])
def test_liveness_trace_names_blocked_goal(backend, moore):
    spec = GameSpec(**{**GRANT.__dict__, "moore": moore})
    game = build_game(spec, backend)
    res = solve_gr1(game)
    assert not res.realizable
    cs = extract_counter_strategy(res)
    assert cs.winning == game.state_invariant  # the environment wins everywhere
    assert closed_loop_problems(spec, cs, explicit_game(spec)) == []
    text = counter_trace(res)
    assert "initial inputs: req=0 (no winning initial outputs)" in text
    assert "the environment blocks system goal 1" in text
    assert "system goal 1 never holds on the loop" in text
    assert "repeats forever" in text
    assert "no legal move" not in text
    arrow = "--sys grant=0, env req=0-->" if moore else "--env req=0, sys grant=0-->"
    assert arrow in text
    # compact form: the first state in full, then only the changes
    lines = counter_trace(res, wide=1).splitlines()
    assert lines[-3].endswith("(moves list only the variables that change):")
    change = "--sys (no change), env (no change)-->" if moore else "--env (no change), sys"
    assert lines[-2].startswith("  0: req=0, grant=0  " + change)
    assert lines[-1].startswith("  1: back at step 0: step 0 repeats forever")


def test_liveness_loop_over_several_steps(backend):
    """A loop of two steps on which the environment meets both its assumptions."""
    # the environment must toggle t; the system may set g only when t' is true, and
    # must eventually have g' & !t' in one step, which the environment's toggling
    # does not prevent, but its second goal g & e needs e, which the environment keeps false
    spec = GameSpec(
        variables=[
            ("t", BoolDomain(), "env"),
            ("e", BoolDomain(), "env"),
            ("g", BoolDomain(), "sys"),
        ],
        env_trans=[BinOp("<->", AP("t'"), Not(AP("t"))), Not(AP("e'"))],
        env_init=Not(AP("e")),
        sys_trans=[BinOp("->", AP("g'"), AP("t'"))],
        env_justice=[AP("t"), Not(AP("t"))],
        sys_justice=[AP("t"), BinOp("&", AP("g"), AP("e"))],
    )
    game = build_game(spec, backend)
    res = solve_gr1(game)
    assert not res.realizable
    text = counter_trace(res)
    assert "the environment blocks system goal 1" in text
    assert "back at step 1: steps 1..2 repeat forever; system goal 1 never holds" in text
    assert "environment assumption 0 met" in text or "environment assumption 1 met" in text


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("moore", [False, True])
def test_counter_strategy_alternates_assumptions(backend, moore):
    """The environment must visit n = 0 and n = 2 by turns while avoiding the system's goal
    n = 1: a strategy that stayed with one assumption would lose (found by the closed loop)."""
    n = Var("n")
    spec = GameSpec(
        variables=[("n", IntRange(0, 2), "env"), ("s", BoolDomain(), "sys")],
        env_justice=[Cmp("=", n, Int(0)), Cmp("=", n, Int(2))],
        sys_justice=[Cmp("=", n, Int(1))],
        moore=moore,
    )
    game = build_game(spec, backend)
    res = solve_gr1(game)
    cs = extract_counter_strategy(res)
    assert cs.winning == game.state_invariant
    assert closed_loop_problems(spec, cs, explicit_game(spec)) == []
    text = counter_trace(res)
    assert "environment assumption 0 met" in text and "environment assumption 1 met" in text
    assert "system goal 0 never holds on the loop, every environment assumption holds" in text
    assert counter_trace(res, max_steps=2).splitlines()[-1].endswith("... (cut after 2 steps)")


@pytest.mark.parametrize("backend", BACKENDS)
def test_dead_end_trace_and_init_modes(backend):
    """Safety: the environment drives the system into a state where it cannot move."""
    # after e' the system must move to k = 3, and from k = 3 it has no answer to e'
    spec = GameSpec(
        variables=[("e", BoolDomain(), "env"), ("k", IntRange(1, 3), "sys")],
        sys_init=Cmp("=", Var("k"), Int(1)),
        sys_trans=[
            BinOp("->", AP("e'"), Cmp("=", Var("k'"), Int(3))),
            BinOp("->", Cmp("=", Var("k"), Int(3)), Not(AP("e'"))),
        ],
    )
    for init in ("forall_exists", "forall", "exists"):
        game = build_game(GameSpec(**{**spec.__dict__, "init": init}), backend)
        res = solve_gr1(game)
        assert not res.realizable
        text = counter_trace(res)
        assert text.splitlines()[-1].endswith("system has no legal move"), text
        first = text.splitlines()[1]
        if init == "forall_exists":
            assert first == "  initial inputs: e=0 (no winning initial outputs)"
        elif init == "forall":
            assert first.startswith("  initial state: e=0, k=1")
        else:
            assert first == "  no initial state satisfying env_init & sys_init is winning"
        assert "blocks system goal" not in text  # no system goals: nothing to block


def test_realizable_and_empty(backend):
    spec = GameSpec(variables=[("a", BoolDomain(), "env")], sys_justice=[Const(True)])
    res = solve_gr1(build_game(spec, backend))
    assert res.realizable and counter_trace(res) == ""
    assert extract_counter_strategy(res).layers == []


def test_genbuf_without_assumptions():
    """genbuf_5 without its environment liveness: the environment idles and blocks a goal."""
    path = corpus_dir() / "genbuf_5.slugsin"
    text = path.read_text()
    head, rest = text.split("[ENV_LIVENESS]")
    game = parse_slugsin(head + "[SYS_LIVENESS]" + rest.split("[SYS_LIVENESS]")[1])
    res = solve_gr1(game)
    assert not res.realizable
    trace = counter_trace(res).splitlines()
    assert "(moves list only the variables that change)" in trace[3]
    assert "never holds on the loop, the environment has no liveness assumptions" in trace[-1]
