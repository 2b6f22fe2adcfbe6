"""The runtime monitor: a hand-computed trace, an independent oracle, the wrappers, the
spec library shielded and not, and violation counts in the experiment results."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test

from mbds_formal.envs import gridworld_v0
from mbds_formal.envs.gridworld_abstraction import DOWN, LEFT, RIGHT, STAY, UP, GridworldAbstraction
from mbds_formal.envs.gridworld_maps import load_map, parse_map
from mbds_formal.errors import ShieldError
from mbds_formal.ltl.spec import load_spec, parse_spec
from mbds_formal.marl.closed_loop import closed_loop, hot_cells, make_proposer
from mbds_formal.marl.experiment import RunConfig, run_one
from mbds_formal.marl.monitor import RuntimeMonitor
from mbds_formal.marl.results import read_results, write_results
from mbds_formal.marl.wrapper import MonitoredParallelEnv, ShieldedParallelEnv
from mbds_formal.shields import CentralizedShielding, DynamicShielding
from mbds_formal.shields.obligations import compile_spec
from tests.conftest import REPO

# 0 1 2 3
# 4 # 6 7
# 8 9 10 11
ROOM = parse_map("name room\ngrid\n....\n.#..\n....\n")
ROOM_SPEC = """\
param N = 2
param D = 1
output pos[N] : 0..11
define in_zone(i) := pos[i] = 2 | pos[i] = 3
guarantee no_collision: G(pos[0] != pos[1])
guarantee dwell: forall i in 0..N-1: G(in_zone(i) -> F[0..D] !in_zone(i))
"""
ISR = load_map("ISR")
LIBRARY = sorted((REPO / "specs" / "gridworld").glob("*.ltl"))


ROOM_AB = GridworldAbstraction(ROOM, 2)
ROOM_COMPILED = compile_spec(parse_spec(ROOM_SPEC, "room.ltl"), ROOM_AB)


def room_monitor() -> tuple[GridworldAbstraction, RuntimeMonitor]:
    return ROOM_AB, RuntimeMonitor(ROOM_COMPILED, ROOM_AB)


def st_(*cells: int):
    return tuple((c,) for c in cells)


# ---------------------------------------------------------------- a hand-computed trace


def test_hand_computed_trace():
    ab, mon = room_monitor()
    assert [o.name for o in mon.obligations] == ["no_collision[0,1]", "dwell[0]", "dwell[1]"]
    assert mon.reset(st_(0, 3)) == []  # agent 1 starts in the zone: one step inside
    steps = [
        # (joint action, the cells the abstraction predicts, newly violated)
        ((RIGHT, DOWN), (1, 7), []),  # agent 1 left the zone in time
        ((RIGHT, UP), (2, 3), []),  # both enter the zone
        ((STAY, STAY), (2, 3), ["dwell[0]", "dwell[1]"]),  # second step inside, D = 1
        ((RIGHT, LEFT), (3, 2), []),  # a swap is no state collision; dwell stays violated
        ((STAY, RIGHT), (3, 3), ["no_collision[0,1]"]),
        ((LEFT, STAY), (2, 3), []),  # every sink persists: nothing is reported twice
    ]
    state = st_(0, 3)
    for t, (act, cells, want) in enumerate(steps, start=1):
        assert mon.reads(state, act) == (st_(*cells), [])
        assert mon.step(state, act, st_(*cells)) == want, t
        state = st_(*cells)
    assert mon.t == 6
    assert [(v.t, v.name) for v in mon.episode_violations] == [
        (3, "dwell[0]"),
        (3, "dwell[1]"),
        (5, "no_collision[0,1]"),
    ]
    assert mon.counts == {"no_collision[0,1]": 1, "dwell[0]": 1, "dwell[1]": 1}
    assert mon.agent_counts == {0: 2, 1: 2} and mon.total == 3
    assert mon.first is not None and mon.first.describe() == "room.ltl:6:11: t=3: dwell[0] violated"
    assert mon.involving(["dwell[0]", "dwell[1]", "no_collision[0,1]"], 1) == [
        "dwell[1]",
        "no_collision[0,1]",
    ]
    assert mon.per_agent(["dwell[1]"]) == {0: [], 1: ["dwell[1]"]}
    # a new episode starts afresh; the counts accumulate
    assert mon.reset(st_(3, 3)) == ["no_collision[0,1]"]
    assert mon.violated == {"no_collision[0,1]"}
    assert mon.counts["no_collision[0,1]"] == 2 and mon.episodes == 2 and mon.total == 4
    assert mon.first.t == 3 and mon.first.episode == 0


def test_step_before_reset_and_bad_specs():
    ab, mon = room_monitor()
    with pytest.raises(ShieldError, match="before reset"):
        mon.step(st_(0, 3), (STAY, STAY))
    with pytest.raises(ShieldError, match="no obligation"):
        mon.obligation("nope")
    # a spec written for another map: positioned error
    with pytest.raises(ShieldError, match=r"bounded_dwell.ltl:\d+:\d+:.*domain"):
        RuntimeMonitor(load_spec(REPO / "specs/gridworld/bounded_dwell.ltl", {"N": 2}), ab)


class TwoWayAbstraction(GridworldAbstraction):
    """The room where every move may also fail (the agents stay): nondeterministic."""

    def successors(self, state, joint_action, group=None):
        return super().successors(state, joint_action, group) | {tuple(state)}


def test_nondeterministic_abstraction():
    ab = TwoWayAbstraction(ROOM, 2)
    mon = RuntimeMonitor(parse_spec(ROOM_SPEC, "room.ltl"), ab)
    mon.reset(st_(0, 1))
    assert mon.reads(st_(0, 1), (RIGHT, STAY), st_(1, 1)) == (st_(1, 1), [])
    assert mon.reads(st_(0, 1), (RIGHT, STAY), st_(0, 1)) == (st_(0, 1), [])
    # a next state the abstraction does not predict: every prediction is checked too
    assert mon.reads(st_(0, 1), (RIGHT, STAY), st_(8, 9)) == (st_(8, 9), [st_(0, 1), st_(1, 1)])
    with pytest.raises(ShieldError, match="give the monitor the next state"):
        mon.step(st_(0, 1), (RIGHT, STAY))
    # the real state is safe; one prediction (agent 0 into agent 1's cell) is not
    assert mon.step(st_(0, 1), (RIGHT, STAY), st_(8, 9)) == ["no_collision[0,1]"]
    assert mon.step(st_(8, 9), (STAY, STAY), st_(8, 9)) == []  # the sink persists
    assert mon.violated == {"no_collision[0,1]"}


# ---------------------------------------------------------------- an independent oracle

FREE = [r * ROOM.cols + c for r, c in ROOM.free_cells]


@settings(max_examples=200, deadline=None)
@given(
    start=st.lists(st.sampled_from(FREE), min_size=2, max_size=2, unique=True),
    actions=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), max_size=25),
)
def test_monitor_agrees_with_direct_evaluation(start, actions):
    """On the abstraction's closed loop, ``no_collision`` is violated at the first equal
    pair of cells and ``dwell[i]`` at the first D + 1 = 2 consecutive states in the zone."""
    ab, mon = room_monitor()
    cells = [tuple(start)]
    for act in actions:
        cells.append(tuple(ab.move(c, a) for c, a in zip(cells[-1], act, strict=True)))
    want: dict[str, int] = {}
    zone = {2, 3}
    for t, (a, b) in enumerate(cells):
        if a == b:
            want.setdefault("no_collision[0,1]", t)
        for i in (0, 1):
            if t >= 1 and cells[t][i] in zone and cells[t - 1][i] in zone:
                want.setdefault(f"dwell[{i}]", t)
    got: dict[str, int] = {n: 0 for n in mon.reset(st_(*cells[0]))}
    for t, act in enumerate(actions, start=1):
        for n in mon.step(st_(*cells[t - 1]), act, st_(*cells[t])):
            assert n not in got, n  # once per episode
            got[n] = t
    assert got == want


# ---------------------------------------------------------------- the wrappers


def room_env(starts, goals):
    return gridworld_v0.parallel_env(map=ROOM, n_agents=2, starts=starts, goals=goals)


def test_unshielded_collision_is_seen_although_the_env_resolves_it():
    env = room_env([(0, 0), (0, 2)], [(2, 0), (2, 3)])
    mon = RuntimeMonitor(parse_spec(ROOM_SPEC, "room.ltl"), env.abstraction)
    wrapped = MonitoredParallelEnv(env, mon)
    _, infos = wrapped.reset(seed=0)
    assert infos["agent_0"]["violations"] == [] and infos["agent_1"]["violations"] == []
    assert "violations" in infos["agent_0"] and "shield" not in infos["agent_0"]
    _, _, _, _, infos = wrapped.step({"agent_0": RIGHT, "agent_1": LEFT})  # both into (0, 1)
    assert env.cells == [(0, 0), (0, 2)] and env.step_collisions == 1  # resolved physically
    assert infos["agent_0"]["violations"] == ["no_collision[0,1]"]
    # the automata continue from the real state: agent 1 spent two steps in the zone
    assert infos["agent_1"]["violations"] == ["no_collision[0,1]", "dwell[1]"]
    _, _, _, _, infos = wrapped.step({"agent_0": RIGHT, "agent_1": DOWN})
    assert infos["agent_0"]["violations"] == infos["agent_1"]["violations"] == []
    assert mon.total == 2 and mon.agent_counts == {0: 1, 1: 2}


def test_frozen_agents_execute_stay():
    env = room_env([(0, 0), (2, 2)], [(0, 1), (2, 3)])
    spec = "param N = 2\noutput pos[N] : 0..11\nguarantee no_collision: G(pos[0] != pos[1])\n"
    wrapped = MonitoredParallelEnv(env, parse_spec(spec, "collision.ltl"))
    wrapped.reset(seed=0)
    wrapped.step({"agent_0": RIGHT, "agent_1": UP})  # agent 0 reaches its goal (0, 1)
    assert env.frozen == (True, False) and env.cells == [(0, 1), (1, 2)]
    wrapped.step({"agent_0": STAY, "agent_1": UP})  # agent 1 next to it, on (0, 2)
    # frozen agent 0 proposes RIGHT, into agent 1's cell: the environment ignores it, and
    # so does the monitor (it reads the executed action, stay)
    _, _, _, _, infos = wrapped.step({"agent_0": RIGHT, "agent_1": STAY})
    assert env.cells == [(0, 1), (0, 2)] and env.step_collisions == 0
    assert infos["agent_0"]["violations"] == [] and wrapped.monitor.total == 0


def test_wrappers_pass_the_parallel_api():
    env = gridworld_v0.parallel_env(map="ISR")
    spec = load_spec(REPO / "specs/gridworld/collision.ltl")
    parallel_api_test(MonitoredParallelEnv(env, spec), num_cycles=60)
    env = gridworld_v0.parallel_env(map="ISR")
    shielded = ShieldedParallelEnv(env, DynamicShielding(env.abstraction, k=2), monitor=spec)
    parallel_api_test(shielded, num_cycles=60)


def test_bad_monitor_arguments():
    env = gridworld_v0.parallel_env(map="ISR")
    with pytest.raises(ShieldError, match="monitor must be"):
        MonitoredParallelEnv(env, "collision.ltl")  # type: ignore[arg-type]
    with pytest.raises(ShieldError, match="cannot be monitored"):
        MonitoredParallelEnv(object(), load_spec(REPO / "specs/gridworld/collision.ltl"))


def _env_run(spec_path, shielded: bool, seed: int, steps: int) -> tuple[int, int]:
    """Random actions for ``steps`` steps, over as many episodes as it takes (unshielded:
    until the first violation); (steps taken, violations)."""
    env = gridworld_v0.parallel_env(map="ISR", n_agents=2, max_steps=200)
    compiled = compile_spec(load_spec(spec_path, {"N": 2}), env.abstraction)
    mon = RuntimeMonitor(compiled, env.abstraction)
    if shielded:
        sh = CentralizedShielding(env.abstraction, 3, spec=compiled, duration=1)
        wrapped = ShieldedParallelEnv(env, sh, monitor=mon)
    else:
        wrapped = MonitoredParallelEnv(env, mon)
    rng = np.random.default_rng(seed)
    wrapped.reset(seed=seed)
    n = seen = 0
    while n < steps and not (mon.total and not shielded):
        if not wrapped.agents:
            wrapped.reset()
        _, _, _, _, infos = wrapped.step({a: int(rng.integers(5)) for a in wrapped.agents})
        n += 1
        for i, a in enumerate(env.possible_agents):
            assert infos[a]["violations"] == mon.involving(infos[a]["violations"], i)
            seen += len(infos[a]["violations"])
    assert (seen > 0) == (mon.total > 0)
    return n, mon.total


@pytest.mark.parametrize("spec", LIBRARY, ids=[p.stem for p in LIBRARY])
def test_spec_library_unshielded_random_runs_violate(spec):
    for seed in range(3):
        n, found = _env_run(spec, shielded=False, seed=seed, steps=6000)
        assert found, f"seed {seed}: no violation of {spec.name} in {n} random steps"


@pytest.mark.parametrize("spec", LIBRARY, ids=[p.stem for p in LIBRARY])
def test_spec_library_centralized_shielded_runs_never_violate(spec):
    steps = 0
    for seed in range(2):
        n, found = _env_run(spec, shielded=True, seed=seed, steps=300)
        assert found == 0, found
        steps += n
    # adversarial proposals on the abstraction, through the same scheme
    replaced = 0
    ab = GridworldAbstraction(ISR, 2)
    compiled = compile_spec(load_spec(spec, {"N": 2}), ab)
    for seed in range(2):
        mon = RuntimeMonitor(compiled, ab)
        sh = CentralizedShielding(ab, 3, spec=compiled, duration=1)
        propose = make_proposer("adversarial", ab, spec=compiled, goals=ISR.goals[:2])
        start = ab.state_of_cells(ISR.starts[:2])
        rng = np.random.default_rng(seed)
        recs = list(closed_loop(ab, start, 300, propose, rng, mon, sh))
        assert mon.total == 0 and all(not r["violations"] and "error" not in r for r in recs)
        steps += len(recs) - 1
        replaced += sum(any(r["replaced"]) for r in recs)
    assert steps >= 1000
    assert replaced > 0  # the adversary pushed: the shield had to act


def test_adversarial_hot_cells():
    ab = GridworldAbstraction(ISR, 2)
    dwell = compile_spec(load_spec(REPO / "specs/gridworld/bounded_dwell.ltl", {"N": 2}), ab)
    assert hot_cells(ab, dwell, 0) == hot_cells(ab, dwell, 1) == [19, 28, 37, 46]
    hand = compile_spec(load_spec(REPO / "specs/gridworld/handover.ltl", {"N": 2}), ab)
    assert set(hot_cells(ab, hand, 1)) == {19, 28, 37, 46}
    assert {19, 63, 71} <= set(hot_cells(ab, hand, 0))  # the corridor and the hall
    coll = compile_spec(load_spec(REPO / "specs/gridworld/collision.ltl", {"N": 2}), ab)
    assert hot_cells(ab, coll, 0) == []  # "pos0 != o" holds almost everywhere: chase instead


# ---------------------------------------------------------------- the experiment


def _cfg(method: str, **kw) -> RunConfig:
    base = dict(
        map="ISR", agents=4, method=method, seed=3, episodes=4, max_steps=40, solo_episodes=60, k=2
    )
    base.update(kw)
    return RunConfig(**base)


def test_experiment_counts_violations(tmp_path):
    plain = run_one(_cfg("iql", episodes=6))
    assert plain.collisions > 0 and plain.violations > 0
    # at most one violation per obligation and episode; every collision episode has one
    for e in plain.episodes:  # only no_collision[i,j]: at most 6 an episode, all collisions
        assert e.violations <= 6 and (e.collisions > 0 or e.violations == 0)
    shielded = run_one(_cfg("cq+ds"))
    assert shielded.violations == 0 and shielded.eval_violations == 0
    write_results([plain, shielded], tmp_path, figures=False)
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [r["violations"] for r in doc["runs"]] == [plain.violations, 0]
    assert doc["runs"][0]["interventions_learning"] == 0  # existing fields unchanged
    assert "violations" in doc["summary"][0]
    back = read_results(tmp_path)
    assert [r.violations for r in back] == [plain.violations, 0]
    assert back[0].eval_violations == plain.eval_violations
