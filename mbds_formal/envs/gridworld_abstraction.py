"""The given abstraction of the multi-agent gridworld (Melo & Veloso maps).

Each agent ``i`` has one state variable ``pos{i}``: the index of its cell in
row-major order, ``pos = row * cols + col``, over the whole rectangle
``0 .. rows*cols-1`` (obstacle cells included). The numbering is the one the
spec files use (``specs/collision.ltl``: ``cell = row * SIDE + col``), so a spec
atom such as ``pos0 != 7`` or ``G(pos[i] != o)`` means the same thing here; the
obstacle cells stay in the domain so that "no agent in an obstacle" is a real
spec atom (unreachable by construction, but checked).

Actions (``act{i} : 0..4``): 0 stay, 1 up (row-1), 2 down (row+1), 3 left
(col-1), 4 right (col+1). A move into an obstacle or off the map leaves the
agent in place. The dynamics are deterministic given the joint action, and an
agent's move depends on its own cell and action only.

Safety (the built-in predicate): no two agents in one cell, no agent in an
obstacle cell (states), and no two agents swapping cells (transitions).
"""

from __future__ import annotations

from collections.abc import Sequence

from mbds_formal.envs.abstraction import (
    Action,
    AgentId,
    Group,
    JointAction,
    Proposition,
    State,
    VariableDecl,
    check_proposition,
    check_step,
    declare_group,
)
from mbds_formal.envs.gridworld_maps import Cell, GridMap
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.ast import Cmp, Formula, Int, IntRange, Var, conjoin
from mbds_formal.symbolic.backend import BDDNode
from mbds_formal.symbolic.context import StateBDD, SymbolicContext, Valuation

__all__ = [
    "GridworldAbstraction",
    "STAY",
    "UP",
    "DOWN",
    "LEFT",
    "RIGHT",
    "ACTION_NAMES",
    "N_ACTIONS",
    "DELTA",
]

STAY, UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3, 4
ACTION_NAMES = ("stay", "up", "down", "left", "right")
N_ACTIONS = len(ACTION_NAMES)
"""How many actions a gridworld agent has (the env's ``Discrete(N_ACTIONS)``)."""
DELTA: dict[int, tuple[int, int]] = {
    STAY: (0, 0),
    UP: (-1, 0),
    DOWN: (1, 0),
    LEFT: (0, -1),
    RIGHT: (0, 1),
}
"""The move table: an action's (row, column) offset. The one copy; the env, the local
abstraction and the shields read it from here."""


class GridworldAbstraction:
    """N agents on a :class:`GridMap` (implements :class:`FiniteAbstraction`).

    Args:
        grid: the map.
        n_agents: number of agents (>= 1).

    Raises:
        ShieldError: ``n_agents`` < 1, or the map has fewer free cells than agents.
    """

    def __init__(self, grid: GridMap, n_agents: int) -> None:
        if n_agents < 1:
            raise ShieldError(f"a gridworld needs at least one agent, not {n_agents}")
        if len(grid.free_cells) < n_agents:
            raise ShieldError(
                f"map {grid.name} has {len(grid.free_cells)} free cells for {n_agents} agents"
            )
        self.grid = grid
        self._n = n_agents
        self.n_cells = grid.rows * grid.cols
        self.obstacle_cells = frozenset(self.cell_index(c) for c in grid.obstacles)
        # move[cell][action] -> next cell (obstacle cells: the agent stays, for totality)
        self._safe_cache: dict[Group, tuple[SymbolicContext, StateBDD]] = {}
        self._balls: dict[int, dict[int, dict[int, int]]] = {}
        self._localizers: dict[int, object] = {}
        self._move: list[tuple[int, ...]] = []
        for p in range(self.n_cells):
            r, c = self.cell_of(p)
            row = []
            for a in range(5):
                dr, dc = DELTA[a]
                tgt = (r + dr, c + dc)
                ok = p not in self.obstacle_cells and grid.is_free(tgt)
                row.append(self.cell_index(tgt) if ok else p)
            self._move.append(tuple(row))

    # ------------------------------------------------------------ cells
    @property
    def n_agents(self) -> int:
        return self._n

    def cell_index(self, cell: Cell) -> int:
        """Row-major index of a ``(row, col)`` cell."""
        return cell[0] * self.grid.cols + cell[1]

    def cell_of(self, index: int) -> Cell:
        """The ``(row, col)`` cell of a row-major index."""
        return divmod(index, self.grid.cols)

    def move(self, index: int, action: Action) -> int:
        """The cell an agent at ``index`` reaches with ``action``."""
        return self._move[index][action]

    def state_of_cells(self, cells: Sequence[Cell]) -> State:
        """The abstract state of agents standing on ``cells``."""
        return tuple((self.cell_index((int(r), int(c))),) for r, c in cells)

    def abstract(self, concrete: object) -> State:
        """A concrete state — a sequence of ``(row, col)`` per agent — as an abstract state.

        Raises:
            ShieldError: wrong number of agents, or a cell off the map.
        """
        cells = list(concrete)  # type: ignore[call-overload]
        if len(cells) != self._n:
            raise ShieldError(f"expected {self._n} agent cells, got {len(cells)}")
        for r, c in cells:
            if not (0 <= r < self.grid.rows and 0 <= c < self.grid.cols):
                raise ShieldError(f"cell ({r}, {c}) is off the {self.grid.name} map")
        return self.state_of_cells(cells)

    # ------------------------------------------------------------ variables
    def _group(self, group: Group | None) -> Group:
        return tuple(range(self._n)) if group is None else tuple(group)

    def state_variables(self, agent: AgentId) -> list[VariableDecl]:
        return [(f"pos{agent}", IntRange(0, self.n_cells - 1))]

    def action_variable(self, agent: AgentId) -> VariableDecl:
        return (f"act{agent}", IntRange(0, 4))

    def actions(self, agent: AgentId) -> tuple[Action, ...]:
        return (STAY, UP, DOWN, LEFT, RIGHT)

    # ------------------------------------------------------------ explicit view
    def successors(
        self, state: State, joint_action: JointAction, group: Group | None = None
    ) -> set[State]:
        g = self._group(group)
        check_step(state, joint_action, g)
        return {
            tuple((self._move[int(s[0])][a],) for s, a in zip(state, joint_action, strict=True))
        }

    def is_safe(self, state: State, group: Group | None = None) -> bool:
        cells = [s[0] for s in state]
        return len(set(cells)) == len(cells) and not any(p in self.obstacle_cells for p in cells)

    def is_safe_transition(
        self,
        state: State,
        joint_action: JointAction,
        next_state: State,
        group: Group | None = None,
    ) -> bool:
        n = len(state)
        for i in range(n):
            for j in range(i + 1, n):
                if next_state[i] == state[j] and next_state[j] == state[i] and state[i] != state[j]:
                    return False
        return True

    def propositions(self, group: Group | None = None) -> list[Proposition]:
        g = self._group(group)
        out = ["collision"]
        out += [f"collide{i}_{j}" for k, i in enumerate(g) for j in g[k + 1 :]]
        out += [f"obstacle{i}" for i in g]
        return out

    def label(self, state: State, group: Group | None = None) -> frozenset[Proposition]:
        g = self._group(group)
        out = set()
        for k, i in enumerate(g):
            if state[k][0] in self.obstacle_cells:
                out.add(f"obstacle{i}")
            for m in range(k + 1, len(g)):
                if state[k][0] == state[m][0]:
                    out.add(f"collide{i}_{g[m]}")
                    out.add("collision")
        return frozenset(out)

    def valuation(self, state: State, group: Group | None = None) -> Valuation:
        g = self._group(group)
        return {f"pos{i}": s[0] for i, s in zip(g, state, strict=True)}

    # ------------------------------------------------------------ symbolic view
    def declare(self, ctx: SymbolicContext, group: Group | None = None) -> None:
        declare_group(self, ctx, group)

    def transition_relation(
        self, ctx: SymbolicContext, group: Group | None = None
    ) -> list[BDDNode]:
        """One part per agent: ``pos_i' = move(pos_i, act_i)``."""
        self.declare(ctx, group)
        parts = []
        for i in self._group(group):
            p, a = f"pos{i}", f"act{i}"
            u = ctx.bdd.false
            for cell in range(self.n_cells):
                by_target: dict[int, BDDNode] = {}
                for act in range(5):
                    t = self._move[cell][act]
                    by_target[t] = by_target.get(t, ctx.bdd.false) | ctx.eq(a, act)
                moves = ctx.bdd.false
                for t, acts in by_target.items():
                    moves |= acts & ctx.eq(p, t, primed=True)
                u |= ctx.eq(p, cell) & moves
            parts.append(u)
        return parts

    def safety_formula(self, group: Group | None = None) -> Formula:
        """The state predicate as an AST formula over ``pos`` variables."""
        g = self._group(group)
        fs: list[Formula] = []
        for k, i in enumerate(g):
            for j in g[k + 1 :]:
                fs.append(Cmp("!=", Var(f"pos{i}"), Var(f"pos{j}")))
        for i in g:
            for o in sorted(self.obstacle_cells):
                fs.append(Cmp("!=", Var(f"pos{i}"), Int(o)))
        return conjoin(fs)

    def safe_states(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """No two agents in one cell, no agent on an obstacle (same as :meth:`safety_formula`;
        the equalities are built bit by bit, which is much faster than compiling them)."""
        g = self._group(group)
        hit = self._safe_cache.get(g)
        if hit is not None and hit[0] is ctx:
            return hit[1]
        self.declare(ctx, g)
        bdd = ctx.bdd
        u = ctx.invariant([f"pos{i}" for i in g])
        for k, i in enumerate(g):
            for j in g[k + 1 :]:
                same = bdd.true
                for bi, bj in zip(ctx.vars[f"pos{i}"].bits, ctx.vars[f"pos{j}"].bits, strict=True):
                    same &= bdd.apply("<->", bdd.var(bi), bdd.var(bj))
                u &= ~same
        for i in g:
            for o in self.obstacle_cells:
                u &= ~ctx.eq(f"pos{i}", o)
        self._safe_cache[g] = (ctx, u)  # the all-different BDD is costly: build it once
        return u

    def controlled_invariant(self, ctx: SymbolicContext, group: Group | None = None) -> StateBDD:
        """States from which safety can be kept forever: every safe state (all agents stay).

        An optional extension of :class:`FiniteAbstraction`; the shield's terminal
        condition uses it instead of solving the unbounded safety game.
        """
        return self.safe_states(ctx, group)

    def safe_transitions(self, ctx: SymbolicContext, group: Group | None = None) -> list[BDDNode]:
        """No swap, one part per pair of agents, over current cells and actions only (the
        dynamics are deterministic).

        Written as a disjunction over adjacent cell pairs: the formula
        ``pos_i' = pos_j & pos_j' = pos_i`` has a BDD exponential in the cell bits
        under the interleaved order, this one stays small.
        """
        g = self._group(group)
        self.declare(ctx, g)
        bdd = ctx.bdd
        opposite = {UP: DOWN, DOWN: UP, LEFT: RIGHT, RIGHT: LEFT}
        moves = [
            (c, a, self._move[c][a])
            for c in range(self.n_cells)
            for a in (UP, DOWN, LEFT, RIGHT)
            if self._move[c][a] != c
        ]
        parts = []
        for k, i in enumerate(g):
            for j in g[k + 1 :]:
                swap = bdd.false
                for c, a, d in moves:
                    swap |= (
                        ctx.eq(f"pos{i}", c)
                        & ctx.eq(f"act{i}", a)
                        & ctx.eq(f"pos{j}", d)
                        & ctx.eq(f"act{j}", opposite[a])
                    )
                parts.append(~swap)
        return parts

    def proposition(
        self, ctx: SymbolicContext, name: Proposition, group: Group | None = None
    ) -> StateBDD:
        """``collision``, ``collide{i}_{j}`` or ``obstacle{i}`` as a BDD.

        Raises:
            ShieldError: an unknown proposition, or one about agents outside the group.
        """
        g = self._group(group)
        check_proposition(name, self.propositions(g), g)
        self.declare(ctx, g)
        if name == "collision":
            u = ctx.bdd.false
            for k, i in enumerate(g):
                for j in g[k + 1 :]:
                    u |= self.proposition(ctx, f"collide{i}_{j}", g)
            return u
        if name.startswith("collide"):
            a, b = name[len("collide") :].split("_")
            return ctx.compile(Cmp("=", Var(f"pos{a}"), Var(f"pos{b}")))
        agent = name[len("obstacle") :]
        u = ctx.bdd.false
        for o in self.obstacle_cells:
            u |= ctx.eq(f"pos{agent}", o)
        return u

    # ------------------------------------------------------------ localization
    min_cluster_radius = 2
    """Agents more than 2 moves apart cannot meet or swap in one step (one cell per move)."""

    def cluster(self, state: State, radius: int) -> list[Group]:
        """Groups of agents within ``radius`` moves over free cells of each other
        (connected components; the localization protocol of dynamic shielding)."""
        from mbds_formal.envs.gridworld_local import cluster_agents

        cells = [int(s[0]) for s in state]
        return cluster_agents(self, cells, radius, self._balls.setdefault(radius, {}))

    def local_view(self, group: Group, state: State, k: int):  # noqa: ANN201
        """The :class:`~mbds_formal.envs.gridworld_local.GridLocalView` of ``group`` at its
        state ``state``: the cells its agents reach within ``k`` moves, re-centred."""
        from mbds_formal.envs.gridworld_local import GridLocalizer

        loc = self._localizers.get(k)
        if loc is None:
            loc = self._localizers[k] = GridLocalizer(self, k)
        return loc.view(tuple(group), tuple(state))  # type: ignore[attr-defined]
