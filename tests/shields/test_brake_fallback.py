"""The brake fallback (the particle shields' terminal condition): sound against an explicit
search of the abstraction, invariant on mpe2's own physics, and in closed loop it never
reaches a state with no safe action where the plain k-step game does.

``T`` (:class:`~mbds_formal.envs.particle_abstraction.PairwiseTables`, ``terminal=True``):
"if both agents of the pair brake from now on, they never collide".
"""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from mbds_formal.bench.mpe import make_env
from mbds_formal.envs import spread_v0
from mbds_formal.envs.particle_abstraction import PairwiseTables, ParticleAbstraction
from mbds_formal.envs.particles import _DIRECTION, BRAKE, ParticlePhysics, brake_world
from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop
from mbds_formal.shields.dynamic import DynamicShielding
from mbds_formal.shields.kstep import nearest

ENV = spread_v0.parallel_env(N=2)
AB = ENV.abstraction
M = AB.model
BRAKING = PairwiseTables(M, 2, terminal=True)


def _collide_any(a: set, b: set) -> bool:
    """Whether some cell of ``a`` and some cell of ``b`` may collide (:meth:`CellModel.collide`
    over every pair, vectorised)."""
    pa, pb = np.array(sorted(a)), np.array(sorted(b))
    d = np.abs(pb[None, :, :] - pa[:, None, :])
    m = np.maximum(d - 1, 0)
    return bool(np.any(m[..., 0] ** 2 + m[..., 1] ** 2 < M.q2))


def _brake_closure(sets: tuple[set, set]) -> bool:
    """Explicitly: at every time ``n``, every pair of abstract agent states the two agents
    reach from ``sets`` by braking ``n`` steps in a row (the abstraction's own successor
    sets, per agent: the agents brake independently) is safe, until both are at rest."""
    layers = [set(x) for x in sets]
    for _ in range(300):
        if _collide_any({(s[0], s[1]) for s in layers[0]}, {(s[0], s[1]) for s in layers[1]}):
            return False
        if all(s[2] == 0 and s[3] == 0 for layer in layers for s in layer):
            return True  # at rest: the brake holds them where they are
        layers = [
            {nxt for s in layer for nxt in AB._agent_successors(i, s, BRAKE)}
            for i, layer in enumerate(layers)
        ]
    raise AssertionError(f"{sets}: the brake did not stop the agents in 300 steps")


def test_brake_tables_are_sound_against_an_explicit_search():
    """Every ``(a, b)`` the tables allow leads only to states whose explicit brake closure
    is safe, and ``T`` itself agrees with the explicit closure (sound: never more)."""
    rng = np.random.default_rng(7)
    allowed = refused = exact = 0
    for _ in range(120):
        p = (int(rng.integers(-16, 17)), int(rng.integers(-16, 17)))
        v0 = (int(rng.integers(-M.nv, M.nv + 1)), int(rng.integers(-M.nv, M.nv + 1)))
        v1 = (int(rng.integers(-M.nv, M.nv + 1)), int(rng.integers(-M.nv, M.nv + 1)))
        state = ((0, 0, *v0), (p[0], p[1], *v1))
        inv = BRAKING.brake_invariant(p, v0, v1)
        closed = _brake_closure(({state[0]}, {state[1]}))
        assert closed or not inv, state
        exact += inv == closed
        ok = BRAKING.pair(1, p, v0, v1)
        succ = [AB._agent_successors(i, state[i], a) for i in (0, 1) for a in M.actions]
        for (ia, a), (ib, b) in itertools.product(enumerate(M.actions), repeat=2):
            if (a, b) in ok:
                allowed += 1
                # every successor state of (a, b): the product of the agents' sets
                assert _brake_closure((set(succ[ia]), set(succ[len(M.actions) + ib]))), (
                    state,
                    a,
                    b,
                )
            else:
                refused += 1
    # the sample decides: some refused, some allowed; and the hulls lose little
    assert allowed > 200 and refused > 200
    assert exact >= 100


def test_from_the_invariant_braking_is_always_allowed():
    rng = np.random.default_rng(3)
    seen = 0
    for _ in range(400):
        p = (int(rng.integers(-14, 15)), int(rng.integers(-14, 15)))
        v0 = (int(rng.integers(-M.nv, M.nv + 1)), int(rng.integers(-M.nv, M.nv + 1)))
        v1 = (int(rng.integers(-M.nv, M.nv + 1)), int(rng.integers(-M.nv, M.nv + 1)))
        if BRAKING.brake_invariant(p, v0, v1):
            seen += 1
            assert (BRAKE, BRAKE) in BRAKING.pair(1, p, v0, v1), (p, v0, v1)
    assert seen > 50


# ---------------------------------------------------------------- on mpe2's physics


def _world():
    from mpe2.simple_spread.simple_spread import Scenario

    world = Scenario().make_world(2)
    world.landmarks = []
    for a in world.agents:
        a.state.c = np.zeros(world.dim_c)
    phys = ParticlePhysics.from_world(world)
    return brake_world(world, phys.brake_accel), phys


WORLD, PHYS = _world()
GLOBAL = ParticleAbstraction(PHYS, 2, extent=12.0)


def _pair_of(state: tuple) -> tuple:
    (x0, y0, vx0, vy0), (x1, y1, vx1, vy1) = state
    return (x1 - x0, y1 - y0), (vx0, vy0), (vx1, vy1)


@settings(max_examples=1500, deadline=None, derandomize=True)
@given(
    st.floats(0.0, 2.0 * np.pi),
    st.floats(0.31, 0.9),
    st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    st.integers(0, 35),
)
def test_the_invariant_holds_on_mpe2s_physics(angle, dist, vel, pick):
    """From a concrete pair state in ``T``, any joint action the tables allow leads, by
    stepping the real mpe2 world (brake included), to a state in ``T`` again."""
    pos = np.array([[0.013, -0.021], [0.013 + dist * np.cos(angle), -0.021 + dist * np.sin(angle)]])
    v = np.array(vel, dtype=float).reshape(2, 2)
    before = GLOBAL.abstract((pos, v))
    p, v0, v1 = _pair_of(before)
    if not BRAKING.brake_invariant(p, v0, v1):
        return
    ok = sorted(BRAKING.pair(1, p, v0, v1))
    assert ok, before  # recursive feasibility: the brake at least
    a, b = ok[pick % len(ok)]
    for i, (agent, act) in enumerate(zip(WORLD.agents, (a, b), strict=True)):
        agent.state.p_pos = pos[i].copy()
        agent.state.p_vel = v[i].copy()
        ux, uy = _DIRECTION[int(act)]
        agent.action.u = np.array([ux, uy], dtype=float) * PHYS.accel
        agent.action.c = np.zeros(WORLD.dim_c)
        WORLD.braking[i] = act == BRAKE
    WORLD.step()
    after = GLOBAL.abstract(
        (
            np.array([ag.state.p_pos for ag in WORLD.agents]),
            np.array([ag.state.p_vel for ag in WORLD.agents]),
        )
    )
    assert BRAKING.brake_invariant(*_pair_of(after)), (before, (a, b), after)


# ---------------------------------------------------------------- in closed loop


def _episodes(n: int, terminal: bool, episodes: int) -> tuple[int, int]:
    env = make_env(n, max_cycles=50)
    failed = collisions = 0
    for ep in range(episodes):
        sh = DynamicShielding(env.abstraction, 2, duration=1, terminal=terminal)
        run = particle_loop(env, sh, make_particle_proposer("adversarial"), steps=50, seed=ep)
        failed += run.error is not None
        collisions += run.collisions
    return failed, collisions


def test_the_fallback_never_dead_ends_where_the_plain_game_does():
    """N = 8, adversarial proposals, 50 steps, seeds 0..5: the plain k = 2 game reaches
    states with no safe joint action (measured: 2 of 6 episodes); with the brake fallback
    no episode does, and no pair collides by the env's physics."""
    plain_failed, plain_col = _episodes(8, False, 6)
    assert plain_failed >= 1 and plain_col == 0
    assert _episodes(8, True, 6) == (0, 0)


def test_table_search_picks_what_nearest_picks():
    """:meth:`GroupTables.nearest` (branch and bound) equals :func:`kstep.nearest` over the
    same tables, at sampled group states of 2 to 4 agents, with and without the fallback."""
    ab = spread_v0.parallel_env(N=4).abstraction
    rng = np.random.default_rng(11)
    changed = 0
    for terminal, size, _ in itertools.product((False, True), (2, 3, 4), range(60)):
        state = tuple(
            (
                int(rng.integers(-10, 11)),
                int(rng.integers(-10, 11)),
                int(rng.integers(-9, 10)),
                int(rng.integers(-9, 10)),
            )
            for _ in range(size)
        )
        view = ab.local_view(tuple(range(size)), state, 2)
        tab = view.explicit_tables(terminal)
        local = view.to_local(state)
        ranks = [{a: r for r, a in enumerate(ab.model.actions)} for _ in range(size)]
        prop = tuple(int(x) for x in rng.integers(0, 6, size=size))
        got = tab.nearest(0, local, prop, ranks)
        if got is None:
            assert not any(tab.safe(0, local, j) for j in itertools.product(range(6), repeat=size))
            continue
        assert got == nearest(prop, lambda j, tab=tab, local=local: tab.safe(0, local, j), ranks)
        changed += got != prop
    assert changed >= 10


@settings(max_examples=300, deadline=None)
@given(
    st.integers(-12, 12),
    st.integers(0, 6),
    st.integers(-12, 12),
    st.integers(0, 6),
    st.tuples(st.integers(-M.nv, M.nv), st.integers(-M.nv, M.nv)),
    st.tuples(st.integers(-M.nv, M.nv), st.integers(-M.nv, M.nv)),
)
def test_brake_tables_on_arrays_equal_the_definition(x, w, y, h, v0, v1):
    """The array form of the brake check (with its hull shortcut) allows exactly the
    ``(a, b)`` that :meth:`PairwiseTables._tails_safe` allows one at a time, wherever
    it is asked (the relative box one step on is safe: :meth:`PairwiseTables.pair`)."""
    bx, by = (x, x + w), (y, y + h)
    assume(BRAKING._box_safe(bx, by))
    fresh = PairwiseTables(M, 2, terminal=True)
    tails0 = [M.brake_tail(*M.vsucc[(v0[0], v0[1], a)]) for a in fresh.actions]
    tails1 = [M.brake_tail(*M.vsucc[(v1[0], v1[1], b)]) for b in fresh.actions]
    definition = frozenset(
        (a, b)
        for a, t0 in zip(fresh.actions, tails0, strict=True)
        if t0 is not None
        for b, t1 in zip(fresh.actions, tails1, strict=True)
        if t1 is not None and fresh._tails_safe(bx, by, t0, t1, 1)
    )
    assert fresh._brake_safe(bx, by, v0, v1) == definition
