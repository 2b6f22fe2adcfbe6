"""Split conformal calibration of a world model's one-step predictions.

Given ``n`` calibration transitions the model was not trained on, with residuals
``r_i = y_i - predict(v_i, a_i)`` (4 dimensions), the nonconformity score of a
transition is the *joint* scaled residual::

    s_i = max_d |r_id| / scale_d

where ``scale_d`` is the standard deviation of dimension ``d``'s residuals on the
*training* split (floored at ``1e-12``), so that one score covers all four dimensions
at once. With ``k = ceil((n + 1)(1 - delta))``, the radius is ``q * scale`` (times
``1 + 1e-12`` against rounding) where ``q`` is the ``k``-th smallest score. If
``k > n`` there are too few points for that ``delta`` and :func:`calibrate` refuses.

Guarantee (split conformal prediction, Vovk et al.; Lei et al. 2018): if the ``n``
calibration transitions and a new one are exchangeable, and the model does not depend
on the calibration transitions, then::

    P( |y_d - predict_d| <= radius_d for every d ) >= 1 - delta

for the new transition. (Its score is at most the ``k``-th smallest of the ``n + 1``
scores with probability at least ``k / (n + 1) >= 1 - delta``.) Over an episode of
``T`` steps with ``N`` agents, the union bound gives::

    P( every one of the N * T transitions covered ) >= 1 - N * T * delta

(each of the ``N T`` events "not covered" has probability at most ``delta``; no
independence is needed). What breaks exchangeability, and so the guarantee, is stated
in ``docs/models.md``: a shielded policy visits other states than random actions do,
and contact forces make the residuals of crowded transitions heavier than the rest.

Training-conditional calibration (``confidence = 1 - γ``, optional; Vovk 2012). The
guarantee above is *marginal*: it averages over the draw of the calibration set, and a
single model's realised coverage ``C`` scatters around ``k / (n + 1)`` (``C`` follows
``Beta(k, n + 1 - k)`` for continuous scores). With ``confidence`` the rank is instead
the smallest ``k`` with ``P(Binomial(n, 1 - delta) <= k - 1) >= 1 - γ``, which is
``P(C >= 1 - delta)``: with probability at least ``1 - γ`` over the calibration draw,
*this* model covers a new transition with probability at least ``1 - delta``. This
assumes, like the marginal form, exchangeable transitions; the transitions of one
episode are correlated, which makes the effective ``n`` smaller and ``C`` scatter more
(measured in ``docs/models.md``).

``min_gap`` (optional) restricts the population: the calibration uses only transitions
whose agent is at least ``min_gap`` beyond the collision distance from every other
agent at the start of the step, and the guarantee holds for such transitions (those
of safe states, for a shield whose safe states keep that clearance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mbds_formal.errors import ModelError

__all__ = [
    "Calibration",
    "calibrate",
    "conformal_rank",
    "scores",
    "check_delta",
    "check_confidence",
    "SCALE_FLOOR",
]

SCALE_FLOOR = 1e-12
"""Smallest per-dimension scale (a residual with zero spread on the training split)."""


def _open_unit(value: Any, name: str, hint: str) -> float:
    """``value`` as a float strictly between 0 and 1, else a :class:`ModelError` naming
    ``name`` with ``hint``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be a number in (0, 1), not {value!r}") from None
    if not 0.0 < v < 1.0:
        raise ModelError(f"{name} must be in (0, 1), not {value}: {hint}")
    return v


def check_delta(delta: float) -> float:
    """``delta`` as a float in ``(0, 1)``.

    Raises:
        ModelError: not a number strictly between 0 and 1.
    """
    return _open_unit(delta, "delta", "the coverage level is 1 - delta (e.g. --delta 0.01 for 99%)")


def check_confidence(confidence: float | None) -> float | None:
    """``confidence`` as a float in ``(0, 1)``, or ``None`` (marginal calibration).

    Raises:
        ModelError: not ``None`` and not a number strictly between 0 and 1.
    """
    if confidence is None:
        return None
    return _open_unit(
        confidence,
        "confidence",
        "it is the probability, over the calibration draw, that the model's coverage is at "
        "least 1 - delta (e.g. --confidence 0.95)",
    )


def conformal_rank(n: int, delta: float, confidence: float | None = None) -> int:
    """The rank of the score that calibrates ``n`` points: ``ceil((n + 1)(1 - delta))``
    (marginal), or with ``confidence`` the smallest ``k`` with
    ``P(Binomial(n, 1 - delta) <= k - 1) >= confidence`` (module docstring; ``n + 1``
    where no ``k <= n`` reaches it).

    The marginal rank is computed in exact rational arithmetic on ``delta``'s float value,
    so that e.g. ``n = 99, delta = 0.01`` gives 99, not 100 from rounding.
    """
    from fractions import Fraction

    d = check_delta(delta)
    c = check_confidence(confidence)
    if c is None:
        return math.ceil((n + 1) * (1 - Fraction(d)))
    from scipy.stats import binom

    # binom.cdf(k - 1, n, 1 - d) grows with k; search the first k that reaches c
    lo, hi = 1, n + 1
    while lo < hi:
        mid = (lo + hi) // 2
        if binom.cdf(mid - 1, n, 1.0 - d) >= c:
            hi = mid
        else:
            lo = mid + 1
    return lo


def scores(residuals: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``(n,)``: ``max_d |r_d| / scale_d`` for residuals ``(n, D)``."""
    return np.max(np.abs(residuals) / scale, axis=1)


@dataclass(frozen=True)
class Calibration:
    """A calibrated per-dimension residual bound (module docstring).

    Attributes:
        delta: the miscoverage level; the stated coverage is ``1 - delta``.
        radius: ``(4,)``: the bound per output dimension (``q * scale``).
        n_calibration: the number of calibration transitions.
        scale: ``(4,)``: the training split's residual standard deviation per dimension.
        score_quantile: ``q``, the ``ceil((n + 1)(1 - delta))``-th smallest score.
        min_gap: the population it holds for (``None``: all transitions; module docstring).
        confidence: with a value, the calibration is training-conditional at that
            confidence (module docstring); ``None``: marginal.
    """

    delta: float
    radius: np.ndarray
    n_calibration: int
    scale: np.ndarray
    score_quantile: float
    min_gap: float | None = None
    confidence: float | None = None

    def __post_init__(self) -> None:
        check_delta(self.delta)
        check_confidence(self.confidence)
        r = np.asarray(self.radius, dtype=np.float64)
        s = np.asarray(self.scale, dtype=np.float64)
        if r.ndim != 1 or s.shape != r.shape:
            raise ModelError(f"radius {r.shape} and scale {s.shape} must be equal 1-d shapes")
        if not (np.all(np.isfinite(r)) and np.all(r >= 0)):
            raise ModelError("the calibrated radius must be finite and >= 0")
        if not (np.all(np.isfinite(s)) and np.all(s > 0)):
            raise ModelError("the calibration scale must be finite and > 0")
        if isinstance(self.n_calibration, bool) or int(self.n_calibration) < 1:
            raise ModelError(f"n_calibration must be >= 1, not {self.n_calibration}")
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "scale", s)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        return (
            self.delta == other.delta
            and np.array_equal(self.radius, other.radius)
            and self.n_calibration == other.n_calibration
            and np.array_equal(self.scale, other.scale)
            and self.score_quantile == other.score_quantile
            and self.min_gap == other.min_gap
            and self.confidence == other.confidence
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def level(self) -> float:
        """The stated coverage ``1 - delta``."""
        return 1.0 - self.delta

    def covered(self, pred: np.ndarray, true: np.ndarray) -> np.ndarray:
        """``(B,)`` booleans: every dimension within the radius, ``|true - pred| <= radius``."""
        p = np.asarray(pred, dtype=np.float64)
        t = np.asarray(true, dtype=np.float64)
        if p.shape != t.shape or p.ndim != 2 or p.shape[1] != self.radius.shape[0]:
            raise ModelError(
                f"pred {p.shape} and true {t.shape} must both be (B, {self.radius.shape[0]})"
            )
        return np.all(np.abs(t - p) <= self.radius, axis=1)

    def to_json(self) -> dict[str, Any]:
        return {
            "delta": self.delta,
            "radius": self.radius.tolist(),
            "n_calibration": int(self.n_calibration),
            "scale": self.scale.tolist(),
            "score_quantile": self.score_quantile,
            "min_gap": self.min_gap,
            "confidence": self.confidence,
        }

    @classmethod
    def from_json(cls, data: Any, file: str) -> Calibration:
        """The calibration from :meth:`to_json`'s object.

        Raises:
            ModelError: (naming ``file``) missing or bad fields.
        """
        names = {"delta", "radius", "n_calibration", "scale", "score_quantile", "min_gap"}
        # "confidence" came later: a file without it was calibrated marginally
        if not isinstance(data, dict) or set(data) - {"confidence"} != names:
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ModelError(
                f"'calibration' must have the fields {sorted(names)}, not {got}", file=file
            )
        try:
            gap = data["min_gap"]
            conf = data.get("confidence")
            return cls(
                delta=float(data["delta"]),
                radius=np.array(data["radius"], dtype=np.float64),
                n_calibration=int(data["n_calibration"]),
                scale=np.array(data["scale"], dtype=np.float64),
                score_quantile=float(data["score_quantile"]),
                min_gap=None if gap is None else float(gap),
                confidence=None if conf is None else float(conf),
            )
        except ModelError as e:
            raise ModelError(f"bad 'calibration': {e.message}", file=file) from None
        except (TypeError, ValueError) as e:
            raise ModelError(f"bad 'calibration': {e}", file=file) from None


def calibrate(
    residuals: np.ndarray,
    scale: np.ndarray,
    delta: float,
    *,
    min_gap: float | None = None,
    confidence: float | None = None,
) -> Calibration:
    """Split conformal calibration from the calibration split's ``residuals`` ``(n, D)``
    and the training split's residual ``scale`` ``(D,)`` (module docstring), marginal or,
    with ``confidence``, training-conditional.

    Raises:
        ModelError: ``delta`` or ``confidence`` outside ``(0, 1)``; fewer points than they
            need (:func:`conformal_rank` ``> n``; marginally ``n < (1 - delta) / delta``);
            shapes that do not fit; residuals that are not finite.
    """
    d = check_delta(delta)
    conf = check_confidence(confidence)
    r = np.asarray(residuals, dtype=np.float64)
    if r.ndim != 2 or r.shape[0] < 1:
        raise ModelError(f"residuals must be an (n, D) array with n >= 1, not shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ModelError("the calibration residuals are not finite")
    s = np.maximum(np.asarray(scale, dtype=np.float64), SCALE_FLOOR)
    if s.shape != (r.shape[1],) or not np.all(np.isfinite(s)):
        raise ModelError(f"scale must be a finite ({r.shape[1]},) array, not {np.shape(scale)}")
    n = r.shape[0]
    k = conformal_rank(n, d, conf)
    if k > n:
        if conf is None:
            need = math.ceil((1 - d) / d)
            raise ModelError(
                f"{n} calibration transitions are too few for delta = {d:g}: split conformal "
                f"needs ceil((n + 1)(1 - delta)) <= n, i.e. n >= {need}; collect more "
                "transitions or use a larger delta"
            )
        raise ModelError(
            f"{n} calibration transitions are too few for delta = {d:g} at confidence "
            f"{conf:g}: even the largest score is not enough; collect more transitions, "
            "use a larger delta or a lower confidence"
        )
    sc = scores(r, s)
    q = float(np.partition(sc, k - 1)[k - 1])
    # (1 + 1e-12): |r_d| / s_d <= q must imply |r_d| <= radius_d in floating point too
    return Calibration(
        delta=d,
        radius=q * s * (1.0 + 1e-12),
        n_calibration=n,
        scale=s,
        score_quantile=q,
        min_gap=min_gap,
        confidence=conf,
    )
