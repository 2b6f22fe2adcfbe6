"""ShieldedParallelEnv: the PettingZoo API in both modes, zero collisions, penalties, masks."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from mbds_formal.envs import gridworld_v0
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP
from mbds_formal.envs.gridworld_maps import load_map, parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.marl import ShieldableEnv, ShieldedParallelEnv
from mbds_formal.shields import Capabilities, DynamicShielding, supports
from mbds_formal.shields import schemes as registry

ISR = load_map("ISR")
ROOM = parse_map("name room\ngrid\n....\n.#..\n....\n")
SCHEMES = registry.names()
GROUP_SCHEMES = ("dynamic", "factored")
"""The schemes the substitute-mode tests run (the central shield over ISR's four agents
takes seconds per test and is exercised by the mask tests, which run every scheme)."""


class FakeShielding:
    """Agent 0 may only stay or go right (anything else becomes stay); the others pass.

    ``move_frozen``: a frozen agent (proposing stay) is sent ``move_frozen`` instead.
    """

    capabilities = Capabilities(safe_actions=True)

    def __init__(self, env, move_frozen: int | None = None) -> None:
        self.env = env
        self.move_frozen = move_frozen
        self.resets: list = []
        self.calls: list = []

    def reset(self, state):
        self.resets.append(state)

    def step(self, state, proposed):
        self.calls.append((state, proposed))
        out = list(proposed)
        if out[0] not in (STAY, RIGHT):
            out[0] = STAY
        if self.move_frozen is not None:
            out = [self.move_frozen if f else a for f, a in zip(self.env.frozen, out, strict=True)]
        return tuple(out), tuple(p != a for p, a in zip(proposed, out, strict=True))

    def safe_actions(self, state):
        n = len(state)
        return (frozenset({STAY, RIGHT}),) + (frozenset(range(5)),) * (n - 1)


def room_env(starts, goals, **kw):
    return gridworld_v0.parallel_env(
        map=ROOM, n_agents=len(starts), starts=starts, goals=goals, **kw
    )


def rollout(env, seed: int, steps: int) -> int:
    """Random actions for ``steps`` steps (resetting when an episode ends); total collisions."""
    rng = np.random.default_rng(seed)
    base = env.unwrapped
    env.reset(seed=seed)
    total = 0
    for _ in range(steps):
        if not env.agents:
            total += base.episode_collisions
            env.reset()
        env.step({a: int(rng.integers(5)) for a in env.agents})
    return total + base.episode_collisions


# ---------------------------------------------------------------- API


def _scheme(name, env):
    return registry.make(name, env.abstraction, 2)


def test_every_scheme_declares_safe_actions():
    """Mask mode needs ``safe_actions``: every registered scheme declares it (and has it)."""
    env = room_env([(0, 0), (2, 3)], [(0, 1), (0, 3)])
    for name in SCHEMES:
        assert supports(_scheme(name, env), "safe_actions"), name


@pytest.mark.parametrize("scheme", GROUP_SCHEMES)
def test_api_substitute(scheme):
    env = gridworld_v0.parallel_env(map="ISR")
    shielded = ShieldedParallelEnv(env, _scheme(scheme, env))
    parallel_api_test(shielded, num_cycles=60)
    assert shielded.unwrapped is env


def test_api_mask_with_fake_shielding():
    env = gridworld_v0.parallel_env(map="ISR")
    parallel_api_test(ShieldedParallelEnv(env, FakeShielding(env), mode="mask"), num_cycles=60)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_api_mask(scheme):
    env = gridworld_v0.parallel_env(map="ISR")
    shielded = ShieldedParallelEnv(env, _scheme(scheme, env), mode="mask")
    parallel_api_test(shielded, num_cycles=60)


def test_delegation():
    env = gridworld_v0.parallel_env(map="ISR", render_mode="ansi")
    shielded = ShieldedParallelEnv(env, FakeShielding(env))
    assert isinstance(env, ShieldableEnv)
    assert shielded.possible_agents == env.possible_agents
    assert shielded.observation_space("agent_0") is env.observation_space("agent_0")
    assert shielded.action_space("agent_3") is env.action_space("agent_3")
    assert shielded.metadata["name"] == "gridworld_v0"
    obs, _ = shielded.reset(seed=0)
    assert shielded.agents == env.agents
    np.testing.assert_array_equal(shielded.state(), env.state())
    assert shielded.render() == env.render()
    assert shielded.frozen == env.frozen  # other attributes too
    shielded.close()


# ---------------------------------------------------------------- safety


@pytest.mark.parametrize("scheme", GROUP_SCHEMES)
def test_shielded_rollout_has_no_collision(scheme):
    seed, steps = 0, 300  # three episodes of 100 steps
    plain = gridworld_v0.parallel_env(map="ISR", max_steps=100)
    assert rollout(plain, seed, steps) > 0
    env = gridworld_v0.parallel_env(map="ISR", max_steps=100)
    shielded = ShieldedParallelEnv(env, _scheme(scheme, env))
    assert rollout(shielded, seed, steps) == 0
    assert shielded.total_interventions > 0


# ---------------------------------------------------------------- substitute mode


def test_penalty_exactly_on_replaced_agents_and_info_schema():
    # README example: agents 0 (right) and 3 (down) would both enter (7, 1)
    env = gridworld_v0.parallel_env(map="ISR")
    shielded = ShieldedParallelEnv(env, DynamicShielding(env.abstraction, k=2), penalty=-5.0)
    shielded.reset(seed=0)
    proposal = dict(zip(env.possible_agents, (RIGHT, STAY, STAY, DOWN), strict=True))
    _, rew, _, _, infos = shielded.step(proposal)
    ref = gridworld_v0.parallel_env(map="ISR")
    ref.reset(seed=0)
    _, base, *_ = ref.step(dict(zip(ref.possible_agents, (STAY, STAY, STAY, DOWN), strict=True)))
    assert env.cells == ref.cells and env.step_collisions == 0
    assert rew == {**base, "agent_0": base["agent_0"] - 5.0}
    assert infos["agent_0"]["shield"] == {"proposed": RIGHT, "executed": STAY, "replaced": True}
    assert infos["agent_3"]["shield"] == {"proposed": DOWN, "executed": DOWN, "replaced": False}
    for a in env.possible_agents:
        info = infos[a]
        assert set(info) == {"cell", "at_goal", "collisions", "frozen", "shield"}
        assert set(info["shield"]) == {"proposed", "executed", "replaced"}
        assert "action_mask" not in info
    assert shielded.interventions == shielded.total_interventions == 1
    assert shielded.last_executed == (STAY, STAY, STAY, DOWN)
    shielded.reset(seed=0)
    assert shielded.interventions == 0 and shielded.total_interventions == 1


def test_frozen_agents_propose_stay_not_counted_as_replaced():
    env = room_env([(0, 0), (2, 0)], [(0, 1), (2, 3)])
    fake = FakeShielding(env)
    shielded = ShieldedParallelEnv(env, fake)
    shielded.reset(seed=0)
    assert fake.resets == [env.abstract_state()]
    shielded.step({"agent_0": RIGHT, "agent_1": UP})  # agent 0 arrives
    assert env.frozen == (True, False)
    _, rew, _, _, infos = shielded.step({"agent_0": LEFT, "agent_1": UP})
    assert fake.calls[-1][1] == (STAY, UP)
    assert infos["agent_0"]["shield"] == {"proposed": STAY, "executed": STAY, "replaced": False}
    assert rew["agent_0"] == 0.0 and shielded.interventions == 0
    shielded.step({"agent_1": UP})  # a frozen agent may be left out
    with pytest.raises(ShieldError, match="no action for agent_1"):
        shielded.step({"agent_0": STAY})


def test_shield_moving_a_frozen_agent_is_executed():
    env = room_env([(0, 0), (2, 3)], [(0, 1), (0, 3)])
    shielded = ShieldedParallelEnv(env, FakeShielding(env, move_frozen=DOWN))
    shielded.reset(seed=0)
    shielded.step({"agent_0": RIGHT, "agent_1": STAY})  # agent 0 on its goal (0, 1)
    shielded.step({"agent_0": STAY, "agent_1": STAY})  # shield: DOWN, into the obstacle
    assert env.cells[0] == (0, 1)
    shielded.shielding.move_frozen = LEFT
    _, rew, _, _, infos = shielded.step({"agent_0": STAY, "agent_1": STAY})
    assert env.cells[0] == (0, 0)  # the environment did what the shield decided
    assert infos["agent_0"]["shield"] == {"proposed": STAY, "executed": LEFT, "replaced": True}
    assert rew["agent_0"] == 0.0 - 1.0  # no step cost (it was at its goal), the penalty


# ---------------------------------------------------------------- mask mode


def test_mask_mode_with_fake_shielding():
    env = room_env([(0, 0), (2, 3)], [(0, 1), (0, 3)])
    shielded = ShieldedParallelEnv(env, FakeShielding(env), mode="mask", penalty=-5.0)
    _, infos = shielded.reset(seed=0)
    for a, want in (("agent_0", [1, 0, 0, 0, 1]), ("agent_1", [1] * 5)):
        mask = infos[a]["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (5,)
        assert mask.tolist() == want
    # agent 0's LEFT is replaced by the safety net, but no penalty in mask mode
    _, rew, _, _, infos = shielded.step({"agent_0": LEFT, "agent_1": STAY})
    assert infos["agent_0"]["shield"]["replaced"] and rew["agent_0"] == -1.0
    assert shielded.interventions == 1
    _, rew, _, _, infos = shielded.step({"agent_0": RIGHT, "agent_1": UP})  # agent 0 arrives
    assert infos["agent_0"]["action_mask"].tolist() == [1, 0, 0, 0, 0]  # frozen: stay only
    assert infos["agent_1"]["action_mask"].tolist() == [1] * 5
    _, _, term, _, infos = shielded.step({"agent_1": UP})  # all arrive
    assert all(term.values()) and shielded.agents == []
    assert all("action_mask" not in i for i in infos.values())


@pytest.mark.parametrize("scheme", SCHEMES)
def test_mask_mode_masks_allow_the_executed_actions(scheme):
    env = gridworld_v0.parallel_env(map="ISR", max_steps=60)
    shielded = ShieldedParallelEnv(env, _scheme(scheme, env), mode="mask")
    rng = np.random.default_rng(1)
    _, infos = shielded.reset(seed=1)
    while shielded.agents:
        masks = {a: infos[a]["action_mask"] for a in shielded.agents}
        actions = {a: int(rng.choice(np.flatnonzero(m))) for a, m in masks.items()}
        frozen = dict(zip(env.possible_agents, env.frozen, strict=True))
        _, rew, _, _, infos = shielded.step(actions)
        for a, m in masks.items():
            assert m[infos[a]["shield"]["executed"]] == 1 or frozen[a]
            assert rew[a] in (0.0, -1.0, 99.0)  # no collision, and no penalty in mask mode
        assert env.step_collisions == 0


# ---------------------------------------------------------------- errors


class NotShieldable:
    possible_agents = ["a"]

    def reset(self, seed=None, options=None):
        return {}, {}

    def step(self, actions):
        return {}, {}, {}, {}, {}


def test_non_shieldable_env_gives_a_clear_error():
    with pytest.raises(ShieldError, match="NotShieldable cannot be shielded: it lacks abstraction"):
        ShieldedParallelEnv(NotShieldable(), FakeShielding(None))  # type: ignore[arg-type]
    assert not isinstance(NotShieldable(), ShieldableEnv)


def test_bad_mode_and_bad_shielding():
    env = gridworld_v0.parallel_env(map="ISR")
    with pytest.raises(ShieldError, match="unknown shield mode"):
        ShieldedParallelEnv(env, FakeShielding(env), mode="veto")  # type: ignore[arg-type]
    with pytest.raises(ShieldError, match="lacks reset"):
        ShieldedParallelEnv(env, object())  # type: ignore[arg-type]

    class NoMask:
        def reset(self, state): ...

        def step(self, state, proposed):
            return proposed, (False,) * len(proposed)

    ShieldedParallelEnv(env, NoMask())
    with pytest.raises(ShieldError, match="NoMask does not declare the capability 'safe_actions'"):
        ShieldedParallelEnv(env, NoMask(), mode="mask")

    class Undeclared(NoMask):  # has the method, but does not say so
        def safe_actions(self, state):
            return (frozenset({STAY}),) * len(state)

    with pytest.raises(ShieldError, match="does not declare the capability 'safe_actions'"):
        ShieldedParallelEnv(env, Undeclared(), mode="mask")

    class Lying(NoMask):  # says so, but has no such method
        capabilities = Capabilities(safe_actions=True)

    with pytest.raises(ShieldError, match=r"declares the capability 'safe_actions' but has no"):
        ShieldedParallelEnv(env, Lying(), mode="mask")
