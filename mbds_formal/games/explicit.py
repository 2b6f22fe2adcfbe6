"""The explicit-state reference solver: plain Python over networkx, no BDDs.

Used as the test oracle of the symbolic solvers, so it shares nothing with them
but the :class:`~mbds_formal.games.arena.GameSpec`: formulas are evaluated by
their own interpreter (:func:`eval_formula`), and GR(1) is solved by a
different algorithm, a reduction to a three-priority parity game (a counter over
the environment goals and one over the system goals; priority 2 when the system
counter wraps, 1 when only the environment counter wraps) solved by Zielonka's
recursive algorithm.

States are tuples of values in the order of ``spec.variables``.
"""

from __future__ import annotations

import itertools
import operator
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import networkx as nx

from mbds_formal.errors import GameError
from mbds_formal.games.arena import GameSpec
from mbds_formal.ltl.ast import (
    AP,
    Arith,
    BinOp,
    BoolDomain,
    Cmp,
    Const,
    Domain,
    EnumLit,
    Formula,
    Int,
    IntRange,
    Not,
    Term,
    UnOp,
    Var,
)
from mbds_formal.symbolic.context import Valuation, Value

__all__ = [
    "ExplicitGame",
    "eval_formula",
    "explicit_game",
    "explicit_safety",
    "explicit_bounded_safety",
    "explicit_gr1",
    "zielonka",
    "explicit_realizable",
    "explicit_attractor",
]

State = tuple[Value, ...]

_CMP = {
    "=": operator.eq,
    "!=": operator.ne,
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
}


def _values(d: Domain) -> list[Value]:
    if isinstance(d, BoolDomain):
        return [False, True]
    if isinstance(d, IntRange):
        return list(range(d.lo, d.hi + 1))
    return list(d.values)


def _term(t: Term, cur: Valuation, nxt: Valuation, primed: bool) -> Value:
    if isinstance(t, Int):
        return t.value
    if isinstance(t, EnumLit):
        if t.name in cur:
            return _term(Var(t.name), cur, nxt, primed)
        return t.name
    if isinstance(t, Var):
        name, pr = (t.name[:-1], True) if t.name.endswith("'") else (t.name, primed)
        env = nxt if pr else cur
        if name in env:
            v = env[name]
            return int(v) if isinstance(v, bool) else v
        if name in cur or name in nxt:
            raise GameError(f"value of {name} not given")
        return name  # an enum literal written as a bare identifier
    if isinstance(t, Arith):
        a, b = _term(t.lhs, cur, nxt, primed), _term(t.rhs, cur, nxt, primed)
        return a + b if t.op == "+" else a - b  # type: ignore[operator]
    if isinstance(t, UnOp) and t.op == "X":
        return _term(t.arg, cur, nxt, True)
    raise GameError(f"not a term: {t!r}")


def eval_formula(
    f: Formula, cur: Valuation, nxt: Valuation | None = None, primed: bool = False
) -> bool:
    """Truth value of a propositional formula over atoms at a state (and next state)."""
    nxt = nxt or {}
    if isinstance(f, Const):
        return f.value
    if isinstance(f, AP | Var):
        name, pr = (f.name[:-1], True) if f.name.endswith("'") else (f.name, primed)
        return bool((nxt if pr else cur)[name])
    if isinstance(f, Cmp):
        return bool(_CMP[f.op](_term(f.lhs, cur, nxt, primed), _term(f.rhs, cur, nxt, primed)))
    if isinstance(f, Not):
        return not eval_formula(f.arg, cur, nxt, primed)
    if isinstance(f, BinOp):
        a = eval_formula(f.lhs, cur, nxt, primed)
        b = eval_formula(f.rhs, cur, nxt, primed)
        return {
            "&": a and b,
            "|": a or b,
            "->": (not a) or b,
            "<->": a == b,
            "xor": a != b,
        }[f.op]
    if isinstance(f, UnOp) and f.op == "X":
        return eval_formula(f.arg, cur, nxt, True)
    raise GameError(f"not a state or transition formula: {f!r}")


@dataclass
class ExplicitGame:
    """A game with enumerated states and moves.

    Attributes:
        names: variable names, in state-tuple order.
        env_idx / sys_idx: positions of the env / sys variables in a state tuple.
        states: every valid state.
        env_moves: state -> list of next input tuples (env values only).
        sys_moves: (state, next inputs) -> list of next output tuples.
        env_goal / sys_goal: predicates on transitions (state, next inputs, next outputs).
    """

    names: list[str]
    env_idx: list[int]
    sys_idx: list[int]
    states: list[State]
    env_init: Callable[[State], bool]
    sys_init: Callable[[State], bool]
    env_moves: dict[State, list[tuple[Value, ...]]]
    sys_moves: dict[tuple[State, tuple[Value, ...]], list[tuple[Value, ...]]]
    env_goals: list[Callable[[State, State], bool]]
    sys_goals: list[Callable[[State, State], bool]]
    moore: bool
    init: str

    def join(self, xs: tuple[Value, ...], ys: tuple[Value, ...]) -> State:
        out: list[Value] = [None] * len(self.names)  # type: ignore[list-item]
        for k, v in zip(self.env_idx, xs, strict=True):
            out[k] = v
        for k, v in zip(self.sys_idx, ys, strict=True):
            out[k] = v
        return tuple(out)

    def valuation(self, s: State) -> Valuation:
        return dict(zip(self.names, s, strict=True))

    def successors(self, s: State) -> Iterable[tuple[tuple[Value, ...], list[State]]]:
        """For each env move: the list of next states the system may choose (Mealy view)."""
        for xs in self.env_moves[s]:
            yield xs, [self.join(xs, ys) for ys in self.sys_moves[(s, xs)]]


def explicit_game(spec: GameSpec) -> ExplicitGame:
    """Enumerate a :class:`GameSpec` (exponential: small games only)."""
    names = [n for n, _, _ in spec.variables]
    doms = [_values(d) for _, d, _ in spec.variables]
    env_idx = [k for k, (_, _, o) in enumerate(spec.variables) if o == "env"]
    sys_idx = [k for k, (_, _, o) in enumerate(spec.variables) if o == "sys"]
    states = [tuple(s) for s in itertools.product(*doms)]
    xs_all = list(itertools.product(*[doms[k] for k in env_idx]))
    ys_all = list(itertools.product(*[doms[k] for k in sys_idx]))

    def val(s: State) -> Valuation:
        return dict(zip(names, s, strict=True))

    def part(idx: list[int], vals: tuple[Value, ...]) -> Valuation:
        return {names[k]: v for k, v in zip(idx, vals, strict=True)}

    env_moves: dict[State, list[tuple[Value, ...]]] = {}
    sys_moves: dict[tuple[State, tuple[Value, ...]], list[tuple[Value, ...]]] = {}
    for s in states:
        cur = val(s)
        env_moves[s] = [
            xs
            for xs in xs_all
            if all(eval_formula(f, cur, part(env_idx, xs)) for f in spec.env_trans)
        ]
        for xs in xs_all:  # all inputs: Moore games need sys moves for every input
            nx_ = part(env_idx, xs)
            sys_moves[(s, xs)] = [
                ys
                for ys in ys_all
                if all(eval_formula(f, cur, {**nx_, **part(sys_idx, ys)}) for f in spec.sys_trans)
            ]

    def goal(f: Formula) -> Callable[[State, State], bool]:
        return lambda s, t: eval_formula(f, val(s), val(t))

    return ExplicitGame(
        names,
        env_idx,
        sys_idx,
        states,
        lambda s: eval_formula(spec.env_init, val(s)),
        lambda s: eval_formula(spec.sys_init, val(s)),
        env_moves,
        sys_moves,
        [goal(f) for f in spec.env_justice] or [lambda s, t: True],
        [goal(f) for f in spec.sys_justice] or [lambda s, t: True],
        spec.moore,
        spec.init,
    )


# ---------------------------------------------------------------- parity games


def zielonka(g: nx.DiGraph) -> tuple[set, set]:
    """Winning regions ``(W_even, W_odd)`` of a max-parity game.

    Nodes carry ``owner`` (0 = even player, 1 = odd) and ``prio``; every node
    must have a successor.
    """
    nodes = set(g.nodes)
    return _zielonka(g, nodes)


def _attr(g: nx.DiGraph, nodes: set, target: set, player: int) -> set:
    attr = set(target)
    count = {v: sum(1 for w in g.successors(v) if w in nodes) for v in nodes}
    queue = list(target)
    while queue:
        w = queue.pop()
        for v in g.predecessors(w):
            if v not in nodes or v in attr:
                continue
            if g.nodes[v]["owner"] == player:
                attr.add(v)
                queue.append(v)
            else:
                count[v] -= 1
                if count[v] == 0:
                    attr.add(v)
                    queue.append(v)
    return attr


def _zielonka(g: nx.DiGraph, nodes: set) -> tuple[set, set]:
    if not nodes:
        return set(), set()
    p = max(g.nodes[v]["prio"] for v in nodes)
    player = p % 2
    top = {v for v in nodes if g.nodes[v]["prio"] == p}
    a = _attr(g, nodes, top, player)
    w = _zielonka(g, nodes - a)
    if not w[1 - player]:
        res: list[set] = [set(), set()]
        res[player] = set(nodes)
        return res[0], res[1]
    b = _attr(g, nodes, w[1 - player], 1 - player)
    w2 = _zielonka(g, nodes - b)
    res = [set(), set()]
    res[1 - player] = w2[1 - player] | b
    res[player] = w2[player]
    return res[0], res[1]


SYS_WIN, ENV_WIN = ("sys-wins",), ("env-wins",)


def _parity_game(
    g: ExplicitGame, *, counters: bool, safe: set[State] | None = None
) -> tuple[nx.DiGraph, Callable[[State], object]]:
    """The game graph; with ``counters`` the GR(1) product with goal counters."""
    G = nx.DiGraph()
    G.add_node(SYS_WIN, owner=0, prio=2)
    G.add_edge(SYS_WIN, SYS_WIN)
    G.add_node(ENV_WIN, owner=0, prio=1)
    G.add_edge(ENV_WIN, ENV_WIN)
    n_e = len(g.env_goals) if counters else 1
    n_s = len(g.sys_goals) if counters else 1
    # all output tuples (for Moore), from the states themselves
    outs = sorted({tuple(s[k] for k in g.sys_idx) for s in g.states}, key=repr)
    seen: set = set()
    todo = [("S", s, i, j) for s in g.states for i in range(n_e) for j in range(n_s)]

    def trans_node(s: State, t: State, i: int, j: int) -> tuple:
        if safe is not None and t not in safe:
            return ENV_WIN
        if not counters:
            return ("T", t, 0, 0, 0)
        i2, j2, wrap_e, wrap_s = i, j, False, False
        if g.env_goals[i](s, t):
            i2 = (i + 1) % n_e
            wrap_e = i2 == 0
        if g.sys_goals[j](s, t):
            j2 = (j + 1) % n_s
            wrap_s = j2 == 0
        prio = 2 if wrap_s else (1 if wrap_e else 0)
        return ("T", t, i2, j2, prio)

    for node in todo:
        if node in seen:
            continue
        seen.add(node)
        _, s, i, j = node
        if safe is not None and s not in safe:
            G.add_node(node, owner=0, prio=0)
            G.add_edge(node, ENV_WIN)
            continue
        if not g.moore:
            G.add_node(node, owner=1, prio=0)
            if not g.env_moves[s]:
                G.add_edge(node, SYS_WIN)
            for xs in g.env_moves[s]:
                mid = ("I", s, i, j, xs)
                G.add_node(mid, owner=0, prio=0)
                G.add_edge(node, mid)
                ys_list = g.sys_moves[(s, xs)]
                if not ys_list:
                    G.add_edge(mid, ENV_WIN)
                for ys in ys_list:
                    t = g.join(xs, ys)
                    tn = trans_node(s, t, i, j)
                    _add_trans(G, tn)
                    G.add_edge(mid, tn)
        else:
            G.add_node(node, owner=0, prio=0)
            for ys in outs:
                mid = ("O", s, i, j, ys)
                G.add_node(mid, owner=1, prio=0)
                G.add_edge(node, mid)
                if not g.env_moves[s]:
                    G.add_edge(mid, SYS_WIN)
                for xs in g.env_moves[s]:
                    if ys in g.sys_moves[(s, xs)]:
                        tn = trans_node(s, g.join(xs, ys), i, j)
                        _add_trans(G, tn)
                        G.add_edge(mid, tn)
                    else:
                        G.add_edge(mid, ENV_WIN)
    return G, (lambda s: ("S", s, 0, 0))


def _add_trans(G: nx.DiGraph, tn: tuple) -> None:
    if tn in (SYS_WIN, ENV_WIN) or tn in G:
        return
    _, t, i, j, prio = tn
    G.add_node(tn, owner=0, prio=prio)
    G.add_edge(tn, ("S", t, i, j))


def explicit_gr1(g: ExplicitGame) -> set[State]:
    """The GR(1) winning region of the system (via the parity reduction)."""
    G, start = _parity_game(g, counters=True)
    w_sys, _ = zielonka(G)
    return {s for s in g.states if start(s) in w_sys}


def explicit_safety(g: ExplicitGame, safe: Iterable[State] | None = None) -> set[State]:
    """States from which the system can stay in ``safe`` forever (complement of an attractor)."""
    safe_set = set(g.states) if safe is None else set(safe)
    G, start = _parity_game(g, counters=False, safe=safe_set)
    lose = _attr(G, set(G.nodes), {ENV_WIN}, 1)
    return {s for s in g.states if start(s) not in lose}


def explicit_bounded_safety(
    g: ExplicitGame,
    k: int,
    safe: Iterable[State] | None = None,
    terminal: Iterable[State] | None = None,
) -> list[set[State]]:
    """Layers ``W_0 .. W_k`` by backward induction over the game tree (see ``bounded_safety``)."""
    safe_set = set(g.states) if safe is None else set(safe)
    w = set(safe_set) if terminal is None else safe_set & set(terminal)
    layers = [w]
    outs = sorted({tuple(s[k] for k in g.sys_idx) for s in g.states}, key=repr)
    for _ in range(k):
        prev = w
        new: set[State] = set()
        for s in safe_set:
            if not g.moore:
                ok = all(
                    any(g.join(xs, ys) in prev for ys in g.sys_moves[(s, xs)])
                    for xs in g.env_moves[s]
                )
            else:
                ok = any(
                    all(
                        ys in g.sys_moves[(s, xs)] and g.join(xs, ys) in prev
                        for xs in g.env_moves[s]
                    )
                    for ys in outs
                )
            if ok:
                new.add(s)
        w = new
        layers.append(w)
    return layers


def explicit_realizable(g: ExplicitGame, winning: set[State]) -> bool:
    """The initial-state check of the game's quantification mode on an explicit winning set."""
    init_states = [s for s in g.states if g.env_init(s) and g.sys_init(s)]
    if g.init == "forall":
        return all(s in winning for s in init_states)
    if g.init == "exists":
        return any(s in winning for s in init_states)
    # forall env-init inputs (over states satisfying env_init) exists sys-init output
    answered = {tuple(s[k] for k in g.env_idx) for s in g.states if g.sys_init(s) and s in winning}
    return all(tuple(s[k] for k in g.env_idx) in answered for s in g.states if g.env_init(s))


def explicit_attractor(g: ExplicitGame, target: Iterable[State]) -> set[State]:
    """States from which the system can force a visit to ``target`` (an environment that
    cannot move counts as reached, as in the symbolic ``cpre``)."""
    tgt = set(target)
    G, start = _parity_game(g, counters=False)
    goal = {start(s) for s in tgt} | {SYS_WIN}
    att = _attr(G, set(G.nodes), goal, 0)
    return {s for s in g.states if start(s) in att}
