"""Local group shields: k-step shields synthesized on the cells a group can reach.

Group shields are synthesized on a :class:`LocalGridAbstraction`: the cells a
group can reach within ``k`` steps (the paper's locality). Cells are stored
*relative* to the first agent's anchor, so a shield depends only on the group's
relative configuration and the obstacles around it, and :class:`GroupShieldFactory`
caches the synthesized k-step shields on exactly that key (relative anchors + the
reachable cell sets of every agent). This is sound although the map is not
translation invariant: two groups share a shield only when their neighbourhoods
look the same. (A local move that would leave the agent's reachable set leaves it
in place; that only differs from the map from a cell at distance ``k``, i.e. at
time ``k``, when the shield has expired.) Each agent's local state also holds
the direction of its last move, which makes "no swap" a state predicate: the
game then needs no transition flags (with them, four adjacent agents took minutes).
The BDD variables are declared agent by agent in :func:`interaction_order` (agents
whose cells overlap next to each other), which is what keeps crowds of ten or more
agents (a chain at radius ``2k``) synthesizable. Only the built-in safety predicate (no
collision, no swap, no obstacle) is supported here; use
:class:`~mbds_formal.shields.centralized.CentralizedShielding` for spec files.
"""

from __future__ import annotations

import itertools
import weakref
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from mbds_formal.envs.abstraction import Group, JointAction, Proposition, State, declare_group
from mbds_formal.envs.gridworld import DOWN, LEFT, RIGHT, UP, GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import IntRange
from mbds_formal.shields.kstep import (
    KStepShield,
    ShieldGame,
    enumerate_actions,
    nearest_by_search,
    project_actions,
)
from mbds_formal.symbolic.backend import BackendName, BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation

__all__ = [
    "LocalGridAbstraction",
    "GroupShield",
    "GroupShieldFactory",
    "reachable_cells",
    "agent_cells",
    "interaction_order",
    "ENUMERATE_UP_TO",
]

Offset = tuple[int, int]
_DELTA = {0: (0, 0), UP: (-1, 0), DOWN: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}
_OPPOSITE = {UP: DOWN, DOWN: UP, LEFT: RIGHT, RIGHT: LEFT}


def agent_cells(base: GridworldAbstraction, state: State) -> list[int]:
    """The cell index of every agent in a gridworld state over all agents.

    Raises:
        ShieldError: a state of another number of agents.
    """
    if len(state) != base.n_agents:
        raise ShieldError(f"a state of {len(state)} agents for {base.n_agents} agents")
    return [int(s[0]) for s in state]


def reachable_cells(base: GridworldAbstraction, cell: int, k: int) -> dict[int, int]:
    """Free cells reachable from ``cell`` within ``k`` moves, with their BFS distance."""
    dist = {cell: 0}
    todo = deque([cell])
    while todo:
        c = todo.popleft()
        if dist[c] == k:
            continue
        for a in (UP, DOWN, LEFT, RIGHT):
            d = base.move(c, a)
            if d not in dist:
                dist[d] = dist[c] + 1
                todo.append(d)
    return dist


def interaction_order(cells: Sequence[Sequence[Offset]]) -> tuple[int, ...]:
    """A BDD variable order for a group: agents that can meet close together.

    Agents ``i`` and ``j`` interact through the ``w_ij`` cells their cell sets share
    (only then does the safety predicate relate them). A conjunction of pairwise
    constraints has a small BDD when little interaction spans each cut of the order.
    The order minimises the weighted span ``sum w_ij |p_i - p_j|`` (= the sum of the
    weighted cut widths): exhaustively for up to six agents, else greedily (next: the
    agent with the most overlap with the last placed one, then with all placed ones,
    from every start) followed by improving swaps. A crowd clustered at radius ``2k``
    is usually a chain, and its numbering is not the chain's order: a group of six at
    ``k = 3`` took 23 s in id order and 0.7 s in chain order. Identity for up to two
    agents or when nothing is better. Only BDD sizes depend on the order.
    """
    m = len(cells)
    ident = tuple(range(m))
    if m <= 2:
        return ident
    sets = [set(cs) for cs in cells]
    w = [[len(sets[i] & sets[j]) if i != j else 0 for j in range(m)] for i in range(m)]
    pairs = [(i, j, w[i][j]) for i in range(m) for j in range(i + 1, m) if w[i][j]]

    def span(order: Sequence[int]) -> int:
        at = {x: n for n, x in enumerate(order)}
        return sum(wij * abs(at[i] - at[j]) for i, j, wij in pairs)

    best, best_cost = ident, span(ident)
    if m <= 6:
        for perm in itertools.permutations(range(m)):
            if perm[0] > perm[-1]:
                continue  # a reversed order has the same span
            c = span(perm)
            if c < best_cost:
                best, best_cost = perm, c
        return best
    for start in range(m):
        order = [start]
        left = set(range(m)) - {start}
        while left:
            last = order[-1]
            nxt = max(sorted(left), key=lambda j: (w[last][j], sum(w[i][j] for i in order)))
            order.append(nxt)
            left.discard(nxt)
        c = span(order)
        improved = True
        while improved:  # swap two agents while that lowers the span
            improved = False
            for a in range(m):
                for b in range(a + 1, m):
                    order[a], order[b] = order[b], order[a]
                    d = span(order)
                    if d < c:
                        c, improved = d, True
                    else:
                        order[a], order[b] = order[b], order[a]
        if c < best_cost:
            best, best_cost = tuple(order), c
    return best


class LocalGridAbstraction:
    """Agents ``0..m-1`` of a gridworld, agent ``i`` confined to the cells ``cells[i]``.

    Implements :class:`~mbds_formal.envs.abstraction.FiniteAbstraction`. Agent ``i``
    has two state variables: ``pos{i}``, an index into ``cells[i]``, and ``dir{i}``,
    the action of its last move (0 if it did not move). A local state is
    ``((pos_0, dir_0), ..)``. With the direction in the state, "two agents swapped
    cells" is a *state* predicate (both moved, in opposite directions, and now stand
    where the other came from), so the shield game needs no transition flags: those
    make the bounded game of four adjacent agents take minutes instead of a second.

    Args:
        cells: per agent, its cells as ``(row, col)`` offsets (any common origin).
        order: the order in which :meth:`declare` puts the agents' variables into the
            BDD (default: :func:`interaction_order`, which keeps agents whose cells
            overlap close together). Only the BDDs' sizes depend on it, not the game.
    """

    def __init__(
        self, cells: Sequence[Sequence[Offset]], order: Sequence[int] | None = None
    ) -> None:
        self.cells = [tuple(cs) for cs in cells]
        self.index = [{c: n for n, c in enumerate(cs)} for cs in self.cells]
        self._n = len(self.cells)
        self.order = tuple(interaction_order(self.cells) if order is None else order)
        if sorted(self.order) != list(range(self._n)):
            raise ShieldError(f"variable order {self.order} is not a permutation of the agents")
        self._move = [
            [
                tuple(self.index[i].get((r + _DELTA[a][0], c + _DELTA[a][1]), n) for a in range(5))
                for n, (r, c) in enumerate(cs)
            ]
            for i, cs in enumerate(self.cells)
        ]

    @property
    def n_agents(self) -> int:
        return self._n

    def _group(self, group: Group | None) -> Group:
        return tuple(range(self._n)) if group is None else tuple(group)

    def state_variables(self, agent: int) -> list[tuple[str, IntRange]]:
        return [
            (f"pos{agent}", IntRange(0, len(self.cells[agent]) - 1)),
            (f"dir{agent}", IntRange(0, 4)),
        ]

    def action_variable(self, agent: int) -> tuple[str, IntRange]:
        return (f"act{agent}", IntRange(0, 4))

    def actions(self, agent: int) -> tuple[int, ...]:
        return (0, UP, DOWN, LEFT, RIGHT)

    # ------------------------------------------------------------ explicit view
    def successors(self, state: State, joint_action: JointAction, group: Group | None = None):
        g = self._group(group)
        out = []
        for i, s, a in zip(g, state, joint_action, strict=True):
            n = self._move[i][int(s[0])][a]
            out.append((n, a if n != int(s[0]) else 0))
        return {tuple(out)}

    def _swapped(self, i: int, si: tuple, j: int, sj: tuple) -> bool:
        di, dj = int(si[1]), int(sj[1])
        if di == 0 or dj != _OPPOSITE.get(di):
            return False
        (r, c), (dr, dc) = self.cells[i][int(si[0])], _DELTA[di]
        return self.cells[j][int(sj[0])] == (r - dr, c - dc)

    def is_safe(self, state: State, group: Group | None = None) -> bool:
        g = self._group(group)
        cs = [self.cells[i][int(s[0])] for i, s in zip(g, state, strict=True)]
        if len(set(cs)) != len(cs):
            return False
        return not any(
            self._swapped(g[x], state[x], g[y], state[y])
            for x, y in itertools.combinations(range(len(g)), 2)
        )

    def is_safe_transition(self, state, joint_action, next_state, group=None) -> bool:
        return True  # swaps are visible in the next state (is_safe)

    def propositions(self, group: Group | None = None) -> list[Proposition]:
        return ["collision"]

    def label(self, state: State, group: Group | None = None) -> frozenset[Proposition]:
        return frozenset() if self.is_safe(state, group) else frozenset({"collision"})

    def valuation(self, state: State, group: Group | None = None) -> Valuation:
        out: dict = {}
        for i, s in zip(self._group(group), state, strict=True):
            out[f"pos{i}"], out[f"dir{i}"] = s[0], s[1]
        return out

    def abstract(self, concrete: object) -> State:
        """Offsets ``(row, col)`` per agent as a local state (directions 0)."""
        offsets: list = list(concrete)  # type: ignore[call-overload]
        return tuple((self.index[i][(int(r), int(c))], 0) for i, (r, c) in enumerate(offsets))

    # ------------------------------------------------------------ symbolic view
    def declare(self, ctx: SymbolicContext, group: Group | None = None) -> None:
        """Declare each agent's ``pos``, ``dir`` and ``act`` together, agents in :attr:`order`."""
        g = set(self._group(group))
        declare_group(self, ctx, tuple(i for i in self.order if i in g))

    def transition_relation(
        self, ctx: SymbolicContext, group: Group | None = None
    ) -> list[BDDNode]:
        """One part per agent: ``pos_i' = move(pos_i, act_i)``, ``dir_i'`` = the move made."""
        self.declare(ctx, group)
        parts = []
        g = set(self._group(group))
        for i in (i for i in self.order if i in g):  # in BDD order: the image follows it
            p, a, d = f"pos{i}", f"act{i}", f"dir{i}"
            u = ctx.bdd.false
            for n, row in enumerate(self._move[i]):
                by_target: dict[tuple[int, int], BDDNode] = {}
                for act, t in enumerate(row):
                    key = (t, act if t != n else 0)
                    by_target[key] = by_target.get(key, ctx.bdd.false) | ctx.eq(a, act)
                moves = ctx.bdd.false
                for (t, dv), acts in by_target.items():
                    moves |= acts & ctx.eq(p, t, primed=True) & ctx.eq(d, dv, primed=True)
                u |= ctx.eq(p, n) & moves
            parts.append(u)
        return parts

    def safe_states(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """No two agents in one cell, no two agents just swapped (disjunctions over the
        cells two agents share)."""
        g = self._group(group)
        self.declare(ctx, g)
        u = ctx.invariant([n for i in g for n, _ in self.state_variables(i)])
        # pairs conjoined bottom-up in the BDD order (the deepest pairs first): the partial
        # conjunctions stay small (a 13-agent group: 0.3 s instead of 1.5 s in id order)
        at = {x: n for n, x in enumerate(self.order)}
        pairs = sorted(
            itertools.combinations(g, 2),
            key=lambda p: (-max(at[p[0]], at[p[1]]), -min(at[p[0]], at[p[1]])),
        )
        for i, j in pairs:
            common = set(self.cells[i]) & set(self.cells[j])
            bad = ctx.bdd.false
            for c in common:
                bad |= ctx.eq(f"pos{i}", self.index[i][c]) & ctx.eq(f"pos{j}", self.index[j][c])
                for a in (UP, DOWN, LEFT, RIGHT):  # i arrived at c moving a, from cell e
                    e = (c[0] - _DELTA[a][0], c[1] - _DELTA[a][1])
                    if e in common:
                        bad |= (
                            ctx.eq(f"pos{i}", self.index[i][c])
                            & ctx.eq(f"dir{i}", a)
                            & ctx.eq(f"pos{j}", self.index[j][e])
                            & ctx.eq(f"dir{j}", _OPPOSITE[a])
                        )
            u &= ~bad
        return u

    def controlled_invariant(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """Every safe state: all agents can stay forever (then no one has moved)."""
        return self.safe_states(ctx, group)

    def safe_transitions(self, ctx: SymbolicContext, group: Group | None = None) -> list[BDDNode]:
        """None: swaps are a state predicate here (see the class docstring)."""
        return []

    def proposition(self, ctx: SymbolicContext, name: Proposition, group: Group | None = None):
        if name != "collision":
            raise ShieldError(f"unknown proposition {name!r}: expected collision")
        g = self._group(group)
        names = [n for i in g for n, _ in self.state_variables(i)]
        return ~self.safe_states(ctx, group) & ctx.invariant(names)


class _PositionTables:
    """A local shield's tables with the directions quantified out (they never matter for
    what is safe next), queried by positions only, memoised."""

    def __init__(self, sh: KStepShield) -> None:
        game = sh.game
        ctx = game.ctx
        dirs = [n for n in game.state_vars if n.startswith("dir")]
        self.pos_vars = [n for n in game.state_vars if n.startswith("pos")]
        self.tables = [ctx.exist(dirs, u) for u in sh.tables]
        self.reach = [ctx.exist(dirs, u) for u in sh.reach[: sh.k]]
        self.bits = game._bits
        self.ctx = ctx
        self.action_vars = game.action_vars
        self.allowed: dict[tuple[int, tuple[int, ...]], frozenset[JointAction]] = {}
        self.covers: dict[tuple[int, tuple[int, ...]], bool] = {}
        self.cofactors: dict[tuple[int, tuple[int, ...]], BDDNode] = {}
        self.projections: dict[tuple[int, tuple[int, ...]], tuple[frozenset[int], ...]] = {}
        self.memo: dict = {}
        self.decisions: dict[tuple[int, tuple[int, ...], JointAction, bool], JointAction] = {}

    def assignment(self, pos: tuple[int, ...]) -> dict[str, bool]:
        a: dict[str, bool] = {}
        for n, v in zip(self.pos_vars, pos, strict=True):
            a.update(self.bits[n][v])
        return a

    def cofactor(self, t: int, pos: tuple[int, ...]) -> BDDNode:
        key = (t, pos)
        hit = self.cofactors.get(key)
        if hit is None:
            hit = self.cofactors[key] = self.ctx.bdd.let(self.assignment(pos), self.tables[t])
        return hit


_TABLES: weakref.WeakKeyDictionary[KStepShield, _PositionTables] = weakref.WeakKeyDictionary()


def _tables(sh: KStepShield) -> _PositionTables:
    hit = _TABLES.get(sh)
    if hit is None:
        hit = _TABLES[sh] = _PositionTables(sh)
    return hit


@dataclass(frozen=True, eq=False)
class GroupShield:
    """A k-step shield for a group of agents of a gridworld, in global terms.

    Attributes:
        group: the agents (global ids, sorted).
        origin: the global ``(row, col)`` of the local offsets' origin.
        local: the local abstraction the shield was synthesized on.
        shield: the k-step shield over ``local``.
        anchor: the global group state the shield is anchored at.
    """

    group: Group
    origin: Offset
    local: LocalGridAbstraction
    shield: KStepShield
    anchor: State

    def memo(self) -> dict:
        """A scratch memo that lives as long as the k-step shield (shared by every
        :class:`GroupShield` on it; keys must therefore include :attr:`origin`)."""
        return _tables(self.shield).memo

    def to_local(self, base: GridworldAbstraction, cells: Sequence[int]) -> tuple[int, ...] | None:
        """The local positions of the group's global cells, or ``None`` if one is outside."""
        out = []
        r0, c0 = self.origin
        for i, cell in enumerate(cells):
            r, c = base.cell_of(cell)
            n = self.local.index[i].get((r - r0, c - c0))
            if n is None:
                return None
            out.append(n)
        return tuple(out)

    def covers(self, base: GridworldAbstraction, t: int, cells: Sequence[int]) -> bool:
        """Whether the group's cells are reachable at time ``t`` (``t < k``)."""
        if not 0 <= t < self.shield.k:
            return False
        pos = self.to_local(base, cells)
        if pos is None:
            return False
        tab = _tables(self.shield)
        key = (t, pos)
        hit = tab.covers.get(key)
        if hit is None:
            bdd = tab.ctx.bdd
            hit = tab.covers[key] = bdd.let(tab.assignment(pos), tab.reach[t]) == bdd.true
        return hit

    def _pos(self, base: GridworldAbstraction, t: int, cells: Sequence[int]) -> tuple[int, ...]:
        self.shield._check_t(t)
        pos = self.to_local(base, cells)
        if pos is None:
            raise ShieldError(f"group {self.group} left its shield's region")
        return pos

    def allowed(self, base: GridworldAbstraction, t: int, cells: Sequence[int]):
        """Every safe joint action of the group (enumerated: exponential in the group size)."""
        pos = self._pos(base, t, cells)
        tab = _tables(self.shield)
        hit = tab.allowed.get((t, pos))
        if hit is None:
            u = tab.cofactor(t, pos)
            hit = tab.allowed[(t, pos)] = enumerate_actions(tab.ctx.bdd, u, self.shield.game)
        return hit

    def decide(
        self, base: GridworldAbstraction, t: int, cells: Sequence[int], proposal: JointAction
    ) -> JointAction:
        """``λ``: the proposal if safe, else the nearest safe joint action.

        Same answer as :func:`~mbds_formal.shields.kstep.nearest` over :meth:`allowed`,
        found by :func:`~mbds_formal.shields.kstep.nearest_by_search` (candidates with
        fewest changes first). Groups of up to :data:`ENUMERATE_UP_TO` agents test the
        candidates against their enumerated safe joint actions (cached per state), larger
        groups against the shield's BDD. Decisions are memoised per (time, positions,
        proposal) on the k-step shield, so a repeated query is two dictionary lookups.

        Raises:
            ShieldError: the group left the shield's region, or no joint action is safe.
        """
        pos = self._pos(base, t, cells)
        tab = _tables(self.shield)
        enumerate_ = len(self.group) <= ENUMERATE_UP_TO
        key = (t, pos, proposal, enumerate_)
        hit = tab.decisions.get(key)
        if hit is not None:
            return hit
        game = self.shield.game
        if enumerate_:
            ok = self.allowed(base, t, cells)
            if not ok:
                raise ShieldError(f"no safe joint action for group {self.group} at step {t}")
            out = nearest_by_search(proposal, ok.__contains__, game.ranks)
        else:
            bdd = tab.ctx.bdd
            u = tab.cofactor(t, pos)
            if u == bdd.false:
                raise ShieldError(f"no safe joint action for group {self.group} at step {t}")
            bits = game.action_bits

            def safe(b: JointAction) -> bool:
                a: dict[str, bool] = {}
                for table, act in zip(bits, b, strict=True):
                    a.update(table[act])
                return bdd.let(a, u) == bdd.true

            out = nearest_by_search(proposal, safe, game.ranks)
        if len(tab.decisions) >= _MAX_DECISIONS:
            tab.decisions.clear()
        tab.decisions[key] = out
        return out

    def safe_actions(
        self, base: GridworldAbstraction, t: int, cells: Sequence[int]
    ) -> tuple[frozenset[int], ...]:
        """Per agent of the group, the actions that occur in some safe joint action.

        Computed on the shield's BDD (one cofactor per agent and action), memoised.

        Raises:
            ShieldError: the group left the shield's region.
        """
        pos = self._pos(base, t, cells)
        tab = _tables(self.shield)
        hit = tab.projections.get((t, pos))
        if hit is None:
            hit = project_actions(tab.ctx.bdd, tab.cofactor(t, pos), self.shield.game)
            tab.projections[(t, pos)] = hit
        return hit


ENUMERATE_UP_TO = 2
"""Groups up to this size decide from the enumerated safe joint actions (cached per state);
larger groups test candidates against the BDD (a fresh state's 3^4 .. 5^4 safe joint actions
cost more to enumerate than the few candidates a decision tests)."""

_MAX_DECISIONS = 1 << 12
"""Memoised decisions kept per k-step shield (the memo is cleared when it is full)."""


def _action_bits(game: ShieldGame) -> list[dict[int, dict[str, bool]]]:
    """Per executed-action variable: value -> its bit assignment (for cofactoring)."""
    return game.action_bits


_MEMORY_BY_SIZE = (4 << 20, 8 << 20, 32 << 20, 128 << 20, 512 << 20)
"""The BDD manager's memory estimate for a group of 1, 2, .. agents (the last for larger)."""


class GroupShieldFactory:
    """Builds :class:`GroupShield` objects, caching them by relative configuration.

    Args:
        base: the gridworld.
        k: the look-ahead.
        terminal: the shields' terminal condition.
        cache: reuse shields whose key (relative anchors, reachable cell sets) matches.
        backend: BDD backend.
        max_cache: shields kept (least recently used evicted first). Each holds its own
            BDD manager (a :func:`~mbds_formal.shields.kstep.small_manager`, sized by the
            group: well under 1 MB for the groups of one or two agents that make up most
            of the cache), so the cache bounds the memory.

    Attributes:
        synthesized: shields actually synthesized; ``cache_hits``: shields served from cache.
    """

    def __init__(
        self,
        base: GridworldAbstraction,
        k: int,
        *,
        terminal: bool = False,
        cache: bool = True,
        backend: BackendName | None = None,
        max_cache: int = 512,
    ) -> None:
        self.base, self.k, self.terminal, self.cache = base, k, terminal, cache
        self.backend = backend
        self.max_cache = max_cache
        self._store: dict[tuple, tuple[LocalGridAbstraction, KStepShield]] = {}
        self._reach: dict[int, dict[int, int]] = {}
        self._rel: dict[int, tuple[Offset, ...]] = {}
        self._keys: dict[tuple[int, ...], tuple] = {}
        self.synthesized = 0
        self.cache_hits = 0

    def reach(self, cell: int) -> dict[int, int]:
        hit = self._reach.get(cell)
        if hit is None:
            hit = self._reach[cell] = reachable_cells(self.base, cell, self.k)
        return hit

    def _reach_offsets(self, cell: int) -> tuple[Offset, ...]:
        """The reachable cells of ``cell`` as sorted offsets from ``cell`` itself."""
        hit = self._rel.get(cell)
        if hit is None:
            base = self.base
            r0, c0 = base.cell_of(cell)
            cs = sorted(base.cell_of(d) for d in self.reach(cell))
            hit = self._rel[cell] = tuple((r - r0, c - c0) for r, c in cs)
        return hit

    def key(self, cells: Sequence[int]) -> tuple:
        """The cache key of a group anchored at ``cells``: the anchors relative to the first,
        and every agent's reachable cell set relative to the first anchor."""
        cells = tuple(cells)
        hit = self._keys.get(cells)
        if hit is None:
            base = self.base
            r0, c0 = base.cell_of(cells[0])
            anchors = tuple((r - r0, c - c0) for r, c in (base.cell_of(x) for x in cells))
            rel = tuple(
                tuple((r + dr, c + dc) for r, c in self._reach_offsets(cell))
                for cell, (dr, dc) in zip(cells, anchors, strict=True)
            )
            if len(self._keys) >= 1 << 16:
                self._keys.clear()
            hit = self._keys[cells] = (anchors, rel)
        return hit

    def build(self, group: Group, cells: Sequence[int]) -> GroupShield:
        """The k-step shield of ``group`` anchored at its global ``cells``."""
        base = self.base
        r0, c0 = base.cell_of(cells[0])
        key = self.key(cells)
        anchors, rel = key
        hit = self._store.pop(key, None) if self.cache else None
        if hit is None:
            local = LocalGridAbstraction(rel)
            origin_state = tuple((local.index[i][a], 0) for i, a in enumerate(anchors))
            memory = _MEMORY_BY_SIZE[min(len(cells), len(_MEMORY_BY_SIZE)) - 1]
            game = ShieldGame(local, backend=self.backend, memory_estimate=memory)
            sh = game.kstep(origin_state, self.k, terminal=self.terminal)
            self.synthesized += 1
            if self.cache:
                if len(self._store) >= self.max_cache:  # evict the least recently used
                    self._store.pop(next(iter(self._store)))
                self._store[key] = (local, sh)
        else:
            self._store[key] = hit  # re-inserted: most recently used
            local, sh = hit
            self.cache_hits += 1
        return GroupShield(tuple(group), (r0, c0), local, sh, tuple((c,) for c in cells))
