"""Test helpers: a one-way conveyor abstraction, random maps, and the explicit oracle game."""

from __future__ import annotations

import itertools
from collections.abc import Callable

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant

from mbds_formal.envs.abstraction import FiniteAbstraction, Group, JointAction, State
from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
from mbds_formal.envs.gridworld_maps import GridMap
from mbds_formal.games.explicit import ExplicitGame
from mbds_formal.ltl.ast import IntRange

# ---------------------------------------------------------------- conveyor


class ConveyorAbstraction:
    """One agent on a line ``0 .. n-1``: actions 0 stay, 1 left, 2 right.

    Cells in ``belt`` are a one-way conveyor: whatever the agent does, it moves one
    cell right. The last cell is a hazard (unsafe). Staying is therefore not always
    safe: an agent on the belt is doomed ``n-1-c`` steps later.
    """

    n_agents = 1

    def __init__(self, n: int = 8, belt: tuple[int, ...] = (3, 4, 5, 6)) -> None:
        self.n = n
        self.belt = frozenset(belt)
        self.hazard = n - 1

    def move(self, c: int, a: int) -> int:
        if c in self.belt:
            return c + 1
        if c == self.hazard:
            return c
        return max(0, c - 1) if a == 1 else min(self.n - 1, c + 1) if a == 2 else c

    def state_variables(self, agent):
        return [("pos0", IntRange(0, self.n - 1))]

    def action_variable(self, agent):
        return ("act0", IntRange(0, 2))

    def actions(self, agent):
        return (0, 1, 2)

    def successors(self, state, joint_action, group=None):
        return {((self.move(state[0][0], joint_action[0]),),)}

    def is_safe(self, state, group=None):
        return state[0][0] != self.hazard

    def is_safe_transition(self, state, joint_action, next_state, group=None):
        return True

    def propositions(self, group=None):
        return ["hazard"]

    def label(self, state, group=None):
        return frozenset({"hazard"}) if state[0][0] == self.hazard else frozenset()

    def valuation(self, state, group=None):
        return {"pos0": state[0][0]}

    def abstract(self, concrete):
        return ((int(concrete),),)

    def declare(self, ctx, group=None):
        for name, dom in [*self.state_variables(0), self.action_variable(0)]:
            if name not in ctx.vars:
                ctx.declare(name, dom)

    def transition_relation(self, ctx, group=None):
        self.declare(ctx)
        u = ctx.bdd.false
        for c in range(self.n):
            for a in range(3):
                nxt = ctx.eq("pos0", self.move(c, a), primed=True)
                u |= ctx.eq("pos0", c) & ctx.eq("act0", a) & nxt
        return [u]

    def safe_states(self, ctx, group=None):
        self.declare(ctx)
        return ctx.invariant(["pos0"]) & ~ctx.eq("pos0", self.hazard)

    def safe_transitions(self, ctx, group=None):
        return []

    def proposition(self, ctx, name, group=None):
        return ctx.eq("pos0", self.hazard)


# ---------------------------------------------------------------- maps


@st.composite
def small_maps(draw, min_free: int = 3) -> GridMap:
    rows = draw(st.integers(3, 4))
    cols = draw(st.integers(3, 5))
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    obstacles = draw(st.sets(st.sampled_from(cells), max_size=len(cells) // 4))
    if rows * cols - len(obstacles) < min_free:
        obstacles = set()
    return GridMap("random", rows, cols, frozenset(obstacles))


@st.composite
def starts(draw, grid: GridMap, n: int) -> tuple:
    return tuple(draw(st.permutations(list(grid.free_cells)))[:n])


# ---------------------------------------------------------------- explicit oracle


def explicit_shield_game(
    ab: FiniteAbstraction,
    group: Group,
    is_safe: Callable[[State], bool] | None = None,
    is_safe_transition: Callable[[State, JointAction, State], bool] | None = None,
    states: list[State] | None = None,
) -> tuple[ExplicitGame, set]:
    """The shield game built from the abstraction's explicit view only.

    A game state is ``(local states..., actions..., bad)``; returns the game and its
    safe states. ``states`` defaults to every valuation of the state variables.
    """
    is_safe = is_safe or (lambda s: ab.is_safe(s, group))
    is_safe_transition = is_safe_transition or (
        lambda s, a, t: ab.is_safe_transition(s, a, t, group)
    )
    if states is None:
        doms = []
        for i in group:
            ((name, dom),) = ab.state_variables(i)
            doms.append([(v,) for v in range(dom.lo, dom.hi + 1)])
        states = [tuple(s) for s in itertools.product(*doms)]
    acts = [tuple(a) for a in itertools.product(*(ab.actions(i) for i in group))]
    n = len(group)
    names = [f"s{i}" for i in group] + [f"a{i}" for i in group] + ["bad"]
    env_idx = [*range(n), 2 * n]
    sys_idx = list(range(n, 2 * n))
    gstates = [(*s, *a, b) for s in states for a in acts for b in (False, True)]
    env_moves, sys_moves = {}, {}
    for g in gstates:
        s, a = g[:n], g[n : 2 * n]
        moves = []
        for t in sorted(ab.successors(s, a, group)):
            moves.append((*t, not is_safe_transition(s, a, t)))
        env_moves[g] = moves
        for xs in moves:
            sys_moves[(g, xs)] = acts
    game = ExplicitGame(
        names,
        env_idx,
        sys_idx,
        gstates,
        lambda s: True,
        lambda s: True,
        env_moves,
        sys_moves,
        [lambda s, t: True],
        [lambda s, t: True],
        False,
        "forall",
    )
    safe = {g for g in gstates if is_safe(g[:n]) and not g[2 * n]}
    return game, safe


# ---------------------------------------------------------------- shield state machines


def one_step_safe(ab, state, action) -> bool:
    """The explicit criterion: in the gridworld every safe state can be held forever (all
    stay), so a joint action is winning iff its successor and its transition are safe."""
    return all(
        ab.is_safe(t) and ab.is_safe_transition(state, action, t)
        for t in ab.successors(state, action)
    )


class ShieldMachine(RuleBasedStateMachine):
    """What the shield state machines share: a random world, a checked step, safety.

    Subclasses draw the world with :meth:`draw_world`, build ``self.shield``, and in
    their rule call :meth:`checked_step`, add their own properties, then :meth:`advance`.
    """

    def draw_world(self, data) -> int:
        """Draw map, agents and starts into ``self.ab`` / ``self.state``; returns ``k``."""
        grid = data.draw(small_maps(), label="map")
        n = data.draw(st.integers(2, 3), label="agents")
        self.ab = GridworldAbstraction(grid, n)
        self.state = self.ab.state_of_cells(data.draw(starts(grid, n), label="starts"))
        return data.draw(st.integers(1, 3), label="k")

    def checked_step(self, data) -> tuple[tuple, tuple, tuple]:
        """One shield step on an arbitrary proposal, with properties (3) and (1) checked."""
        n = self.ab.n_agents
        proposal = tuple(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
        # (3) a safe action always exists: step never raises
        out, flags = self.shield.step(self.state, proposal)
        assert flags == tuple(p != a for p, a in zip(proposal, out, strict=True)), (out, flags)
        # (1) the executed joint action never collides, swaps or enters an obstacle
        assert one_step_safe(self.ab, self.state, out), (self.state, proposal, out)
        return proposal, out, flags

    def advance(self, out) -> None:
        (self.state,) = self.ab.successors(self.state, out)

    @invariant()
    def state_is_safe(self):
        if hasattr(self, "ab"):
            assert self.ab.is_safe(self.state), self.state
