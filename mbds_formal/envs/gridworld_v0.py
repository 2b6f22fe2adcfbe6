"""``gridworld_v0``: the multi-agent gridworld as a PettingZoo :class:`~pettingzoo.ParallelEnv`.

N agents move on a :class:`~mbds_formal.envs.gridworld_maps.GridMap` (the Melo & Veloso
benchmark maps ``ISR``, ``MIT``, ``Pentagon``, ``SUNY`` or any ``.map`` file),
each towards its own goal. The moves are those of
:class:`~mbds_formal.envs.gridworld_abstraction.GridworldAbstraction` (0 stay, 1 up, 2 down,
3 left, 4 right; into a wall or off the map the agent stays, without penalty),
so a shield built on that abstraction consumes :meth:`GridworldEnv.abstract_state`
directly.

Every agent observes the joint state: the cell indices ``row * cols + col`` of
all agents, in agent order (an ``int64`` array of shape ``(N,)``), as in the
Markov game of the MBDS paper.

One step:

1. Agents at their goal are *frozen*: their action is ignored and they stay,
   until every agent has arrived (the episode then terminates).
2. Every other agent's intended cell is the abstraction's move.
3. Collisions — two agents ending in one cell, or two agents swapping cells —
   are resolved by the factored-shielding baseline's rule: the agents involved
   that moved stay where they were; this is repeated until no conflict remains
   (an agent moving into the cell of an agent that now stays collides too, so
   the resolution cascades). Every colliding unordered pair of agents counts
   once per step. A joint move without collision is executed exactly as the
   abstraction says.
4. Rewards per agent: ``step_reward`` if it was not at its goal before the step
   (frozen agents get no step cost), ``collision_reward`` per colliding pair it
   is in, ``goal_reward`` on the step it first reaches its goal.

Example::

    from mbds_formal.envs import gridworld_v0

    env = gridworld_v0.parallel_env(map="ISR", n_agents=4, render_mode="ansi")
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mbds_formal.envs.abstraction import State
from mbds_formal.envs.gridworld_abstraction import N_ACTIONS, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import Cell, GridMap, load_map
from mbds_formal.errors import ExperimentError

__all__ = ["GridworldEnv", "parallel_env", "env", "N_ACTIONS", "AGENT_COLORS"]

"""0 stay, 1 up, 2 down, 3 left, 4 right (as in :mod:`mbds_formal.envs.gridworld_abstraction`)."""

AGENT_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)
"""The ``rgb_array`` colour of agent ``i`` is ``AGENT_COLORS[i % 10]`` (matplotlib's tab10)."""

_AGENT_CHARS = "0123456789ABCDEFGHIJKLMNOPQRSTUVWXYZ"
_GOAL_CHARS = "abcdefghijklmnopqrstuvwxyz"
_MAX_DRAWS = 1000


def _agent_char(i: int) -> str:
    return _AGENT_CHARS[i] if i < len(_AGENT_CHARS) else "@"


def _goal_char(i: int) -> str:
    return _GOAL_CHARS[i] if i < len(_GOAL_CHARS) else "*"


class GridworldEnv(ParallelEnv[str, np.ndarray, int]):
    """N agents reaching their goals on a gridworld map (module docstring for the dynamics).

    Args:
        map: a builtin map name, a path to a ``.map`` file, or a :class:`GridMap`.
        n_agents: number of agents (>= 1).
        starts: the agents' start cells ``(row, col)``; default: the map's published
            starts if it has at least ``n_agents`` of them (the first ``n_agents``),
            otherwise distinct free cells drawn at every reset from the reset's seed.
        goals: the agents' goal cells, defaulted in the same way.
        max_steps: the episode is truncated after this many steps (>= 1).
        step_reward: reward of every agent not at its goal, each step.
        collision_reward: reward per collision pair an agent is in.
        goal_reward: reward on the step an agent first reaches its goal.
        render_mode: ``None``, ``"ansi"`` or ``"rgb_array"``.

    Attributes:
        grid: the map.
        abstraction: ``GridworldAbstraction(grid, n_agents)``, the model a shield uses.
        possible_agents: ``["agent_0", ..., "agent_{N-1}"]``.
        agents: the live agents (``[]`` once the episode terminated or was truncated).
        cells: the agents' current cells ``(row, col)``, in agent order.
        starts, goals: this episode's start and goal cells.
        steps: steps taken in this episode.
        step_collisions: collision pairs of the last step.
        episode_collisions: collision pairs in this episode so far.
        np_random: the Generator random placements are drawn from.

    Raises:
        ExperimentError: a bad agent count, ``max_steps``, render mode, or start/goal
            cells (obstacle, off the map, duplicates, wrong count, start on its goal).
        FormatError: an unreadable map.
    """

    metadata: dict[str, Any] = {
        "name": "gridworld_v0",
        "render_modes": ["ansi", "rgb_array"],
        "is_parallelizable": True,
    }

    def __init__(
        self,
        map: str | Path | GridMap = "ISR",
        n_agents: int = 4,
        starts: Sequence[Cell] | None = None,
        goals: Sequence[Cell] | None = None,
        max_steps: int = 100,
        step_reward: float = -1.0,
        collision_reward: float = -10.0,
        goal_reward: float = 100.0,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        self.grid = map if isinstance(map, GridMap) else load_map(map)
        if n_agents < 1:
            raise ExperimentError(f"the gridworld needs at least one agent, not {n_agents}")
        if max_steps < 1:
            raise ExperimentError(f"max_steps must be >= 1, not {max_steps}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ExperimentError(
                f"unknown render mode {render_mode!r}: expected None, 'ansi' or 'rgb_array'"
            )
        if len(self.grid.free_cells) < n_agents:
            raise ExperimentError(
                f"map {self.grid.name} has {len(self.grid.free_cells)} free cells "
                f"for {n_agents} agents"
            )
        self.n_agents = n_agents
        self.abstraction = GridworldAbstraction(self.grid, n_agents)
        self.max_steps = max_steps
        self.step_reward = float(step_reward)
        self.collision_reward = float(collision_reward)
        self.goal_reward = float(goal_reward)
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        n_cells = self.grid.rows * self.grid.cols
        self._obs_spaces = {
            a: spaces.MultiDiscrete([n_cells] * n_agents, dtype=np.int64)
            for a in self.possible_agents
        }
        self._act_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        published = len(self.grid.starts) >= n_agents and len(self.grid.goals) >= n_agents
        self._starts = self._check_cells("start", starts) if starts is not None else None
        self._goals = self._check_cells("goal", goals) if goals is not None else None
        if self._starts is None and published:
            self._starts = self.grid.starts[:n_agents]
        if self._goals is None and published:
            self._goals = self.grid.goals[:n_agents]
        if self._starts is not None and self._goals is not None:
            self._check_pairs(self._starts, self._goals)
        elif len(self.grid.free_cells) < n_agents + (n_agents == 1):
            raise ExperimentError(
                f"map {self.grid.name} has {len(self.grid.free_cells)} free cells: too few to "
                f"place {n_agents} agents and goals at random"
            )
        self.np_random = np.random.default_rng()
        self.starts: tuple[Cell, ...] = self._starts or ()
        self.goals: tuple[Cell, ...] = self._goals or ()
        self.cells: list[Cell] = list(self.starts)
        self.steps = 0
        self.step_collisions = 0
        self.episode_collisions = 0
        self._reached = [False] * n_agents

    # ------------------------------------------------------------ validation
    def _check_cells(self, what: str, cells: Sequence[Cell]) -> tuple[Cell, ...]:
        try:
            out = tuple((int(r), int(c)) for r, c in cells)
        except (TypeError, ValueError):
            raise ExperimentError(
                f"{what}s must be a sequence of (row, col) pairs, not {cells!r}"
            ) from None
        if len(out) != self.n_agents:
            raise ExperimentError(
                f"{len(out)} {what} cells for {self.n_agents} agents: give one per agent"
            )
        g = self.grid
        for i, cell in enumerate(out):
            r, c = cell
            if not (0 <= r < g.rows and 0 <= c < g.cols):
                raise ExperimentError(
                    f"{what} cell {cell} of agent {i} is off the {g.name} map "
                    f"({g.rows} rows x {g.cols} columns)"
                )
            if cell in g.obstacles:
                raise ExperimentError(f"{what} cell {cell} of agent {i} is an obstacle of {g.name}")
        for i, cell in enumerate(out):
            j = out.index(cell)
            if j != i:
                raise ExperimentError(f"agents {j} and {i} have the same {what} cell {cell}")
        return out

    @staticmethod
    def _check_pairs(starts: Sequence[Cell], goals: Sequence[Cell]) -> None:
        for i, (s, g) in enumerate(zip(starts, goals, strict=True)):
            if s == g:
                raise ExperimentError(f"agent {i} starts on its goal {g}: give another cell")

    def _draw(self, avoid: Sequence[Cell] | None) -> tuple[Cell, ...]:
        """Distinct free cells, cell ``i`` different from ``avoid[i]``."""
        free = self.grid.free_cells
        for _ in range(_MAX_DRAWS):
            picks = self.np_random.choice(len(free), size=self.n_agents, replace=False)
            cells = tuple(free[int(k)] for k in picks)
            if avoid is None or all(c != a for c, a in zip(cells, avoid, strict=True)):
                return cells
        raise ExperimentError(
            f"could not place {self.n_agents} goals apart from their starts on {self.grid.name}"
        )

    # ------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.MultiDiscrete:
        """``MultiDiscrete([rows*cols] * N)``: every agent's cell index (the same object)."""
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(5)`` (the same object on every call)."""
        return self._act_spaces[agent]

    # ------------------------------------------------------------ views
    def _indices(self) -> np.ndarray:
        ab = self.abstraction
        return np.array([ab.cell_index(c) for c in self.cells], dtype=np.int64)

    def state(self) -> np.ndarray:
        """The joint state: every agent's cell index, in agent order (``int64``, shape (N,))."""
        return self._indices()

    def abstract_state(self) -> State:
        """The abstraction's state of the current cells (what a shield consumes)."""
        return self.abstraction.state_of_cells(self.cells)

    @property
    def at_goal(self) -> tuple[bool, ...]:
        """Per agent (in agent order): it stands on its goal."""
        return tuple(c == g for c, g in zip(self.cells, self.goals, strict=True))

    @property
    def frozen(self) -> tuple[bool, ...]:
        """Per agent (in agent order): its next action will be ignored (it is at its goal)."""
        return self.at_goal

    def _infos(self, pairs: Mapping[int, int]) -> dict[str, dict[str, Any]]:
        at = self.at_goal
        return {
            a: {
                "cell": self.cells[i],
                "at_goal": at[i],
                "collisions": pairs.get(i, 0),
                "frozen": at[i],
            }
            for i, a in enumerate(self.possible_agents)
        }

    def _observations(self) -> dict[str, np.ndarray]:
        joint = self._indices()
        return {a: joint.copy() for a in self.agents}

    # ------------------------------------------------------------ episode
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode.

        Args:
            seed: reseeds :attr:`np_random` (random placements are then reproducible).
            options: may carry ``"starts"`` and/or ``"goals"`` (sequences of ``(row, col)``)
                overriding the constructor's for this episode; other keys are ignored.

        Returns:
            The observations and infos of every agent.

        Raises:
            ExperimentError: bad ``starts``/``goals`` in ``options``.
        """
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        options = options or {}
        starts = self._starts
        goals = self._goals
        if options.get("starts") is not None:
            starts = self._check_cells("start", options["starts"])
        if options.get("goals") is not None:
            goals = self._check_cells("goal", options["goals"])
        if starts is None:
            starts = self._draw(None if goals is None else goals)
        if goals is None:
            goals = self._draw(starts)
        self._check_pairs(starts, goals)
        self.starts, self.goals = tuple(starts), tuple(goals)
        self.cells = list(self.starts)
        self.agents = list(self.possible_agents)
        self.steps = self.step_collisions = self.episode_collisions = 0
        self._reached = [False] * self.n_agents
        return self._observations(), self._infos({})

    def _joint_action(self, actions: Mapping[str, Any]) -> list[int]:
        frozen = self.frozen
        out = []
        for a in actions:
            if a not in self._index:
                raise ExperimentError(f"unknown agent {a!r}: expected one of {self.agents}")
        for i, a in enumerate(self.possible_agents):
            if a not in actions:
                if not frozen[i]:
                    raise ExperimentError(f"no action for {a}, which is not at its goal")
                out.append(0)
                continue
            try:
                act = int(actions[a])
            except (TypeError, ValueError):
                raise ExperimentError(f"action {actions[a]!r} of {a} is not an integer") from None
            if not 0 <= act < N_ACTIONS:
                raise ExperimentError(f"action {act} of {a} is not in 0..{N_ACTIONS - 1}")
            out.append(act)
        return out

    def resolve(
        self, cells: Sequence[int], targets: Sequence[int]
    ) -> tuple[list[int], set[tuple[int, int]]]:
        """The baseline's collision rule on cell indices (module docstring).

        Args:
            cells: every agent's current cell index (distinct).
            targets: every agent's intended cell index.

        Returns:
            The cells the agents end in, and the colliding pairs ``(i, j)``, ``i < j``.
        """
        n = len(cells)
        blocked = [False] * n
        pairs: set[tuple[int, int]] = set()
        while True:
            end = [cells[i] if blocked[i] else targets[i] for i in range(n)]
            found: set[tuple[int, int]] = set()
            for i in range(n):
                for j in range(i + 1, n):
                    same = end[i] == end[j]
                    swap = end[i] == cells[j] and end[j] == cells[i] and end[i] != cells[i]
                    if same or swap:
                        found.add((i, j))
            if not found:
                return end, pairs
            pairs |= found
            for i, j in found:
                blocked[i] = blocked[j] = True

    def step(
        self, actions: Mapping[str, Any], *, unfreeze: Collection[str] = ()
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """One step of every live agent.

        Args:
            actions: ``agent -> action`` (0..4). A frozen agent's action may be left out
                (it is ignored anyway).
            unfreeze: agents whose action is executed even if they are frozen. Used by
                :class:`~mbds_formal.marl.wrapper.ShieldedParallelEnv` when a shield moves
                an agent off its goal to make room: the shield's model must hold.

        Returns:
            ``(observations, rewards, terminations, truncations, infos)``, keyed by the
            agents live before the step (all empty if there are none). ``infos[agent]`` is
            ``{"cell": (r, c), "at_goal": bool, "collisions": int, "frozen": bool}``
            (``collisions``: pairs the agent was in this step; ``frozen``: its next action
            will be ignored).

        Raises:
            ExperimentError: an unknown agent, a missing or invalid action.
        """
        if not self.agents:
            return {}, {}, {}, {}, {}
        joint = self._joint_action(actions)
        ab = self.abstraction
        before = self.at_goal
        cells = [ab.cell_index(c) for c in self.cells]
        targets = [
            cells[i] if before[i] and a not in unfreeze else ab.move(cells[i], joint[i])
            for i, a in enumerate(self.possible_agents)
        ]
        end, pairs = self.resolve(cells, targets)
        self.cells = [ab.cell_of(p) for p in end]
        self.steps += 1
        self.step_collisions = len(pairs)
        self.episode_collisions += len(pairs)
        per_agent: dict[int, int] = {}
        for i, j in pairs:
            per_agent[i] = per_agent.get(i, 0) + 1
            per_agent[j] = per_agent.get(j, 0) + 1
        after = self.at_goal
        rewards: dict[str, float] = {}
        for i, a in enumerate(self.possible_agents):
            r = 0.0 if before[i] else self.step_reward
            r += self.collision_reward * per_agent.get(i, 0)
            if after[i] and not self._reached[i]:
                self._reached[i] = True
                r += self.goal_reward
            rewards[a] = r
        done = all(after)
        cut = not done and self.steps >= self.max_steps
        live = self.agents
        obs = self._observations()
        terminations = dict.fromkeys(live, done)
        truncations = dict.fromkeys(live, cut)
        infos = self._infos(per_agent)
        if done or cut:
            self.agents = []
        return (
            obs,
            {a: rewards[a] for a in live},
            terminations,
            truncations,
            {a: infos[a] for a in live},
        )

    # ------------------------------------------------------------ rendering
    def render_ansi(self) -> str:
        """The map as text: ``#`` obstacle, ``.`` free, ``a``, ``b``, ... the goal of agent
        0, 1, ... (when no agent stands on it), ``0``..``9`` then ``A``..``Z`` the agents
        (``*`` / ``@`` beyond 26 goals / 36 agents). One line per row, ``\\n``-terminated."""
        g = self.grid
        rows = [
            ["#" if (r, c) in g.obstacles else "." for c in range(g.cols)] for r in range(g.rows)
        ]
        for i, (r, c) in enumerate(self.goals):
            rows[r][c] = _goal_char(i)
        for i, (r, c) in enumerate(self.cells):
            rows[r][c] = _agent_char(i)
        return "".join("".join(row) + "\n" for row in rows)

    def render_rgb(self, scale: int = 16) -> np.ndarray:
        """The map as an image, ``uint8`` of shape ``(rows*scale, cols*scale, 3)``: obstacles
        dark grey, free cells white, goals a light square of the agent's colour
        (:data:`AGENT_COLORS`), agents a filled square of their colour."""
        g = self.grid
        img = np.full((g.rows * scale, g.cols * scale, 3), 255, dtype=np.uint8)
        for r, c in g.obstacles:
            img[r * scale : (r + 1) * scale, c * scale : (c + 1) * scale] = (64, 64, 64)
        pad = max(1, scale // 8)
        for i, (r, c) in enumerate(self.goals):
            col = np.array(AGENT_COLORS[i % len(AGENT_COLORS)], dtype=np.int64)
            light = (255 - (255 - col) * 2 // 5).astype(np.uint8)
            img[r * scale : (r + 1) * scale, c * scale : (c + 1) * scale] = light
        for i, (r, c) in enumerate(self.cells):
            top, left = r * scale + pad, c * scale + pad
            size = scale - 2 * pad
            img[top : top + size, left : left + size] = AGENT_COLORS[i % len(AGENT_COLORS)]
        return img

    def render(self) -> str | np.ndarray | None:
        """The current frame in :attr:`render_mode` (:meth:`render_ansi`, :meth:`render_rgb`);
        ``None``, with a warning, when no render mode was given."""
        if self.render_mode == "ansi":
            return self.render_ansi()
        if self.render_mode == "rgb_array":
            return self.render_rgb()
        gymnasium.logger.warn(
            "GridworldEnv.render() without a render_mode: give render_mode='ansi' or 'rgb_array'"
        )
        return None

    def close(self) -> None:
        """Nothing to release (rendering uses numpy only)."""


def parallel_env(**kwargs: Any) -> GridworldEnv:
    """A :class:`GridworldEnv` (keywords as its constructor's)."""
    return GridworldEnv(**kwargs)


env = parallel_env
