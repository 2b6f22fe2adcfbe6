"""Model files: round trip, weights_only loading, refusals."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from mbds_formal.errors import ModelError
from mbds_formal.models.collect import collect, make_env
from mbds_formal.models.files import (
    LearnedModel,
    check_compatible,
    load_model,
    sidecar_path,
)
from mbds_formal.models.train import train
from mbds_formal.models.world import ModelConfig

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def learned() -> LearnedModel:
    data = collect("adversary", 3, 3000, brake=True, seed=2)
    lm, _ = train(
        data,
        ModelConfig(hidden=(16, 8), max_epochs=2, seed=0),
        delta=0.1,
        resolution={"position_resolution": 0.1, "velocity_resolution": 0.5},
    )
    return lm


@pytest.fixture
def saved(tmp_path: Path, learned: LearnedModel) -> Path:
    return learned.save(tmp_path / "model.pt")


def test_round_trip_gives_identical_predictions(saved: Path, learned: LearnedModel):
    back = load_model(saved)
    v = np.random.default_rng(1).uniform(-2, 2, (100, 2))
    a = np.arange(100) % 6
    np.testing.assert_array_equal(back.model.predict(v, a), learned.model.predict(v, a))
    lo, hi = back.model.predict_boxes(v, v + 0.1, a)
    lo0, hi0 = learned.model.predict_boxes(v, v + 0.1, a)
    np.testing.assert_array_equal(lo, lo0)
    np.testing.assert_array_equal(hi, hi0)
    assert back.calibration == learned.calibration
    assert back.model.config == learned.model.config
    assert back.meta["resolution"] == {
        "position_resolution": 0.1,
        "velocity_resolution": 0.5,
        "velocity_rest_cells": 6,
    }
    assert back.meta["data_sha256"] == learned.meta["data_sha256"]
    side = json.loads(sidecar_path(saved).read_text())
    assert side["architecture"]["hidden"] == [16, 8]
    assert side["env"]["task"] == "adversary" and side["env"]["brake"] is True
    assert side["calibration"]["n_calibration"] == learned.calibration.n_calibration


def test_loading_uses_weights_only(saved: Path, monkeypatch: pytest.MonkeyPatch):
    seen = {}
    real = torch.load

    def spy(*args, **kw):
        seen.update(kw)
        return real(*args, **kw)

    monkeypatch.setattr(torch, "load", spy)
    load_model(saved)
    assert seen.get("weights_only") is True


class _Payload:
    def __reduce__(self):
        return (print, ("unpickled!",))


def _replace_weights(path: Path, data: bytes) -> None:
    """Write new weights and make the sidecar's SHA-256 match, as an attacker could."""
    path.write_bytes(data)
    side = sidecar_path(path)
    meta = json.loads(side.read_text())
    meta["weights"]["sha256"] = hashlib.sha256(data).hexdigest()
    side.write_text(json.dumps(meta))


def test_a_pickle_in_the_weights_is_not_executed(saved: Path, capsys):
    buf = io.BytesIO()
    torch.save({"x": _Payload()}, buf)
    _replace_weights(saved, buf.getvalue())
    with pytest.raises(ModelError, match="not a readable weights file") as e:
        load_model(saved)
    assert str(saved) in str(e.value)
    assert "unpickled" not in capsys.readouterr().out


def test_wrong_tensor_shapes_are_refused(saved: Path):
    sd = torch.load(saved, weights_only=True)
    sd["dynamics.0.weight"] = torch.zeros(3, 3, dtype=torch.float64)
    buf = io.BytesIO()
    torch.save(sd, buf)
    _replace_weights(saved, buf.getvalue())
    with pytest.raises(ModelError, match=r"dynamics.0.weight has shape \(3, 3\)"):
        load_model(saved)


def test_changed_weights_are_refused(saved: Path):
    data = bytearray(saved.read_bytes())
    data[-20] ^= 0xFF
    saved.write_bytes(bytes(data))
    with pytest.raises(ModelError, match="SHA-256 differs"):
        load_model(saved)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda m: m.update(version=2), "version 2"),
        (lambda m: m.update(format="x"), "not a mbds-world-model"),
        (lambda m: m.pop("calibration"), "lacks calibration"),
        (lambda m: m["calibration"].update(delta=1.5), "delta must be in"),
        (lambda m: m["architecture"].update(hidden=[16, 9]), "differs from config.hidden"),
        (lambda m: m["env"]["physics"].pop("dt"), "'physics' must have the fields"),
    ],
)
def test_malformed_sidecars_are_refused(saved: Path, edit, words):
    side = sidecar_path(saved)
    meta = json.loads(side.read_text())
    edit(meta)
    side.write_text(json.dumps(meta))
    with pytest.raises(ModelError, match=words) as e:
        load_model(saved)
    assert str(side) in str(e.value)


def test_missing_and_broken_sidecars_are_refused(saved: Path):
    side = sidecar_path(saved)
    side.write_text("{ not json")
    with pytest.raises(ModelError, match=r"model.pt.json:1:3: malformed model sidecar"):
        load_model(saved)
    side.unlink()
    with pytest.raises(ModelError, match="missing: a model file needs its JSON sidecar"):
        load_model(saved)


def test_mismatched_envs_are_refused(saved: Path):
    lm = load_model(saved)
    env = make_env("adversary", 5, brake=True)
    check_compatible(lm, task="adversary", brake=True, physics=env.physics)  # N is free
    with pytest.raises(
        ModelError,
        match="trained on adversary with the brake; this env is "
        "spread without the brake: collect and train again",
    ):
        check_compatible(lm, task="spread", brake=False, physics=env.physics)
    other = dataclasses.replace(env.physics, damping=0.5)
    with pytest.raises(ModelError, match=r"other physics: damping 0.25 \(model\) vs 0.5"):
        check_compatible(lm, task="adversary", brake=True, physics=other)
    with pytest.raises(ModelError, match="with 3 agents, not 5"):
        check_compatible(lm, task="adversary", brake=True, physics=env.physics, agents=5)
    with pytest.raises(ModelError, match="resolution"):
        check_compatible(
            lm,
            task="adversary",
            brake=True,
            physics=env.physics,
            resolution={"position_resolution": 0.05, "velocity_resolution": 0.25},
        )


def test_saving_onto_a_folder_is_refused(tmp_path: Path, learned: LearnedModel):
    (tmp_path / "m.pt").mkdir()
    with pytest.raises(ModelError, match="is a folder"):
        learned.save(tmp_path / "m.pt")
    assert not sidecar_path(tmp_path / "m.pt").exists()
