"""The gridworld's local group abstractions: what dynamic and factored shielding need of it.

Group shields are synthesized on a :class:`LocalGridAbstraction`: the cells a
group can reach within ``k`` steps (the paper's locality). Cells are stored
*relative* to the first agent's anchor, so a shield depends only on the group's
relative configuration and the obstacles around it; :class:`GridLocalizer` gives
each group a :class:`GridLocalView` whose ``key`` (relative anchors + the reachable
cell sets of every agent) is what shields may be cached on. This is sound although
the map is not translation invariant: two groups share a key only when their
neighbourhoods look the same. (A local move that would leave the agent's reachable
set leaves it in place; that only differs from the map from a cell at distance
``k``, i.e. at time ``k``, when the shield has expired.) Each agent's local state
also holds the direction of its last move, which makes "no swap" a state
predicate: the game then needs no transition flags (with them, four adjacent
agents took minutes). The BDD variables are declared agent by agent in
:func:`interaction_order` (agents whose cells overlap next to each other), which is
what keeps crowds of ten or more agents (a chain at radius ``2k``) synthesizable.

Spec atoms are over the *global* variables (``pos3 = 17``: agent 3 on cell 17);
:meth:`LocalGridAbstraction.compile_atom` evaluates them on the global cells of
the local positions, so a group shield carries any spec obligation of its agents.
An obligation with such an absolute atom is not translation invariant, so its
shields are cached on the absolute :attr:`GridLocalView.position` as well.

This module is the gridworld's implementation of the localization protocol of
:mod:`mbds_formal.envs.abstraction` (``cluster``, ``local_view``, ``regions``); the
shielding schemes use only that protocol.
"""

from __future__ import annotations

import itertools
import weakref
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

from mbds_formal.envs.abstraction import (
    Group,
    JointAction,
    Proposition,
    State,
    declare_group,
)
from mbds_formal.envs.gridworld_abstraction import (
    DELTA,
    DOWN,
    LEFT,
    N_ACTIONS,
    RIGHT,
    STAY,
    UP,
    GridworldAbstraction,
)
from mbds_formal.envs.pairwise import Constraints, PairConstraintTables
from mbds_formal.errors import ShieldError
from mbds_formal.games.explicit import eval_formula
from mbds_formal.ltl.ast import AP, Arith, Cmp, Formula, IntRange, UnOp, Var, subformulas
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation, Value

__all__ = [
    "LocalGridAbstraction",
    "GridLocalView",
    "GridLocalizer",
    "GridTables",
    "reachable_cells",
    "interaction_order",
    "cluster_agents",
]

Offset = tuple[int, int]
_OPPOSITE = {UP: DOWN, DOWN: UP, LEFT: RIGHT, RIGHT: LEFT}

_MEMORY_BY_SIZE = (4 << 20, 8 << 20, 32 << 20, 128 << 20, 512 << 20)
"""The BDD manager's memory estimate for a group of 1, 2, .. agents (the last for larger)."""


def _atom_vars(atom: Formula) -> list[str]:
    out: set[str] = set()
    for g in subformulas(atom):
        if isinstance(g, AP):
            out.add(g.name)
        elif isinstance(g, Cmp):
            stack: list[object] = [g.lhs, g.rhs]
            while stack:
                t = stack.pop()
                if isinstance(t, Var):
                    out.add(t.name)
                elif isinstance(t, Arith):
                    stack += [t.lhs, t.rhs]
                elif isinstance(t, UnOp):
                    stack.append(t.arg)
    return sorted(out)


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
        globals_: ``(global agent ids, absolute (row, col) of the offsets' origin, map
            columns)``: what :meth:`compile_atom` needs to evaluate spec atoms.
    """

    def __init__(
        self,
        cells: Sequence[Sequence[Offset]],
        order: Sequence[int] | None = None,
        *,
        globals_: tuple[Group, Offset, int] | None = None,
    ) -> None:
        self.cells = [tuple(cs) for cs in cells]
        self.globals = globals_
        self.index = [{c: n for n, c in enumerate(cs)} for cs in self.cells]
        self._n = len(self.cells)
        self._order: tuple[int, ...] | None = None
        if order is not None:
            self._order = tuple(order)
            if sorted(self._order) != list(range(self._n)):
                raise ShieldError(
                    f"variable order {self._order} is not a permutation of the agents"
                )
        self._move = [
            [
                tuple(
                    self.index[i].get((r + DELTA[a][0], c + DELTA[a][1]), n)
                    for a in range(N_ACTIONS)
                )
                for n, (r, c) in enumerate(cs)
            ]
            for i, cs in enumerate(self.cells)
        ]

    @property
    def order(self) -> tuple[int, ...]:
        """The agents in the order :meth:`declare` puts their BDD variables
        (:func:`interaction_order` unless given; computed when first asked: the
        closed-form tables of :class:`GridTables` need no BDD, and for a crowd of 30 the
        order search takes seconds)."""
        if self._order is None:
            self._order = tuple(interaction_order(self.cells))
        return self._order

    @property
    def n_agents(self) -> int:
        return self._n

    def _group(self, group: Group | None) -> Group:
        return tuple(range(self._n)) if group is None else tuple(group)

    def state_variables(self, agent: int) -> list[tuple[str, IntRange]]:
        return [
            (f"pos{agent}", IntRange(0, len(self.cells[agent]) - 1)),
            (f"dir{agent}", IntRange(0, N_ACTIONS - 1)),
        ]

    def action_variable(self, agent: int) -> tuple[str, IntRange]:
        return (f"act{agent}", IntRange(0, N_ACTIONS - 1))

    def actions(self, agent: int) -> tuple[int, ...]:
        return (STAY, UP, DOWN, LEFT, RIGHT)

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
        (r, c), (dr, dc) = self.cells[i][int(si[0])], DELTA[di]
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
                    e = (c[0] - DELTA[a][0], c[1] - DELTA[a][1])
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

    def global_cell(self, agent: int, index: int) -> int:
        """The global cell index of local position ``index`` of local agent ``agent``."""
        if self.globals is None:
            raise ShieldError("this local abstraction has no global frame (globals_)")
        _ids, (r0, c0), cols = self.globals
        r, c = self.cells[agent][index]
        return (r + r0) * cols + (c + c0)

    def compile_atom(
        self, ctx: SymbolicContext, atom: Formula, group: Group | None = None, *, primed: bool
    ) -> BDDNode:
        """A spec atom over global variables (``pos{g}`` = agent ``g``'s global cell) as a
        BDD over the local positions: evaluated on every combination of the local positions
        of the agents it mentions (their global cells), one cube each.

        Raises:
            ShieldError: no global frame, or the atom mentions an agent outside the group.
        """
        if self.globals is None:
            raise ShieldError("this local abstraction has no global frame (globals_)")
        ids = self.globals[0]
        local_of = {f"pos{g}": n for n, g in enumerate(ids)}
        names = _atom_vars(atom)
        try:
            agents = [local_of[v] for v in names]
        except KeyError as e:
            raise ShieldError(f"atom over {e.args[0]}, not a variable of group {ids}") from None
        self.declare(ctx, group)
        bdd = ctx.bdd
        cells = [[self.global_cell(n, i) for i in range(len(self.cells[n]))] for n in agents]
        u = bdd.false
        for combo in itertools.product(*(range(len(cs)) for cs in cells)):
            val: dict[str, Value] = {v: cs[i] for v, cs, i in zip(names, cells, combo, strict=True)}
            if eval_formula(atom, val):
                cube = bdd.true
                for n, i in zip(agents, combo, strict=True):
                    cube &= ctx.eq(f"pos{n}", i, primed=primed)
                u |= cube
        return u

    def proposition(self, ctx: SymbolicContext, name: Proposition, group: Group | None = None):
        if name != "collision":
            raise ShieldError(f"unknown proposition {name!r}: expected collision")
        g = self._group(group)
        names = [n for i in g for n, _ in self.state_variables(i)]
        return ~self.safe_states(ctx, group) & ctx.invariant(names)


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

    def ball(c: int) -> dict[int, int]:
        hit = None if balls is None else balls.get(c)
        if hit is None:
            hit = reachable_cells(base, c, radius)
            if balls is not None:
                balls[c] = hit
        return hit

    # Candidate pairs from a spatial hash: the BFS distance is at least the Manhattan
    # distance, so two agents within `radius` moves lie in the same or adjacent blocks of
    # side `radius`. Only candidates are checked against a BFS ball (linear in N while the
    # agents are sparse; an agent with no candidate needs no BFS at all).
    side = max(radius, 1)
    cols = base.grid.cols
    blocks: dict[tuple[int, int], list[int]] = {}
    where = []
    for i, c in enumerate(cells):
        b = ((c // cols) // side, (c % cols) // side)
        where.append(b)
        blocks.setdefault(b, []).append(i)
    for i, c in enumerate(cells):
        br, bc = where[i]
        near: dict[int, int] | None = None
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                for j in blocks.get((br + dr, bc + dc), ()):
                    if j <= i:
                        continue
                    ri, rj = find(i), find(j)
                    if ri == rj:
                        continue
                    if near is None:
                        near = ball(c)
                    if cells[j] in near:
                        parent[max(ri, rj)] = min(ri, rj)
    comps: dict[int, list[int]] = {}
    for i in range(len(cells)):
        comps.setdefault(find(i), []).append(i)
    return sorted(tuple(g) for g in comps.values())


class GridTables(PairConstraintTables):
    """The bounded game of a gridworld group for the built-in predicate, in closed form:
    the ``explicit tables`` of :mod:`mbds_formal.shields.local`, exactly the tables of the
    synthesized k-step shield (:class:`~mbds_formal.shields.kstep.KStepShield` on the
    group's :class:`LocalGridAbstraction`), at every local state and time ``t < k``.

    Why it is exact. Every agent can stay, and a state with no two agents in one cell is
    safe once no one moves, so every safe state can be kept safe forever: the controlled
    invariant is the safe set (:meth:`LocalGridAbstraction.controlled_invariant`). By
    induction from the horizon, the states winning at time ``t`` are then the safe states
    reachable in ``t`` steps, ``W_t = safe & R_t`` (all agents staying from a state of
    ``R_t`` stays in ``R_{t+1}``), with or without the terminal condition. So a joint
    action is safe at a group state at time ``t`` iff the state is in ``safe & R_t`` and
    its successor is safe: no two agents in one cell, no two agents swapped. The
    successor is a product over agents and both conditions are on pairs, so the tables
    are pair constraints (:class:`~mbds_formal.envs.pairwise.PairConstraintTables`).

    The queried state holds the positions only (a shield's tables quantify the last
    moves ``dir`` out), so the state condition is ``R_t`` and "some last moves make the
    positions safe": ``R_t`` is the product of each agent's cells at distance ``<= t``
    from its anchor with the last moves that reach them in ``t`` steps (a stay, or a
    move from a cell at distance ``<= t - 1``). Tested equal to the synthesized shield
    on every state and time of generated groups.

    Args:
        local: the group's local abstraction.
        anchor: the local state the shield is anchored at (one ``(pos, dir)`` per agent).
        k: the look-ahead.
    """

    def __init__(self, local: LocalGridAbstraction, anchor: State, k: int) -> None:
        super().__init__((STAY, UP, DOWN, LEFT, RIGHT), local.n_agents)
        self.k = k
        self.local = local
        self.dist: list[dict[int, int]] = []
        for i, s in enumerate(anchor):
            d = {int(s[0]): 0}
            todo = deque([int(s[0])])
            while todo:
                p = todo.popleft()
                for q in local._move[i][p]:
                    if q not in d:
                        d[q] = d[p] + 1
                        todo.append(q)
            self.dist.append(d)
        self.pairs = list(itertools.combinations(range(local.n_agents), 2))
        self._cons_memo: dict[tuple[int, tuple], Constraints | None] = {}

    def covers(self, t: int, local: tuple) -> bool:
        """Whether the positions are reachable at time ``t < k`` (every agent within
        ``t`` moves of its anchor)."""
        if not 0 <= t < self.k:
            return False
        return all(self.dist[i].get(p, self.k + 1) <= t for i, p in enumerate(local))

    def _last_moves(self, t: int, i: int, p: int) -> tuple[int, ...]:
        """The last moves agent ``i`` can have at position ``p`` at time ``t``."""
        d = self.dist[i]
        out = []
        if (t == 0 and d.get(p) == 0) or (t >= 1 and d.get(p, t) <= t - 1):
            out.append(STAY)
        if t >= 1:
            r, c = self.local.cells[i][p]
            for a in (UP, DOWN, LEFT, RIGHT):
                e = self.local.index[i].get((r - DELTA[a][0], c - DELTA[a][1]))
                if e is not None and d.get(e, t) <= t - 1:
                    out.append(a)
        return tuple(out)

    def _live(self, t: int, local: tuple) -> bool:
        """Whether the positions are in ``safe & R_t`` for some last moves."""
        cells = [self.local.cells[i][p] for i, p in enumerate(local)]
        if len(set(cells)) != len(cells):
            return False
        moves = [self._last_moves(t, i, p) for i, p in enumerate(local)]
        if not all(moves):
            return False
        # an agent that may have stayed does: it then swapped with no one; the others
        # (at distance exactly t) need last moves with no swapped pair among them
        forced = [i for i, ms in enumerate(moves) if STAY not in ms]
        for choice in itertools.product(*(moves[i] for i in forced)):
            last = dict(zip(forced, choice, strict=True))
            if not any(
                self._swap(cells[i], last[i], cells[j], last[j])
                for i, j in itertools.combinations(forced, 2)
            ):
                return True
        return False

    @staticmethod
    def _swap(ci: Offset, ai: int, cj: Offset, aj: int) -> bool:
        """Whether agents at ``ci``, ``cj`` that last moved ``ai``, ``aj`` just swapped."""
        if ai == STAY or aj != _OPPOSITE[ai]:
            return False
        return cj == (ci[0] - DELTA[ai][0], ci[1] - DELTA[ai][1])

    def constraints(self, t: int, local: tuple) -> Constraints | None:
        """``None`` off ``safe & R_t``; else per pair of agents that can meet in one step,
        the joint actions after which they are in different cells and have not swapped."""
        key = (t, local)
        if key in self._cons_memo:
            return self._cons_memo[key]
        out: Constraints | None = None
        if self.covers(t, local) and self._live(t, local):
            cells = self.local.cells
            nxt = [[cells[i][q] for q in self.local._move[i][p]] for i, p in enumerate(local)]
            out = {}
            for i, j in self.pairs:
                (ri, ci), (rj, cj) = cells[i][local[i]], cells[j][local[j]]
                if abs(ri - rj) + abs(ci - cj) > 2:
                    continue  # one move each cannot bring them together
                here_i, here_j = (ri, ci), (rj, cj)
                ok = frozenset(
                    (a, b)
                    for a, ni in enumerate(nxt[i])
                    for b, nj in enumerate(nxt[j])
                    if ni != nj and not (ni == here_j and nj == here_i)
                )
                if len(ok) < N_ACTIONS * N_ACTIONS:
                    out[(i, j)] = ok
        if len(self._cons_memo) >= 1 << 14:
            self._cons_memo.clear()
        self._cons_memo[key] = out
        return out


@dataclass(frozen=True, eq=False)
class GridLocalView:
    """One group's local abstraction, anchored at the group's cells (see the module docstring).

    Attributes:
        abstraction: the local abstraction (agents ``0..m-1`` = the group in order).
        key: what the local game depends on: relative anchors and reachable cell sets.
        position: the absolute origin (for obligations that are not translation invariant).
        anchor: the local state of the group's cells (directions 0).
        query_vars: the local variables a global state fixes (the positions); the last
            moves (``dir``) are quantified out of a shield's tables.
        memory_estimate: bytes for the group game's BDD manager.
    """

    abstraction: LocalGridAbstraction
    key: tuple
    position: Offset
    anchor: State
    query_vars: tuple[str, ...]
    memory_estimate: int
    base: GridworldAbstraction
    k: int = 0
    _seen: dict = field(default_factory=dict, compare=False, repr=False)
    _tables: dict = field(default_factory=dict, compare=False, repr=False)

    def explicit_tables(self, terminal: bool) -> GridTables:
        """The group's tables in closed form for the built-in predicate
        (:class:`GridTables`; the same with and without the terminal condition, which is
        the safe set), shared by the views with the same :attr:`key`."""
        hit = self._tables.get(self.key)
        if hit is None:
            if len(self._tables) >= 1 << 12:
                self._tables.clear()
            hit = self._tables[self.key] = GridTables(self.abstraction, self.anchor, self.k)
        return hit

    def to_local(self, state: State) -> tuple[int, ...] | None:
        """The local positions of a global group state, or ``None`` if one is outside."""
        hit = self._seen.get(state, False)
        if hit is not False:
            return hit
        out: list[int] | None = []
        r0, c0 = self.position
        cols = self.base.grid.cols
        index = self.abstraction.index
        for n, s in enumerate(state):
            r, c = divmod(int(s[0]), cols)
            p = index[n].get((r - r0, c - c0))
            if p is None:
                out = None
                break
            out.append(p)  # type: ignore[union-attr]
        local = None if out is None else tuple(out)
        if len(self._seen) >= 4096:
            self._seen.clear()
        self._seen[state] = local
        return local


class GridLocalizer:
    """Builds the :class:`GridLocalView` of groups of a gridworld for look-ahead ``k``,
    with the BFS balls and keys cached."""

    def __init__(self, base: GridworldAbstraction, k: int) -> None:
        # a proxy: the gridworld keeps its localizers, and a reference cycle through it would
        # leave its cached BDDs to the garbage collector (which may free a manager first)
        self.base: GridworldAbstraction = weakref.proxy(base)
        self.k = k
        self._reach: dict[int, dict[int, int]] = {}
        self._rel: dict[int, tuple[Offset, ...]] = {}
        self._keys: dict[tuple[int, ...], tuple] = {}
        self._views: dict[tuple[Group, tuple[int, ...]], GridLocalView] = {}
        self._tables: dict[tuple, GridTables] = {}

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
        """The key of a group anchored at ``cells``: the anchors relative to the first,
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

    def view(self, group: Group, state: State) -> GridLocalView:
        """The local view of ``group`` at its global state ``state`` (one ``(cell,)`` each)."""
        cells = [int(s[0]) for s in state]
        hit = self._views.get((group, tuple(cells)))
        if hit is not None:
            return hit
        base = self.base
        key = self.key(cells)
        anchors, rel = key
        origin = base.cell_of(cells[0])
        local = LocalGridAbstraction(rel, globals_=(tuple(group), origin, base.grid.cols))
        anchor = tuple((local.index[i][a], 0) for i, a in enumerate(anchors))
        memory = _MEMORY_BY_SIZE[min(len(cells), len(_MEMORY_BY_SIZE)) - 1]
        qv = tuple(f"pos{n}" for n in range(len(cells)))
        view = GridLocalView(
            local, key, origin, anchor, qv, memory, base, self.k, _tables=self._tables
        )
        if len(self._views) >= 1 << 14:
            self._views.clear()
        self._views[(group, tuple(cells))] = view
        return view
