"""The MPE environments with the brake (spread_v0, adversary_v0)."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from mbds_formal.envs import adversary_v0, spread_v0
from mbds_formal.envs.particles import BRAKE, RIGHT, STAY
from mbds_formal.errors import ExperimentError, ShieldError


@pytest.mark.parametrize("mod", [spread_v0, adversary_v0])
@pytest.mark.parametrize("brake", [True, False])
def test_pettingzoo_api_and_seed(mod, brake):
    env = mod.parallel_env(N=4, brake=brake)
    parallel_api_test(env, num_cycles=30)
    parallel_seed_test(lambda: mod.parallel_env(N=4, brake=brake))
    assert env.action_space(env.possible_agents[0]).n == (6 if brake else 5)
    assert len(env.possible_agents) == 4


def test_adversary_has_one_adversary_and_n_minus_1_good():
    env = adversary_v0.parallel_env(N=5)
    assert env.possible_agents == ["adversary_0", "agent_0", "agent_1", "agent_2", "agent_3"]


@pytest.mark.parametrize("n", [1, 0, -3, 2.5, True])
def test_bad_agent_counts(n):
    with pytest.raises(ExperimentError, match="N"):
        spread_v0.parallel_env(N=n)


def _solo(env, pos, vel):
    """Put agent 0 at pos with vel, the others far away at rest."""
    for i, a in enumerate(env.world.agents):
        a.state.p_pos = np.array(pos if i == 0 else (3.0 * i, 5.0), dtype=float)
        a.state.p_vel = np.array(vel if i == 0 else (0.0, 0.0), dtype=float)


def _step(env, a0):
    env.step({a: (a0 if i == 0 else STAY) for i, a in enumerate(env.possible_agents)})


def test_action_first_moves_the_agent_two_steps_later():
    """mpe2 updates the position with the velocity of the step before."""
    env = spread_v0.parallel_env(N=2, max_cycles=10)
    env.reset(seed=0)
    _solo(env, (0.0, 0.0), (0.0, 0.0))
    _step(env, RIGHT)  # step t: the action
    pos, vel = env.concrete_state()
    assert pos[0, 0] == 0.0 and vel[0, 0] > 0  # t+1: velocity changed, position not
    _step(env, STAY)
    pos, _ = env.concrete_state()
    assert pos[0, 0] > 0  # t+2: first moved


def _stop(env, v):
    env.reset(seed=0)
    _solo(env, (0.0, 0.0), (v, 0.0))
    steps = 0
    while env.concrete_state()[1][0, 0] != 0.0:
        _step(env, BRAKE)
        steps += 1
        assert steps < 20
    x = env.concrete_state()[0][0, 0]
    _step(env, BRAKE)  # at rest, braking holds it exactly
    pos, vel = env.concrete_state()
    assert pos[0, 0] == x and vel[0, 0] == 0.0
    return steps, x


def test_brake_stops_and_faster_needs_longer():
    env = spread_v0.parallel_env(N=2, max_cycles=50)
    slow, d_slow = _stop(env, 0.5)
    fast, d_fast = _stop(env, 2.0)
    assert 1 <= slow < fast
    assert 0 < d_slow < d_fast
    # never reverses
    env.reset(seed=0)
    _solo(env, (0.0, 0.0), (2.0, 1.0))
    for _ in range(4):
        _step(env, BRAKE)
        assert env.concrete_state()[1][0, 0] >= 0 and env.concrete_state()[1][0, 1] >= 0


def test_without_brake_action_5_is_invalid():
    env = spread_v0.parallel_env(N=2, brake=False)
    env.reset(seed=0)
    with pytest.raises(ExperimentError, match="outside 0..4"):
        env.step({a: 5 for a in env.possible_agents})


def test_reset_resamples_overlapping_starts_and_counts_them():
    env = spread_v0.parallel_env(N=8)
    redrawn = 0
    for seed in range(6):
        _, infos = env.reset(seed=seed)
        redrawn += infos["agent_0"]["resamples"]
        assert env.abstraction.is_safe(env.abstract_state())
        assert env.collisions() == []
    assert env.resamples == redrawn > 0
    # the same seed draws the same start
    env.reset(seed=3)
    a = env.concrete_state()[0]
    env.reset(seed=3)
    assert np.array_equal(a, env.concrete_state()[0])
    tight = spread_v0.parallel_env(N=30, max_resamples=2)
    with pytest.raises(ExperimentError, match="no savable start state"):
        tight.reset(seed=0)


def test_starts_without_the_brake_are_savable_also_under_a_learned_abstraction():
    """Without the brake a start is drawn until every pair satisfies the coasting
    fallback's invariant (more than safety: pairs at rest need a cell or two more), and
    by the given abstraction even where another one replaces ``env.abstraction``, so
    every method starts alike."""
    env = spread_v0.parallel_env(N=6, brake=False)
    given = env.abstraction
    starts = []
    for seed in range(5):
        env.reset(seed=seed)
        assert given.savable(env.abstract_state())
        starts.append(env.concrete_state()[0])
    env.abstraction = None  # what a learned abstraction would do: the starts do not read it
    for seed in range(5):
        env.reset(seed=seed)
        assert np.array_equal(env.concrete_state()[0], starts[seed])


def test_concrete_and_abstract_state():
    env = spread_v0.parallel_env(N=3)
    env.reset(seed=1)
    pos, vel = env.concrete_state()
    assert pos.shape == vel.shape == (3, 2) and not vel.any()
    s = env.unwrapped.abstract_state()
    hp = env.abstraction.model.hp
    assert s == tuple((int(np.floor(p[0] / hp)), int(np.floor(p[1] / hp)), 0, 0) for p in pos)
    _solo(env, (20.0, 0.0), (0.0, 0.0))
    with pytest.raises(ShieldError, match="left the frame"):
        env.abstract_state()
