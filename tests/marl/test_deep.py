"""The deep learners (DDPG, MADDPG), what they share, and the shielded training loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from mbds_formal.errors import ExperimentError, FormatError, ShieldError  # noqa: E402
from mbds_formal.marl.ddpg import DDPG, DDPGConfig  # noqa: E402
from mbds_formal.marl.deep import (  # noqa: E402
    ReplayBuffer,
    Spaces,
    clip_gradients,
    gumbel_softmax,
    load_checkpoint,
    masked_argmax,
    mlp,
    soft_update,
)
from mbds_formal.marl.deep_loop import (  # noqa: E402
    DEEP_METHODS,
    evaluate,
    make_env,
    make_learner,
    train,
)
from mbds_formal.marl.maddpg import MADDPG, MADDPGConfig  # noqa: E402

TINY = {"batch_size": 32, "min_buffer": 32, "update_every": 5, "hidden": (16, 16)}


def tiny(learner: str):
    return MADDPGConfig(**TINY) if learner == "maddpg" else DDPGConfig(**TINY)


# ---------------------------------------------------------------- replay


def test_replay_is_a_ring_and_samples_only_stored_entries():
    buf = ReplayBuffer(3, {"x": ((2,), np.float32), "a": ((), np.int64)}, seed=0)
    for t in range(5):
        buf.add(x=[t, -t], a=t)
    assert len(buf) == 3
    # slots 0 and 1 were overwritten by t = 3 and 4; slot 2 holds t = 2
    assert buf.data["a"].tolist() == [3, 4, 2]
    assert buf.data["x"][:, 0].tolist() == [3, 4, 2]
    sample = buf.sample(200)
    assert set(sample["a"].tolist()) == {2, 3, 4}
    assert np.array_equal(sample["x"][:, 0], sample["a"].astype(np.float32))


def test_replay_sampling_is_seeded_and_partial_fill_is_respected():
    def filled(seed):
        buf = ReplayBuffer(100, {"a": ((), np.int64)}, seed=seed)
        for t in range(7):
            buf.add(a=t)
        return buf

    a, b, c = filled(1), filled(1), filled(2)
    ia, ib, ic = a.indices(50), b.indices(50), c.indices(50)
    assert np.array_equal(ia, ib)
    assert not np.array_equal(ia, ic)
    assert ia.max() < 7 and ia.min() >= 0
    with pytest.raises(ExperimentError, match="fields"):
        a.add(b=1)
    with pytest.raises(ExperimentError, match="empty"):
        ReplayBuffer(4, {"a": ((), np.int64)}, seed=0).sample(1)


# ---------------------------------------------------------------- networks


def test_gumbel_softmax_is_one_hot_forward_with_a_gradient_backward():
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(64, 6, requires_grad=True)
    y = gumbel_softmax(logits, generator=gen)
    assert torch.all((y == 0) | (y == 1))
    assert torch.all(y.sum(dim=-1) == 1)
    weights = torch.arange(6, dtype=torch.float32)
    (y * weights).sum().backward()
    assert logits.grad is not None
    assert torch.isfinite(logits.grad).all()
    assert logits.grad.abs().sum() > 0


def test_gumbel_softmax_never_picks_a_masked_action():
    gen = torch.Generator().manual_seed(1)
    # the masked action has by far the largest logit: only the mask keeps it out
    logits = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 50.0]]).repeat(2000, 1)
    logits.requires_grad_(True)
    mask = torch.tensor([True, True, True, True, True, False])
    y = gumbel_softmax(logits, mask=mask, generator=gen)
    picked = y.argmax(dim=-1)
    assert int(picked.max()) < 5
    assert len(set(picked.tolist())) == 5  # and it does explore the others
    y.sum().backward()
    assert torch.isfinite(logits.grad).all()
    assert torch.all(logits.grad[:, 5] == 0)
    assert int(masked_argmax(logits.detach(), mask)[0]) < 5


def test_soft_update_arithmetic():
    src, dst = mlp(3, 2, (4,)), mlp(3, 2, (4,))
    with torch.no_grad():
        for p in src.parameters():
            p.fill_(2.0)
        for p in dst.parameters():
            p.fill_(10.0)
    soft_update(dst, src, 0.25)
    for p in dst.parameters():
        assert torch.allclose(p, torch.full_like(p, 0.75 * 10.0 + 0.25 * 2.0))


def test_gradients_are_clipped_tensor_by_tensor():
    net = mlp(3, 2, (4,))
    for p in net.parameters():
        p.grad = torch.full_like(p, 100.0)
    small = next(iter(net.parameters()))
    small.grad = torch.full_like(small, 1e-3)
    clip_gradients(net.parameters(), 0.5)
    norms = [float(p.grad.norm()) for p in net.parameters()]
    assert max(norms) <= 0.5 + 1e-6
    assert norms[0] < 0.01  # a small gradient is left alone, not scaled with the others


# ---------------------------------------------------------------- checkpoints


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny MADDPG and DDPG trained for 3 episodes on spread N = 4, and their folders."""
    out = {}
    for name in ("maddpg", "ddpg"):
        learner = make_learner(name, "spread", 4, 3, config=tiny(name))
        stats = train(name, "spread", 4, 3, 3, learner=learner)
        assert sum(s.updates for s in stats) > 0
        folder = tmp_path_factory.mktemp(name)
        learner.save(folder)
        out[name] = (learner, folder)
    return out


def _observations(seed: int, n: int = 5):
    env = make_env("spread", 4)
    out = []
    for s in range(n):
        obs, _ = env.reset(seed=seed + s)
        out.append(obs)
    return out


@pytest.mark.parametrize("name,cls", [("maddpg", MADDPG), ("ddpg", DDPG)])
def test_checkpoint_round_trip_gives_identical_actions(trained, name, cls):
    learner, folder = trained[name]
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.pt"]
    loaded = cls.load(folder, spaces=learner.spaces)
    assert loaded.config == learner.config
    for obs in _observations(10):
        assert loaded.act(obs, explore=False) == learner.act(obs, explore=False)
    for mine, theirs in zip(learner.actors.parameters(), loaded.actors.parameters(), strict=True):
        assert torch.equal(mine, theirs)
    # the loaded policy is tested like the trained one
    a = evaluate(learner, name, "spread", 4, 0, runs=2)
    b = evaluate(loaded, name, "spread", 4, 0, runs=2)
    assert [s.reward for s in a] == [s.reward for s in b]


def test_a_tampered_model_is_refused(trained, tmp_path):
    _, folder = trained["maddpg"]
    copy = tmp_path / "ck"
    copy.mkdir()
    for f in folder.iterdir():
        (copy / f.name).write_bytes(f.read_bytes())
    data = bytearray((copy / "model.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / "model.pt").write_bytes(bytes(data))
    with pytest.raises(FormatError, match="SHA-256") as err:
        MADDPG.load(copy)
    assert str(copy / "model.pt") in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_configs_and_other_sizes_are_refused(trained, tmp_path):
    learner, folder = trained["maddpg"]
    copy = tmp_path / "ck"
    copy.mkdir()
    (copy / "model.pt").write_bytes((folder / "model.pt").read_bytes())
    with pytest.raises(FormatError, match="no config.json"):
        MADDPG.load(copy)
    (copy / "config.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(FormatError, match="malformed") as err:
        MADDPG.load(copy)
    assert err.value.line == 1
    meta = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    (copy / "config.json").write_text(json.dumps({**meta, "seed": "x"}), encoding="utf-8")
    with pytest.raises(FormatError, match="malformed"):
        MADDPG.load(copy)
    (copy / "config.json").write_text(json.dumps(meta), encoding="utf-8")
    assert load_checkpoint(copy).spaces == learner.spaces
    with pytest.raises(FormatError, match="a maddpg checkpoint, not ddpg"):
        DDPG.load(copy)
    other = Spaces.of(make_env("spread", 5))
    with pytest.raises(FormatError, match="this task and N"):
        MADDPG.load(copy, spaces=other)
    # sizes in config.json that the weights do not fit
    wrong = {**meta, "obs_sizes": [s + 1 for s in meta["obs_sizes"]]}
    (copy / "config.json").write_text(json.dumps(wrong), encoding="utf-8")
    with pytest.raises(FormatError, match="do not fit"):
        MADDPG.load(copy)
    bad_field = {**meta, "config": {**meta["config"], "nope": 1}}
    (copy / "config.json").write_text(json.dumps(bad_field), encoding="utf-8")
    with pytest.raises(FormatError, match="nope"):
        MADDPG.load(copy)


# ---------------------------------------------------------------- the schedule and determinism


def test_updates_follow_the_schedule():
    learner = make_learner("maddpg", "spread", 4, 0, config=tiny("maddpg"))
    env = make_env("spread", 4)
    obs, _ = env.reset(seed=0)
    results = []
    for _ in range(20):
        acts = learner.act(obs, explore=True)
        nxt, rew, term, _trunc, _ = env.step(acts)
        learner.record(obs, acts, rew, nxt, term)
        results.append(learner.update())
        obs = nxt
    # every 5 steps, from the first step the replay holds 32
    assert [t + 1 for t, r in enumerate(results) if r is not None] == []
    for _ in range(25):
        if not env.agents:
            obs, _ = env.reset(seed=1)
        acts = learner.act(obs, explore=True)
        nxt, rew, term, _trunc, _ = env.step(acts)
        learner.record(obs, acts, rew, nxt, term)
        results.append(learner.update())
        obs = nxt
    assert [t + 1 for t, r in enumerate(results) if r is not None] == [35, 40, 45]
    assert set(results[34]) == {
        f"{a}/{w}" for a in learner.spaces.agents for w in ("critic", "actor")
    }


UPDATES = 1000
"""The issue's determinism bar: the same seed gives the same first 1000 updates."""


@pytest.mark.parametrize("name", ["maddpg", "ddpg"])
def test_the_same_seed_gives_the_same_first_1000_updates(name):
    """Two shielded training runs from one seed make the same first 1000 updates (every
    loss of every agent, bit for bit); another seed does not. Small nets, N = 2 and an
    update every step keep the 2 x 1000 updates to seconds."""
    small = {"batch_size": 16, "min_buffer": 16, "update_every": 1, "hidden": (8, 8)}
    cfg = DDPGConfig(**small) if name == "ddpg" else MADDPGConfig(**small)
    episodes = -(-(UPDATES + small["min_buffer"]) // 25)  # 25 steps an episode

    def losses(seed, n):
        stats = train(name + "+ds", "spread", 2, seed, n, config=cfg)
        return [u for s in stats for u in s.losses]

    a, b = losses(5, episodes), losses(5, episodes)
    assert len(a) >= UPDATES
    assert a[:UPDATES] == b[:UPDATES]
    c = losses(6, 2)
    assert c and a[: len(c)] != c


# ---------------------------------------------------------------- the loop


@pytest.mark.parametrize("task", ["spread", "adversary"])
@pytest.mark.parametrize("method", sorted(m for m in DEEP_METHODS if not m.endswith("+mbds")))
def test_every_method_trains_and_tests_at_n4(method, task):
    """Every method but ``+mbds`` (it needs a world model: tests/models/)."""
    m = DEEP_METHODS[method]
    learner = make_learner(method, task, 4, 0, config=tiny(m.learner))
    stats = train(method, task, 4, 0, 2, learner=learner)
    assert [s.steps for s in stats] == [25, 25]
    assert sum(s.updates for s in stats) > 0
    for s in stats:
        assert s.reward < 0 if task == "spread" else np.isfinite(s.reward)
        assert s.reward_per_agent == pytest.approx(s.reward / 4)
        if not m.shielded:
            assert s.interventions == 0 and s.shield_seconds == 0.0
        if m.safety is None:
            assert s.penalties == 0.0
        if m.safety == "ds":
            assert s.collisions == 0  # counted by env.collisions(), the physics
        if m.shielded:
            assert s.penalties == s.interventions  # p = 1 per replaced proposal
    tests = evaluate(learner, method, task, 4, 0, runs=2)
    assert len(tests) == 2 and all(t.updates == 0 and not t.losses for t in tests)
    if m.safety == "ds":
        assert all(t.collisions == 0 for t in tests)


def test_safe_shaping_charges_collisions_and_the_shield_prevents_them():
    cfg = tiny("maddpg")
    plain = train("maddpg+safe", "spread", 8, 0, 4, config=cfg)
    shielded = train("maddpg+ds", "spread", 8, 0, 4, config=cfg)
    hits = sum(s.collisions for s in plain)
    assert hits > 0
    # every collision is a pair: each of its two agents pays p = 1
    assert sum(s.penalties for s in plain) == 2 * hits
    assert sum(s.collisions for s in shielded) == 0
    assert sum(s.interventions for s in shielded) > 0


def test_idle_counts_are_the_stay_and_brake_proposals_and_executions(monkeypatch):
    """``proposed_idle`` / ``executed_idle`` against the joint actions themselves,
    recorded around the shield's ``step``."""
    from mbds_formal.shields.dynamic import DynamicShielding

    real = DynamicShielding.step
    seen: list[tuple[tuple, tuple]] = []

    def spy(self, state, proposed):
        executed, replaced = real(self, state, proposed)
        seen.append((tuple(proposed), tuple(executed)))
        return executed, replaced

    monkeypatch.setattr(DynamicShielding, "step", spy)
    for brake in (True, False):
        seen.clear()
        stats = train("ddpg+ds", "spread", 4, 0, 2, config=tiny("ddpg"), brake=brake)
        idle = {0, 5} if brake else {0}
        assert sum(s.proposed_idle for s in stats) == sum(
            sum(a in idle for a in p) for p, _ in seen
        )
        assert sum(s.executed_idle for s in stats) == sum(
            sum(a in idle for a in e) for _, e in seen
        )
        assert all(0 <= s.proposed_idle <= 4 * s.steps for s in stats)


def test_a_shield_without_a_safe_action_does_not_stop_training(monkeypatch):
    from mbds_formal.shields.dynamic import DynamicShielding

    real = DynamicShielding.step
    calls = {"n": 0}

    def flaky(self, state, proposed):
        calls["n"] += 1
        if calls["n"] % 10 == 0:
            raise ShieldError("no safe action (test)")
        return real(self, state, proposed)

    monkeypatch.setattr(DynamicShielding, "step", flaky)
    stats = train("ddpg+ds", "spread", 4, 0, 2, config=tiny("ddpg"))
    assert [s.steps for s in stats] == [25, 25]
    assert sum(s.shield_failures for s in stats) == 5


def test_the_loops_freeze_the_gc_per_episode_and_unfreeze_it_after():
    """Each episode starts with ``gc.freeze()``; after training and testing nothing is left
    frozen; a process that had frozen objects itself keeps them frozen."""
    import gc

    from mbds_formal.marl import deep_loop

    seen = []

    orig = deep_loop._run_episode

    def spy(*args, **kwargs):
        seen.append(gc.get_freeze_count())
        return orig(*args, **kwargs)

    assert gc.get_freeze_count() == 0
    deep_loop._run_episode = spy
    try:
        learner = make_learner("ddpg+ds", "spread", 2, 0, config=tiny("ddpg"))
        train("ddpg+ds", "spread", 2, 0, 2, learner=learner)
        evaluate(learner, "ddpg+ds", "spread", 2, 0, runs=1)
        assert gc.get_freeze_count() == 0
        assert len(seen) == 3 and all(n > 0 for n in seen)
        gc.freeze()
        kept = gc.get_freeze_count()
        train("ddpg+ds", "spread", 2, 0, 1, learner=learner)
        assert 0 < gc.get_freeze_count() <= kept  # not unfrozen, nothing more frozen
    finally:
        deep_loop._run_episode = orig
        gc.unfreeze()


def test_bad_arguments_are_refused():
    with pytest.raises(ExperimentError, match="unknown deep method"):
        train("qmix+ds", "spread", 4, 0, 1)
    with pytest.raises(ExperimentError, match="unknown task"):
        train("maddpg", "tag", 4, 0, 1)
    with pytest.raises(ExperimentError, match="penalty"):
        train("maddpg+ds", "spread", 4, 0, 1, penalty=-1.0)
    learner = make_learner("maddpg", "spread", 4, 0, config=tiny("maddpg"))
    with pytest.raises(ExperimentError, match="the env has"):
        evaluate(learner, "maddpg", "spread", 5, 0, runs=1)
    with pytest.raises(ExperimentError, match="batch_size"):
        MADDPGConfig(batch_size=0)
