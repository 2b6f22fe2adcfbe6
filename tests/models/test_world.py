"""The world model: it learns mpe2's dynamics, and its box bounds are sound."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mbds_formal.errors import ModelError
from mbds_formal.models.collect import Dataset, collect
from mbds_formal.models.files import LearnedModel
from mbds_formal.models.train import TrainingLog, train
from mbds_formal.models.world import (
    Denormaliser,
    MLPDynamics,
    ModelConfig,
    Normaliser,
    WorldModel,
)

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def data() -> Dataset:
    return collect("adversary", 4, 20_000, brake=True, seed=11)


@pytest.fixture(scope="module")
def trained(data: Dataset) -> tuple[LearnedModel, TrainingLog]:
    return train(data, ModelConfig(max_epochs=15, seed=3), delta=0.05)


def test_the_model_learns_mpe_dynamics(data: Dataset, trained: tuple[LearnedModel, TrainingLog]):
    """On held-out episodes (the validation split), 20k random-action transitions of simple
    adversary with the brake and 15 epochs give a next-velocity RMSE below 0.03 and a
    displacement RMSE below 0.003 per axis (measured: about 0.01 and 0.001). The
    baseline that predicts the mean has an RMSE equal to the targets' standard deviation,
    about 0.42 for the velocity and 0.042 for the displacement: the model must be more
    than ten times better, which it can only be by learning how the action, damping and
    the brake change the velocity."""
    lm, log = trained
    baseline = data.targets.std(axis=0)
    assert np.all(baseline[2:] > 0.3) and np.all(baseline[:2] > 0.03)
    assert np.all(log.validation_rmse[2:] < 0.03), log.validation_rmse
    assert np.all(log.validation_rmse[:2] < 0.003), log.validation_rmse
    assert np.all(log.validation_rmse < baseline / 10)
    assert log.sizes["train"] + log.sizes["validation"] + log.sizes["calibration"] == len(data)
    # early stopping kept the best validation epoch
    assert log.validation_loss == min(e[2] for e in log.epochs)


def test_the_action_matters(trained: tuple[LearnedModel, TrainingLog]):
    """From rest, 'right' accelerates to +0.5 (accel * dt / mass) in x, 'left' to -0.5,
    'brake' and 'stay' keep the agent at 0; the displacement from rest is 0."""
    model = trained[0].model
    p = model.predict(np.zeros((6, 2)), np.arange(6))
    np.testing.assert_allclose(
        p[:, 2:], [[0, 0], [-0.5, 0], [0.5, 0], [0, -0.5], [0, 0.5], [0, 0]], atol=0.05
    )
    np.testing.assert_allclose(p[:, :2], 0.0, atol=0.005)


def test_training_is_deterministic(data: Dataset, trained: tuple[LearnedModel, TrainingLog]):
    small = data.subset(np.flatnonzero(data.episode < 60))
    a, _ = train(small, ModelConfig(max_epochs=2, seed=1), delta=0.1)
    b, _ = train(small, ModelConfig(max_epochs=2, seed=1), delta=0.1)
    v = np.random.default_rng(0).uniform(-2, 2, (50, 2))
    act = np.arange(50) % 6
    np.testing.assert_array_equal(a.model.predict(v, act), b.model.predict(v, act))
    np.testing.assert_array_equal(a.calibration.radius, b.calibration.radius)


def _random_model(seed: int, hidden: tuple[int, ...], n_actions: int = 6) -> WorldModel:
    rng = np.random.default_rng(seed)
    widths = [2 + n_actions, *hidden, 4]
    layers = tuple(
        (rng.normal(0, 3, (widths[i + 1], widths[i])), rng.normal(0, 2, widths[i + 1]))
        for i in range(len(widths) - 1)
    )
    return WorldModel(
        Normaliser(rng.normal(0, 1, 2), rng.uniform(0.1, 2, 2)),
        MLPDynamics(layers, n_actions),
        Denormaliser(rng.normal(0, 10, 4), rng.uniform(0.01, 5, 4)),
        config=ModelConfig(hidden=hidden),
        n_actions=n_actions,
    )


RANDOM = [_random_model(s, h) for s, h in ((0, (32, 64, 32)), (1, (8,)), (2, (16, 16, 16, 16)))]
coord = st.floats(-3.0, 3.0, allow_nan=False)
frac = st.floats(0.0, 1.0)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    which=st.integers(0, len(RANDOM)),
    corner=st.tuples(coord, coord),
    size=st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 2.0)),
    where=st.lists(st.tuples(frac, frac), min_size=1, max_size=8),
    action=st.integers(0, 5),
)
def test_predict_box_is_sound(trained, which, corner, size, where, action):
    """For random boxes (degenerate ones included) and points inside them, corners and
    the centre among them, predict(point) lies in predict_box's bounds; for the trained
    model and for random MLPs with large weights (wide cancellations)."""
    model = trained[0].model if which == len(RANDOM) else RANDOM[which]
    lo = np.array(corner)
    hi = lo + np.array(size)
    b_lo, b_hi = model.predict_box(lo, hi, action)
    assert b_lo.shape == b_hi.shape == (4,) and np.all(b_lo <= b_hi)
    pts = [lo + np.array(w) * (hi - lo) for w in where] + [lo, hi, (lo + hi) / 2]
    pts += [np.array([lo[0], hi[1]]), np.array([hi[0], lo[1]])]
    pts = np.clip(np.array(pts), lo, hi)
    pred = model.predict(pts, np.full(len(pts), action))
    assert np.all(pred >= b_lo) and np.all(pred <= b_hi)


def test_predict_boxes_matches_predict_box_and_is_tight_on_points(trained):
    model = trained[0].model
    rng = np.random.default_rng(4)
    lo = rng.uniform(-2, 2, (30, 2))
    hi = lo + rng.uniform(0, 0.5, (30, 2))
    a = rng.integers(0, 6, 30)
    blo, bhi = model.predict_boxes(lo, hi, a)
    for i in range(30):
        one = model.predict_box(lo[i], hi[i], int(a[i]))
        # (BLAS may sum a batch in another order: equal up to rounding)
        np.testing.assert_allclose(one[0], blo[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one[1], bhi[i], rtol=1e-12, atol=1e-12)
    # a point box bounds its prediction to within the rounding padding, not loosely
    p = model.predict(lo, a)
    plo, phi = model.predict_boxes(lo, lo, a)
    assert np.all(phi - plo <= 1e-8 * (1 + np.abs(p)))


def test_bad_inputs_are_refused(trained):
    model = trained[0].model
    with pytest.raises(ModelError, match=r"\(B, 2\)"):
        model.predict(np.zeros(2), np.zeros(1, dtype=int))
    with pytest.raises(ModelError, match="0..5"):
        model.predict(np.zeros((1, 2)), np.array([6]))
    with pytest.raises(ModelError, match="finite"):
        model.predict(np.full((1, 2), np.nan), np.array([0]))
    with pytest.raises(ModelError, match="v_lo <= v_hi"):
        model.predict_box([1.0, 0.0], [0.0, 0.0], 0)
    with pytest.raises(ModelError, match="split"):
        ModelConfig(split=(0.5, 0.5, 0.5))
