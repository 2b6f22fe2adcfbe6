"""``mbds bench learn``: does MADDPG learn? MADDPG on simple spread, N = 3, the standard
task (mpe2's five actions, no brake, no shield), against a uniform random policy.

:func:`run` trains :class:`~mbds_formal.marl.maddpg.MADDPG` with the original code's
hyper-parameters (:class:`~mbds_formal.marl.maddpg.MADDPGConfig`: updates start after
``1024 * 25`` transitions, i.e. episode 1024) for ``episodes`` episodes of 25 steps,
then tests it (:func:`~mbds_formal.marl.deep_loop.evaluate`: exploration off,
``test_runs`` episodes) and a uniform random policy on the same test seeds. The figure
is the testing-phase return per agent (the env's rewards summed over the episode's
steps and averaged over agents). The check passes when the trained policy's mean beats
the random one's by at least ``margin``. The reference is PettingZoo's published
``simple_spread`` curve, about -16 per agent after 5k episodes (:data:`REFERENCE`); it is
reported beside the figure, not asserted.

Needs ``torch`` (the ``learn`` extra).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mbds_formal.errors import ExperimentError

if TYPE_CHECKING:
    from mbds_formal.marl.deep import Spaces

__all__ = ["LearnResult", "UniformPolicy", "run", "REFERENCE", "DEFAULT_EPISODES", "MARGIN"]

REFERENCE = -16.0
"""PettingZoo's published ``simple_spread`` return per agent after 5k episodes (about)."""

DEFAULT_EPISODES = 5000
"""The budget: the reference curve's 5k episodes."""

MARGIN = 5.0
"""How much the trained return per agent must exceed the random policy's."""


class UniformPolicy:
    """Every agent draws an action uniformly from its own actions (seeded)."""

    def __init__(self, spaces: Spaces, seed: int) -> None:
        self.spaces = spaces
        self.rng = np.random.default_rng(seed)

    def act(self, obs: Mapping[str, np.ndarray], explore: bool) -> dict[str, int]:
        return {
            a: int(self.rng.integers(0, n))
            for a, n in zip(self.spaces.agents, self.spaces.action_sizes, strict=True)
        }


@dataclass
class LearnResult:
    """What :func:`run` measured (returns per agent in the testing phase)."""

    episodes: int
    seed: int
    trained_mean: float
    trained_std: float
    random_mean: float
    random_std: float
    margin: float
    reference: float
    last_train_mean: float
    """Mean training return per agent over the last 100 episodes (exploration on)."""
    seconds: float

    @property
    def improvement(self) -> float:
        return self.trained_mean - self.random_mean

    @property
    def passed(self) -> bool:
        return self.improvement >= self.margin

    def lines(self) -> list[str]:
        verdict = "PASS" if self.passed else "FAIL"
        return [
            f"MADDPG, simple spread, N = 3, standard task (no brake), {self.episodes} episodes, "
            f"seed {self.seed}, {self.seconds:.0f} s",
            f"  trained (testing): {self.trained_mean:.2f} +- {self.trained_std:.2f} per agent",
            f"  uniform random:    {self.random_mean:.2f} +- {self.random_std:.2f} per agent",
            f"  improvement {self.improvement:.2f} (needs >= {self.margin:.2f}): {verdict}",
            f"  last 100 training episodes: {self.last_train_mean:.2f} per agent; "
            f"PettingZoo's reference after 5k episodes: about {self.reference:.0f}",
        ]


def run(
    episodes: int = DEFAULT_EPISODES,
    *,
    seed: int = 0,
    test_runs: int = 100,
    margin: float = MARGIN,
    progress: Callable[[int, int], None] | None = None,
) -> LearnResult:
    """Train and test MADDPG on spread N = 3 (module docstring).

    Raises:
        ExperimentError: ``episodes`` or ``test_runs`` < 1.
    """
    from mbds_formal.marl.deep import Spaces
    from mbds_formal.marl.deep_loop import EpisodeStats, evaluate, make_env, make_learner, train

    if int(episodes) < 1 or int(test_runs) < 1:
        raise ExperimentError("episodes and test runs must be >= 1")
    t0 = time.perf_counter()
    learner = make_learner("maddpg", "spread", 3, seed, brake=False)

    def tick(s: EpisodeStats) -> None:
        if progress is not None:
            progress(s.episode + 1, int(episodes))

    stats = train(
        "maddpg", "spread", 3, seed, int(episodes), learner=learner, brake=False, progress=tick
    )
    trained = [
        s.reward_per_agent
        for s in evaluate(learner, "maddpg", "spread", 3, seed, int(test_runs), brake=False)
    ]
    uniform = UniformPolicy(Spaces.of(make_env("spread", 3, brake=False)), seed)
    rand = [
        s.reward_per_agent
        for s in evaluate(uniform, "maddpg", "spread", 3, seed, int(test_runs), brake=False)
    ]
    return LearnResult(
        episodes=int(episodes),
        seed=int(seed),
        trained_mean=float(np.mean(trained)),
        trained_std=float(np.std(trained, ddof=1)) if len(trained) > 1 else 0.0,
        random_mean=float(np.mean(rand)),
        random_std=float(np.std(rand, ddof=1)) if len(rand) > 1 else 0.0,
        margin=float(margin),
        reference=REFERENCE,
        last_train_mean=float(np.mean([s.reward_per_agent for s in stats[-100:]])),
        seconds=time.perf_counter() - t0,
    )
