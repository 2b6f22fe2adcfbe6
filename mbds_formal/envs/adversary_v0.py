"""``adversary_v0``: mpe2's *simple adversary* with the brake, as a PettingZoo ``ParallelEnv``.

``N`` agents in all, as in the paper's Table 1: agent 0 is the adversary
(``adversary_0``), agents ``1..N-1`` the good agents (``agent_0 ..``), with ``N - 1``
landmarks, one of them the target (mpe2's ``simple_adversary_v3`` rewards). mpe2's
agents here do not collide physically (no contact forces), but a collision — two
agents nearer than the sum of their radii — is what the shields prevent and what
:meth:`~mbds_formal.envs.particles.ParticleEnv.collisions` counts.
``brake=True`` (default) adds action 5, the brake; ``brake=False`` is the standard task.
``specs/mpe/keep_distance.ltl`` is a spec for this task.
"""

from __future__ import annotations

from typing import Any

from mpe2.simple_adversary.simple_adversary import Scenario

from mbds_formal.envs.particles import ParticleEnv, check_agents

__all__ = ["parallel_env", "env"]


def parallel_env(
    N: int = 4,  # noqa: N803 (the paper's name)
    brake: bool = True,
    max_cycles: int = 25,
    **kwargs: Any,
) -> ParticleEnv:
    """Simple adversary with ``N`` agents in all (>= 2: one adversary, ``N - 1`` good);
    other keywords go to :class:`~mbds_formal.envs.particles.ParticleEnv`.

    Raises:
        ExperimentError: ``N < 2`` or a bad keyword.
    """
    n = check_agents(N)
    scenario = Scenario()
    world = scenario.make_world(n - 1)
    return ParticleEnv(
        scenario, world, name="adversary_v0", brake=brake, max_cycles=max_cycles, **kwargs
    )


env = parallel_env
