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

Shield penalty. When a shield replaced agent ``i``'s proposed action,
:meth:`Learner.observe` gets the executed ``action`` with its ``reward`` (as the
env returned it) and additionally ``proposed`` and the shield ``penalty``; the
learner then also updates ``(state, proposed)`` with reward ``penalty`` and the
same next state, as the factored-shielding baseline (Elsayed-Aly et al., AAMAS
2021) does, so that the agent learns to stop proposing unsafe actions.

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

__all__ = [
    "JointState",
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
    "N_ACTIONS",
]

JointState: TypeAlias = tuple[int, ...]
"""The cells of all agents, agent ``i``'s cell at index ``i``."""

N_ACTIONS = 5
"""Gridworld actions: 0 stay, 1 up, 2 down, 3 left, 4 right."""


# ---------------------------------------------------------------- interface
@runtime_checkable
class Learner(Protocol):
    """A tabular multi-agent learner, one object for all agents."""

    def act(self, i: int, joint: JointState, *, explore: bool = True) -> int:
        """Agent ``i``'s action in ``joint`` (epsilon-greedy, or greedy if not ``explore``)."""
        ...

    def observe(
        self,
        i: int,
        joint: JointState,
        action: int,
        reward: float,
        next_joint: JointState,
        done: bool,
        *,
        proposed: int | None = None,
        penalty: float = 0.0,
    ) -> None:
        """Learn from agent ``i``'s transition; ``action`` is the executed action.

        ``done`` means agent ``i``'s episode ended in a terminal state (its goal):
        no bootstrapping. A step-limit truncation is not ``done``. When a shield
        replaced the proposal, ``proposed`` is the proposed action and ``penalty``
        the shield penalty: an extra update of ``(state, proposed)`` with reward
        ``penalty`` and the same next state follows.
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
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], not {self.alpha}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], not {self.gamma}")
        if not 0.0 <= self.epsilon_min <= self.epsilon <= 1.0:
            raise ValueError(
                f"need 0 <= epsilon_min <= epsilon <= 1, not {self.epsilon_min}, {self.epsilon}"
            )
        if not 0.0 < self.epsilon_decay <= 1.0:
            raise ValueError(f"epsilon_decay must be in (0, 1], not {self.epsilon_decay}")


class TabularLearner:
    """The sizes, the generator and the zero local tables ``q[agent, cell, action]`` that
    the tabular learners share (:class:`IndependentQ`, CQ-learning).

    Raises:
        ValueError: a size below 1.
    """

    def __init__(
        self, n_agents: int, n_cells: int, n_actions: int, rng: np.random.Generator
    ) -> None:
        if n_agents < 1 or n_cells < 1 or n_actions < 1:
            raise ValueError(f"bad sizes: {n_agents} agents, {n_cells} cells, {n_actions} actions")
        self.n_agents = n_agents
        self.n_cells = n_cells
        self.n_actions = n_actions
        self.rng = rng
        self.q = np.zeros((n_agents, n_cells, n_actions))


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
        super().__init__(n_agents, n_cells, n_actions, rng)
        self.config = config or QConfig()
        self.epsilon = [self.config.epsilon] * n_agents

    # -- helpers
    def _choose(self, i: int, cell: int, explore: bool) -> int:
        if explore and self.rng.random() < self.epsilon[i]:
            return int(self.rng.integers(self.n_actions))
        return int(self.q[i, cell].argmax())

    def _update(self, i: int, cell: int, action: int, reward: float, nxt: int, done: bool) -> None:
        c = self.config
        target = reward if done else reward + c.gamma * float(self.q[i, nxt].max())
        self.q[i, cell, action] += c.alpha * (target - self.q[i, cell, action])

    def _decay(self, i: int) -> None:
        c = self.config
        self.epsilon[i] = max(c.epsilon_min, self.epsilon[i] * c.epsilon_decay)

    # -- Learner
    def act(self, i: int, joint: JointState, *, explore: bool = True) -> int:
        """Epsilon-greedy on ``Q_i[joint[i]]`` (greedy, lowest index on ties, if not explore)."""
        return self._choose(i, joint[i], explore)

    def observe(
        self,
        i: int,
        joint: JointState,
        action: int,
        reward: float,
        next_joint: JointState,
        done: bool,
        *,
        proposed: int | None = None,
        penalty: float = 0.0,
    ) -> None:
        """Q-learning update of ``Q_i[joint[i], action]`` (and of ``proposed``, see module doc)."""
        s, s2 = joint[i], next_joint[i]
        self._update(i, s, action, reward, s2, done)
        if proposed is not None and proposed != action:
            self._update(i, s, proposed, penalty, s2, done)

    def end_episode(self) -> None:
        """Decay every agent's epsilon."""
        for i in range(self.n_agents):
            self._decay(i)

    # -- SoloLearner
    def solo_act(self, i: int, cell: int, *, explore: bool = True) -> int:
        """Same as :meth:`act`: IQL only looks at the own cell anyway."""
        return self._choose(i, cell, explore)

    def solo_observe(
        self, i: int, cell: int, action: int, reward: float, next_cell: int, done: bool
    ) -> None:
        """Q-learning update of ``Q_i[cell, action]``."""
        self._update(i, cell, action, reward, next_cell, done)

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
        ValueError: ``episodes`` < 0, ``max_steps`` < 1, or an empty start sequence.
    """
    if episodes < 0 or max_steps < 1:
        raise ValueError(f"need episodes >= 0 and max_steps >= 1, not {episodes}, {max_steps}")
    starts = [start_cell] if isinstance(start_cell, int) else list(start_cell)
    if not starts:
        raise ValueError("empty sequence of start cells")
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


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta function ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(ln_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def student_t_sf(t: float, df: float) -> float:
    """Two-sided tail ``P(|T| >= |t|)`` of Student's t with ``df`` (> 0, real) degrees of freedom.

    ``I_{df/(df+t^2)}(df/2, 1/2)``; the normal tail for ``df`` > 1e7.

    Raises:
        ValueError: ``df`` <= 0 or nan.
    """
    if not df > 0.0:
        raise ValueError(f"degrees of freedom must be > 0, not {df}")
    if math.isinf(t):
        return 0.0
    if df > 1e7:
        return math.erfc(abs(t) / math.sqrt(2.0))
    return _betainc(0.5 * df, 0.5, df / (df + t * t))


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
        ValueError: an empty sample.
    """
    xa = np.asarray(a, dtype=float)
    xb = np.asarray(b, dtype=float)
    na, nb = xa.size, xb.size
    if na < 1 or nb < 1:
        raise ValueError(f"Welch's test needs non-empty samples, got sizes {na} and {nb}")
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
