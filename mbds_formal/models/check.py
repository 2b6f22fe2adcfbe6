"""A world model's calibration checked on fresh rollouts (``mbds model check``, and
``mbds experiment mbds`` at every N it runs).

Uniform random actions from a seed the training data were not collected with; a
transition is *covered* when every predicted dimension is within the calibrated radius
(:meth:`~mbds_formal.models.conformal.Calibration.covered`). Where the calibration holds
for contact-free transitions only (``min_gap``), the coverage is measured on those. The
verdicts:

- ``FAIL``: the 95% Clopper–Pearson interval of the coverage lies below ``1 - delta``
  (the violation rate is significantly above ``delta``);
- ``PASS``: it does not. ``at_most_delta`` says, beside it, whether the measured
  violation rate itself is at most ``delta``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mbds_formal.errors import ModelError

__all__ = ["Coverage", "coverage"]


@dataclass(frozen=True)
class Coverage:
    """One coverage measurement (module docstring)."""

    task: str
    agents: int
    seed: int
    transitions: int
    """Fresh transitions rolled out (all of them)."""
    covered_all: int
    """Of those, covered."""
    n: int
    """Transitions in the calibrated population (``min_gap``), the ones measured."""
    k: int
    """Of those, covered."""
    ci_low: float
    ci_high: float
    delta: float

    @property
    def rate(self) -> float:
        return self.k / self.n

    @property
    def violation_rate(self) -> float:
        return 1.0 - self.k / self.n

    @property
    def passed(self) -> bool:
        """Not significantly below ``1 - delta`` (the upper bound reaches it)."""
        return self.ci_high >= 1.0 - self.delta

    @property
    def at_most_delta(self) -> bool:
        return self.violation_rate <= self.delta

    def to_json(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "agents": self.agents,
            "seed": self.seed,
            "transitions": self.transitions,
            "covered_all": self.covered_all,
            "n": self.n,
            "k": self.k,
            "ci_low": self.ci_low,
            "ci_high": self.ci_high,
            "delta": self.delta,
        }


def coverage(
    lm: Any,
    task: str,
    agents: int,
    transitions: int,
    *,
    seed: int | None = None,
    brake: bool = False,
    episode_steps: int = 25,
    progress: bool = False,
) -> Coverage:
    """Measure ``lm``'s coverage on ``transitions`` fresh random-action transitions of
    ``task`` at ``agents`` agents (module docstring). ``seed`` defaults to one past the
    training data's seed.

    Raises:
        ModelError: the model does not fit the env; ``seed`` is the training data's; no
            fresh transition is in the calibrated population.
    """
    from scipy.stats import binomtest

    from mbds_formal.models.collect import collect, make_env
    from mbds_formal.models.files import check_compatible

    env = make_env(task, agents, brake=brake, episode_steps=episode_steps)
    check_compatible(lm, task=task, brake=brake, physics=env.physics)
    data_seed = lm.meta.get("data_seed")
    if seed is None:
        seed = (int(data_seed) + 1) if isinstance(data_seed, int) else 1
    elif seed == data_seed:
        raise ModelError(
            f"seed {seed} is the seed the training data were collected with: its rollouts "
            "are not fresh; give another --seed"
        )
    data = collect(
        task,
        agents,
        transitions,
        brake=brake,
        seed=seed,
        episode_steps=episode_steps,
        progress=progress,
    )
    cal = lm.calibration
    ok = cal.covered(lm.model.predict(data.v, data.a), data.targets)
    covered_all = int(ok.sum())
    if cal.min_gap is not None:
        ok = ok[data.gap >= cal.min_gap]
    n, k = len(ok), int(ok.sum())
    if n == 0:
        raise ModelError("no fresh transition is in the calibrated population: roll out more")
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    return Coverage(
        task=task,
        agents=agents,
        seed=int(seed),
        transitions=len(data),
        covered_all=covered_all,
        n=n,
        k=k,
        ci_low=float(ci.low),
        ci_high=float(ci.high),
        delta=float(cal.delta),
    )
