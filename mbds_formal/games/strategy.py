"""Strategies of GR(1) games: a symbolic Mealy machine, explicit enumeration, export, checking.

The symbolic strategy has the goal counter ``j`` as its memory (Bloem et al.,
JCSS 2012, Sect. 5). Every state of the winning region gets a *rank* per goal:
the first ``(r, i)``, in layer order, whose ``X`` fixpoint ``X_{r,i}`` of the
final iteration contains it. From a state of rank ``(r, i)`` the strategy
allows every move to the target of that fixpoint,
``(J^s_j & Z') | Y_r' | (!J^e_i & X_{r,i}')``: the move reaches goal ``j`` (and
the play stays in ``Z``), descends to a lower ``Y`` layer, or stays in
``X_{r,i}`` on a transition that falsifies assumption ``i``. Ranks never
increase (lexicographically), so a play that misses goal ``j`` forever ends
with a constant rank ``(r, i)`` and falsifies assumption ``i`` forever.
``X_{r,i}`` is a fixpoint of its operator, so the system has such a move from
each of its states for every input (``X_{r,i} <= cpre(target)``). The counter
moves on when the transition satisfies goal ``j`` (and skips goals satisfied by
the same transition, slugs' stuttering avoidance).

Per goal the strategy keeps, for each rank ``k``, the rank set
``rank_k = X_k & !(X_1 | ... | X_{k-1})`` (the lower ranks accumulated once, as
the ranks are walked) and the target ``target_k``: two BDDs of the size of the
fixpoint's layers, nothing of the fixpoint recomputed and nothing quantified.
The moves of rank ``k`` are ``sys_trans & rank_k & target_k``, a conjunctively
partitioned relation like the arena's own. Its product is taken per concrete
state (:meth:`SymbolicStrategy.outputs`, a cube against each part), and the
whole relation of a goal, one BDD, is built only on request
(:meth:`SymbolicStrategy.relation`): keeping ``rank_k & target_k`` as one BDD per
rank costs three to five times the peak nodes of the winning set on the jcss12
family, and the disjunction over the ranks with ``sys_trans`` more than the
winning set's time on synt15 and genbuf. Moore games need the moves
quantified over the next inputs (the system commits before it sees them):
there the target is ``\\A x'. env_trans -> sys_trans & target_k``, one
quantification per rank.

The explicit Mealy machine (:func:`enumerate_strategy`) is built only when an
explicit strategy is written, and refuses to grow past ``max_nodes`` states.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field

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
    """A Mealy machine with memory ``0 .. len(ranks)-1`` (the goal being pursued).

    Attributes:
        game: the arena.
        winning: the winning region the strategy is winning from.
        ranks: per goal, the rank sets in order: disjoint state sets whose union
            is ``winning``.
        targets: per goal and rank, where the moves from that rank may go.
            Mealy: a set of transitions, over current and next bits (the moves
            are those of ``sys_trans & rank & target``; the arena's relation is
            not conjoined in); Moore: the outputs that answer every input, over
            current bits and next outputs (``sys_trans`` is in it).
    """

    game: GR1Game
    winning: StateBDD
    ranks: list[list[StateBDD]]
    targets: list[list[BDDNode]]
    _relations: dict[int, BDDNode] = field(default_factory=dict, repr=False, compare=False)

    @property
    def initial(self) -> StateBDD:
        """Initial states of the closed loop: ``env_init & sys_init & winning``."""
        g = self.game
        return g.env_init & g.sys_init & self.winning & g.state_invariant

    def rank(self, memory: int, state: Valuation) -> int | None:
        """The rank of ``state`` for goal ``memory`` (``None`` outside the winning region)."""
        for k, u in enumerate(self.ranks[memory]):
            if self.game.holds(u, state):
                return k
        return None

    def relation(self, memory: int) -> BDDNode:
        """The strategy's relation for goal ``memory`` as one BDD (built on first request).

        Mealy: ``sys_trans & ((rank_1 & target_1) | (rank_2 & target_2) | ...)``
        over ``x, y, x', y'``; Moore: the same disjunction over ``x, y, y'``. The
        ranks are disjoint, so it is one ``ite`` per rank, the last rank innermost.
        """
        u = self._relations.get(memory)
        if u is None:
            g = self.game
            u = g.bdd.false
            for rank, target in zip(
                reversed(self.ranks[memory]), reversed(self.targets[memory]), strict=True
            ):
                u = g.bdd.apply("ite", rank, target, u)
            if not g.moore:
                u = g.sys_rel.monolithic & u
            self._relations[memory] = u
        return u

    @property
    def relations(self) -> list[BDDNode]:
        """:meth:`relation` of every goal (each built on first request)."""
        return [self.relation(j) for j in range(len(self.ranks))]

    def _moves_at(self, memory: int, state: Valuation, inputs: Valuation) -> BDDNode:
        g, ctx = self.game, self.game.ctx
        k = self.rank(memory, state)
        if k is None:
            return g.bdd.false
        u = self.targets[memory][k] & ctx.cube(state) & ctx.cube(inputs, primed=True)
        if not g.moore:
            for p in g.sys_rel.parts:
                if u == g.bdd.false:
                    break
                u &= p
        return u

    def outputs(self, memory: int, state: Valuation, inputs: Valuation) -> list[Valuation]:
        """Every next output valuation the strategy allows (from ``state`` on next ``inputs``)."""
        u = self._moves_at(memory, state, inputs)
        return list(self.game.ctx.valuations(u, self.game.sys_vars, primed=True))

    def output(self, memory: int, state: Valuation, inputs: Valuation) -> Valuation | None:
        """The first of :meth:`outputs` (``None`` when there is none), without listing the rest."""
        u = self._moves_at(memory, state, inputs)
        return next(iter(self.game.ctx.valuations(u, self.game.sys_vars, primed=True)), None)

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
    """Build the symbolic strategy from a solved (realizable or not) game.

    Uses the ``Y``/``X`` layers :func:`~mbds_formal.games.gr1.solve_gr1` kept from
    its final iteration; nothing of the fixpoint is recomputed. The strategy is
    winning from every state of ``result.winning``.

    Raises:
        GameError: the result is not complete (early unrealizability detection).
    """
    if not result.complete:
        raise GameError(
            "the winning region is incomplete (solved with early_unrealizable): "
            "solve again without it to extract a strategy"
        )
    g, ctx, bdd = result.game, result.game.ctx, result.game.bdd
    zp = ctx.prime(result.winning)
    not_assums = [~a for a in g.assumptions]
    all_ranks: list[list[StateBDD]] = []
    all_targets: list[list[BDDNode]] = []
    for j, goal in enumerate(g.goals):
        live = goal & zp
        ranks: list[StateBDD] = []
        targets: list[BDDNode] = []
        seen = bdd.false
        for layer in result.layers[j]:
            start = live | ctx.prime(layer.y) if layer.y != bdd.false else live
            for i, x in enumerate(layer.xs):
                rank = x & ~seen
                if rank == bdd.false:  # a fixpoint inside the lower ranks adds no state
                    continue
                seen |= x
                target = start | (not_assums[i] & ctx.prime(x))
                if g.moore:  # the system commits to y' before it sees x'
                    target = ~g.env_rel.and_exists(~(g.sys_rel.monolithic & target))
                ranks.append(rank)
                targets.append(target)
        all_ranks.append(ranks)
        all_targets.append(targets)
    return SymbolicStrategy(g, result.winning, all_ranks, all_targets)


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
                raise GameError(
                    f"the explicit strategy has more than {max_nodes} nodes; raise the "
                    "limit (mbds solve --max-nodes N) or keep the symbolic strategy"
                )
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
            out = strategy.output(rank, val, xs)
            if out is None:
                raise GameError(f"strategy has no move from {val} on input {xs}")
            nxt = {**xs, **out}
            m = node(nxt, strategy.next_memory(rank, val, nxt))
            graph.add_edge(n, m, inputs=xs, outputs=out)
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
