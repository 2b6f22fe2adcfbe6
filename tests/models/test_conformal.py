"""Split conformal calibration: the quantile, the refusals, and coverage on fresh rollouts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbds_formal.errors import ModelError
from mbds_formal.models.collect import collect
from mbds_formal.models.conformal import Calibration, calibrate, conformal_rank


def test_the_quantile_is_the_kth_smallest_joint_score():
    rng = np.random.default_rng(0)
    for n, delta in ((19, 0.1), (9, 0.1), (40, 0.05), (99, 0.01), (7, 0.3)):
        r = rng.normal(0, 1, (n, 4)) * [1, 2, 3, 4]
        scale = np.array([1.0, 2.0, 0.5, 4.0])
        cal = calibrate(r, scale, delta)
        # direct: per transition the largest scaled |residual|, sorted, the
        # ceil((n + 1)(1 - delta))-th one (1-based)
        direct = sorted(max(abs(r[i, d]) / scale[d] for d in range(4)) for i in range(n))
        k = math.ceil(round((n + 1) * (1 - delta), 9))
        assert conformal_rank(n, delta) == k
        assert cal.score_quantile == direct[k - 1]
        np.testing.assert_allclose(cal.radius, direct[k - 1] * scale, rtol=1e-11)
        assert cal.n_calibration == n and cal.delta == delta
        # exactly k of the n calibration transitions are covered (no ties)
        assert int(cal.covered(np.zeros_like(r), r).sum()) == k


def test_rank_is_exact_where_floats_would_round_up():
    # (99 + 1) * (1 - 0.01) is 99.00000000000001 in floats: the rank is 99, not 100
    assert conformal_rank(99, 0.01) == 99
    assert conformal_rank(19, 0.05) == 19


def test_too_few_points_are_refused():
    with pytest.raises(ModelError, match=r"too few for delta = 0.01.*n >= 99"):
        calibrate(np.ones((98, 4)), np.ones(4), 0.01)
    calibrate(np.ones((99, 4)), np.ones(4), 0.01)  # 99 is enough


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    n=st.integers(1, 3000),
    delta=st.sampled_from([0.01, 0.05, 0.1, 0.2]),
    conf=st.sampled_from([0.5, 0.9, 0.95, 0.99]),
)
def test_training_conditional_rank_is_the_smallest_that_reaches_the_confidence(n, delta, conf):
    """Against the definition by exact summation: ``P(C >= 1 - delta)`` for the ``k``-th
    order statistic of ``n`` uniforms is ``P(Binomial(n, 1 - delta) <= k - 1)``, summed
    here term by term in rationals; the rank is the first ``k`` where it reaches
    ``conf`` (``n + 1`` if none)."""
    from fractions import Fraction

    k = conformal_rank(n, delta, conf)
    p = 1 - Fraction(delta)
    if n > 400:  # exact sums get slow; check the two neighbours with scipy's survival form
        from scipy.stats import binom

        assert k == n + 1 or binom.cdf(k - 1, n, float(p)) >= conf
        assert k == 1 or binom.cdf(k - 2, n, float(p)) < conf
        return
    cdf, ks = Fraction(0), []
    for j in range(n + 1):
        cdf += math.comb(n, j) * p**j * (1 - p) ** (n - j)
        ks.append(cdf)  # ks[j] = P(B <= j)
    want = next((j + 1 for j in range(n + 1) if ks[j] >= Fraction(conf)), n + 1)
    # the binary search runs on floats: allow it to stop one early or late only where the
    # exact value is within float rounding of the confidence
    if k != want:
        j = min(k, want) - 1
        assert abs(float(ks[j]) - conf) < 1e-9


def test_training_conditional_calibration_covers_more_and_is_recorded():
    rng = np.random.default_rng(3)
    r = rng.normal(0, 1, (30_000, 4))
    marginal = calibrate(r, np.ones(4), 0.01)
    pac = calibrate(r, np.ones(4), 0.01, confidence=0.95)
    assert pac.confidence == 0.95 and marginal.confidence is None
    assert pac.score_quantile > marginal.score_quantile
    assert conformal_rank(30_000, 0.01, 0.95) == int(pac.covered(np.zeros_like(r), r).sum())
    back = Calibration.from_json(pac.to_json(), "m.pt.json")
    assert back == pac
    old = marginal.to_json()
    del old["confidence"]  # a file from before the field: marginal
    assert Calibration.from_json(old, "m.pt.json") == marginal
    with pytest.raises(ModelError, match="too few for delta = 0.01 at confidence 0.99"):
        calibrate(np.ones((99, 4)), np.ones(4), 0.01, confidence=0.99)
    for bad in (0.0, 1.0, 2.0, "x"):
        with pytest.raises(ModelError, match="confidence must be"):
            calibrate(r, np.ones(4), 0.01, confidence=bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("delta", [0.0, 1.0, -0.1, 1.5, float("nan"), "x"])
def test_delta_outside_the_open_unit_interval_is_refused(delta):
    with pytest.raises(ModelError, match=r"delta must be"):
        calibrate(np.ones((500, 4)), np.ones(4), delta)  # type: ignore[arg-type]


def test_covered_is_every_dimension_within_the_radius():
    cal = Calibration(0.1, np.array([1.0, 1.0, 2.0, 2.0]), 10, np.ones(4), 1.0)
    pred = np.zeros((3, 4))
    true = np.array([[1.0, -1.0, 2.0, -2.0], [0, 0, 2.1, 0], [1.01, 0, 0, 0]])
    assert cal.covered(pred, true).tolist() == [True, False, False]


def test_coverage_on_fresh_rollouts():
    """A model trained and calibrated at delta = 0.05 (simple adversary, brake, N = 4, 20k
    transitions from seed 21, so about 3000 calibration transitions) covers fresh
    rollouts (seed 22, n = 10000 transitions) at a rate within eps = 0.031 of 0.95.

    eps has two parts. (1) Given the calibration set, the coverage of a new transition is
    a random variable; for exchangeable continuous scores it is Beta(k, n_cal + 1 - k)
    distributed with k = ceil((n_cal + 1)(1 - delta)): mean 1 - delta, standard deviation
    sqrt(0.95 * 0.05 / 3002) = 0.0040, below 0.95 - 0.0123 with probability under 1e-3
    (3.09 standard deviations). (2) The empirical rate of n = 10000 test transitions is
    within sqrt(ln(1000) / (2 n)) = 0.0186 of that coverage with probability at least
    1 - 1e-3 (Hoeffding). So with probability >= 0.998 for independent transitions,
    coverage >= 1 - delta - 0.031; transitions of one episode are dependent, which the
    fixed seeds make deterministic here. The upper side (coverage <= 1 - delta +
    1/(n_cal + 1) + eps) makes a radius that is merely large fail too."""
    from mbds_formal.models.train import train
    from mbds_formal.models.world import ModelConfig

    pytest.importorskip("torch")
    data = collect("adversary", 4, 20_000, brake=True, seed=21)
    lm, _ = train(data, ModelConfig(max_epochs=12, seed=0), delta=0.05)
    cal = lm.calibration
    assert 2800 <= cal.n_calibration <= 3200
    fresh = collect("adversary", 4, 10_000, brake=True, seed=22)
    rate = float(cal.covered(lm.model.predict(fresh.v, fresh.a), fresh.targets).mean())
    eps = 0.0123 + 0.0186
    assert 0.95 - eps <= rate <= 0.95 + 1 / (cal.n_calibration + 1) + eps, rate
