"""``spread_v0``: mpe2's *simple spread* with the brake, as a PettingZoo ``ParallelEnv``.

``N`` agents (radius 0.15, colliding: mpe2's contact forces push them apart) and
``N`` landmarks; every agent is rewarded by how well the landmarks are covered and
penalised for collisions (mpe2's ``simple_spread_v4`` rewards, ``local_ratio``).
``brake=True`` (default) adds action 5, the brake (:mod:`mbds_formal.envs.particles`);
``brake=False`` is the standard task with mpe2's five actions. Start states, the
abstraction a shield uses and the concrete state accessor: see
:class:`~mbds_formal.envs.particles.ParticleEnv`.

Example::

    from mbds_formal.envs import spread_v0

    env = spread_v0.parallel_env(N=4, brake=True, max_cycles=25)
    obs, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
"""

from __future__ import annotations

from typing import Any

from mpe2.simple_spread.simple_spread import Scenario

from mbds_formal.envs.particles import ParticleEnv, check_agents
from mbds_formal.errors import ExperimentError

__all__ = ["parallel_env", "env"]


def parallel_env(
    N: int = 4,  # noqa: N803 (the paper's name)
    brake: bool = True,
    max_cycles: int = 25,
    local_ratio: float = 0.5,
    **kwargs: Any,
) -> ParticleEnv:
    """Simple spread with ``N`` agents (>= 2); other keywords go to
    :class:`~mbds_formal.envs.particles.ParticleEnv` (resolutions, clearance, extent,
    ``brake_accel``, ``max_resamples``).

    Raises:
        ExperimentError: ``N < 2``, ``local_ratio`` outside ``[0, 1]``, or a bad keyword.
    """
    n = check_agents(N)
    if not 0.0 <= float(local_ratio) <= 1.0:
        raise ExperimentError(f"local_ratio must be in [0, 1], not {local_ratio}")
    scenario = Scenario()
    world = scenario.make_world(n)
    return ParticleEnv(
        scenario,
        world,
        name="spread_v0",
        brake=brake,
        max_cycles=max_cycles,
        local_ratio=float(local_ratio),
        **kwargs,
    )


env = parallel_env
