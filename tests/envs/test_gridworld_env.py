"""gridworld_v0: the PettingZoo API, placements, the collision rule, rewards and rendering."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test

from mbds_formal.envs import gridworld_v0
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP
from mbds_formal.envs.gridworld_maps import BUILTIN_MAPS, load_map, parse_map
from mbds_formal.errors import ExperimentError, MbdsError

# a 3 x 4 room with one obstacle at (1, 1)
ROOM = parse_map("name room\ngrid\n....\n.#..\n....\n")


def make(starts, goals, **kw):
    env = gridworld_v0.parallel_env(
        map=ROOM, n_agents=len(starts), starts=starts, goals=goals, **kw
    )
    env.reset(seed=0)
    return env


def act(env, *joint):
    return env.step(dict(zip(env.possible_agents, joint, strict=True)))


# ---------------------------------------------------------------- API


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_api_and_seed(name):
    parallel_api_test(gridworld_v0.parallel_env(map=name), num_cycles=150)
    parallel_seed_test(lambda: gridworld_v0.parallel_env(map=name), num_cycles=20)


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_api_and_seed_random_placement(name):
    parallel_api_test(gridworld_v0.parallel_env(map=name, n_agents=6), num_cycles=150)
    parallel_seed_test(lambda: gridworld_v0.parallel_env(map=name, n_agents=6), num_cycles=20)


def test_metadata_spaces_and_module_aliases():
    env = gridworld_v0.env(map="ISR")
    assert isinstance(env, gridworld_v0.GridworldEnv)
    assert env.metadata["name"] == "gridworld_v0"
    assert env.metadata["is_parallelizable"]
    assert env.possible_agents == ["agent_0", "agent_1", "agent_2", "agent_3"]
    assert env.agents == []
    g = env.grid
    space = env.observation_space("agent_1")
    assert space is env.observation_space("agent_1")
    assert list(space.nvec) == [g.rows * g.cols] * 4
    assert env.action_space("agent_0") is env.action_space("agent_0")
    assert env.action_space("agent_0").n == 5
    obs, infos = env.reset(seed=3)
    assert env.agents == env.possible_agents
    for a in env.agents:
        assert obs[a].dtype == np.int64 and obs[a].shape == (4,)
        assert space.contains(obs[a])
        assert set(infos[a]) == {"cell", "at_goal", "collisions", "frozen"}
    np.testing.assert_array_equal(env.state(), obs["agent_0"])
    assert env.abstract_state() == env.abstraction.state_of_cells(env.cells)


# ---------------------------------------------------------------- placements


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_published_starts_and_goals(name):
    g = load_map(name)
    env = gridworld_v0.parallel_env(map=name, n_agents=4)
    obs, infos = env.reset(seed=123)
    assert tuple(env.cells) == g.starts[:4] and env.goals == g.goals[:4]
    assert [infos[a]["cell"] for a in env.agents] == list(g.starts[:4])
    assert list(obs["agent_2"]) == [r * g.cols + c for r, c in g.starts[:4]]
    env2 = gridworld_v0.parallel_env(map=name, n_agents=2)
    env2.reset()
    assert tuple(env2.cells) == g.starts[:2] and env2.goals == g.goals[:2]


@pytest.mark.parametrize("name", BUILTIN_MAPS)
def test_random_placement_is_valid_and_seeded(name):
    env = gridworld_v0.parallel_env(map=name, n_agents=6)
    seen = set()
    for seed in range(5):
        env.reset(seed=seed)
        starts, goals = tuple(env.cells), env.goals
        assert len(set(starts)) == 6 and len(set(goals)) == 6
        assert all(env.grid.is_free(c) for c in starts + goals)
        assert all(s != g for s, g in zip(starts, goals, strict=True))
        other = gridworld_v0.parallel_env(map=name, n_agents=6)
        other.reset(seed=seed)
        assert tuple(other.cells) == starts and other.goals == goals
        seen.add((starts, goals))
    assert len(seen) > 1


def test_random_placement_fills_a_full_map():
    env = gridworld_v0.parallel_env(map=ROOM, n_agents=len(ROOM.free_cells))
    env.reset(seed=5)
    assert sorted(env.cells) == sorted(env.goals) == sorted(ROOM.free_cells)
    assert all(s != g for s, g in zip(env.cells, env.goals, strict=True))


def test_options_override_and_random_goals_for_given_starts():
    env = gridworld_v0.parallel_env(map=ROOM, n_agents=2, starts=[(0, 0), (2, 3)])
    env.reset(seed=1)
    assert env.cells == [(0, 0), (2, 3)]
    assert all(s != g for s, g in zip(env.cells, env.goals, strict=True))
    env.reset(options={"starts": [(0, 3), (2, 0)], "goals": [(2, 0), (0, 3)]})
    assert env.cells == [(0, 3), (2, 0)] and env.goals == ((2, 0), (0, 3))


@pytest.mark.parametrize(
    "kw, words",
    [
        ({"starts": [(1, 1), (0, 0)], "goals": [(2, 2), (2, 3)]}, "obstacle"),
        ({"starts": [(0, 0), (5, 0)], "goals": [(2, 2), (2, 3)]}, "off the room map"),
        ({"starts": [(0, 0), (0, 0)], "goals": [(2, 2), (2, 3)]}, "same start"),
        ({"starts": [(0, 0)], "goals": [(2, 2), (2, 3)]}, "1 start cells for 2 agents"),
        ({"starts": [(0, 0), (0, 1)], "goals": [(2, 2), (2, 2)]}, "same goal"),
        ({"starts": [(0, 0), (0, 1)], "goals": [(0, 0), (2, 2)]}, "starts on its goal"),
        ({"starts": [(0, 0), (0, 1)], "goals": "nope"}, "(row, col) pairs"),
        ({"n_agents": 0}, "at least one agent"),
        ({"n_agents": 12, "starts": None, "goals": None}, "11 free cells for 12 agents"),
        ({"max_steps": 0}, "max_steps"),
        ({"render_mode": "human"}, "render mode"),
    ],
)
def test_bad_arguments_give_typed_errors(kw, words):
    kw = {"map": ROOM, "n_agents": 2, **kw}
    with pytest.raises(ExperimentError) as err:
        gridworld_v0.parallel_env(**kw)
    assert words in str(err.value)
    assert isinstance(err.value, MbdsError)


def test_bad_options_and_actions():
    env = make([(0, 0), (2, 3)], [(2, 0), (0, 3)])
    with pytest.raises(ExperimentError, match="obstacle"):
        env.reset(options={"starts": [(1, 1), (0, 0)]})
    env.reset()
    with pytest.raises(ExperimentError, match="not in 0..4"):
        act(env, 7, 0)
    with pytest.raises(ExperimentError, match="no action for agent_1"):
        env.step({"agent_0": 0})
    with pytest.raises(ExperimentError, match="unknown agent"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_9": 0})


# ---------------------------------------------------------------- collisions


def test_wall_bump_is_no_collision():
    env = make([(0, 0), (2, 3)], [(2, 0), (0, 3)])
    _, rew, *_ = act(env, UP, RIGHT)  # both off the map: stay
    assert env.cells == [(0, 0), (2, 3)]
    assert env.step_collisions == 0 and rew == {"agent_0": -1.0, "agent_1": -1.0}
    act(env, DOWN, STAY)
    assert env.cells[0] == (1, 0)
    act(env, RIGHT, STAY)  # into the obstacle (1, 1): stay, no penalty
    assert env.cells[0] == (1, 0) and env.step_collisions == 0


def test_same_cell_collision():
    env = make([(0, 0), (0, 2)], [(2, 0), (2, 3)])
    _, rew, _, _, infos = act(env, RIGHT, LEFT)  # both into (0, 1)
    assert env.cells == [(0, 0), (0, 2)]
    assert env.step_collisions == 1 and env.episode_collisions == 1
    assert rew == {"agent_0": -11.0, "agent_1": -11.0}
    assert infos["agent_0"]["collisions"] == 1 and infos["agent_1"]["collisions"] == 1


def test_swap_collision():
    env = make([(0, 0), (0, 1)], [(2, 0), (2, 3)])
    _, rew, _, _, infos = act(env, RIGHT, LEFT)
    assert env.cells == [(0, 0), (0, 1)]
    assert env.step_collisions == 1 and rew["agent_0"] == rew["agent_1"] == -11.0


def test_moving_into_a_staying_agent():
    env = make([(0, 0), (0, 1)], [(2, 0), (2, 3)])
    _, rew, *_ = act(env, RIGHT, STAY)
    assert env.cells == [(0, 0), (0, 1)] and env.step_collisions == 1
    assert rew == {"agent_0": -11.0, "agent_1": -11.0}


def test_following_is_no_collision():
    env = make([(0, 0), (0, 1)], [(2, 0), (2, 3)])
    act(env, RIGHT, RIGHT)  # a train: the leader frees the cell the follower enters
    assert env.cells == [(0, 1), (0, 2)] and env.step_collisions == 0


def test_cascade():
    # agent 0 follows agent 1 right; agent 1 meets agent 2 in (0, 2): 1 and 2 stay,
    # so agent 0 now moves into agent 1's cell and stays too: pairs (1, 2) and (0, 1).
    env = make([(0, 0), (0, 1), (0, 3)], [(2, 0), (2, 1), (2, 3)])
    _, rew, _, _, infos = act(env, RIGHT, RIGHT, LEFT)
    assert env.cells == [(0, 0), (0, 1), (0, 3)]
    assert env.step_collisions == 2 and env.episode_collisions == 2
    assert [infos[a]["collisions"] for a in env.possible_agents] == [1, 2, 1]
    assert rew == {"agent_0": -11.0, "agent_1": -21.0, "agent_2": -11.0}
    act(env, STAY, STAY, LEFT)  # now 2 into (0, 2) is free
    assert env.cells[2] == (0, 2) and env.step_collisions == 0 and env.episode_collisions == 2


def test_resolve_is_stable():
    env = make([(0, 0), (2, 3)], [(2, 0), (0, 3)])
    end, pairs = env.resolve([0, 1, 2, 3], [1, 2, 3, 3])  # a chain into a staying agent
    assert end == [0, 1, 2, 3] and pairs == {(2, 3), (1, 2), (0, 1)}


@st.composite
def joint_moves(draw):
    n = draw(st.integers(1, 4))
    free = ROOM.free_cells
    starts = draw(st.permutations(free))[:n]
    goals = [c for c in draw(st.permutations(free)) if c not in starts][:n]
    actions = draw(st.lists(st.lists(st.integers(0, 4), min_size=n, max_size=n), max_size=8))
    return starts, goals, actions


@settings(max_examples=100, deadline=None)
@given(joint_moves())
def test_without_collision_the_env_follows_the_abstraction(case):
    starts, goals, actions = case
    env = make(starts, goals, max_steps=100)
    ab = env.abstraction
    for joint in actions:
        if not env.agents:
            break
        state = env.abstract_state()
        executed = tuple(0 if f else a for f, a in zip(env.frozen, joint, strict=True))
        (nxt,) = ab.successors(state, executed)
        collides = not ab.is_safe(nxt) or not ab.is_safe_transition(state, executed, nxt)
        before = list(env.cells)
        act(env, *joint)
        if collides:
            assert env.step_collisions > 0
            # agents involved stay; nobody ends in an occupied-by-two cell
            assert len(set(env.cells)) == len(env.cells)
            for c, b, s in zip(env.abstract_state(), before, nxt, strict=True):
                assert c[0] in (ab.cell_index(b), s[0])
        else:
            assert env.step_collisions == 0
            assert env.abstract_state() == nxt


# ---------------------------------------------------------------- goals, episode end


def test_goal_reward_once_frozen_and_termination():
    env = make([(0, 0), (0, 3)], [(0, 1), (2, 3)])
    obs, rew, term, trunc, infos = act(env, RIGHT, DOWN)
    assert rew == {"agent_0": 99.0, "agent_1": -1.0}
    assert infos["agent_0"]["at_goal"] and infos["agent_0"]["frozen"]
    assert env.frozen == (True, False)
    assert not any(term.values()) and not any(trunc.values())
    _, rew, term, *_ = act(env, RIGHT, STAY)  # agent 0 frozen: its action is ignored
    assert env.cells[0] == (0, 1) and rew["agent_0"] == 0.0
    _, rew, term, *_ = env.step({"agent_1": DOWN})  # a frozen agent's action may be left out
    assert rew == {"agent_0": 0.0, "agent_1": 99.0}
    assert term == {"agent_0": True, "agent_1": True}
    assert env.agents == [] and env.steps == 3
    assert env.step({}) == ({}, {}, {}, {}, {})


def test_frozen_agent_bumped_gets_collision_penalty_and_unfreeze():
    env = make([(0, 0), (0, 2)], [(0, 1), (2, 3)])
    act(env, RIGHT, STAY)  # agent 0 reaches (0, 1)
    _, rew, *_ = act(env, STAY, LEFT)  # agent 1 bumps into the frozen agent 0
    assert env.cells == [(0, 1), (0, 2)] and rew == {"agent_0": -10.0, "agent_1": -11.0}
    _, rew, *_ = env.step({"agent_0": DOWN, "agent_1": STAY}, unfreeze=["agent_0"])
    assert env.cells[0] == (0, 1)  # (1, 1) is an obstacle: it stays
    _, rew, *_ = env.step({"agent_0": LEFT, "agent_1": STAY}, unfreeze=["agent_0"])
    assert env.cells[0] == (0, 0) and env.frozen == (False, False) and rew["agent_0"] == 0.0
    _, rew, *_ = act(env, RIGHT, STAY)
    assert rew["agent_0"] == -1.0  # back on its goal: no second goal reward


def test_truncation_at_max_steps():
    env = make([(0, 0), (2, 3)], [(2, 0), (0, 3)], max_steps=3)
    for _ in range(2):
        _, _, term, trunc, _ = act(env, STAY, STAY)
        assert not any(trunc.values())
    _, _, term, trunc, _ = act(env, STAY, STAY)
    assert trunc == {"agent_0": True, "agent_1": True} and not any(term.values())
    assert env.agents == [] and env.steps == 3
    env.reset()
    assert env.agents == env.possible_agents and env.steps == 0


# ---------------------------------------------------------------- rendering


def test_render_ansi_and_rgb():
    env = make([(0, 0), (2, 3)], [(2, 0), (0, 3)], render_mode="ansi")
    assert env.render() == "0..b\n.#..\na..1\n"
    img = gridworld_v0.parallel_env(map="ISR", render_mode="rgb_array")
    img.reset(seed=0)
    frame = img.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.shape == (img.grid.rows * 16, img.grid.cols * 16, 3)
    assert img.render_rgb(scale=4).shape == (img.grid.rows * 4, img.grid.cols * 4, 3)
    r, c = next(iter(img.grid.obstacles))
    assert tuple(frame[r * 16 + 8, c * 16 + 8]) == (64, 64, 64)
    r, c = img.cells[0]
    assert tuple(frame[r * 16 + 8, c * 16 + 8]) == gridworld_v0.AGENT_COLORS[0]
    with pytest.warns(UserWarning, match="render_mode"):
        assert gridworld_v0.parallel_env(map="ISR").render() is None
    img.close()
