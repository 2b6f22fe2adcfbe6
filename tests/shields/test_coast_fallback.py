"""The coasting fallback (the particle shields' terminal condition without the brake):
its tails hold mpe2's own coasting, the learned model's tails hold every covered coast,
and in closed loop the no-brake shields no longer dead-end.

``T`` without the brake: "if both agents of the pair coast (action 0) from now on, they
do not collide within the horizon" (:meth:`CellModel.coast_tail`).
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs import spread_v0
from mbds_formal.envs.particle_abstraction import ParticleAbstraction
from mbds_formal.envs.particles import ParticlePhysics
from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop
from mbds_formal.shields.dynamic import DynamicShielding

HORIZON = 40


def _world():
    from mpe2.simple_spread.simple_spread import Scenario

    world = Scenario().make_world(2)
    world.landmarks = []
    for a in world.agents:
        a.state.c = np.zeros(world.dim_c)
        a.action.c = np.zeros(world.dim_c)
    return world, ParticlePhysics.from_world(world)


WORLD, PHYS = _world()
GLOBAL = ParticleAbstraction(PHYS, 2, extent=16.0, brake=False, horizon=HORIZON)
M = GLOBAL.model


def _inside(offset: tuple[int, int], entry: tuple) -> bool:
    (xl, xh), (yl, yh) = entry
    return xl <= offset[0] <= xh and yl <= offset[1] <= yh


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-1.9, 1.9), min_size=2, max_size=2),
    st.lists(st.floats(-1.0, 1.0), min_size=2, max_size=2),
)
def test_coast_tails_hold_mpe2s_coasting(vel, pos):
    """Step the real mpe2 world (contact forces on, the other agent 6 units away) with
    action 0 for the horizon: every position cell, as an offset from the first one, lies
    in the tail entry of its step (the last entry for every later step)."""
    p0 = np.array([[pos[0], pos[1]], [pos[0] + 6.0, pos[1]]])
    v0 = np.array([vel, [0.0, 0.0]])
    for i, agent in enumerate(WORLD.agents):
        agent.state.p_pos = p0[i].copy()
        agent.state.p_vel = v0[i].copy()
        agent.action.u = np.zeros(2)
    start = GLOBAL.abstract((p0, v0))
    (x0, y0, vx, vy) = start[0]
    tail = M.coast_tail((vx, vx), (vy, vy), HORIZON)
    assert tail is not None
    for n in range(1, HORIZON + 1):
        WORLD.step()
        now = GLOBAL.abstract(
            (
                np.array([a.state.p_pos for a in WORLD.agents]),
                np.array([a.state.p_vel for a in WORLD.agents]),
            )
        )
        off = (now[0][0] - x0, now[0][1] - y0)
        assert _inside(off, tail[min(n, len(tail) - 1)]), (start, n, off, tail)


def test_coast_tails_end_and_settle_near_the_start():
    """Every velocity cell has a tail; from rest the settle box is one cell either way (a
    position anywhere in its cell, moved by a few 1e-6), and a tail is never longer than
    the decay needs."""
    n = M.nv
    lengths = []
    for jx in range(-n, n + 1):
        for jy in range(-n, n + 1):
            tail = M.coast_tail((jx, jx), (jy, jy), HORIZON)
            assert tail is not None
            lengths.append(len(tail))
    assert M.coast_tail((0, 0), (0, 0), HORIZON)[-1] == ((-1, 1), (-1, 1))
    assert max(lengths) <= 20


class _Oracle:
    """mpe2's dynamics without contact forces, as interval bounds (a 'world model')."""

    n_actions = 5
    _dir = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.float64)

    def __init__(self, physics) -> None:
        self.p = physics

    def predict_boxes(self, lo: np.ndarray, hi: np.ndarray, a: np.ndarray):
        p = self.p

        def f(v: np.ndarray) -> np.ndarray:
            nxt = v * (1 - p.damping) + self._dir[a] * p.accel / p.mass * p.dt
            return np.concatenate([v * p.dt, nxt], axis=1)

        out_lo, out_hi = f(lo), f(hi)
        pad = 1e-9 * np.maximum(np.abs(out_lo), np.abs(out_hi)) + 1e-12
        return out_lo - pad, out_hi + pad


def _learned_cells(boxes, radius, **kw):
    """The learned cell tables of ``boxes`` at the given abstraction's resolutions."""
    from mbds_formal.models.abstraction import LearnedCellModel

    return LearnedCellModel(
        boxes,
        radius,
        n_actions=5,
        physics=PHYS,
        position_resolution=0.05,
        velocity_resolution=0.25,
        clearance=0.01,
        **kw,
    )


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-1.9, 1.9), min_size=2, max_size=2),
    st.lists(st.floats(0.0, 0.999), min_size=2, max_size=2),
    st.integers(0, 2**31 - 1),
)
def test_learned_coast_tails_hold_every_covered_coast(vel, frac, seed):
    """With a model whose transitions are covered (the oracle's next velocity moved by
    anything within the radius, at every step), the learned tail holds the coast."""
    radius = np.array([1e-6, 1e-6, 0.01, 0.01])
    if not hasattr(test_learned_coast_tails_hold_every_covered_coast, "cells"):
        test_learned_coast_tails_hold_every_covered_coast.cells = _learned_cells(  # type: ignore[attr-defined]
            _Oracle(PHYS).predict_boxes, radius
        )
    cells = test_learned_coast_tails_hold_every_covered_coast.cells  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    v = np.array(vel)
    x = (np.array(frac) + 3.0) * cells.hp  # somewhere inside cell 3
    jx, jy = cells.velocity_cell(v[0]), cells.velocity_cell(v[1])
    if max(abs(jx), abs(jy)) > cells.nv:
        return
    tail = cells.coast_tail((jx, jx), (jy, jy), 25)
    # a box of cells around it (its tail is the hull of its cells' tails)
    bx = (max(jx - 1, -cells.nv), jx)
    by = (jy, min(jy + 1, cells.nv))
    box = cells.coast_tail(bx, by, 25)
    assert tail is not None and box is not None
    start = np.floor(x / cells.hp)
    for n in range(1, 26):
        x = x + v * PHYS.dt
        v = v * (1 - PHYS.damping) + rng.uniform(-1, 1, 2) * radius[2:] * 0.999
        off = tuple(int(c) for c in np.floor(x / cells.hp) - start)
        assert _inside(off, tail[min(n, len(tail) - 1)]), (vel, n, off, tail)
        assert _inside(off, box[min(n, len(box) - 1)]), (vel, n, off, box)


def _episodes(n: int, terminal: bool, episodes: int, proposals: str) -> tuple[int, int, int]:
    failed = collisions = fallbacks = 0
    for ep in range(episodes):
        env = spread_v0.parallel_env(N=n, brake=False, max_cycles=50)
        sh = DynamicShielding(env.abstraction, 2, duration=1, terminal=terminal)
        run = particle_loop(env, sh, make_particle_proposer(proposals), steps=50, seed=ep)
        failed += run.error is not None
        collisions += run.collisions
        fallbacks += sh.fallbacks
    return failed, collisions, fallbacks


def test_the_coast_fallback_never_dead_ends_where_the_plain_game_does():
    """N = 8 without the brake, adversarial proposals, 50 steps, seeds 0..5: the plain
    k = 2 game reaches states with no safe joint action (measured: all 6 episodes); with
    the coasting fallback no episode stops, groups with no safe joint action coast
    (counted), and no pair collides by the env's physics."""
    plain_failed, _, _ = _episodes(8, False, 6, "adversarial")
    assert plain_failed >= 3
    failed, collisions, fallbacks = _episodes(8, True, 6, "adversarial")
    assert (failed, collisions) == (0, 0)
    assert fallbacks > 0


def test_coast_bench_rows_count_what_the_runs_did(tmp_path, capsys):
    """``mbds bench coast`` on one episode at N = 4: every configuration and scheme has
    its row; the fallback rows never stop an episode and the physics sees no collision;
    the halving cells' rows start from the same states as the uniform ones (safe starts)
    and the savable rows redraw at least as often; ``--write`` replaces its section."""
    from mbds_formal.bench.coast import CONFIGS, run_coast_bench
    from tests.cli.helpers import run

    rows = run_coast_bench((4,), episodes=2)
    assert len(rows) == (len(CONFIGS) + 1) * 2
    for r in rows:
        assert r.episodes == 2 and 0 <= r.episodes_coasting <= 2
        if r.scheme == "fallback":
            assert r.stopped == 0 and r.collisions == 0
        else:
            assert r.coasted == 0
    by = {(r.config, r.scheme, r.proposals): r for r in rows}
    for prop in ("random", "adversarial"):
        uniform = by[("uniform, safe starts", "fallback", prop)]
        halving = by[("halving, safe starts", "fallback", prop)]
        savable = by[("halving, savable starts", "fallback", prop)]
        assert uniform.redraws == halving.redraws <= savable.redraws
    out = tmp_path / "bench.md"
    out.write_text("# Benchmarks\n\n## Other\n\nkept\n")
    code, text, _err = run(
        capsys, "bench", "coast", "--episodes", "1", "--agents", "4", "--write", str(out)
    )
    assert code == 0 and "| halving, savable starts | plain game |" in text
    doc = out.read_text()
    assert "## Other\n\nkept" in doc and "## Coasting fallback (particle worlds" in doc


class _LooseOracle:
    """A model whose interval bounds are loose the way a network's are near rest: a box
    of half-width ``h`` around ``c`` maps to half-width ``0.75 h + 0.25 h0 (1 - e^(-h/h0))
    + e`` (as wide as the box itself for small boxes, damped for wide ones) around
    ``0.75 c + b - k h`` (wider boxes shift), as the adversary world model of the
    2026-12-23 model-based experiment did (356 of its 841 velocity cells had no tail).
    Its boxes from rest converge with no invariant box an eighth wider; only a wider one
    is mapped into itself."""

    H0, E, B, K = 0.05, 0.0, 0.0002, 0.1

    def __init__(self, physics) -> None:
        self.p = physics

    def image(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, h = (lo + hi) / 2, (hi - lo) / 2
        half = 0.75 * h + 0.25 * self.H0 * (1 - np.exp(-h / self.H0)) + self.E
        mid = 0.75 * c + self.B - self.K * h
        return mid - half, mid + half

    def predict_boxes(self, lo: np.ndarray, hi: np.ndarray, a: np.ndarray):
        vlo, vhi = self.image(lo, hi)
        dt = self.p.dt
        return np.concatenate([lo * dt, vlo], axis=1), np.concatenate([hi * dt, vhi], axis=1)


def test_learned_coast_tails_end_where_only_a_wide_box_is_invariant(monkeypatch):
    """From rest, the loose model's boxes converge with no invariant box an eighth wider
    (without the wider candidates the tail does not end, and dynamic shielding groups the
    agent with every other); with them the tail ends, and it holds every coast whose
    velocities the model's bounds cover (sampled)."""
    import mbds_formal.models.abstraction as ma

    radius = np.array([1e-6, 1e-6, 0.001, 0.001])
    oracle = _LooseOracle(PHYS)

    def cells():
        # splits=1: the looseness is the model's own, not split away
        return _learned_cells(oracle.predict_boxes, radius, splits=1)

    with monkeypatch.context() as m:
        m.setattr(ma, "_WIDER", ())
        assert cells().coast_tail((0, 0), (0, 0), 25) is None
    model = cells()
    tail = model.coast_tail((0, 0), (0, 0), 25)
    assert tail is not None
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform(0, 1, 2) * model.hp
        start = np.floor(x / model.hp)
        v = np.zeros(2)
        for n in range(1, 26):
            x = x + v * PHYS.dt
            lo, hi = oracle.image(v[None], v[None])
            v = rng.uniform(lo[0] - radius[2:], hi[0] + radius[2:])
            off = tuple(int(c) for c in np.floor(x / model.hp) - start)
            assert _inside(off, tail[min(n, len(tail) - 1)]), (n, off, tail)
