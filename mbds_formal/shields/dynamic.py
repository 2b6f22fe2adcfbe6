"""Dynamic shielding (paper, Algorithm 1) and the local group shields it is built from.

Every step, :class:`DynamicShielding`

1. *clusters* the agents: the connected components of the graph "BFS distance
   on the free cells <= radius" (default ``radius = 2k``: agents whose k-step
   reachable sets can touch);
2. *reconstructs* shields: a group equal to a group of the previous step whose
   shield has not expired (fewer than ``k`` steps old) and still covers the
   group's state keeps that shield; every other group gets a new k-step shield
   anchored at its current state — a *merge* when its agents come from several
   previous groups, a *split* when it is a strict part of one previous group, a
   *recompute* otherwise (expiry, escape, or a first shield);
3. *shields*: each group's shield replaces its unsafe proposals (nearest safe
   joint action, see :func:`mbds_formal.shields.kstep.nearest`).

Safety for the step until the next clustering: two agents of different groups
are more than ``radius >= 2`` apart (BFS distance over free cells, which is at
least the number of moves between them), i.e. at least 3 moves. One step moves
each by at most one cell, so afterwards they are at least 1 apart (not in one
cell), and a swap needs them adjacent now. Within a group the k-step shield
keeps the group safe. Hence every executed joint action is safe; ``radius`` < 2
is refused.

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
game then needs no transition flags, which keeps the bounded game of four
adjacent agents at about two seconds instead of minutes. Only the built-in safety predicate (no
collision, no swap, no obstacle) is supported here; use
:class:`~mbds_formal.shields.centralized.CentralizedShielding` for spec files.
"""

from __future__ import annotations

import itertools
import weakref
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from mbds_formal.envs.abstraction import Group, JointAction, Proposition, State
from mbds_formal.envs.gridworld import DOWN, LEFT, RIGHT, UP, GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import IntRange
from mbds_formal.shields.kstep import KStepShield, ShieldGame, nearest
from mbds_formal.symbolic.backend import BackendName, BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation

__all__ = [
    "DynamicShielding",
    "LocalGridAbstraction",
    "GroupShield",
    "GroupShieldFactory",
    "reachable_cells",
    "cluster_agents",
]

Offset = tuple[int, int]
_DELTA = {0: (0, 0), UP: (-1, 0), DOWN: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}
_OPPOSITE = {UP: DOWN, DOWN: UP, LEFT: RIGHT, RIGHT: LEFT}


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
    """

    def __init__(self, cells: Sequence[Sequence[Offset]]) -> None:
        self.cells = [tuple(cs) for cs in cells]
        self.index = [{c: n for n, c in enumerate(cs)} for cs in self.cells]
        self._n = len(self.cells)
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
        for i in self._group(group):
            for name, dom in [*self.state_variables(i), self.action_variable(i)]:
                if name not in ctx.vars:
                    ctx.declare(name, dom)

    def transition_relation(
        self, ctx: SymbolicContext, group: Group | None = None
    ) -> list[BDDNode]:
        """One part per agent: ``pos_i' = move(pos_i, act_i)``, ``dir_i'`` = the move made."""
        self.declare(ctx, group)
        parts = []
        for i in self._group(group):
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
        for i, j in itertools.combinations(g, 2):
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
            names = tab.action_vars
            hit = frozenset(tuple(int(v[n]) for n in names) for v in tab.ctx.valuations(u, names))
            tab.allowed[(t, pos)] = hit
        return hit

    def decide(
        self, base: GridworldAbstraction, t: int, cells: Sequence[int], proposal: JointAction
    ) -> JointAction:
        """``λ``: the proposal if safe, else the nearest safe joint action.

        Same answer as :func:`~mbds_formal.shields.kstep.nearest` over :meth:`allowed`;
        groups of more than :data:`ENUMERATE_UP_TO` agents test candidates (fewest changes
        first) against the shield's BDD instead of enumerating every safe joint action.

        Raises:
            ShieldError: the group left the shield's region, or no joint action is safe.
        """
        game = self.shield.game
        if len(self.group) <= ENUMERATE_UP_TO:
            ok = self.allowed(base, t, cells)
            if proposal in ok:
                return proposal
            if not ok:
                raise ShieldError(f"no safe joint action for group {self.group} at step {t}")
            return nearest(proposal, ok, game.ranks)
        pos = self._pos(base, t, cells)
        tab = _tables(self.shield)
        bdd = tab.ctx.bdd
        u = tab.cofactor(t, pos)
        if u == bdd.false:
            raise ShieldError(f"no safe joint action for group {self.group} at step {t}")
        bits = _action_bits(game)

        def safe(b: JointAction) -> bool:
            a: dict[str, bool] = {}
            for table, act in zip(bits, b, strict=True):
                a.update(table[act])
            return bdd.let(a, u) == bdd.true

        if safe(proposal):
            return proposal
        m, ranks = len(proposal), game.ranks
        for d in range(1, m + 1):
            best: tuple | None = None
            choice = None
            for who in itertools.combinations(range(m), d):
                alts = [[a for a in ranks[i] if a != proposal[i]] for i in who]
                for pick in itertools.product(*alts):
                    cand = list(proposal)
                    for i, a in zip(who, pick, strict=True):
                        cand[i] = a
                    c = tuple(cand)
                    key = (
                        sum(ranks[i][a] != 0 for i, a in zip(who, pick, strict=True)),
                        tuple(ranks[i][a] for i, a in enumerate(c)),
                    )
                    if (best is None or key < best) and safe(c):
                        best, choice = key, c
            if choice is not None:
                return choice
        raise ShieldError(f"no safe joint action for group {self.group} at step {t}")


ENUMERATE_UP_TO = 4
"""Groups up to this size decide from the enumerated safe joint actions (cached per state)."""

_ACTION_BITS: weakref.WeakKeyDictionary[ShieldGame, list[dict[int, dict[str, bool]]]] = (
    weakref.WeakKeyDictionary()
)


def _action_bits(game: ShieldGame) -> list[dict[int, dict[str, bool]]]:
    """Per executed-action variable: value -> its bit assignment (for cofactoring)."""
    hit = _ACTION_BITS.get(game)
    if hit is None:
        hit = []
        for n in game.action_vars:
            v = game.ctx.vars[n]
            hit.append(
                {
                    int(val): {b: bool((code >> k) & 1) for k, b in enumerate(v.bits)}
                    for code, val in enumerate(v.values())
                }
            )
        _ACTION_BITS[game] = hit
    return hit


class GroupShieldFactory:
    """Builds :class:`GroupShield` objects, caching them by relative configuration.

    Args:
        base: the gridworld.
        k: the look-ahead.
        terminal: the shields' terminal condition.
        cache: reuse shields whose key (relative anchors, reachable cell sets) matches.
        backend: BDD backend.
        max_cache: shields kept (oldest evicted first). Each holds its own BDD manager,
            about 9 MB with ``dd.cudd``, so the cache bounds the memory.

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
        max_cache: int = 64,
    ) -> None:
        self.base, self.k, self.terminal, self.cache = base, k, terminal, cache
        self.backend = backend
        self.max_cache = max_cache
        self._store: dict[tuple, tuple[LocalGridAbstraction, KStepShield]] = {}
        self._reach: dict[int, dict[int, int]] = {}
        self.synthesized = 0
        self.cache_hits = 0

    def reach(self, cell: int) -> dict[int, int]:
        hit = self._reach.get(cell)
        if hit is None:
            hit = self._reach[cell] = reachable_cells(self.base, cell, self.k)
        return hit

    def build(self, group: Group, cells: Sequence[int]) -> GroupShield:
        """The k-step shield of ``group`` anchored at its global ``cells``."""
        base = self.base
        r0, c0 = base.cell_of(cells[0])
        rel = []
        for cell in cells:
            cs = sorted(base.cell_of(d) for d in self.reach(cell))
            rel.append(tuple((r - r0, c - c0) for r, c in cs))
        anchors = tuple((r - r0, c - c0) for r, c in (base.cell_of(x) for x in cells))
        key = (anchors, tuple(rel))
        hit = self._store.get(key) if self.cache else None
        if hit is None:
            local = LocalGridAbstraction(rel)
            origin_state = tuple((local.index[i][a], 0) for i, a in enumerate(anchors))
            game = ShieldGame(local, backend=self.backend)
            sh = game.kstep(origin_state, self.k, terminal=self.terminal)
            self.synthesized += 1
            if self.cache:
                if len(self._store) >= self.max_cache:  # evict the oldest
                    self._store.pop(next(iter(self._store)))
                self._store[key] = (local, sh)
        else:
            local, sh = hit
            self.cache_hits += 1
        return GroupShield(tuple(group), (r0, c0), local, sh, tuple((c,) for c in cells))


# ---------------------------------------------------------------- clustering


def cluster_agents(
    base: GridworldAbstraction,
    cells: Sequence[int],
    radius: int,
    balls: dict[int, dict[int, int]] | None = None,
) -> list[Group]:
    """Algorithm 1, clustering phase: connected components of "BFS distance <= radius".

    Args:
        base: the gridworld (distance is the number of moves over free cells).
        cells: every agent's cell index.
        radius: the clustering distance.
        balls: an optional cache ``cell -> {cell within radius: distance}``.

    Returns:
        The groups (sorted tuples), ordered by their smallest agent.
    """
    parent = list(range(len(cells)))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    where: dict[int, list[int]] = {}
    for i, c in enumerate(cells):
        where.setdefault(c, []).append(i)
    for i, c in enumerate(cells):
        ball = None if balls is None else balls.get(c)
        if ball is None:
            ball = reachable_cells(base, c, radius)
            if balls is not None:
                balls[c] = ball
        for d in ball:
            for j in where.get(d, ()):
                if j != i:
                    ri, rj = find(i), find(j)
                    if ri != rj:
                        parent[max(ri, rj)] = min(ri, rj)
    comps: dict[int, list[int]] = {}
    for i in range(len(cells)):
        comps.setdefault(find(i), []).append(i)
    return sorted(tuple(g) for g in comps.values())


# ---------------------------------------------------------------- the scheme


class DynamicShielding:
    """Dynamic shielding (Algorithm 1): cluster, merge/split/recompute, shield.

    Args:
        abstraction: a gridworld (states are over all agents).
        k: look-ahead horizon and shield duration (>= 1).
        radius: clustering distance (BFS moves over free cells); default ``2k``; >= 2.
        terminal: the shields' terminal condition (see :mod:`mbds_formal.shields.kstep`).
        cache: reuse synthesized shields by relative configuration (module docstring).
        backend: BDD backend.

    Attributes:
        shields: ``group -> (GroupShield, t)``: the current shield set, ``t`` steps old.
        merges, splits, recomputes: shields built for a merged group, a split group,
            or a group that is new, expired or escaped its shield.
        interventions: agent actions replaced so far.

    Raises:
        ShieldError: not a gridworld, ``k < 1`` or ``radius < 2``.
    """

    def __init__(
        self,
        abstraction: GridworldAbstraction,
        k: int,
        *,
        radius: int | None = None,
        terminal: bool = False,
        cache: bool = True,
        backend: BackendName | None = None,
    ) -> None:
        if not isinstance(abstraction, GridworldAbstraction):
            raise ShieldError("dynamic shielding needs a GridworldAbstraction")
        if k < 1:
            raise ShieldError(f"the look-ahead k must be >= 1, not {k}")
        radius = 2 * k if radius is None else radius
        if radius < 2:
            raise ShieldError(
                f"clustering radius {radius} < 2: agents of different groups could meet in one step"
            )
        self.abstraction = abstraction
        self.k = k
        self.radius = radius
        self.terminal = terminal
        self.factory = GroupShieldFactory(
            abstraction, k, terminal=terminal, cache=cache, backend=backend
        )
        self.shields: dict[Group, tuple[GroupShield, int]] = {}
        self._balls: dict[int, dict[int, int]] = {}
        self.merges = self.splits = self.recomputes = self.interventions = 0

    # ------------------------------------------------------------ observation
    @property
    def cache_hits(self) -> int:
        """Shields served from the cache instead of being synthesized."""
        return self.factory.cache_hits

    @property
    def synthesized(self) -> int:
        """Shields actually synthesized."""
        return self.factory.synthesized

    def shield_set(self) -> list[tuple[Group, int]]:
        """The current groups and each shield's remaining duration (steps)."""
        return [(g, self.k - t) for g, (_gs, t) in sorted(self.shields.items())]

    def counters(self) -> dict[str, int]:
        """Merges, splits, recomputes, cache hits, syntheses and interventions so far."""
        return {
            "merges": self.merges,
            "splits": self.splits,
            "recomputes": self.recomputes,
            "cache_hits": self.cache_hits,
            "synthesized": self.synthesized,
            "interventions": self.interventions,
        }

    # ------------------------------------------------------------ Algorithm 1
    def _cells(self, state: State) -> list[int]:
        if len(state) != self.abstraction.n_agents:
            raise ShieldError(
                f"a state of {len(state)} agents for {self.abstraction.n_agents} agents"
            )
        return [int(s[0]) for s in state]

    def clusters(self, state: State) -> list[Group]:
        """The groups of ``state`` (clustering phase)."""
        return cluster_agents(self.abstraction, self._cells(state), self.radius, self._balls)

    def _reconstruct(self, cells: list[int]) -> None:
        base = self.abstraction
        groups = cluster_agents(base, cells, self.radius, self._balls)
        old = self.shields
        owner = {a: g for g in old for a in g}
        new: dict[Group, tuple[GroupShield, int]] = {}
        for g in groups:
            mine = [cells[i] for i in g]
            hit = old.get(g)
            if hit is not None:
                gs, t = hit
                if t < self.k and gs.covers(base, t, mine):
                    new[g] = hit  # same group, not expired, still covered: reuse
                    continue
                self.recomputes += 1  # expired or escaped
            else:
                sources = {owner[a] for a in g if a in owner}
                if len(sources) > 1:
                    self.merges += 1
                elif sources and len(next(iter(sources))) > len(g):
                    self.splits += 1
                else:
                    self.recomputes += 1
            new[g] = (self.factory.build(g, mine), 0)
        self.shields = new

    def reset(self, state: State) -> None:
        """Start an episode in ``state``: one shield per initial group."""
        self.shields = {}
        cells = self._cells(tuple(state))
        if not self.abstraction.is_safe(tuple(state)):
            raise ShieldError(f"initial state {tuple(state)} is not safe")
        self._reconstruct(cells)

    def step(self, state: State, proposed: JointAction) -> tuple[JointAction, tuple[bool, ...]]:
        """The executed joint action and the per-agent "replaced" flags (Algorithm 1).

        Raises:
            ShieldError: malformed input, or a group has no safe joint action.
        """
        cells = self._cells(tuple(state))
        proposed = tuple(proposed)
        if len(proposed) != len(cells):
            raise ShieldError(f"a joint action of {len(proposed)} actions for {len(cells)} agents")
        self._reconstruct(cells)
        out = list(proposed)
        base = self.abstraction
        for g, (gs, t) in self.shields.items():
            prop = tuple(proposed[i] for i in g)
            for i, a in zip(g, gs.decide(base, t, [cells[i] for i in g], prop), strict=True):
                out[i] = a
        self.shields = {g: (gs, t + 1) for g, (gs, t) in self.shields.items()}
        flags = tuple(p != a for p, a in zip(proposed, out, strict=True))
        self.interventions += sum(flags)
        return tuple(out), flags

    # the closed-loop checker branches on the manager's state through these
    def snapshot(self) -> tuple:
        """The current shield set (hashable)."""
        return tuple(sorted(self.shields.items()))

    def restore(self, snap: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        self.shields = dict(snap)
