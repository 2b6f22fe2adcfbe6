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

from mbds_formal.envs.abstraction import Group, JointAction, Proposition, State, declare_group
from mbds_formal.envs.gridworld import DOWN, LEFT, RIGHT, UP, GridworldAbstraction
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import IntRange
from mbds_formal.shields.kstep import KStepShield, ShieldGame, nearest
from mbds_formal.symbolic.backend import BackendName, BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation

__all__ = [
    "LocalGridAbstraction",
    "GroupShield",
    "GroupShieldFactory",
    "reachable_cells",
    "ENUMERATE_UP_TO",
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
        declare_group(self, ctx, group)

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
