"""Collection from the real particle worlds, and the ``.npz`` data set's checks."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from mbds_formal.envs.particles import ParticlePhysics
from mbds_formal.errors import ModelError
from mbds_formal.models.collect import Dataset, collect, load_dataset


@pytest.fixture(scope="module")
def adversary() -> Dataset:
    return collect("adversary", 3, 3000, brake=True, seed=5)


def test_arrays_have_the_documented_shapes_and_count(adversary: Dataset):
    m = 3000
    assert len(adversary) == m and adversary.meta["count"] == m
    assert adversary.v.shape == adversary.dx.shape == adversary.v_next.shape == (m, 2)
    assert adversary.a.shape == adversary.gap.shape == adversary.episode.shape == (m,)
    assert adversary.a.dtype == np.int64 and adversary.v.dtype == np.float64
    assert set(np.unique(adversary.a)) == set(range(6))
    # 3 agents, 25 steps an episode: 75 samples per episode
    assert np.bincount(adversary.episode).tolist() == [75] * 40


def test_samples_are_the_worlds_physics(adversary: Dataset):
    """The position moves by the old velocity (mpe2), and without contact forces (simple
    adversary) the next velocity is exactly ParticlePhysics' nominal one: the samples are
    read from the world state, per agent, in the right order."""
    phys = ParticlePhysics(**adversary.meta["physics"])
    np.testing.assert_allclose(adversary.dx, adversary.v * phys.dt, rtol=0, atol=1e-12)
    nominal = phys.velocity_options(adversary.v, 6)[np.arange(len(adversary)), adversary.a]
    np.testing.assert_array_equal(adversary.v_next, nominal)
    # every episode starts at rest
    first = np.r_[True, adversary.episode[1:] != adversary.episode[:-1]]
    starts = np.flatnonzero(first)
    assert np.all(adversary.v[starts[:, None] + np.arange(3)] == 0.0)


def test_spread_samples_hold_the_contacts_in_the_residual():
    d = collect("spread", 4, 4000, brake=False, seed=1)
    phys = ParticlePhysics(**d.meta["physics"])
    nominal = phys.velocity_options(d.v, 5)[np.arange(len(d)), d.a]
    res = np.abs(d.v_next - nominal).max(axis=1)
    assert (res > 0.1).any(), "random actions in spread should bump agents into each other"
    # contact forces matter only on crowded transitions: at a gap (at the step's start) of
    # 0.01 mpe2's softplus law gives 100 * 0.001 * log(1 + e^-10) * dt = 4.5e-7
    assert np.all(d.gap[res > 1e-5] < 0.01)


def test_a_seed_gives_the_same_data_and_another_seed_other_data(adversary: Dataset):
    again = collect("adversary", 3, 3000, brake=True, seed=5)
    assert again.sha256() == adversary.sha256()
    other = collect("adversary", 3, 3000, brake=True, seed=6)
    assert other.sha256() != adversary.sha256()


def test_exact_count_when_not_a_multiple_of_the_agents():
    d = collect("spread", 3, 100, brake=True, seed=0)
    assert len(d) == 100


def test_round_trip(tmp_path: Path, adversary: Dataset):
    f = tmp_path / "d.npz"
    adversary.save(f)
    back = load_dataset(f)
    assert back.sha256() == adversary.sha256()
    assert back.meta == adversary.meta


def _rewrite(src: Path, dst: Path, **changes: object) -> None:
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v  # type: ignore[assignment]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    dst.write_bytes(buf.getvalue())


@pytest.mark.parametrize(
    "change, words",
    [
        ({"v": None}, "missing v"),
        ({"extra": np.zeros(3)}, "unexpected extra"),
        ({"v": np.zeros((75 * 40, 3))}, "shape"),
        ({"v": np.zeros((75 * 40, 2), dtype=np.float32)}, "dtype float32"),
        ({"a": np.full(75 * 40, 6, dtype=np.int64)}, "outside 0..5"),
        ({"gap": np.full(75 * 40, np.nan)}, "not finite"),
        ({"meta": np.str_("{not json")}, "not JSON"),
        ({"meta": np.str_(json.dumps({"format": "other"}))}, "not a mbds-transitions"),
    ],
)
def test_malformed_data_sets_are_refused_naming_the_file(
    tmp_path: Path, adversary: Dataset, change: dict, words: str
):
    good = tmp_path / "good.npz"
    adversary.save(good)
    bad = tmp_path / "bad.npz"
    _rewrite(good, bad, **change)
    with pytest.raises(ModelError, match=words) as e:
        load_dataset(bad)
    assert str(bad) in str(e.value)


def test_not_an_npz_and_a_pickle_are_refused(tmp_path: Path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ModelError, match="not a readable .npz"):
        load_dataset(junk)
    obj = tmp_path / "obj.npz"
    buf = io.BytesIO()
    np.savez(buf, v=np.array([{"x": 1}], dtype=object))
    obj.write_bytes(buf.getvalue())
    with pytest.raises(ModelError, match=str(obj)):
        load_dataset(obj)


def test_bad_arguments_are_refused():
    with pytest.raises(ModelError, match="unknown env"):
        collect("gridworld", 3, 10, brake=True, seed=0)
    with pytest.raises(ModelError, match="transitions"):
        collect("spread", 3, 0, brake=True, seed=0)
