"""The product game A^S x A^e against an explicit product, on random gridworlds and specs.

The symbolic side is :class:`~mbds_formal.shields.kstep.ShieldGame` (invariants as state
predicates, one-step formulas as transition flags, the other obligations as automaton
variables whose guards are substituted by the atoms' BDDs). The oracle builds the product
explicitly: the abstraction's ``successors``/``is_safe``, and *every* obligation stepped
through its explicit automaton (invariants and one-step formulas included), solved by a
plain recursion over the bounded layers. They share only the automata themselves, which
the automata tests check against MONA.
"""

from __future__ import annotations

import functools
import itertools

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mbds_formal.envs.abstraction import joint_actions
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import Cmp, Formula, Int, IntRange, Pos, Var
from mbds_formal.ltl.classify import is_syntactic_safety
from mbds_formal.ltl.spec import Spec, SpecFormula, Variable
from mbds_formal.shields.kstep import ShieldGame
from mbds_formal.shields.obligations import compile_spec
from tests.shields.helpers import small_maps, starts
from tests.strategies import safety_formulas

CASES = 1000
"""Random (map, spec, k) product games per run (the issue asks for at least 1000 in CI)."""


def position_atoms(n_agents: int, n_cells: int) -> st.SearchStrategy[Formula]:
    cells = st.integers(0, n_cells - 1)
    agents = st.integers(0, n_agents - 1)
    one = st.builds(
        lambda i, op, c: Cmp(op, Var(f"pos{i}"), Int(c)),
        agents,
        st.sampled_from(["=", "!="]),
        cells,
    )
    if n_agents < 2:
        return one
    pair = st.builds(lambda op: Cmp(op, Var("pos0"), Var("pos1")), st.sampled_from(["=", "!="]))
    return st.one_of(one, one, pair)


def make_spec(n_agents: int, n_cells: int, formulas: list[Formula]) -> Spec:
    where = Pos(1, 1, "<random>")
    variables = {
        f"pos{i}": Variable(f"pos{i}", IntRange(0, n_cells - 1), "output", where, "pos", i)
        for i in range(n_agents)
    }
    fs = [SpecFormula(f"g{m}", "guarantee", f, where) for m, f in enumerate(formulas)]
    return Spec("<random>", variables=variables, formulas=fs)


def explicit_tables(ab, obligations, builtin, origin, memory, k, terminal):
    """Per time t, the safe joint actions of every reachable product state (explicitly)."""
    acts = joint_actions(ab)
    monitors = [o for o in obligations if o.kind == "monitor"]
    others = [o for o in obligations if o.kind != "monitor"]

    def val(s):
        return ab.valuation(s)

    def safe(s, qm):
        if builtin and not ab.is_safe(s):
            return False
        if any(o.violated(q) for o, q in zip(monitors, qm, strict=True)):
            return False
        return not any(o.violated(o.start(val(s))) for o in others)

    def tsafe(s, a, t):
        if builtin and not ab.is_safe_transition(s, a, t):
            return False
        return not any(o.violated(o.step(o.start(val(s)), val(t))) for o in others)

    def succ(s, qm, a):
        for t in sorted(ab.successors(s, a)):
            yield t, tuple(o.step(q, val(t)) for o, q in zip(monitors, qm, strict=True))

    term = None
    if terminal:  # the controlled invariant of the whole product, by a greatest fixpoint
        cells = range(ab.n_cells)
        qs = [range(o.automaton.num_states) for o in monitors]
        xs = {
            (tuple((c,) for c in cs), qm)
            for cs in itertools.product(cells, repeat=ab.n_agents)
            for qm in itertools.product(*qs)
        }
        win = {x for x in xs if safe(*x)}
        while True:
            keep = {
                (s, qm)
                for s, qm in win
                if any(
                    all(tsafe(s, a, t) and (t, q2) in win for t, q2 in succ(s, qm, a)) for a in acts
                )
            }
            if keep == win:
                break
            win = keep
        term = win

    @functools.cache
    def ok(s, qm, j):
        if not safe(s, qm):
            return False
        if j == 0:
            return term is None or (s, qm) in term
        return any(
            all(tsafe(s, a, t) and ok(t, q2, j - 1) for t, q2 in succ(s, qm, a)) for a in acts
        )

    tables = []
    layer = {(origin, memory)}
    for t in range(k):
        table = {}
        for s, qm in layer:
            table[(s, qm)] = (
                frozenset(
                    a
                    for a in acts
                    if all(tsafe(s, a, x) and ok(x, q2, k - t - 1) for x, q2 in succ(s, qm, a))
                )
                if safe(s, qm)
                else frozenset()
            )
        tables.append(table)
        layer = {x for s, qm in layer for a in acts for x in succ(s, qm, a)}
    return tables


@settings(
    max_examples=CASES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(data=st.data())
def test_product_game_equals_explicit_product(data):
    grid = data.draw(small_maps(min_free=3), label="map")
    n = data.draw(st.sampled_from([1, 2, 2, 2, 3]), label="agents")
    assume(len(grid.free_cells) >= n)
    ab = GridworldAbstraction(grid, n)
    atoms = position_atoms(n, ab.n_cells)
    fs = data.draw(st.lists(safety_formulas(atoms, max_leaves=4), min_size=1, max_size=2))
    assume(all(is_syntactic_safety(f) for f in fs))
    try:
        compiled = compile_spec(make_spec(n, ab.n_cells, fs), ab)
    except ShieldError:
        assume(False)  # an instance that is constantly false
        return
    builtin = data.draw(st.booleans(), label="builtin")
    terminal = data.draw(st.booleans(), label="terminal") and n == 1
    k = data.draw(st.integers(1, 3 if n < 3 else 2), label="k")
    origin = ab.state_of_cells(data.draw(starts(grid, n), label="start"))
    game = ShieldGame(ab, spec=compiled, builtin=builtin)
    memory = tuple(o.start(ab.valuation(origin)) for o in game.monitors)
    sh = game.kstep(origin, k, terminal=terminal, memory=memory)
    want = explicit_tables(ab, game.obligations, builtin, origin, memory, k, terminal)
    ctx = game.ctx
    for t in range(k):
        got_states = set()
        for v in ctx.valuations(sh.reach[t], game.product_vars):
            s = tuple((v[f"pos{i}"],) for i in range(n))
            qm = tuple(int(v[name]) for name in game.monitor_vars)
            got_states.add((s, qm))
            assert sh.allowed(t, s, qm) == want[t][(s, qm)], (t, s, qm, fs)
        assert got_states == set(want[t]), (t, fs)
