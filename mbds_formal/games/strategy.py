"""Strategies of GR(1) games: a symbolic Mealy machine, explicit enumeration, export, checking.

The symbolic strategy has the goal counter ``j`` as its memory and one relation
``strategy_j(x, y, x', y')`` per goal (Bloem et al., JCSS 2012, Sect. 5; the
construction slugs uses): for each state and next input, the moves of the
first ``Y``/``X`` layer that offers one, in layer order, so that every move
either reaches goal ``j``, descends a ``Y`` layer, or stays in an ``X`` fixpoint
that falsifies an environment goal. The counter moves on when the transition
satisfies goal ``j`` (and skips goals satisfied by the same transition, slugs'
stuttering avoidance).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass

import networkx as nx

from mbds_formal.errors import GameError
from mbds_formal.games.arena import GR1Game
from mbds_formal.games.gr1 import GR1Result
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, Valuation

__all__ = [
    "SymbolicStrategy",
    "extract_strategy",
    "enumerate_strategy",
    "strategy_to_slugs_json",
    "strategy_to_json",
    "strategy_to_dot",
    "check_strategy",
]


@dataclass
class SymbolicStrategy:
    """A Mealy machine with memory ``0 .. len(relations)-1`` (the goal being pursued)."""

    game: GR1Game
    winning: StateBDD
    relations: list[BDDNode]

    @property
    def initial(self) -> StateBDD:
        """Initial states of the closed loop: ``env_init & sys_init & winning``."""
        g = self.game
        return g.env_init & g.sys_init & self.winning & g.state_invariant

    def outputs(self, memory: int, state: Valuation, inputs: Valuation) -> list[Valuation]:
        """Every next output valuation the strategy allows (from ``state`` on next ``inputs``)."""
        g, ctx = self.game, self.game.ctx
        u = self.relations[memory] & ctx.cube(state) & ctx.cube(inputs, primed=True)
        return list(ctx.valuations(u, g.sys_vars, primed=True))

    def next_memory(self, memory: int, state: Valuation, nxt: Valuation) -> int:
        """The goal pursued after the transition ``state -> nxt``."""
        g = self.game
        goals = g.goals
        j = memory
        for _ in range(len(goals)):
            if g.holds(goals[j], state, nxt):
                j = (j + 1) % len(goals)
            else:
                break
        return j

    def env_moves(self, state: Valuation) -> list[Valuation]:
        """The next inputs the environment may pick in ``state``."""
        g, ctx = self.game, self.game.ctx
        u = g.env_rel.monolithic & ctx.cube(state)
        return list(ctx.valuations(u, g.env_vars, primed=True))


def extract_strategy(result: GR1Result) -> SymbolicStrategy:
    """Build the symbolic Mealy strategy from a solved (realizable or not) game.

    Raises:
        GameError: the result is not complete (early unrealizability detection).
    """
    if not result.complete:
        raise GameError("the winning region is incomplete (solved with early_unrealizable)")
    g, ctx, bdd = result.game, result.game.ctx, result.game.bdd
    z = result.winning
    zp = ctx.prime(z)
    rho_s = g.sys_rel.monolithic
    rho_e = g.env_rel.monolithic
    ybits = g.sys_rel.qvars
    xbits = g.env_rel.qvars
    rels: list[BDDNode] = []
    for j, goal in enumerate(g.goals):
        live = goal & zp
        covered = bdd.false
        strat = bdd.false
        for layer in result.layers[j]:
            start = live | ctx.prime(layer.y)
            for i, x in enumerate(layer.xs):
                paths = rho_s & (start | (~g.assumptions[i] & ctx.prime(x)))
                if g.moore:  # the system commits to y' before seeing x'
                    paths = bdd.forall(xbits, ~rho_e | paths)
                new = bdd.exist(ybits, paths) & ~covered & z
                strat |= new & paths
                covered |= new
        rels.append(strat)
    return SymbolicStrategy(g, z, rels)


def _key(ctx, names: list[str], val: Valuation) -> tuple:
    return tuple(val[n] for n in names)


def enumerate_strategy(strategy: SymbolicStrategy, *, max_nodes: int = 100_000) -> nx.DiGraph:
    """The explicit Mealy machine reachable from the initial states (one output per input).

    Nodes are integers with attributes ``state`` (valuation), ``rank`` (goal) and
    ``initial``; edges carry ``inputs`` and ``outputs``.

    Raises:
        GameError: more than ``max_nodes`` nodes, or a state without a move.
    """
    g, ctx = strategy.game, strategy.game.ctx
    names = g.env_vars + g.sys_vars
    graph = nx.DiGraph()
    ids: dict[tuple, int] = {}
    todo: deque[tuple] = deque()

    def node(val: Valuation, rank: int, initial: bool = False) -> int:
        key = (_key(ctx, names, val), rank)
        if key not in ids:
            if len(ids) >= max_nodes:
                raise GameError(f"the explicit strategy has more than {max_nodes} nodes")
            ids[key] = len(ids)
            graph.add_node(ids[key], state=dict(val), rank=rank, initial=initial)
            todo.append(key)
        return ids[key]

    for val in ctx.valuations(strategy.initial, names):
        node(val, 0, True)
    while todo:
        key = todo.popleft()
        n = ids[key]
        val, rank = graph.nodes[n]["state"], key[1]
        for xs in strategy.env_moves(val):
            outs = strategy.outputs(rank, val, xs)
            if not outs:
                raise GameError(f"strategy has no move from {val} on input {xs}")
            nxt = {**xs, **outs[0]}
            m = node(nxt, strategy.next_memory(rank, val, nxt))
            graph.add_edge(n, m, inputs=xs, outputs=outs[0])
    return graph


def _bits_of(ctx, names: list[str], val: Valuation) -> list[int]:
    out: list[int] = []
    for n in names:
        v = ctx.vars[n]
        code = v.encode(val[n])
        out.extend((code >> k) & 1 for k in range(len(v.bits)))
    return out


def strategy_to_slugs_json(strategy: SymbolicStrategy, graph: nx.DiGraph) -> str:
    """The explicit strategy in slugs' ``--explicitStrategy --jsonOutput`` schema."""
    g, ctx = strategy.game, strategy.game.ctx
    names = g.env_vars + g.sys_vars
    doc = {
        "version": 0,
        "slugs": "0.0.1",
        "variables": ctx.bits(names),
        "nodes": {
            str(n): {
                "rank": d["rank"],
                "state": _bits_of(ctx, names, d["state"]),
                "trans": sorted(graph.successors(n)),
            }
            for n, d in graph.nodes(data=True)
        },
    }
    return json.dumps(doc, indent=1) + "\n"


def strategy_to_json(strategy: SymbolicStrategy, graph: nx.DiGraph) -> str:
    """The explicit strategy with domain values (our own, self-describing schema)."""
    g = strategy.game
    doc = {
        "format": "mbds-strategy",
        "version": 1,
        "inputs": g.env_vars,
        "outputs": g.sys_vars,
        "nodes": [
            {
                "id": n,
                "rank": d["rank"],
                "initial": d["initial"],
                "state": d["state"],
                "trans": sorted(graph.successors(n)),
            }
            for n, d in graph.nodes(data=True)
        ],
    }
    return json.dumps(doc, indent=1) + "\n"


def strategy_to_dot(strategy: SymbolicStrategy, graph: nx.DiGraph) -> str:
    """The explicit strategy as a Graphviz digraph."""

    def fmt(val: Valuation) -> str:
        return ", ".join(f"{k}={int(v) if isinstance(v, bool) else v}" for k, v in val.items())

    lines = ["digraph strategy {", "  node [shape=box];"]
    for n, d in graph.nodes(data=True):
        style = ", peripheries=2" if d["initial"] else ""
        label = f"{n} (goal {d['rank']})\\n{fmt(d['state'])}"
        lines.append(f'  {n} [label="{label}"{style}];')
    for a, b, d in graph.edges(data=True):
        lines.append(f'  {a} -> {b} [label="{fmt(d["inputs"])}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def check_strategy(strategy: SymbolicStrategy, *, max_nodes: int = 200_000) -> list[str]:
    """Model-check the closed loop of ``strategy`` against every environment move.

    Explores every output the strategy allows (not one choice) from every
    initial state and checks: every reached state is winning; every input the
    environment may give has an answer, and every answer satisfies the system's
    transition relation; and no cycle satisfies all environment goals while
    missing a system goal (for each goal ``j``, no strongly connected component
    of the transitions falsifying ``j`` contains transitions satisfying every
    environment goal).

    Returns:
        Problems found, as messages (empty: the strategy is winning).
    """
    g, ctx = strategy.game, strategy.game.ctx
    names = g.env_vars + g.sys_vars
    problems: list[str] = []
    loop = nx.MultiDiGraph()
    todo: deque[tuple] = deque()
    seen: set[tuple] = set()

    def visit(val: Valuation, rank: int) -> tuple:
        key = (_key(ctx, names, val), rank)
        if key not in seen:
            if len(seen) >= max_nodes:
                raise GameError(f"closed loop has more than {max_nodes} nodes")
            seen.add(key)
            loop.add_node(key, state=val)
            todo.append(key)
        return key

    for val in ctx.valuations(strategy.initial, names):
        visit(val, 0)
    if not g.initial_ok(strategy.winning) and not problems:
        problems.append("the initial condition is not met by the winning region")
    while todo and len(problems) < 10:
        key = todo.popleft()
        val, rank = loop.nodes[key]["state"], key[1]
        if not g.holds(strategy.winning, val):
            problems.append(f"reached a losing state {val}")
            continue
        for xs in strategy.env_moves(val):
            outs = strategy.outputs(rank, val, xs)
            if not outs:
                problems.append(f"no answer in {val} to input {xs}")
            for ys in outs:
                nxt = {**xs, **ys}
                if not all(g.holds(u, val, nxt) for u in g.sys_trans):
                    problems.append(f"move {val} -> {nxt} violates the system transitions")
                env_ok = frozenset(i for i, u in enumerate(g.assumptions) if g.holds(u, val, nxt))
                sys_ok = frozenset(j for j, u in enumerate(g.goals) if g.holds(u, val, nxt))
                tgt = visit(nxt, strategy.next_memory(rank, val, nxt))
                loop.add_edge(key, tgt, env=env_ok, sys=sys_ok)
    if problems:
        return problems
    n_env = len(g.assumptions)
    for j in range(len(g.goals)):
        sub = nx.DiGraph()
        labels: dict[tuple, set[int]] = {}
        for a, b, d in loop.edges(data=True):
            if j in d["sys"]:
                continue
            sub.add_edge(a, b)
            labels.setdefault((a, b), set()).update(d["env"])
        for comp in nx.strongly_connected_components(sub):
            inside: set[int] = set()
            for a in comp:
                for b in sub.successors(a):
                    if b in comp:
                        inside |= labels[(a, b)]
            has_cycle = len(comp) > 1 or any(sub.has_edge(a, a) for a in comp)
            if has_cycle and len(inside) == n_env:
                problems.append(
                    f"a cycle through {len(comp)} states meets every environment goal "
                    f"but never system goal {j}"
                )
    return problems
