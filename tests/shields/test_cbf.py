"""The decentralized CBF filter (:mod:`mbds_formal.shields.cbf`) on the particle worlds.

- ``ParticlePhysics.velocity_options`` is the real world's step (without contact forces);
- the filter's condition equals a brute-force evaluation that steps the real mpe2 world
  for every pair of agents and every pair of their actions;
- an admissible proposal passes unchanged; otherwise the nearest admissible action;
  with none, the largest worst-case slack, counted as ``stuck``;
- closed-loop rollouts (random and adversarial proposals, N = 4 and 8): the pairwise
  distance stays above the radius sum, while the same proposals unshielded collide; the
  adversarial rollouts do get stuck (documented in the module docstring);
- typed errors on bad input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mbds_formal.envs import adversary_v0, spread_v0
from mbds_formal.envs.particles import BRAKE, ParticlePhysics
from mbds_formal.errors import ExperimentError, ShieldError
from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop
from mbds_formal.shields.cbf import CBFFilter
from mbds_formal.shields.interface import supports


def set_state(env, pos, vel) -> None:
    for agent, p, v in zip(env.world.agents, pos, vel, strict=True):
        agent.state.p_pos = np.array(p, dtype=np.float64)
        agent.state.p_vel = np.array(v, dtype=np.float64)


def step_all(env, acts) -> None:
    env.step({a: int(x) for a, x in zip(env.possible_agents, acts, strict=True)})


def fresh(make, n, *, brake=True, seed=0):
    env = make(N=n, brake=brake, max_cycles=10**6)
    env.reset(seed=seed)
    return env


def random_state(rng, n, speed=2.5, spread=1.0):
    return rng.uniform(-spread, spread, (n, 2)), rng.uniform(-speed, speed, (n, 2))


# ---------------------------------------------------------------- velocity_options


@pytest.mark.parametrize("brake", [True, False])
@pytest.mark.parametrize("max_speed", [None, 1.3])
def test_velocity_options_is_the_real_world_step(brake, max_speed):
    """Adversary: no contact forces, so every action's next velocity is exact."""
    env = fresh(adversary_v0.parallel_env, 4, brake=brake)
    for agent in env.world.agents:
        agent.max_speed = max_speed
    phys = ParticlePhysics.from_world(env.world, env.physics.brake_accel)
    assert phys.max_speed == max_speed
    n_act = 6 if brake else 5
    rng = np.random.default_rng(1)
    for trial in range(40):
        # speeds from 0 (exactly at rest) to beyond the clamp, and tiny ones the brake stops
        scale = (0.0, 1e-3, 0.5, 3.0)[trial % 4]
        pos, vel = random_state(rng, 4, speed=scale)
        opts = phys.velocity_options(vel, n_act)
        assert opts.shape == (4, n_act, 2)
        for a in range(n_act):
            set_state(env, pos, vel)
            step_all(env, [a] * 4)
            _, got = env.concrete_state()
            assert np.array_equal(opts[:, a, :], got), (trial, a)
    if brake:  # the brake stops a slow agent exactly, and slows a fast one along -v
        v = np.array([[0.1, 0.0], [3.0, 4.0]])
        o = phys.velocity_options(v, 6)[:, BRAKE]
        assert np.array_equal(o[0], [0.0, 0.0])
        assert o[1, 0] * 4.0 == pytest.approx(o[1, 1] * 3.0) and 0 < o[1, 0] < 3.0


def test_velocity_options_spread_far_apart_is_exact():
    """Spread's agents push each other, but mpe2's contact force underflows to 0 when they
    are far apart: then the real step equals the nominal one."""
    env = fresh(spread_v0.parallel_env, 4)
    rng = np.random.default_rng(2)
    grid = np.array([(0.0, 0.0), (3.0, 0.0), (0.0, 3.0), (3.0, 3.0)])
    for _ in range(10):
        pos = grid + rng.uniform(-0.2, 0.2, (4, 2))
        vel = rng.uniform(-2.5, 2.5, (4, 2))
        opts = env.physics.velocity_options(vel, 6)
        for a in range(6):
            set_state(env, pos, vel)
            step_all(env, [a] * 4)
            assert np.array_equal(opts[:, a, :], env.concrete_state()[1])


def test_velocity_options_bad_input():
    phys = fresh(spread_v0.parallel_env, 2).physics
    with pytest.raises(ExperimentError, match=r"\(N, 2\) array"):
        phys.velocity_options(np.zeros((3, 3)), 6)
    with pytest.raises(ExperimentError, match="5 actions"):
        phys.velocity_options(np.zeros((3, 2)), 7)


# ---------------------------------------------------------------- the condition


def brute_slack(env, pos, vel, gamma, d_min):
    """``slack[i, a]`` by stepping the real world: agent i does a, agent j does b, the
    others stay; two steps give the positions at t + 2 (the second step's actions cannot
    move anyone yet)."""
    n = len(pos)
    n_act = int(env.action_space(env.possible_agents[0]).n)
    out = np.full((n, n_act), np.inf)
    for i in range(n):
        for a in range(n_act):
            for j in range(n):
                if j == i:
                    continue
                for b in range(n_act):
                    acts = [0] * n
                    acts[i], acts[j] = a, b
                    set_state(env, pos, vel)
                    step_all(env, acts)
                    p1 = env.concrete_state()[0]
                    step_all(env, [0] * n)
                    p2 = env.concrete_state()[0]
                    h1 = math.dist(p1[i], p1[j]) - d_min
                    h2 = math.dist(p2[i], p2[j]) - d_min
                    out[i, a] = min(out[i, a], h2 - (1 - gamma) * h1)
    return out


@pytest.mark.parametrize("brake", [True, False])
@pytest.mark.parametrize("gamma, margin", [(0.5, 0.0), (1.0, 0.0), (0.2, 0.05)])
def test_slack_equals_brute_force(brake, gamma, margin):
    env = fresh(adversary_v0.parallel_env, 3, brake=brake)
    cbf = CBFFilter.for_env(env, gamma=gamma, margin=margin)
    assert cbf.n_actions == (6 if brake else 5) and cbf.n_agents == 3
    d_min = env.physics.min_distance + margin
    rng = np.random.default_rng(3)
    signs = set()
    for _ in range(6):
        pos, vel = random_state(rng, 3, speed=2.0, spread=0.6)
        want = brute_slack(env, pos, vel, gamma, d_min)
        got = cbf.slack(pos, vel)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        signs |= set((got >= 0).ravel().tolist())
    assert signs == {True, False}  # the states exercise both sides of the condition


# ---------------------------------------------------------------- decisions


def nearest_admissible(phys, vel, n_act, slack, i, a):
    ok = [b for b in range(n_act) if slack[i, b] >= 0]
    if not ok:
        return int(np.argmax(slack[i])), True
    opts = phys.velocity_options(vel, n_act)
    return min(ok, key=lambda b: (float(np.linalg.norm(opts[i, b] - opts[i, a])), b)), False


def test_admissible_proposals_pass_unchanged_far_apart():
    env = fresh(spread_v0.parallel_env, 4)
    grid = np.array([(0.0, 0.0), (3.0, 0.0), (0.0, 3.0), (3.0, 3.0)])
    set_state(env, grid, np.zeros((4, 2)))
    cbf = CBFFilter.for_env(env)
    assert all(s == frozenset(range(6)) for s in cbf.safe_actions())
    for prop in [(0, 1, 2, 3), (4, 5, 0, 1), (5, 5, 5, 5)]:
        assert cbf.step(None, prop) == (prop, (False,) * 4)
    assert cbf.counters() == {"interventions": 0, "stuck": 0, "steps": 3}


def test_step_is_the_proposal_or_the_nearest_admissible_action():
    """Random close states: every agent's executed action is its proposal when that is
    admissible, else the admissible action nearest in next velocity (lowest index on a
    tie), else (stuck) the largest slack; the counters say how often."""
    env = fresh(adversary_v0.parallel_env, 4)
    cbf = CBFFilter.for_env(env)
    rng = np.random.default_rng(4)
    state = {}
    cbf.concrete = lambda: state["now"]
    seen = {"kept": 0, "nearest": 0, "stuck": 0}
    want_counts = {"interventions": 0, "stuck": 0, "steps": 0}
    for _ in range(150):
        pos, vel = random_state(rng, 4, speed=2.0, spread=0.7)
        state["now"] = (pos, vel)
        prop = tuple(int(a) for a in rng.integers(0, 6, 4))
        slack = cbf.slack(pos, vel)
        masks = cbf.safe_actions()
        executed, replaced = cbf.step(None, prop)
        want_counts["steps"] += 1
        for i, a in enumerate(prop):
            if slack[i, a] >= 0:
                assert executed[i] == a and not replaced[i]
                assert a in masks[i]
                seen["kept"] += 1
                continue
            want, stuck = nearest_admissible(env.physics, vel, 6, slack, i, a)
            assert executed[i] == want and replaced[i] == (want != a)
            assert masks[i] == (
                frozenset({want}) if stuck else frozenset(np.nonzero(slack[i] >= 0)[0].tolist())
            )
            seen["stuck" if stuck else "nearest"] += 1
            want_counts["stuck"] += stuck
            want_counts["interventions"] += want != a
    assert cbf.counters() == want_counts
    assert min(seen.values()) > 0, seen  # every branch was taken


def test_stuck_head_on():
    """Two agents closing head-on at full speed (2 each), 0.8 apart: 0.4 apart at t + 1
    whatever they do. Braking leaves 0.5, but the other may keep accelerating at 2, so at
    t + 2 they may be 0.15, below d_min = 0.3, while the condition asks for at least
    0.3 + 0.5 * 0.1: no action of either meets it. The filter brakes (the largest
    worst-case slack) and counts it."""
    env = fresh(adversary_v0.parallel_env, 2)
    pos = np.array([[-0.4, 0.0], [0.4, 0.0]])
    vel = np.array([[2.0, 0.0], [-2.0, 0.0]])
    set_state(env, pos, vel)
    cbf = CBFFilter.for_env(env)
    slack = cbf.slack(pos, vel)
    assert (slack < 0).all()
    executed, _ = cbf.step(None, (2, 1))
    assert executed == (BRAKE, BRAKE) == tuple(int(np.argmax(r)) for r in slack)
    assert cbf.counters()["stuck"] == 2
    assert cbf.safe_actions() == (frozenset({BRAKE}),) * 2


def test_interface_and_memoryless():
    env = fresh(spread_v0.parallel_env, 3)
    cbf = CBFFilter.for_env(env)
    assert supports(cbf, "snapshot") and supports(cbf, "safe_actions")
    assert supports(cbf, "counters")
    assert cbf.snapshot() is None
    cbf.restore(cbf.snapshot())
    cbf.reset(None)
    assert cbf.concrete_only


# ---------------------------------------------------------------- closed loop


def rollouts(make, n, proposals, scheme, episodes=3, brake=True):
    col = stuck = inter = 0
    proposer = make_particle_proposer(proposals)
    for ep in range(episodes):
        env = make(N=n, brake=brake, max_cycles=25)
        sh = CBFFilter.for_env(env) if scheme == "cbf" else None
        run = particle_loop(env, sh, proposer, steps=25, seed=ep)
        assert run.error is None and run.steps == 25
        col += run.collisions
        stuck += run.counters.get("stuck", 0)
        inter += run.interventions
    return col, stuck, inter


@pytest.mark.parametrize("n", [4, 8])
@pytest.mark.parametrize("make", [spread_v0.parallel_env, adversary_v0.parallel_env])
def test_rollouts_adversarial_keep_distance_but_get_stuck(make, n):
    """Adversarial proposals drive every agent at its nearest neighbour at full thrust.
    Unshielded they collide; filtered the distance stays above the radius sum in these
    rollouts, but the robust condition is infeasible for some agent in some steps
    (``stuck``): there the filter keeps no guarantee (module docstring)."""
    bad, _, _ = rollouts(make, n, "adversarial", "none")
    assert bad > 0
    col, stuck, inter = rollouts(make, n, "adversarial", "cbf")
    assert col == 0 and inter > 0
    assert stuck > 0


@pytest.mark.parametrize("brake", [True, False])
@pytest.mark.parametrize("n", [4, 8])
def test_rollouts_random_keep_distance(n, brake):
    bad, _, _ = rollouts(spread_v0.parallel_env, n, "random", "none", episodes=6, brake=brake)
    assert bad > 0
    col, _stuck, inter = rollouts(spread_v0.parallel_env, n, "random", "cbf", 6, brake)
    assert col == 0 and inter > 0


# ---------------------------------------------------------------- bad input


def _concrete():
    return np.zeros((2, 2)), np.zeros((2, 2))


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"n_agents": 1}, "at least 2 agents"),
        ({"n_agents": 2.5}, "at least 2 agents"),
        ({"n_actions": 0}, "at least one action"),
        ({"gamma": 0.0}, r"gamma must be a number in \(0, 1\]"),
        ({"gamma": 1.5}, "gamma must be"),
        ({"gamma": float("nan")}, "gamma must be"),
        ({"gamma": "0.5"}, "gamma must be"),
        ({"margin": -0.1}, "margin must be a finite number >= 0"),
        ({"margin": float("inf")}, "margin must be"),
    ],
)
def test_constructor_errors(kw, needle):
    phys = fresh(spread_v0.parallel_env, 2).physics
    args = {"n_agents": 2, "n_actions": 6, **kw}
    gm = {k: args.pop(k) for k in ("gamma", "margin") if k in args}
    with pytest.raises(ShieldError, match=needle):
        CBFFilter(phys, args["n_agents"], args["n_actions"], _concrete, **gm)


def test_step_and_state_errors():
    env = fresh(spread_v0.parallel_env, 2)
    cbf = CBFFilter.for_env(env)
    with pytest.raises(ShieldError, match="for 2 agents, got 3 actions"):
        cbf.step(None, (0, 0, 0))
    with pytest.raises(ShieldError, match=r"action 6 of agent 1 is not in 0..5"):
        cbf.step(None, (0, 6))
    with pytest.raises(ShieldError, match="is not an integer"):
        cbf.step(None, (0, "up"))
    with pytest.raises(ShieldError, match=r"shape \(2, 2\)"):
        cbf.slack(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ShieldError, match="not finite"):
        cbf.slack(np.array([[0.0, np.nan], [1.0, 1.0]]), np.zeros((2, 2)))
    assert cbf.counters()["steps"] == 0  # refused steps are not counted
    with pytest.raises(ShieldError, match="not one"):
        CBFFilter.for_env(object())
