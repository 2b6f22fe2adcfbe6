"""Tabular learners for the gridworld experiments: the interface, independent Q-learning,
the solo training loop, and the two-sample test CQ-learning uses.

Every learner serves all agents of an experiment; methods take the agent index
``i``. The *joint state* is the tuple of all agents' cell indices
(``row * cols + col``), the observation of the PettingZoo gridworld env.

Two protocols:

- :class:`Learner` — what the experiment runner calls in the multi-agent
  environment: :meth:`~Learner.act`, :meth:`~Learner.observe`,
  :meth:`~Learner.end_episode`. ``act(..., explore=False)`` is the greedy
  policy used for evaluation.
- :class:`SoloLearner` — the *solo* (single-agent) view used by
  :func:`train_solo`: the agent is alone in the environment and its state is
  its own cell only, so the solo methods take a cell instead of a joint tuple.
  CQ-learning's first phase (learning alone, recording baseline rewards) is
  exactly this; see :mod:`mbds_formal.marl.cq`.

Transitions. :meth:`Learner.observe` takes agent ``i``'s step as one
:class:`Transition`: the joint state, the executed ``action``, its ``reward`` (as
the env returned it), the next joint state and ``done``.

Shield penalty. When a shield replaced agent ``i``'s proposed action, the
transition also carries ``proposed`` and the shield ``penalty``; the learner then
also updates ``(state, proposed)`` with reward ``penalty`` and the same next
state, as the factored-shielding baseline (Elsayed-Aly et al., AAMAS 2021) does,
so that the agent learns to stop proposing unsafe actions.

Configuration errors (a learning rate outside (0, 1], a bad epsilon schedule, a
size below 1, a solo budget below its minimum) raise
:class:`~mbds_formal.errors.ExperimentError`.

Tie-breaking. Greedy actions break ties by the lowest action index
(``numpy.argmax``), so greedy policies are deterministic; exploration draws
from the learner's ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol, TypeAlias, runtime_checkable

import numpy as np

from mbds_formal.envs.gridworld_abstraction import N_ACTIONS
from mbds_formal.errors import ExperimentError

__all__ = [
    "JointState",
    "Transition",
    "Learner",
    "SoloLearner",
    "QConfig",
    "IndependentQ",
    "TabularLearner",
    "train_solo",
    "greedy_rollout",
    "WelchResult",
    "welch_t_test",
    "student_t_sf",
    "check_rates",
    "check_schedule",
]

JointState: TypeAlias = tuple[int, ...]
"""The cells of all agents, agent ``i``'s cell at index ``i``."""


class Transition(NamedTuple):
    """One step of one agent in the multi-agent environment, as :meth:`Learner.observe`
    learns from it."""

    joint: JointState
    """The joint state the agent acted in."""
    action: int
    """The executed action (the shield's, when it replaced the proposal)."""
    reward: float
    """The reward the env returned for the step."""
    next_joint: JointState
    """The joint state after the step."""
    done: bool
    """The agent's episode ended in a terminal state (its goal): no bootstrapping. A
    step-limit truncation is not ``done``."""
    proposed: int | None = None
    """The proposed action, when a shield replaced it (``None``: not replaced)."""
    penalty: float = 0.0
    """The shield penalty, the reward of the extra update of ``proposed``."""


# ---------------------------------------------------------------- interface
@runtime_checkable
class Learner(Protocol):
    """A tabular multi-agent learner, one object for all agents."""

    def act(self, i: int, joint: JointState, *, explore: bool = True) -> int:
        """Agent ``i``'s action in ``joint`` (epsilon-greedy, or greedy if not ``explore``)."""
        ...

    def observe(self, i: int, t: Transition) -> None:
        """Learn from agent ``i``'s transition ``t``.

        When a shield replaced the proposal (``t.proposed`` set and not ``t.action``),
        an extra update of ``(state, t.proposed)`` with reward ``t.penalty`` and the
        same next state follows.
        """
        ...

    def end_episode(self) -> None:
        """End of a multi-agent episode (epsilon decay)."""
        ...


@runtime_checkable
class SoloLearner(Protocol):
    """The single-agent view of a learner, used by :func:`train_solo`."""

    def solo_act(self, i: int, cell: int, *, explore: bool = True) -> int:
        """Agent ``i``'s action in ``cell`` when alone."""
        ...

    def solo_observe(
        self, i: int, cell: int, action: int, reward: float, next_cell: int, done: bool
    ) -> None:
        """Learn from agent ``i``'s solo transition."""
        ...

    def solo_end_episode(self, i: int) -> None:
        """End of a solo episode of agent ``i`` (decays agent ``i``'s epsilon only)."""
        ...


# ---------------------------------------------------------------- IQL
@dataclass(frozen=True)
class QConfig:
    """Hyper-parameters of tabular Q-learning with an episodic epsilon schedule.

    The defaults learn shortest paths on the gridworld maps (10x9 .. 10x23 cells,
    paths up to ~30 steps) within a few hundred episodes: full exploration at
    first, epsilon multiplied by ``epsilon_decay`` after each episode
    (0.99**300 ~ 0.05), and ``gamma`` high enough that the +100 goal reward
    still dominates the -1 step costs 30 steps away.
    """

    alpha: float = 0.1
    """Learning rate."""
    gamma: float = 0.95
    """Discount factor."""
    epsilon: float = 1.0
    """Initial exploration probability."""
    epsilon_min: float = 0.05
    """Exploration floor."""
    epsilon_decay: float = 0.99
    """Multiplicative decay of epsilon per episode."""

    def __post_init__(self) -> None:
        check_rates(self.alpha, self.gamma)
        check_schedule("", self.epsilon, self.epsilon_min, self.epsilon_decay)


def check_rates(alpha: float, gamma: float) -> None:
    """The learning rate and discount factor of a learner's configuration.

    Raises:
        ExperimentError: ``alpha`` outside (0, 1] or ``gamma`` outside [0, 1].
    """
    if not 0.0 < alpha <= 1.0:
        raise ExperimentError(f"the learning rate alpha must be in (0, 1], not {alpha}")
    if not 0.0 <= gamma <= 1.0:
        raise ExperimentError(f"the discount factor gamma must be in [0, 1], not {gamma}")


def check_schedule(prefix: str, start: float, floor: float, decay: float) -> None:
    """An epsilon schedule: ``start``, its floor and the per-episode decay.

    Args:
        prefix: the fields' prefix in the message (``""`` or ``"joint_"``).

    Raises:
        ExperimentError: not ``0 <= floor <= start <= 1`` or ``decay`` outside (0, 1].
    """
    if not 0.0 <= floor <= start <= 1.0:
        raise ExperimentError(
            f"need 0 <= {prefix}epsilon_min <= {prefix}epsilon <= 1, not {floor}, {start}"
        )
    if not 0.0 < decay <= 1.0:
        raise ExperimentError(f"{prefix}epsilon_decay must be in (0, 1], not {decay}")


class TabularLearner:
    """What the tabular learners (:class:`IndependentQ`, CQ-learning) share: the sizes,
    the generator, the zero local tables ``q[agent, cell, action]``, epsilon-greedy
    choice on a row and the local Q-learning update.

    Args:
        n_agents: number of agents.
        n_cells: number of cells.
        n_actions: actions per agent.
        rng: the only source of randomness (exploration).
        alpha: the learning rate of :meth:`_local_update`.
        gamma: the discount factor of :meth:`_local_update`.

    Raises:
        ExperimentError: a size below 1.
    """

    def __init__(
        self,
        n_agents: int,
        n_cells: int,
        n_actions: int,
        rng: np.random.Generator,
        *,
        alpha: float,
        gamma: float,
    ) -> None:
        if n_agents < 1 or n_cells < 1 or n_actions < 1:
            raise ExperimentError(
                f"a tabular learner needs at least one agent, cell and action, not "
                f"{n_agents} agents, {n_cells} cells, {n_actions} actions"
            )
        self.n_agents = n_agents
        self.n_cells = n_cells
        self.n_actions = n_actions
        self.rng = rng
        self.q = np.zeros((n_agents, n_cells, n_actions))
        self.epsilon: list[float] = [1.0] * n_agents
        self._alpha, self._gamma = alpha, gamma

    def _choose(self, i: int, row: np.ndarray, explore: bool) -> int:
        """Epsilon-greedy on ``row`` with agent ``i``'s epsilon (lowest index on ties)."""
        if explore and self.rng.random() < self.epsilon[i]:
            return int(self.rng.integers(self.n_actions))
        return int(row.argmax())

    def _local_update(
        self, i: int, cell: int, action: int, reward: float, nxt: int, done: bool
    ) -> None:
        """Q-learning update of the local ``q[i, cell, action]`` (no bootstrap if ``done``)."""
        target = reward if done else reward + self._gamma * float(self.q[i, nxt].max())
        self.q[i, cell, action] += self._alpha * (target - self.q[i, cell, action])


class IndependentQ(TabularLearner):
    """Independent Q-learning: agent ``i`` learns ``Q_i[own_cell, action]``, ignoring the others.

    Args:
        n_agents: number of agents.
        n_cells: number of cells (``rows * cols``); cells are ``0 .. n_cells-1``.
        config: hyper-parameters.
        rng: the only source of randomness (exploration).
        n_actions: actions per agent.

    Attributes:
        q: the Q tables, shape ``(n_agents, n_cells, n_actions)``, initialised to 0.
        epsilon: the current exploration probability of each agent.
    """

    def __init__(
        self,
        n_agents: int,
        n_cells: int,
        config: QConfig | None = None,
        *,
        rng: np.random.Generator,
        n_actions: int = N_ACTIONS,
    ) -> None:
        self.config = config or QConfig()
        super().__init__(
            n_agents, n_cells, n_actions, rng, alpha=self.config.alpha, gamma=self.config.gamma
        )
        self.epsilon = [self.config.epsilon] * n_agents

    def _decay(self, i: int) -> None:
        c = self.config
        self.epsilon[i] = max(c.epsilon_min, self.epsilon[i] * c.epsilon_decay)

    # -- Learner
    def act(self, i: int, joint: JointState, *, explore: bool = True) -> int:
        """Epsilon-greedy on ``Q_i[joint[i]]`` (greedy, lowest index on ties, if not explore)."""
        return self._choose(i, self.q[i, joint[i]], explore)

    def observe(self, i: int, t: Transition) -> None:
        """Q-learning update of ``Q_i[joint[i], action]`` (and of ``proposed``, see module doc)."""
        s, s2 = t.joint[i], t.next_joint[i]
        self._local_update(i, s, t.action, t.reward, s2, t.done)
        if t.proposed is not None and t.proposed != t.action:
            self._local_update(i, s, t.proposed, t.penalty, s2, t.done)

    def end_episode(self) -> None:
        """Decay every agent's epsilon."""
        for i in range(self.n_agents):
            self._decay(i)

    # -- SoloLearner
    def solo_act(self, i: int, cell: int, *, explore: bool = True) -> int:
        """Same as :meth:`act`: IQL only looks at the own cell anyway."""
        return self._choose(i, self.q[i, cell], explore)

    def solo_observe(
        self, i: int, cell: int, action: int, reward: float, next_cell: int, done: bool
    ) -> None:
        """Q-learning update of ``Q_i[cell, action]``."""
        self._local_update(i, cell, action, reward, next_cell, done)

    def solo_end_episode(self, i: int) -> None:
        """Decay agent ``i``'s epsilon."""
        self._decay(i)


# ---------------------------------------------------------------- solo loop
def train_solo(
    learner: SoloLearner,
    i: int,
    move: Callable[[int, int], int],
    start_cell: int | Sequence[int],
    goal_cell: int,
    episodes: int,
    max_steps: int,
    rng: np.random.Generator,
    step_reward: float = -1.0,
    goal_reward: float = 100.0,
) -> list[int]:
    """Train agent ``i`` alone: the single-agent gridworld with the env's reward scheme.

    Each step costs ``step_reward``; the step that reaches ``goal_cell`` earns
    ``goal_reward`` instead and ends the episode (``done``). An episode that hits
    ``max_steps`` is truncated (the last update still bootstraps). The learner
    sees the agent's own cell only (:class:`SoloLearner`), never a joint tuple.

    Args:
        learner: the learner; its own generator drives exploration.
        i: the agent index.
        move: the one-agent dynamics ``move(cell, action) -> cell``
            (e.g. :meth:`GridworldAbstraction.move`).
        start_cell: the start cell, or a sequence of cells from which each
            episode's start is drawn uniformly with ``rng``.
        goal_cell: the goal cell.
        episodes: number of episodes.
        max_steps: step limit per episode.
        rng: draws the start cells (unused for a single start cell).
        step_reward: reward of a step that does not reach the goal.
        goal_reward: reward of the step that reaches the goal.

    Returns:
        The number of steps of each episode (``max_steps`` for a truncated one).

    Raises:
        ExperimentError: ``episodes`` < 0, ``max_steps`` < 1, or an empty start sequence.
    """
    if episodes < 0 or max_steps < 1:
        raise ExperimentError(
            f"the solo phase needs episodes >= 0 and max_steps >= 1, not {episodes}, {max_steps}"
        )
    starts = [start_cell] if isinstance(start_cell, int) else list(start_cell)
    if not starts:
        raise ExperimentError("the solo phase got no start cells: give at least one")
    lengths = []
    for _ in range(episodes):
        cell = starts[0] if len(starts) == 1 else starts[int(rng.integers(len(starts)))]
        steps = 0
        while cell != goal_cell and steps < max_steps:
            a = learner.solo_act(i, cell, explore=True)
            nxt = move(cell, a)
            done = nxt == goal_cell
            learner.solo_observe(i, cell, a, goal_reward if done else step_reward, nxt, done)
            cell = nxt
            steps += 1
        learner.solo_end_episode(i)
        lengths.append(steps)
    return lengths


def greedy_rollout(
    learner: SoloLearner,
    i: int,
    move: Callable[[int, int], int],
    start_cell: int,
    goal_cell: int,
    max_steps: int,
) -> list[int]:
    """The cells agent ``i`` visits alone under its greedy solo policy.

    Returns:
        ``[start_cell, ..., last]``; ``last == goal_cell`` when the goal was
        reached within ``max_steps`` steps.
    """
    path = [start_cell]
    cell = start_cell
    while cell != goal_cell and len(path) <= max_steps:
        cell = move(cell, learner.solo_act(i, cell, explore=False))
        path.append(cell)
    return path


# ---------------------------------------------------------------- Welch's t-test
class WelchResult(NamedTuple):
    """Result of :func:`welch_t_test`."""

    t: float
    """``(mean(a) - mean(b)) / se``; ``+-inf`` for two different constants, 0 for equal ones."""
    df: float
    """Welch-Satterthwaite degrees of freedom (``nan`` when both samples are constant)."""
    p: float
    """Two-sided p-value."""


def student_t_sf(t: float, df: float) -> float:
    """Two-sided tail ``P(|T| >= |t|)`` of Student's t with ``df`` (> 0, real) degrees of
    freedom (scipy's ``stats.t.sf``, the one t distribution the package uses).

    Raises:
        ExperimentError: ``df`` <= 0 or nan.
    """
    from scipy import stats

    if not df > 0.0:
        raise ExperimentError(f"degrees of freedom must be > 0, not {df}")
    if math.isinf(t):
        return 0.0
    return float(min(1.0, 2.0 * stats.t.sf(abs(t), df)))


def welch_t_test(a: Sequence[float], b: Sequence[float]) -> WelchResult:
    """Welch's unequal-variance two-sample t-test, two-sided.

    Zero variance (a constant sample, including a single observation, whose
    variance is taken as 0) is handled explicitly: two constant samples are
    "not different" (``p = 1``) when their values are equal and "different"
    (``p = 0``) otherwise; one constant sample contributes nothing to the
    standard error and the degrees of freedom (``df = n_other - 1``). Variances
    below ``1e-12 * max(1, mean^2)`` count as zero, so rounding noise in a
    constant float sample does not make it "random".

    Args:
        a: the first sample (at least one value).
        b: the second sample (at least one value).

    Returns:
        ``t``, ``df`` and the two-sided p-value.

    Raises:
        ExperimentError: an empty sample.
    """
    xa = np.asarray(a, dtype=float)
    xb = np.asarray(b, dtype=float)
    na, nb = xa.size, xb.size
    if na < 1 or nb < 1:
        raise ExperimentError(f"Welch's test needs non-empty samples, got sizes {na} and {nb}")
    ma, mb = float(xa.mean()), float(xb.mean())
    va = float(xa.var(ddof=1)) if na > 1 else 0.0
    vb = float(xb.var(ddof=1)) if nb > 1 else 0.0
    if va <= 1e-12 * max(1.0, ma * ma):
        va = 0.0
    if vb <= 1e-12 * max(1.0, mb * mb):
        vb = 0.0
    sa, sb = va / na, vb / nb
    se2 = sa + sb
    diff = ma - mb
    if se2 == 0.0:
        if math.isclose(ma, mb, rel_tol=1e-12, abs_tol=1e-12):
            return WelchResult(0.0, math.nan, 1.0)
        return WelchResult(math.copysign(math.inf, diff), math.nan, 0.0)
    t = diff / math.sqrt(se2)
    den = (sa * sa / (na - 1) if sa else 0.0) + (sb * sb / (nb - 1) if sb else 0.0)
    df = se2 * se2 / den
    return WelchResult(t, df, student_t_sf(t, df))
