"""Dynamic shielding on the particle worlds (spread, N = 4): zero collisions by the env's
own physics, while the same proposals unshielded collide; and look-ahead matters.

Configuration (documented): ``spread_v0.parallel_env(N=4, brake=True)`` at the default
resolution (position 0.05, velocity 0.25, clearance 0.01), ``DynamicShielding(ab, k=2,
duration=1)``: a receding horizon, every step looks 2 steps ahead. ``k = 1`` cannot steer
at all (an action first moves the agent two steps later), so with adversarial proposals
it finds no safe action (counted) and the agents collide.
"""

from __future__ import annotations

import numpy as np

from mbds_formal.envs import spread_v0
from mbds_formal.errors import ShieldError
from mbds_formal.shields.dynamic import DynamicShielding


def adversarial(env) -> dict[str, int]:
    """Every agent accelerates at full thrust towards its nearest neighbour."""
    pos, _ = env.concrete_state()
    out = {}
    for i, a in enumerate(env.possible_agents):
        d = pos - pos[i]
        d[i] = 1e9
        j = int(np.argmin(np.sum(d * d, axis=1)))
        dx, dy = pos[j] - pos[i]
        out[a] = (2 if dx > 0 else 1) if abs(dx) > abs(dy) else (4 if dy > 0 else 3)
    return out


def rollout(k: int | None, proposals: str, episodes: int, max_cycles: int = 25):
    """Collisions (pairs nearer than the radius sum, per step) and "no safe action" counts."""
    env = spread_v0.parallel_env(N=4, brake=True, max_cycles=max_cycles)
    rng = np.random.default_rng(0)
    shield = None if k is None else DynamicShielding(env.abstraction, k, duration=1)
    collisions = no_action = 0
    for ep in range(episodes):
        env.reset(seed=ep)
        if shield is not None:
            shield.reset(env.abstract_state())
        while env.agents:
            if proposals == "adversarial":
                acts = adversarial(env)
            else:
                acts = {a: int(rng.integers(6)) for a in env.agents}
            if shield is not None:
                prop = tuple(acts[a] for a in env.possible_agents)
                try:
                    done, _ = shield.step(env.abstract_state(), prop)
                    acts = dict(zip(env.possible_agents, done, strict=True))
                except ShieldError:
                    no_action += 1  # reported, and the proposal runs unshielded
            env.step(acts)
            collisions += env.step_collisions
    return collisions, no_action, shield


def test_adversarial_unshielded_collides_shielded_does_not():
    bad, _, _ = rollout(None, "adversarial", 2, max_cycles=15)
    assert bad > 0
    col, none, sh = rollout(2, "adversarial", 2, max_cycles=15)
    assert (col, none) == (0, 0)
    assert sh is not None and sh.interventions > 0 and sh.merges > 0


def test_random_proposals_shielded_no_collision():
    bad, _, _ = rollout(None, "random", 12)
    assert bad > 0
    col, none, _ = rollout(2, "random", 3)
    assert (col, none) == (0, 0)


def test_lookahead_one_cannot_steer_momentum():
    col, none, _ = rollout(1, "adversarial", 2, max_cycles=15)
    assert col > 0 and none > 0
