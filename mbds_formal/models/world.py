"""World models of one particle: the encoder/dynamics/decoder interface and the MLP.

What is predicted, and why. mpe2 integrates, per agent and step
(:mod:`mbds_formal.envs.particles`)::

    x_{t+1} = x_t + v_t dt
    v_{t+1} = (1 - damping) v_t + (u(a_t) + f_contact) dt / m     (+ brake law, + speed clamp)

so the next *position* depends on the old velocity only: a model on ``[x, v, a]`` that
predicts ``x_{t+1}`` learns nothing about the action (the paper's model), and a shield
cannot steer with it. The dynamics are also translation invariant. Our model therefore
maps ``[vx, vy, onehot(a)]`` (5 actions, or 6 with the brake) to
``[dx, dy, vx_next, vy_next]`` with ``dx = x_{t+1} - x_t`` and ``vx_next = v_{t+1}``:
the displacement the shield's next cell needs and the velocity the step after needs.
Contact forces from other agents are not inputs: they are part of the residual, which
the calibration (:mod:`mbds_formal.models.conformal`) bounds.

The interface follows the RSSM framing of the paper (encoder, dynamics, decoder), so a
recurrent model can be added later:

- :class:`Encoder`: observation -> latent; here :class:`Normaliser` (the velocity,
  standardised by the training split's mean and standard deviation: an identity latent);
- :class:`Dynamics`: (latent, action) -> next latent; here :class:`MLPDynamics`, an MLP
  on ``[latent, onehot(a)]`` with ReLU hidden layers (32, 64, 32 as in the paper,
  configurable);
- :class:`Decoder`: latent -> prediction; here :class:`Denormaliser` (the outputs'
  training mean and standard deviation).

Each part also maps *boxes* (elementwise lower and upper bounds) soundly, so that
:meth:`WorldModel.predict_box` bounds every prediction over a box of velocities:
standardisation and de-standardisation are monotone in floating point too (IEEE
rounding is monotone), ReLU is exact, and every affine layer is bounded with
``lo @ W+ + hi @ W- + b`` and padded outward by twice the worst-case rounding error of a
dot product of that length (``gamma_n * (|W| max(|lo|, |hi|) + |b|)``), which covers both
the bound's own rounding and the rounding of :meth:`WorldModel.predict`. The result is
finally padded by a relative ``1e-9`` and an absolute ``1e-12``.

Everything here is numpy float64 (no torch): the weights are trained in torch
(:mod:`mbds_formal.models.train`) and held as float64 arrays, and the model is *defined*
as the float64 evaluation of :meth:`WorldModel.predict`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from mbds_formal.errors import ModelError

__all__ = [
    "ModelConfig",
    "Encoder",
    "Dynamics",
    "Decoder",
    "Normaliser",
    "MLPDynamics",
    "Denormaliser",
    "WorldModel",
    "OUTPUTS",
    "REL_PAD",
    "ABS_PAD",
]

OUTPUTS = ("dx", "dy", "vx_next", "vy_next")
"""The predicted dimensions, in order."""

REL_PAD = 1e-9
ABS_PAD = 1e-12
"""Final outward padding of every box bound: relative and absolute."""

_U = 2.0**-53  # unit roundoff of float64


@dataclass(frozen=True)
class ModelConfig:
    """How a world model is built and trained.

    Attributes:
        hidden: the hidden layer widths of the MLP (the paper: 32, 64, 32), ReLU between.
        learning_rate: Adam's step size.
        batch_size: minibatch size.
        max_epochs: epochs at most (one epoch: one pass over the training split).
        patience: stop after this many epochs without a better validation loss (the best
            weights are restored).
        weight_decay: Adam's L2 penalty.
        split: the fractions of *episodes* for training, validation and calibration
            (they sum to 1).
        seed: seeds the split, the initial weights and the minibatch order.
        threads: ``torch.set_num_threads`` during training (``None``: torch's default).
    """

    hidden: tuple[int, ...] = (32, 64, 32)
    learning_rate: float = 1e-3
    batch_size: int = 256
    max_epochs: int = 40
    patience: int = 5
    weight_decay: float = 0.0
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    seed: int = 0
    threads: int | None = None

    def __post_init__(self) -> None:
        if not self.hidden or any(
            isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden
        ):
            raise ModelError(f"hidden layer widths must be integers >= 1, not {self.hidden!r}")
        if not self.learning_rate > 0:
            raise ModelError(f"the learning rate must be > 0, not {self.learning_rate}")
        for name in ("batch_size", "max_epochs", "patience"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ModelError(f"{name} must be an integer >= 1, not {v!r}")
        if not self.weight_decay >= 0:
            raise ModelError(f"weight_decay must be >= 0, not {self.weight_decay}")
        if (
            len(self.split) != 3
            or any(not f > 0 for f in self.split)
            or abs(sum(self.split) - 1.0) > 1e-9
        ):
            raise ModelError(f"split must be three fractions > 0 summing to 1, not {self.split}")
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            raise ModelError(f"threads must be an integer >= 1 or None, not {self.threads!r}")

    def to_json(self) -> dict[str, Any]:
        return {
            "hidden": list(self.hidden),
            "learning_rate": self.learning_rate,
            "batch_size": self.batch_size,
            "max_epochs": self.max_epochs,
            "patience": self.patience,
            "weight_decay": self.weight_decay,
            "split": list(self.split),
            "seed": self.seed,
            "threads": self.threads,
        }

    @classmethod
    def from_json(cls, data: Any, file: str) -> ModelConfig:
        """The config from :meth:`to_json`'s object.

        Raises:
            ModelError: (naming ``file``) missing or bad fields.
        """
        names = set(cls().to_json())
        if not isinstance(data, dict) or set(data) != names:
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ModelError(f"'config' must have the fields {sorted(names)}, not {got}", file=file)
        try:
            return cls(
                hidden=tuple(data["hidden"]),
                learning_rate=float(data["learning_rate"]),
                batch_size=data["batch_size"],
                max_epochs=data["max_epochs"],
                patience=data["patience"],
                weight_decay=float(data["weight_decay"]),
                split=tuple(float(f) for f in data["split"]),  # type: ignore[arg-type]
                seed=int(data["seed"]),
                threads=data["threads"],
            )
        except ModelError as e:
            raise ModelError(f"bad 'config': {e.message}", file=file) from None
        except (TypeError, ValueError) as e:
            raise ModelError(f"bad 'config': {e}", file=file) from None


# ---------------------------------------------------------------- the interface

Box = tuple[np.ndarray, np.ndarray]


class Encoder(Protocol):
    """Observation (here: velocity, ``(B, 2)``) -> latent ``(B, L)``; boxes -> boxes."""

    def encode(self, v: np.ndarray) -> np.ndarray: ...

    def encode_box(self, lo: np.ndarray, hi: np.ndarray) -> Box: ...


class Dynamics(Protocol):
    """(latent ``(B, L)``, actions ``(B,)``) -> next latent ``(B, K)``; boxes -> boxes."""

    def step(self, z: np.ndarray, a: np.ndarray) -> np.ndarray: ...

    def step_box(self, lo: np.ndarray, hi: np.ndarray, a: np.ndarray) -> Box: ...


class Decoder(Protocol):
    """Next latent ``(B, K)`` -> prediction ``(B, 4)``; boxes -> boxes."""

    def decode(self, z: np.ndarray) -> np.ndarray: ...

    def decode_box(self, lo: np.ndarray, hi: np.ndarray) -> Box: ...


# ---------------------------------------------------------------- the implementation


def _positive_scale(std: np.ndarray, what: str) -> np.ndarray:
    s = np.asarray(std, dtype=np.float64)
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ModelError(f"the {what} standard deviations must be finite and > 0, not {s}")
    return s


@dataclass(frozen=True)
class Normaliser:
    """The encoder: ``z = (v - mean) / std`` per axis (``std > 0``, so monotone)."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", _positive_scale(self.std, "input"))

    def encode(self, v: np.ndarray) -> np.ndarray:
        return (v - self.mean) / self.std

    def encode_box(self, lo: np.ndarray, hi: np.ndarray) -> Box:
        # IEEE rounding is monotone and std > 0: encode(lo) <= encode(v) <= encode(hi)
        return self.encode(lo), self.encode(hi)


@dataclass(frozen=True)
class Denormaliser:
    """The decoder: ``y = z * std + mean`` per output (``std > 0``, so monotone)."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", _positive_scale(self.std, "output"))

    def decode(self, z: np.ndarray) -> np.ndarray:
        return z * self.std + self.mean

    def decode_box(self, lo: np.ndarray, hi: np.ndarray) -> Box:
        return self.decode(lo), self.decode(hi)


@dataclass(frozen=True)
class MLPDynamics:
    """An MLP on ``[z, onehot(a)]``: affine layers ``(W, b)`` (``W``: ``(out, in)``, as
    torch's ``nn.Linear``) with ReLU between them (not after the last).

    Attributes:
        layers: the ``(W, b)`` pairs, float64.
        n_actions: the one-hot width.
    """

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]
    n_actions: int
    _abs: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        fixed = []
        width = None
        for i, (w, b) in enumerate(self.layers):
            w = np.asarray(w, dtype=np.float64)
            b = np.asarray(b, dtype=np.float64)
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ModelError(f"layer {i}: weights {w.shape} and bias {b.shape} do not fit")
            if width is not None and w.shape[1] != width:
                raise ModelError(
                    f"layer {i} takes {w.shape[1]} inputs, the layer before gives {width}"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ModelError(f"layer {i} has weights that are not finite")
            width = w.shape[0]
            fixed.append((w, b))
        if not fixed:
            raise ModelError("an MLP needs at least one layer")
        object.__setattr__(self, "layers", tuple(fixed))
        object.__setattr__(self, "_abs", tuple(np.abs(w) for w, _ in fixed))

    @property
    def in_features(self) -> int:
        return int(self.layers[0][0].shape[1])

    @property
    def out_features(self) -> int:
        return int(self.layers[-1][0].shape[0])

    def _input(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        onehot = np.zeros((len(a), self.n_actions))
        onehot[np.arange(len(a)), a] = 1.0
        return np.concatenate([z, onehot], axis=1)

    def step(self, z: np.ndarray, a: np.ndarray) -> np.ndarray:
        h = self._input(z, a)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i < last:
                h = np.maximum(h, 0.0)
        return h

    def step_box(self, lo: np.ndarray, hi: np.ndarray, a: np.ndarray) -> Box:
        lo, hi = self._input(lo, a), self._input(hi, a)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            wp, wn = np.maximum(w, 0.0), np.minimum(w, 0.0)
            nlo = lo @ wp.T + hi @ wn.T + b
            nhi = hi @ wp.T + lo @ wn.T + b
            # rounding: the bound is a sum of 2n + 1 terms, predict's a sum of n + 1; both
            # err by at most gamma_k * (|W| max|x| + |b|) (Higham, Thm 3.5), k <= 2n + 2
            n = w.shape[1]
            gamma = (2 * n + 2) * _U / (1 - (2 * n + 2) * _U)
            mag = np.maximum(np.abs(lo), np.abs(hi)) @ self._abs[i].T + np.abs(b)
            err = 2.0 * gamma * mag * (1.0 + 1e-6)
            lo, hi = nlo - err, nhi + err
            if i < last:
                lo, hi = np.maximum(lo, 0.0), np.maximum(hi, 0.0)
        return lo, hi


class WorldModel:
    """A per-agent world model: ``predict(v, a) -> [dx, dy, vx', vy']`` (module docstring).

    Attributes:
        config: the :class:`ModelConfig` it was trained with.
        n_actions: 5 (mpe2's actions) or 6 (with the brake).
        meta: what it is a model of: ``task``, ``agents``, ``brake``, ``physics`` (the
            :class:`~mbds_formal.envs.particles.ParticlePhysics` fields), ``data_sha256``,
            ``resolution`` and the training summary (:mod:`mbds_formal.models.files`).
        encoder, dynamics, decoder: the three parts.
    """

    def __init__(
        self,
        encoder: Normaliser,
        dynamics: MLPDynamics,
        decoder: Denormaliser,
        *,
        config: ModelConfig,
        n_actions: int,
        meta: dict[str, Any] | None = None,
    ) -> None:
        if n_actions not in (5, 6):
            raise ModelError(f"a particle model has 5 or 6 actions, not {n_actions}")
        if dynamics.n_actions != n_actions:
            raise ModelError(
                f"the MLP's one-hot has {dynamics.n_actions} actions, the model {n_actions}"
            )
        if dynamics.in_features != 2 + n_actions or dynamics.out_features != len(OUTPUTS):
            raise ModelError(
                f"the MLP maps {dynamics.in_features} -> {dynamics.out_features} features; "
                f"a model needs {2 + n_actions} -> {len(OUTPUTS)}"
            )
        if np.shape(encoder.mean) != (2,) or np.shape(decoder.mean) != (len(OUTPUTS),):
            raise ModelError("the normalisation statistics have the wrong shapes")
        self.encoder = encoder
        self.dynamics = dynamics
        self.decoder = decoder
        self.config = config
        self.n_actions = int(n_actions)
        self.meta: dict[str, Any] = dict(meta or {})

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w, _ in self.dynamics.layers[:-1])

    # ------------------------------------------------------------ checks
    def _velocities(self, v: Any, what: str) -> np.ndarray:
        x = np.asarray(v, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 2:
            raise ModelError(f"{what} must be a (B, 2) array of velocities, not shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ModelError(f"{what} must be finite")
        return x

    def _actions(self, a: Any, b: int) -> np.ndarray:
        x = np.asarray(a)
        if x.shape != (b,) or (x.size and x.dtype.kind not in "iu"):
            raise ModelError(f"actions must be a ({b},) integer array, not {x.dtype} {x.shape}")
        x = x.astype(np.int64)
        if x.size and (x.min() < 0 or x.max() >= self.n_actions):
            raise ModelError(
                f"actions must be in 0..{self.n_actions - 1}, not {x.min()}..{x.max()}"
            )
        return x

    # ------------------------------------------------------------ predictions
    def predict(self, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``(B, 4)``: ``[dx, dy, vx_next, vy_next]`` for velocities ``v`` ``(B, 2)`` and
        actions ``a`` ``(B,)``.

        Raises:
            ModelError: wrong shapes, values that are not finite, actions out of range.
        """
        x = self._velocities(v, "v")
        act = self._actions(a, len(x))
        return self.decoder.decode(self.dynamics.step(self.encoder.encode(x), act))

    def predict_boxes(
        self, v_lo: np.ndarray, v_hi: np.ndarray, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sound bounds ``(lo, hi)``, each ``(B, 4)``: for every ``b`` and every ``v`` in the
        closed box ``[v_lo[b], v_hi[b]]``, ``predict(v, a[b])`` lies in ``[lo[b], hi[b]]``
        (module docstring: interval bound propagation with rounding padded).

        Raises:
            ModelError: wrong shapes, ``v_lo > v_hi``, values that are not finite, actions
                out of range.
        """
        lo = self._velocities(v_lo, "v_lo")
        hi = self._velocities(v_hi, "v_hi")
        if lo.shape != hi.shape:
            raise ModelError(f"v_lo {lo.shape} and v_hi {hi.shape} differ in shape")
        if np.any(lo > hi):
            raise ModelError("every box needs v_lo <= v_hi")
        act = self._actions(a, len(lo))
        zl, zh = self.encoder.encode_box(lo, hi)
        nl, nh = self.dynamics.step_box(zl, zh, act)
        yl, yh = self.decoder.decode_box(nl, nh)
        return (
            yl - REL_PAD * np.abs(yl) - ABS_PAD,
            yh + REL_PAD * np.abs(yh) + ABS_PAD,
        )

    def predict_box(
        self, v_lo: Sequence[float] | np.ndarray, v_hi: Sequence[float] | np.ndarray, a: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_boxes` for one box: ``(lo (4,), hi (4,))``."""
        lo, hi = self.predict_boxes(
            np.asarray(v_lo, dtype=np.float64).reshape(1, -1),
            np.asarray(v_hi, dtype=np.float64).reshape(1, -1),
            np.array([a]),
        )
        return lo[0], hi[0]
