"""CQ-learning: independent learners that look at the other agents only where it matters.

De Hauwere, Vrancx & Nowé, "Learning multi-agent state space representations",
AAMAS 2010 — the MARL algorithm of the gridworld experiment of Xiao, Lyu & Dolan,
"Model-based Dynamic Shielding" (AAMAS 2023), alone and with shields.

The algorithm, per agent ``i`` (``s_i`` its own cell, ``js`` the joint state):

1. **Solo phase** (:meth:`CQLearner.solo_phase`, via :func:`train_solo`): agent
   ``i`` learns ``Q_i[s_i, a]`` alone in the environment, and records for every
   ``(s_i, a)`` a *baseline* sample of the immediate rewards it got there (the
   last ``window`` of them). In the deterministic gridworld this sample is
   constant (-1, or +100 on the step into the goal).
2. **Joint phase** (:meth:`CQLearner.act` / :meth:`CQLearner.observe`): for every
   ``(s_i, a)`` the agent keeps a sliding window of the last ``window`` rewards
   observed among the other agents. Whenever the window is full and the latest
   reward is more than ``margin`` below the baseline mean, Welch's t-test
   (:func:`welch_t_test`) compares window and baseline; if they differ at level
   ``significance``, ``s_i`` is *marked* (dangerous): the other agents influence
   agent ``i``'s rewards there.
3. **Action selection**: in a marked ``s_i`` the agent acts on joint Q-values
   ``Q_i^joint[js, a]`` (a dict keyed by the joint tuple, so over the other
   agents' cells too); elsewhere on its local ``Q_i[s_i]``. Epsilon-greedy in
   both; greedy ties go to the lowest action index.
4. **Updates**: in a marked state the joint entry is updated (created on first
   use as a copy of the local row ``Q_i[s_i]``, the paper's initialisation) with
   target ``r + gamma * max_a' Q(next)``, where ``Q(next)`` is the joint entry of
   the next joint state if the next local state is marked (the local row when
   that entry does not exist yet), else the local ``Q_i[s_i']``. In an unmarked
   state, ordinary Q-learning on the local table, with the same next-state value
   (the value of ``s_i'`` as the agent acts there).
5. Marks are permanent (no unmarking): the paper's optional removal of
   augmented states is not implemented.
6. Shield penalty (see :mod:`mbds_formal.marl.learners`): when a shield replaced
   the proposal, the table the agent acted from (joint entry or local row) also
   gets an update of the proposed action with reward ``penalty`` and the same
   next state. With ``mark_on_intervention`` (default) the state is marked first,
   so that table is the joint entry.

Deviations from the 2010 paper, deliberately:

- The paper's Algorithm 1 only updates the augmented (joint) Q-values in the
  multi-agent phase and keeps acting on the single-agent Q-values elsewhere; it
  also tests, inside a marked state, which joint states are responsible and
  augments only those. Here the whole local state is marked (all joint states
  through it use joint entries, created lazily), and the local table keeps
  learning in unmarked states (``learn_local_in_joint_phase``, default on) —
  needed so that shield penalties and shield-displaced trajectories are learned
  outside marked states. Set it to ``False`` for the paper's frozen local table
  (penalty updates still apply).
- The test is two-sided Welch (unequal variances) instead of Student's t; the
  one-sidedness is the separate ``margin`` condition on the latest reward.
- ``(s_i, a)`` pairs never tried in the solo phase have no baseline and are
  never tested. Windows are only kept for unmarked states.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mbds_formal.envs.gridworld_v0 import N_ACTIONS
from mbds_formal.errors import ExperimentError
from mbds_formal.marl.learners import (
    JointState,
    TabularLearner,
    Transition,
    check_rates,
    check_schedule,
    train_solo,
    welch_t_test,
)

__all__ = ["CQConfig", "CQLearner"]


@dataclass(frozen=True)
class CQConfig:
    """Hyper-parameters of CQ-learning (defaults: the gridworld maps of the MBDS paper)."""

    alpha: float = 0.1
    """Learning rate (local and joint Q-values)."""
    gamma: float = 0.95
    """Discount factor."""
    epsilon: float = 1.0
    """Initial exploration probability of the solo phase (per agent)."""
    epsilon_min: float = 0.05
    """Exploration floor of the solo phase."""
    epsilon_decay: float = 0.99
    """Per-episode multiplicative epsilon decay in the solo phase."""
    joint_epsilon: float = 0.1
    """Exploration probability at the start of the joint phase (the local policy is learned)."""
    joint_epsilon_min: float = 0.01
    """Exploration floor of the joint phase."""
    joint_epsilon_decay: float = 0.995
    """Per-episode multiplicative epsilon decay in the joint phase (:meth:`end_episode`)."""
    window: int = 20
    """``W``: size of the baseline sample and of the sliding reward windows."""
    significance: float = 0.05
    """Level of Welch's t-test: p below it means "rewards differ"."""
    margin: float = 5.0
    """The latest reward must be this far below the baseline mean (only worse rewards mark).

    Below the -10 collision penalty, above noise such as a differently counted goal step."""
    solo_episodes: int = 300
    """Default number of solo episodes per agent (:meth:`CQLearner.solo_phase`)."""
    solo_max_steps: int = 200
    """Default step limit of a solo episode."""
    learn_local_in_joint_phase: bool = True
    """Keep Q-learning the local table in unmarked states during the joint phase."""
    mark_on_intervention: bool = True
    """Mark ``s_i`` at once when a shield replaces agent ``i``'s proposal there: a shield
    intervenes only because of the other agents (or an obstacle the agent was about to
    enter), which is the evidence the reward test looks for, without waiting for a window
    of rewards. The penalty update then goes to the joint entry, so one blocked situation
    does not teach the agent to avoid its path in every other one."""

    def __post_init__(self) -> None:
        """Raises :class:`~mbds_formal.errors.ExperimentError` on a value out of range."""
        check_rates(self.alpha, self.gamma)
        check_schedule("", self.epsilon, self.epsilon_min, self.epsilon_decay)
        check_schedule(
            "joint_", self.joint_epsilon, self.joint_epsilon_min, self.joint_epsilon_decay
        )
        if self.window < 2:
            raise ExperimentError(f"the reward window needs at least 2 samples, not {self.window}")
        if not 0.0 < self.significance < 1.0:
            raise ExperimentError(f"significance must be in (0, 1), not {self.significance}")
        if self.margin < 0.0:
            raise ExperimentError(f"margin must be >= 0, not {self.margin}")


class CQLearner(TabularLearner):
    """CQ-learning for all agents of an experiment (implements ``Learner`` and ``SoloLearner``).

    Args:
        n_agents: number of agents.
        n_cells: number of cells (``rows * cols``).
        config: hyper-parameters.
        rng: the only source of randomness (exploration).
        n_actions: actions per agent.

    Attributes:
        q: local Q-values, shape ``(n_agents, n_cells, n_actions)``, initialised to 0.
        q_joint: per agent, the joint Q-values ``{joint state: row of n_actions}``.
        marked: per agent, the marked (dangerous) local states.
        mark_log: ``(agent, state, action, p-value)`` of every marking, in order.
        baseline: per agent, the solo reward sample of each ``(state, action)``.
        windows: per agent, the joint-phase reward window of each ``(state, action)``.
        epsilon: current exploration probability of each agent.
        joint_phase: whether :meth:`begin_joint_phase` has run.
    """

    def __init__(
        self,
        n_agents: int,
        n_cells: int,
        config: CQConfig | None = None,
        *,
        rng: np.random.Generator,
        n_actions: int = N_ACTIONS,
    ) -> None:
        self.config = config or CQConfig()
        super().__init__(
            n_agents, n_cells, n_actions, rng, alpha=self.config.alpha, gamma=self.config.gamma
        )
        self.q_joint: list[dict[JointState, np.ndarray]] = [{} for _ in range(n_agents)]
        self.marked: list[set[int]] = [set() for _ in range(n_agents)]
        self.mark_log: list[tuple[int, int, int, float]] = []
        W = self.config.window
        self.baseline: list[dict[tuple[int, int], deque[float]]] = [{} for _ in range(n_agents)]
        self.windows: list[dict[tuple[int, int], deque[float]]] = [{} for _ in range(n_agents)]
        self._W = W
        self.epsilon = [self.config.epsilon] * n_agents
        self.joint_phase = False

    # ------------------------------------------------------------ phase 1: solo
    def solo_act(self, i: int, cell: int, *, explore: bool = True) -> int:
        """Epsilon-greedy on the local ``Q_i[cell]``."""
        return self._choose(i, self.q[i, cell], explore)

    def solo_observe(
        self, i: int, cell: int, action: int, reward: float, next_cell: int, done: bool
    ) -> None:
        """Record ``reward`` in the baseline of ``(cell, action)``; local Q-learning update."""
        key = (cell, action)
        sample = self.baseline[i].get(key)
        if sample is None:
            sample = self.baseline[i][key] = deque(maxlen=self._W)
        sample.append(reward)
        self._local_update(i, cell, action, reward, next_cell, done)

    def solo_end_episode(self, i: int) -> None:
        """Decay agent ``i``'s solo epsilon."""
        c = self.config
        self.epsilon[i] = max(c.epsilon_min, self.epsilon[i] * c.epsilon_decay)

    def solo_phase(
        self,
        i: int,
        move: Callable[[int, int], int],
        start_cell: int | Sequence[int],
        goal_cell: int,
        rng: np.random.Generator,
        episodes: int | None = None,
        max_steps: int | None = None,
    ) -> list[int]:
        """Phase 1 for agent ``i``: :func:`train_solo` with the configured budget.

        Args:
            i: the agent.
            move: one-agent dynamics ``move(cell, action) -> cell``.
            start_cell: start cell, or cells to draw each episode's start from.
            goal_cell: goal cell.
            rng: draws start cells (see :func:`train_solo`).
            episodes: defaults to ``config.solo_episodes``.
            max_steps: defaults to ``config.solo_max_steps``.

        Returns:
            The length of each solo episode.
        """
        c = self.config
        return train_solo(
            self,
            i,
            move,
            start_cell,
            goal_cell,
            c.solo_episodes if episodes is None else episodes,
            c.solo_max_steps if max_steps is None else max_steps,
            rng,
        )

    # ------------------------------------------------------------ phase 2: joint
    def begin_joint_phase(self) -> None:
        """Start the joint phase: every agent's epsilon becomes ``config.joint_epsilon``.

        Called by the first :meth:`act` / :meth:`observe` if not called before.
        """
        self.joint_phase = True
        self.epsilon = [self.config.joint_epsilon] * self.n_agents

    def act(self, i: int, joint: JointState, *, explore: bool = True) -> int:
        """Epsilon-greedy on the joint row if ``joint[i]`` is marked, else on ``Q_i[joint[i]]``."""
        if not self.joint_phase:
            self.begin_joint_phase()
        return self._choose(i, self._row(i, joint), explore)

    def observe(self, i: int, t: Transition) -> None:
        """Detect a reward change at ``(joint[i], action)``, then update (see the module doc)."""
        if not self.joint_phase:
            self.begin_joint_phase()
        joint, action, reward = t.joint, t.action, t.reward
        s = joint[i]
        c = self.config
        proposed = t.proposed if t.proposed != action else None
        if s not in self.marked[i]:
            if proposed is not None and c.mark_on_intervention:
                self.marked[i].add(s)
                self.mark_log.append((i, s, proposed, 0.0))
            else:
                self._detect(i, s, action, reward)  # may mark s: then this update is joint
        nxt = 0.0 if t.done else c.gamma * self._next_value(i, t.next_joint)
        if s in self.marked[i]:
            row = self.q_joint[i].get(joint)
            if row is None:  # first visit: initialised from the local row
                row = self.q_joint[i][joint] = self.q[i, s].copy()
            learn = True
        else:
            row = self.q[i, s]  # a view: updates write into the local table
            learn = c.learn_local_in_joint_phase
        if learn:
            row[action] += c.alpha * (reward + nxt - row[action])
        if proposed is not None:
            row[proposed] += c.alpha * (t.penalty + nxt - row[proposed])

    def end_episode(self) -> None:
        """Decay every agent's joint-phase epsilon."""
        c = self.config
        self.epsilon = [max(c.joint_epsilon_min, e * c.joint_epsilon_decay) for e in self.epsilon]

    # ------------------------------------------------------------ counters
    def n_marked(self, i: int) -> int:
        """Number of marked local states of agent ``i``."""
        return len(self.marked[i])

    def n_joint_entries(self, i: int) -> int:
        """Number of joint states with joint Q-values for agent ``i``."""
        return len(self.q_joint[i])

    def stats(self) -> dict[str, list[int]]:
        """``{"marked": [...], "joint_entries": [...]}``, one count per agent."""
        return {
            "marked": [self.n_marked(i) for i in range(self.n_agents)],
            "joint_entries": [self.n_joint_entries(i) for i in range(self.n_agents)],
        }

    # ------------------------------------------------------------ internals
    def _row(self, i: int, joint: JointState) -> np.ndarray:
        """The Q-row agent ``i`` acts on in ``joint`` (no entry is created)."""
        s = joint[i]
        if s in self.marked[i]:
            row = self.q_joint[i].get(joint)
            if row is not None:
                return row
        return self.q[i, s]

    def _next_value(self, i: int, next_joint: JointState) -> float:
        return float(self._row(i, next_joint).max())

    def _detect(self, i: int, s: int, action: int, reward: float) -> None:
        """Phase 2's change detection at ``(s, action)``: maybe mark ``s``."""
        key = (s, action)
        base = self.baseline[i].get(key)
        if base is None:
            return  # never tried alone: nothing to compare with
        win = self.windows[i].get(key)
        if win is None:
            win = self.windows[i][key] = deque(maxlen=self._W)
        win.append(reward)
        if len(win) < self._W or reward >= sum(base) / len(base) - self.config.margin:
            return
        p = welch_t_test(win, base).p
        if p < self.config.significance:
            self.marked[i].add(s)
            self.mark_log.append((i, s, action, p))
