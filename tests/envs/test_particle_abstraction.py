"""Soundness of the particle abstraction against the real (brake) mpe2 world."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mpe2.simple_spread.simple_spread import Scenario as Spread

from mbds_formal.envs.particle_abstraction import ParticleAbstraction
from mbds_formal.envs.particles import _DIRECTION, BRAKE, ParticlePhysics, brake_world
from mbds_formal.errors import ShieldError

BATCH = 64
SAMPLES = 160  # examples: 160 * 64 = 10240 agent-steps


def _world(collide: bool = True):
    world = Spread().make_world(BATCH)
    world.landmarks = []  # they do not collide; leaving them out keeps the batch fast
    for a in world.agents:
        a.collide = collide
        a.state.c = np.zeros(world.dim_c)
    phys = ParticlePhysics.from_world(world)
    return brake_world(world, phys.brake_accel), phys


WORLD, PHYS = _world()
ABS = ParticleAbstraction(PHYS, BATCH, extent=12.0)


def _sample(rng: np.random.Generator, m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (pairs at exactly the clearance distance, else far apart), velocities
    and actions, with cell edges and exact zeros mixed in."""
    hp, hv, vmax = m.hp, m.hv, m.velocity_top()
    pos = np.zeros((BATCH, 2))
    for p in range(BATCH // 2):
        base = np.array([(p % 8) * 2.5 - 10.0, (p // 8) * 2.5 - 10.0])
        off = rng.uniform(0, 0.3, 2)
        if rng.random() < 0.3:  # on a cell edge
            off = np.round(off / hp) * hp
        pos[2 * p] = base + off
        ang = rng.uniform(0, 2 * np.pi)
        d = (2 * PHYS.radius + m.clearance) * (1 + 1e-9) + rng.choice([0.0, rng.uniform(0, 0.5)])
        pos[2 * p + 1] = pos[2 * p] + d * np.array([np.cos(ang), np.sin(ang)])
    vel = rng.uniform(-vmax, vmax, (BATCH, 2))
    kind = rng.integers(0, 5, (BATCH, 2))
    vel[kind == 0] = 0.0  # exactly at rest on that axis
    edges = m.velocity_edges(rng.integers(0, m.nv + 1, (BATCH, 2)))
    edges *= rng.choice([-1.0, 1.0], (BATCH, 2))
    vel[kind == 1] = edges[kind == 1]  # on a velocity cell edge (the fine ones near rest too)
    small = rng.uniform(-hv, hv, (BATCH, 2)) * np.exp2(-rng.uniform(0, 12, (BATCH, 2)))
    vel[kind == 2] = small[kind == 2]  # slow, down to all but at rest
    acts = rng.integers(0, len(m.actions), BATCH)
    gaps = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() >= 2 * PHYS.radius + m.clearance  # the abstraction's precondition
    return pos, vel, acts


def _check(world, ab, pos, vel, acts) -> None:
    m = ab.model
    for i, a in enumerate(world.agents):
        a.state.p_pos = pos[i].copy()
        a.state.p_vel = vel[i].copy()
        ux, uy = _DIRECTION[int(acts[i])]
        a.action.u = np.array([ux, uy], dtype=float) * PHYS.accel
        a.action.c = np.zeros(world.dim_c)
        if hasattr(world, "braking"):
            world.braking[i] = acts[i] == BRAKE
    before = ab.abstract((pos, vel))
    world.step()
    after = ab.abstract(
        (
            np.array([a.state.p_pos for a in world.agents]),
            np.array([a.state.p_vel for a in world.agents]),
        )
    )
    for i in range(BATCH):
        succ = ab._agent_successors(i, before[i], int(acts[i]))
        assert after[i] in succ, (
            f"agent {i}: {pos[i]}, {vel[i]}, action {acts[i]}: abstract {before[i]} -> "
            f"{after[i]}, not among {sorted(succ)[:4]}.. (velocity cells "
            f"{m.vsucc[(before[i][2], before[i][3], int(acts[i]))]})"
        )


@settings(max_examples=SAMPLES, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1))
def test_concrete_successor_is_an_abstract_successor(seed):
    rng = np.random.default_rng(seed)
    _check(WORLD, ABS, *_sample(rng, ABS.model))


def test_sound_without_the_brake_with_cells_halving_toward_rest():
    """mpe2's standard world (no brake): 5 actions, and six velocity cells in
    ``(0, h_v]`` (the no-brake default), the smallest ``(0, h_v / 32]``."""
    world = Spread().make_world(BATCH)
    world.landmarks = []
    for a in world.agents:
        a.state.c = np.zeros(world.dim_c)
    ab = ParticleAbstraction(PHYS, BATCH, extent=12.0, brake=False)
    assert ab.model.rest_cells == 6 and ab.model.actions == (0, 1, 2, 3, 4)
    rng = np.random.default_rng(11)
    for _ in range(40):
        _check(world, ab, *_sample(rng, ab.model))


def test_sound_without_contact_forces_and_at_other_resolutions():
    world, phys = _world(collide=False)
    assert phys.disturbance(0.01) == 0.0
    rng = np.random.default_rng(7)
    for hp, hv, rest in ((0.05, 0.25, 1), (0.03, 0.1, 3), (0.1, 0.5, 1), (0.05, 0.25, 10)):
        ab = ParticleAbstraction(
            phys,
            BATCH,
            position_resolution=hp,
            velocity_resolution=hv,
            extent=12.0,
            rest_cells=rest,
        )
        for _ in range(10):
            _check(world, ab, *_sample(rng, ab.model))


def test_exact_zero_cell_keeps_a_braking_agent_in_place():
    m = ABS.model
    assert m.offsets[0] == (0, 0)
    assert m.vsucc[(0, 0, BRAKE)] == ((0, 0), (0, 0))  # held at rest despite contact forces
    assert m.vsucc[(0, 0, 0)] != ((0, 0), (0, 0))  # stay: contact forces may move it
    vx, vy = m.vsucc[(m.nv, 0, BRAKE)]
    assert vx[1] < m.nv and vx[0] >= 0  # slows down, never reverses


def test_collision_predicate_is_conservative():
    m = ABS.model
    rng = np.random.default_rng(3)
    r = 2 * PHYS.radius + m.clearance
    for _ in range(5000):
        p = rng.uniform(-1, 1, 2)
        q = p + rng.uniform(-0.5, 0.5, 2)
        if np.hypot(*(p - q)) < r:
            cp, cq = np.floor(p / m.hp), np.floor(q / m.hp)
            assert m.collide(int(cp[0] - cq[0]), int(cp[1] - cq[1]))
    assert not m.collide(m.c + 1, 0) and m.collide(m.c, 0)


def test_explicit_and_symbolic_views_agree():
    from mbds_formal.symbolic.context import SymbolicContext

    ab = ParticleAbstraction(PHYS, 2, extent=0.5)
    ctx = SymbolicContext()
    ab.declare(ctx, (0, 1))
    safe = ab.safe_states(ctx, (0, 1))
    rng = np.random.default_rng(0)
    for _ in range(200):
        s = tuple(
            (int(rng.integers(-10, 10)), int(rng.integers(-10, 10)), int(rng.integers(-3, 4)), 0)
            for _ in range(2)
        )
        val = ab.valuation(s)
        cube = ctx.cube(val)
        assert ((cube & safe) != ctx.bdd.false) == ab.is_safe(s)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    rest=st.integers(1, 12),
    hv=st.sampled_from([0.25, 0.1, 0.5, 0.3]),
    vs=st.lists(
        st.one_of(
            st.floats(-3.0, 3.0),
            st.floats(-1e-3, 1e-3),
            st.integers(-20, 20).map(float),  # indices: mapped onto cell edges below
        ),
        min_size=1,
        max_size=20,
    ),
)
def test_velocity_cells_partition_the_line(rest, hv, vs):
    """The velocity cells: every speed lies in the closed hull of its cell (on an edge
    float rounding may pick either neighbour, both hulls hold it), scalar and array
    versions agree, the cells tile ``(0, top]`` edge to edge, halving toward rest below
    ``h_v`` and ``h_v`` wide above."""
    ab = ParticleAbstraction(PHYS, 2, velocity_resolution=hv, rest_cells=rest, brake=False)
    m = ab.model
    assert m.rest_cells == rest and m.velocity_edge(rest) == hv
    for j in range(1, m.nv + 1):
        lo, hi = m.velocity_interval(j)
        assert lo == m.velocity_edge(j - 1) and 0 <= lo < hi
        assert m.velocity_interval(-j) == (-hi, -lo)
        if j > rest:
            assert hi - lo == pytest.approx(hv)
        else:  # halving toward rest, exactly
            assert hi == 2 * lo if j > 1 else hi == hv / 2 ** (rest - 1)
    values = [m.velocity_edge(int(abs(v))) * np.sign(v) if v == int(v) else v for v in vs]
    cells = m.velocity_cells_of(np.array(values))
    for v, c in zip(values, cells, strict=True):
        assert c == m.velocity_cell(v)
        iv = m.velocity_interval(int(c))
        assert (iv is None) == (v == 0)
        if iv is not None:  # the closed hull (what the successors are computed on)
            assert iv[0] <= v <= iv[1] and (iv[0] >= 0) == (v > 0)


def test_rest_cells_default_and_bad_values():
    assert ParticleAbstraction(PHYS, 2).model.rest_cells == 1
    assert ParticleAbstraction(PHYS, 2, brake=False).model.rest_cells == 6
    for bad in (0, 31, 2.0, True):
        with pytest.raises(ShieldError, match="rest_cells must be an integer in 1..30"):
            ParticleAbstraction(PHYS, 2, rest_cells=bad)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), brake=st.booleans())
def test_savable_is_safe_and_every_pair_in_the_fallback_invariant(seed, brake):
    """:meth:`ParticleAbstraction.savable` against its definition pair by pair (no quick
    test), on states at rest and moving; with the brake, at rest it is safety itself."""
    from mbds_formal.envs.particle_abstraction import PairwiseTables

    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    ab = ParticleAbstraction(PHYS, n, brake=brake, horizon=25)
    m = ab.model
    moving = rng.random() < 0.5
    s = tuple(
        (
            int(rng.integers(-16, 16)),
            int(rng.integers(-16, 16)),
            int(rng.integers(-m.nv, m.nv + 1)) if moving else 0,
            int(rng.integers(-m.nv, m.nv + 1)) if moving else 0,
        )
        for _ in range(n)
    )
    tables = PairwiseTables(m, 1, terminal=True, horizon=25)
    want = ab.is_safe(s) and all(
        tables.brake_invariant(
            (s[j][0] - s[i][0], s[j][1] - s[i][1]), (s[i][2], s[i][3]), (s[j][2], s[j][3])
        )
        for i in range(n)
        for j in range(i + 1, n)
    )
    assert ab.savable(s) == want
    if brake and not moving:
        assert ab.savable(s) == ab.is_safe(s)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"position_resolution": 0.0}, "position_resolution"),
        ({"velocity_resolution": -1.0}, "velocity_resolution"),
        ({"velocity_resolution": 1e-6}, "coarser"),
        ({"position_resolution": 1e-7}, "too fine"),
        ({"extent": 0}, "extent"),
        ({"clearance": float("nan")}, "clearance"),
    ],
)
def test_impossible_resolutions(kw, match):
    with pytest.raises(ShieldError, match=match):
        ParticleAbstraction(PHYS, 2, **kw)


def test_collision_spec_is_the_builtin_predicate():
    from mbds_formal.ltl.spec import load_spec
    from mbds_formal.shields.obligations import compile_spec

    ab = ParticleAbstraction(PHYS, 2, extent=0.5)  # a small frame: the check is quick
    params = {k: v for k, v in ab.spec_params().items() if k != "VCELLS"}
    compiled = compile_spec(load_spec("specs/mpe/collision.ltl", params=params), ab)
    assert [(o.name, o.kind, o.implied) for o in compiled.obligations] == [
        ("no_collision[0,1]", "invariant", True)
    ]
