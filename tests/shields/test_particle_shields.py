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


# ---------------------------------------------------------------- shields without synthesis


def _sample_group(rng: np.random.Generator, size: int, nv: int, spread: int) -> tuple:
    """A group state: cells within ``spread`` of each other, random velocity cells."""
    return tuple(
        (
            int(rng.integers(-spread, spread + 1)),
            int(rng.integers(-spread, spread + 1)),
            int(rng.integers(-nv, nv + 1)),
            int(rng.integers(-nv, nv + 1)),
        )
        for _ in range(size)
    )


def _compare(k: int, size: int, samples: int, seed: int) -> tuple[int, int]:
    """Explicit tables vs the synthesized k-step shield at sampled group states (time 0 at
    the anchor, and time 1 at a successor state): the same safe joint actions. Returns
    (states compared, states with some but not every joint action safe)."""
    from mbds_formal.shields.local import ExplicitGroupShield, GroupShieldFactory

    env = spread_v0.parallel_env(N=size)
    ab = env.abstraction
    factory = GroupShieldFactory(ab, k, cache=False)
    rng = np.random.default_rng(seed)
    group = tuple(range(size))
    compared = mixed = 0
    everything = len(ab.model.actions) ** size
    for _ in range(samples):
        state = _sample_group(rng, size, ab.model.nv, 14)
        ex = factory.build_free(group, state)
        assert isinstance(ex, ExplicitGroupShield)
        gs = factory.build(group, state)
        assert ex.allowed(0, state) == gs.allowed(0, state), state
        assert ex.safe_actions(0, state) == gs.safe_actions(0, state), state
        n = len(gs.allowed(0, state))
        mixed += 0 < n < everything
        compared += 1
        if k > 1:  # a state reachable at time 1 (one of the anchor's successors)
            succ = sorted(ab.successors(state, (0,) * size, group))
            nxt = succ[int(rng.integers(len(succ)))]
            assert ex.allowed(1, nxt) == gs.allowed(1, nxt), (state, nxt)
            compared += 1
    return compared, mixed


def test_explicit_pair_tables_equal_the_synthesized_shields():
    compared, mixed = _compare(2, 2, 40, 1)
    assert compared == 80 and mixed >= 5  # the sample has states where the shield chooses
    _compare(1, 2, 10, 2)


def test_explicit_group_tables_equal_the_synthesized_shields_for_triples():
    compared, mixed = _compare(2, 3, 6, 3)
    assert compared == 12 and mixed >= 1


def test_lone_agent_game_allows_every_action():
    from mbds_formal.shields.local import FreeGroupShield, GroupShieldFactory

    env = spread_v0.parallel_env(N=2)
    ab = env.abstraction
    factory = GroupShieldFactory(ab, 2, cache=False)
    rng = np.random.default_rng(5)
    for _ in range(8):
        state = _sample_group(rng, 1, ab.model.nv, 40)
        gs = factory.build((1,), state)
        assert gs.allowed(0, state) == {(a,) for a in ab.model.actions}
        free = factory.build_free((1,), state)
        assert isinstance(free, FreeGroupShield) and free.allowed(0, state) == gs.allowed(0, state)


def test_dynamic_shielding_synthesizes_nothing_at_k2_and_falls_back_at_k3():
    env = spread_v0.parallel_env(N=4, brake=True, max_cycles=6)
    env.reset(seed=1)
    sh = DynamicShielding(env.abstraction, 2, duration=1)
    sh.reset(env.abstract_state())
    sh.step(env.abstract_state(), (0, 0, 0, 0))
    assert sh.synthesized == 0 and sh.counters()["explicit"] >= 1
    sh3 = DynamicShielding(env.abstraction, 3, duration=1)
    sh3.reset(env.abstract_state())
    groups = sh3.clusters(env.abstract_state())
    assert sh3.synthesized == sum(len(g) > 1 for g in groups)


def test_bench_mpe_rows_and_figure(tmp_path):
    from mbds_formal.bench import mpe as bm

    bare = bm.run_row("none", 4, "adversarial", episodes=1, steps=15, seed=0)
    shielded = bm.run_row("dynamic", 4, "adversarial", episodes=1, steps=15, seed=0)
    assert bare.collisions > 0 and shielded.collisions == 0
    assert shielded.agent_steps == 60 and shielded.interventions > 0
    table = bm.format_markdown([bare, shielded], [], seconds=1.0)
    assert "| adversarial | dynamic | 4 | 1 | 60 |" in table
    big = bm.make_env(24)
    big.reset(seed=0)  # fits: the spawn square grows with N
    pos, _ = big.concrete_state()
    assert np.abs(pos).max() <= bm.spawn_scale(24) + 1e-9
    drawn = bm.rollout_figure(str(tmp_path / "r.png"), steps=12)
    assert (tmp_path / "r.png").stat().st_size > 10_000
    assert drawn["unshielded_collision_steps"] > 0 and drawn["shielded_collision_steps"] == 0
