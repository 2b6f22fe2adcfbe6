"""The learned abstraction's cell tables (``mbds_formal.models.abstraction``).

Two independent checks, both against mpe2's own float operations
(:meth:`~mbds_formal.envs.particles.ParticlePhysics.velocity_options`, the position
update ``x + v dt``), never against the tables' own arithmetic:

- with an *oracle* model (mpe2's equations without contact forces, as interval bounds)
  every covered concrete successor of one agent is an abstract successor;
- the oracle's tables contain the given abstraction's (its radius exceeds the contact
  force bound);
- the learned abstraction is a drop-in :class:`ParticleAbstraction`: the dynamic scheme
  runs on it in closed loop on the real env.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.envs import spread_v0
from mbds_formal.envs.particle_abstraction import ParticleAbstraction
from mbds_formal.errors import ExperimentError, ShieldError
from mbds_formal.models.abstraction import LearnedAbstraction, LearnedCellModel

_DIR = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.float64)


class _Oracle:
    """mpe2's dynamics without contact forces as a 'world model' (monotone in v)."""

    def __init__(self, physics) -> None:
        self.p = physics
        self.n_actions = 5

    def predict(self, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        p = self.p
        nxt = v * (1 - p.damping) + _DIR[a] * p.accel / p.mass * p.dt
        return np.concatenate([v * p.dt, nxt], axis=1)

    def predict_boxes(self, lo: np.ndarray, hi: np.ndarray, a: np.ndarray):
        out_lo, out_hi = self.predict(lo, a), self.predict(hi, a)
        pad = 1e-9 * np.maximum(np.abs(out_lo), np.abs(out_hi)) + 1e-12
        return out_lo - pad, out_hi + pad


class _Model:
    def __init__(self, world, radius) -> None:
        self.model = world
        self.calibration = type("C", (), {"radius": np.asarray(radius, dtype=float)})()
        self.meta = {"resolution": {"position_resolution": 0.05, "velocity_resolution": 0.25}}


RADIUS = np.array([1e-6, 1e-6, 0.02, 0.02])


@pytest.fixture(scope="module")
def learned():
    env = spread_v0.parallel_env(N=2, brake=False)
    return env, LearnedAbstraction(_Model(_Oracle(env.physics), RADIUS), env.physics, 1)


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-2, 2),
    y=st.floats(-2, 2),
    vx=st.floats(-1.9, 1.9),
    vy=st.floats(-1.9, 1.9),
    a=st.integers(0, 4),
    zero=st.sampled_from([None, "x", "y", "both"]),
)
def test_covered_successors_are_abstract_successors(learned, x, y, vx, vy, a, zero) -> None:
    env, ab = learned
    p = env.physics
    if zero in ("x", "both"):
        vx = 0.0
    if zero in ("y", "both"):
        vy = 0.0
    pos = np.array([[x, y]])
    vel = np.array([[vx, vy]])
    nxt_pos = pos + vel * p.dt
    nxt_vel = p.velocity_options(vel, 5)[:, a, :]
    s, t = ab.abstract((pos, vel)), ab.abstract((nxt_pos, nxt_vel))
    assert t in ab.successors(s, (a,))


def test_velocity_domain_is_invariant_and_near_the_terminal_speed(learned) -> None:
    env, ab = learned
    m = ab.model
    n = m.nv
    for (_jx, _jy, _a), ((xl, xh), (yl, yh)) in m.vsucc.items():
        assert -n <= xl <= xh <= n and -n <= yl <= yh <= n
    # the oracle has no contact forces: its terminal speed is accel dt / (m damping) = 2.0;
    # the learned square holds it, inflated by the radius, and not much more
    vmax = env.physics.accel * env.physics.dt / env.physics.mass / env.physics.damping
    assert m.velocity_edge(n - 1) < vmax + 0.02 / env.physics.damping + m.hv
    assert m.velocity_top() >= vmax


def test_dynamic_scheme_runs_on_the_learned_abstraction() -> None:
    from mbds_formal.marl.particle_loop import make_particle_proposer, particle_loop
    from mbds_formal.shields.dynamic import DynamicShielding

    env = spread_v0.parallel_env(N=3, brake=False, max_cycles=25)
    env.abstraction = LearnedAbstraction(_Model(_Oracle(env.physics), RADIUS), env.physics, 3)
    run = particle_loop(
        env,
        DynamicShielding(env.abstraction, 2, duration=1),
        make_particle_proposer("random"),
        steps=25,
        seed=4,
    )
    assert run.steps == 25 and run.error is None
    assert run.collisions == 0 and run.interventions > 0


def test_oracle_tables_contain_the_given_ones(learned) -> None:
    """The oracle's radius (0.02) exceeds the given abstraction's contact-force bound
    (about 1e-6), so each learned velocity successor box holds the given one."""
    env, ab = learned
    given = env.abstraction.model
    m = ab.model
    assert m.nv >= given.nv
    for key, ((gxl, gxh), (gyl, gyh)) in given.vsucc.items():
        (xl, xh), (yl, yh) = m.vsucc[key]
        assert xl <= gxl and gxh <= xh and yl <= gyl and gyh <= yh, key
    for j, o in given.offsets.items():
        assert m.offsets[j] == o


def test_refusals() -> None:
    env = spread_v0.parallel_env(N=2, brake=False)
    oracle = _Oracle(env.physics)
    oracle.n_actions = 6
    with pytest.raises(ShieldError, match="without the brake"):
        LearnedAbstraction(_Model(oracle, RADIUS), env.physics, 1)

    class Growing(_Oracle):
        def predict(self, v, a):
            return np.concatenate([v * 0.1, v * 1.5 + 0.3], axis=1)

    with pytest.raises(ShieldError, match="extrapolates without bound"):
        LearnedCellModel(
            Growing(env.physics).predict_boxes,
            RADIUS,
            n_actions=5,
            physics=env.physics,
            position_resolution=0.05,
            velocity_resolution=0.25,
            clearance=0.01,
            splits=1,
        )
    with pytest.raises(ShieldError, match="radius"):
        LearnedCellModel(
            oracle.predict_boxes,
            np.array([1.0, -1.0, 0, 0]),
            n_actions=5,
            physics=env.physics,
            position_resolution=0.05,
            velocity_resolution=0.25,
            clearance=0.01,
        )


# ---------------------------------------------------------------- a trained model


@pytest.fixture(scope="module")
def trained():
    """A model of simple spread without the brake, calibrated on contact-free
    transitions (``min_gap`` = the abstraction's clearance, 0.01)."""
    from mbds_formal.models.collect import collect
    from mbds_formal.models.train import train
    from mbds_formal.models.world import ModelConfig

    data = collect("spread", 3, 12_000, brake=False, seed=5)
    lm, _log = train(data, ModelConfig(max_epochs=12, seed=1), delta=0.05, min_gap=0.01)
    env = spread_v0.parallel_env(N=3, brake=False)
    ab = LearnedAbstraction(lm, env.physics, 3)
    # one agent on the same tables (the cell model is per agent)
    one = LearnedAbstraction.__new__(LearnedAbstraction)
    one.__dict__.update(ab.__dict__)
    one.doms = ab.doms[:1]
    one._localizers = {}
    return lm, env, ab, one


coord = st.floats(-2.0, 2.0)
frac = st.floats(0.0, 1.0)


@settings(max_examples=200, deadline=None)
@given(
    corner=st.tuples(coord, coord),
    size=st.tuples(st.floats(0.0, 0.5), st.floats(0.0, 0.5)),
    where=st.lists(st.tuples(frac, frac), min_size=1, max_size=6),
    action=st.integers(0, 4),
)
def test_mean_value_bounds_are_sound(trained, corner, size, where, action) -> None:
    """predict(v) of points in a box (its corners and centre among them) lies within
    mean_value_boxes' bounds, which are never looser than plain interval propagation."""
    from mbds_formal.models.abstraction import mean_value_boxes

    world = trained[0].model
    lo = np.array([corner])
    hi = lo + np.array([size])
    blo, bhi = mean_value_boxes(world, lo, hi, np.array([action]))
    plo, phi = world.predict_boxes(lo, hi, np.array([action]))
    assert np.all(blo >= plo) and np.all(bhi <= phi)
    pts = [lo[0] + np.array(w) * (hi[0] - lo[0]) for w in where]
    pts += [lo[0], hi[0], (lo[0] + hi[0]) / 2]
    pred = world.predict(np.array(pts), np.full(len(pts), action))
    assert np.all(pred >= blo) and np.all(pred <= bhi)


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-2, 2),
    y=st.floats(-2, 2),
    vx=st.floats(-1.9, 1.9),
    vy=st.floats(-1.9, 1.9),
    a=st.integers(0, 4),
    zero=st.sampled_from([None, "x", "y", "both"]),
)
def test_covered_successors_of_the_trained_model_are_abstract_successors(
    trained, x, y, vx, vy, a, zero
) -> None:
    """The learned abstraction is sound where the model is covered: mpe2's own next state
    of an agent with no contact force (``velocity_options``, ``x + v dt``), whenever the
    calibration covers it, is among the abstract successors. Uncovered transitions (the
    calibrated radius is for 95% of them) carry no claim and are skipped."""
    from hypothesis import assume

    lm, env, ab, single = trained
    p = env.physics
    if zero in ("x", "both"):
        vx = 0.0
    if zero in ("y", "both"):
        vy = 0.0
    pos = np.array([[x, y]])
    vel = np.array([[vx, vy]])
    assume(np.all(np.abs(vel) < ab.model.nv * ab.model.hv))
    nxt_pos = pos + vel * p.dt
    nxt_vel = p.velocity_options(vel, 5)[:, a, :]
    pred = lm.model.predict(vel, np.array([a]))
    true = np.concatenate([nxt_pos - pos, nxt_vel], axis=1)
    assume(bool(lm.calibration.covered(pred, true)[0]))
    s, t = single.abstract((pos, vel)), single.abstract((nxt_pos, nxt_vel))
    assert t in single.successors(s, (a,))


def test_the_trained_tables_are_about_as_tight_as_the_given_ones(trained) -> None:
    """How much wider the learned velocity successors are than the given abstraction's,
    in cells per (cell, action). Measured with this small model (12k transitions,
    radius about 0.045): 0.29 cells on average, 26% wider by one cell, none by more than
    3; with the 100k-transition model of ``docs/models.md`` (radius 0.007) none of the
    1805 is wider. Plain interval propagation instead of the mean-value form gives about
    22 cells on average: the bound below fails at once if the bounds get loose.

    Counted on uniform velocity cells (``rest_cells=1``): the default's cells halving
    toward rest are far narrower than this small model's radius, so a count of cells
    there measures the radius, not the bounds."""
    lm, env, _ab, _one = trained
    given = ParticleAbstraction(env.physics, 3, brake=False, rest_cells=1).model
    ab = LearnedAbstraction(lm, env.physics, 3, rest_cells=1)
    width = lambda t: (t[0][1] - t[0][0]) + (t[1][1] - t[1][0])  # noqa: E731
    extra = np.array([width(ab.model.vsucc[k]) - width(given.vsucc[k]) for k in given.vsucc])
    assert ab.model.nv <= given.nv + 1
    assert extra.mean() < 0.6 and np.mean(extra > 1) < 0.1 and extra.max() <= 4


def test_mbds_trains_in_the_deep_loop(trained) -> None:
    """``maddpg+mbds``: the learned shield between the learner and mpe2 (no brake)."""
    from mbds_formal.marl.deep_loop import evaluate, make_learner, train
    from mbds_formal.marl.maddpg import MADDPGConfig

    lm = trained[0]
    cfg = MADDPGConfig(batch_size=32, min_buffer=64, update_every=10, hidden=(16, 16))
    learner = make_learner("maddpg+mbds", "spread", 3, 0, config=cfg, brake=False)
    stats = train("maddpg+mbds", "spread", 3, 0, 3, learner=learner, brake=False, model=lm)
    assert [s.steps for s in stats] == [25, 25, 25]
    assert all(s.penalties == s.interventions for s in stats)
    tests = evaluate(learner, "maddpg+mbds", "spread", 3, 0, runs=2, brake=False, model=lm)
    assert all(0 <= t.collision_steps <= t.steps for t in tests)
    with pytest.raises(ExperimentError, match="learned world model"):
        train("maddpg+mbds", "spread", 3, 0, 1, brake=False)


def test_simulate_with_a_learned_model(trained, tmp_path, capsys) -> None:
    """``mbds simulate --env spread --no-brake --model FILE``: the shield over the learned
    abstraction in closed loop; the summary names the model; refusals are one line."""
    from tests.cli.helpers import lines, run

    path = trained[0].save(tmp_path / "spread.pt")
    trace = tmp_path / "t.jsonl"
    code, _out, err = run(
        capsys, "simulate", "--env", "spread", "--agents", "3", "--no-brake",
        "--model", path, "--seed", "1", "--trace", trace,
    )  # fmt: skip
    assert code in (0, 1), err
    assert f"learned abstraction {path}" in err
    recs = lines(trace)
    assert recs[0]["t"] == 0 and len(recs) >= 2
    for args, words in (
        (["--env", "spread", "--model", path], "--no-brake"),
        (["--env", "spread", "--no-brake", "--scheme", "cbf", "--model", path], "--scheme cbf"),
        (["--env", "adversary", "--no-brake", "--model", path], "trained on spread"),
        (["--env", "spread", "--no-brake", "--model", tmp_path / "none.pt"], "no such model"),
    ):
        code, _out, err = run(capsys, "simulate", *args, "--trace", tmp_path / "x.jsonl")
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "x.jsonl").exists()


def test_coast_bench_shields_over_the_learned_abstraction(trained) -> None:
    """``mbds bench coast --model``: the learned rows run from the same savable starts
    as the given abstraction's (the starts never read the learned abstraction)."""
    from mbds_formal.bench.coast import run_coast_bench

    lm = trained[0]
    rows = run_coast_bench((3,), episodes=1, proposals=("random",), model=lm, model_name="m.pt")
    learned = [r for r in rows if r.config.startswith("learned (m.pt)")]
    given = [r for r in rows if r.config == "halving, savable starts" and r.scheme == "fallback"]
    assert len(learned) == len(given) == 1
    assert learned[0].episodes == 1 and learned[0].steps == 25
    assert learned[0].redraws == given[0].redraws


def test_synth_and_check_with_a_learned_model(trained, tmp_path, capsys) -> None:
    """``mbds synth --env spread --no-brake --model FILE``: the dynamic shields over the
    learned abstraction as a shield file; ``mbds check`` rebuilds that abstraction from
    the model beside the file (or ``--model``) and refuses another one."""
    import json

    from tests.cli.helpers import run

    path = trained[0].save(tmp_path / "spread.pt")
    out = tmp_path / "s.json"
    code, text, err = run(
        capsys, "synth", "--env", "spread", "--agents", "3", "--no-brake", "--model", path,
        "--seed", "1", "-o", out,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["abstraction"]["kind"] == "learned"
    assert doc["abstraction"]["model"]["file"] == "spread.pt"
    code, text, err = run(capsys, "check", out)
    assert code == 0 and "judged by the learned abstraction" in text, err
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (moved / "s.json").write_text(out.read_text())
    code, _text, err = run(capsys, "check", moved / "s.json")
    assert code == 2 and "give the model with --model" in err, err
    assert run(capsys, "check", moved / "s.json", "--model", path)[0] == 0
    doc["abstraction"]["model"]["sha256"] = "0" * 64
    (moved / "s.json").write_text(json.dumps(doc))
    code, _text, err = run(capsys, "check", moved / "s.json", "--model", path)
    assert code == 2 and "is not the one the shields were synthesized with" in err, err
    assert len(err.strip().splitlines()) == 1
