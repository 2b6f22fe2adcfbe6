"""Training a world model on collected transitions, then calibrating it.

:func:`train`:

1. (optional ``min_gap``) keeps only transitions whose agent starts at least
   ``min_gap`` beyond the collision distance from every other agent (contact-free);
2. splits the *episodes* (seeded) into training, validation and calibration sets
   (``ModelConfig.split``, 70/15/15 by default), so no episode is in two of them and the
   calibration transitions are independent of the trained weights;
3. standardises inputs and outputs with the training split's mean and standard
   deviation (the encoder and decoder of :mod:`mbds_formal.models.world`);
4. trains the MLP with Adam on the mean squared error of the standardised outputs, in
   shuffled minibatches, for at most ``max_epochs`` epochs, stopping after ``patience``
   epochs without a better validation loss and restoring the best weights;
5. calibrates on the calibration split (:func:`mbds_formal.models.conformal.calibrate`,
   the scale being the training split's residual standard deviation per dimension).

Everything is seeded by ``ModelConfig.seed``: the split (numpy), the initial weights
(``torch.manual_seed`` inside ``torch.random.fork_rng``, so the caller's torch state is
untouched) and the minibatch order (a ``torch.Generator``); the same data, config and
number of threads give the same model. Training runs in float32; the trained weights
are then held as float64 and the model *is* their float64 evaluation.

This module imports torch inside :func:`train` only (the ``learn`` extra).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mbds_formal.envs.particle_abstraction import REST_CELLS_WITHOUT_BRAKE, rest_cells_for
from mbds_formal.errors import ModelError, ShieldError
from mbds_formal.models.collect import Dataset, ProgressBar
from mbds_formal.models.conformal import calibrate, check_confidence, check_delta
from mbds_formal.models.files import LearnedModel, import_torch
from mbds_formal.models.world import (
    OUTPUTS,
    Denormaliser,
    MLPDynamics,
    ModelConfig,
    Normaliser,
    WorldModel,
)

__all__ = ["train", "split_episodes", "TrainingLog", "DEFAULT_RESOLUTION"]

DEFAULT_RESOLUTION = {
    "position_resolution": 0.05,
    "velocity_resolution": 0.25,
    "velocity_rest_cells": REST_CELLS_WITHOUT_BRAKE,
}
"""The abstraction resolution recorded when none is asked for (ParticleAbstraction's
without the brake: the learned abstraction models mpe2 without it)."""


@dataclass
class TrainingLog:
    """What training did.

    Attributes:
        epochs: ``(epoch, train_loss, validation_loss)`` per epoch (standardised MSE).
        best_epoch: the epoch whose weights were kept (1-based).
        sizes: transitions in the ``train``, ``validation`` and ``calibration`` splits.
        validation_rmse: ``(4,)`` root mean squared error per output, world units, of the
            kept weights on the validation split.
        seconds: wall-clock time of the training and the calibration.
    """

    epochs: list[tuple[int, float, float]] = field(default_factory=list)
    best_epoch: int = 0
    sizes: dict[str, int] = field(default_factory=dict)
    validation_rmse: np.ndarray = field(default_factory=lambda: np.zeros(len(OUTPUTS)))
    seconds: float = 0.0

    @property
    def train_loss(self) -> float:
        return self.epochs[self.best_epoch - 1][1]

    @property
    def validation_loss(self) -> float:
        return self.epochs[self.best_epoch - 1][2]


def split_episodes(
    episodes: np.ndarray, fractions: tuple[float, float, float], seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the training, validation and calibration samples: the distinct episode
    numbers shuffled (``numpy.random.default_rng(seed)``) and cut by ``fractions``.

    Raises:
        ModelError: fewer than 3 episodes (each split needs one).
    """
    ids = np.unique(episodes)
    if len(ids) < 3:
        raise ModelError(
            f"the data hold {len(ids)} episode(s): training, validation and calibration need "
            "at least one each (collect more transitions)"
        )
    perm = np.random.default_rng(seed).permutation(ids)
    n = len(ids)
    n_train = min(max(1, round(fractions[0] * n)), n - 2)
    n_val = min(max(1, round(fractions[1] * n)), n - n_train - 1)
    groups = (perm[:n_train], perm[n_train : n_train + n_val], perm[n_train + n_val :])
    return tuple(np.flatnonzero(np.isin(episodes, g)) for g in groups)  # type: ignore[return-value]


def train(
    data: Dataset,
    config: ModelConfig | None = None,
    *,
    delta: float = 0.01,
    confidence: float | None = None,
    min_gap: float | None = None,
    resolution: dict[str, float] | None = None,
    progress: bool = False,
) -> tuple[LearnedModel, TrainingLog]:
    """Train and calibrate a world model on ``data`` (module docstring).

    Args:
        data: the transitions (:func:`mbds_formal.models.collect.collect`).
        config: the architecture and training settings (default :class:`ModelConfig`).
        delta: the calibration's miscoverage level, in ``(0, 1)``.
        confidence: calibrate training-conditionally at this confidence
            (:mod:`mbds_formal.models.conformal`); ``None``: marginally.
        min_gap: keep only contact-free transitions (module docstring); ``None``: all.
        resolution: the abstraction resolution to record (``position_resolution``,
            ``velocity_resolution`` and optionally ``velocity_rest_cells``; default 0.05,
            0.25 and 6, :class:`~mbds_formal.envs.particle_abstraction.ParticleAbstraction`'s
            without the brake).
        progress: draw a progress bar (one step per epoch) on stderr.

    Raises:
        ModelError: torch missing; ``delta`` outside ``(0, 1)``; a bad resolution; too few
            episodes, or too few calibration transitions for ``delta``.
    """
    cfg = config or ModelConfig()
    d = check_delta(delta)
    conf = check_confidence(confidence)
    res = dict(DEFAULT_RESOLUTION if resolution is None else resolution)
    res.setdefault("velocity_rest_cells", REST_CELLS_WITHOUT_BRAKE)
    if set(res) != set(DEFAULT_RESOLUTION) or not all(
        isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) and x > 0
        for x in res.values()
    ):
        raise ModelError(
            "the resolution must give position_resolution and velocity_resolution > 0 "
            f"(and velocity_rest_cells, an integer in 1..30), not {res}"
        )
    try:
        rest_cells_for(False, res["velocity_rest_cells"])  # type: ignore[arg-type]
    except ShieldError as e:
        raise ModelError(str(e)) from None
    if min_gap is not None and not np.isfinite(min_gap):
        raise ModelError(f"min_gap must be a finite number, not {min_gap}")
    torch = import_torch()
    t0 = time.perf_counter()
    if min_gap is not None:
        keep = np.flatnonzero(data.gap >= min_gap)
        if len(keep) == 0:
            raise ModelError(f"no transition has gap >= {min_gap}: lower --min-gap")
        data = data.subset(keep)
    i_train, i_val, i_cal = split_episodes(data.episode, cfg.split, cfg.seed)
    n_act = data.n_actions
    y_all = data.targets
    v_tr, a_tr, y_tr = data.v[i_train], data.a[i_train], y_all[i_train]
    enc = Normaliser(v_tr.mean(axis=0), np.maximum(v_tr.std(axis=0), 1e-6))
    dec = Denormaliser(y_tr.mean(axis=0), np.maximum(y_tr.std(axis=0), 1e-6))

    def inputs(idx: np.ndarray) -> Any:
        z = enc.encode(data.v[idx])
        onehot = np.zeros((len(idx), n_act))
        onehot[np.arange(len(idx)), data.a[idx]] = 1.0
        return torch.from_numpy(np.concatenate([z, onehot], axis=1).astype(np.float32))

    def outputs(idx: np.ndarray) -> Any:
        return torch.from_numpy(((y_all[idx] - dec.mean) / dec.std).astype(np.float32))

    x_train, y_train = inputs(i_train), outputs(i_train)
    x_val, y_val = inputs(i_val), outputs(i_val)
    widths = [2 + n_act, *cfg.hidden, len(OUTPUTS)]
    log = TrainingLog(
        sizes={"train": len(i_train), "validation": len(i_val), "calibration": len(i_cal)}
    )
    threads = torch.get_num_threads()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    bar = ProgressBar(cfg.max_epochs, "train epochs", progress)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            layers: list[Any] = []
            for i in range(len(widths) - 1):
                layers.append(torch.nn.Linear(widths[i], widths[i + 1]))
                if i < len(widths) - 2:
                    layers.append(torch.nn.ReLU())
            net = torch.nn.Sequential(*layers)
        opt = torch.optim.Adam(
            net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay
        )
        gen = torch.Generator().manual_seed(cfg.seed)
        loss_fn = torch.nn.MSELoss()
        best: tuple[float, int, dict[str, Any] | None] = (float("inf"), 0, None)
        n = len(x_train)
        for epoch in range(1, cfg.max_epochs + 1):
            net.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for s in range(0, n, cfg.batch_size):
                idx = perm[s : s + cfg.batch_size]
                opt.zero_grad()
                loss = loss_fn(net(x_train[idx]), y_train[idx])
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            net.eval()
            with torch.no_grad():
                val = float(loss_fn(net(x_val), y_val))
            log.epochs.append((epoch, total / n, val))
            if val < best[0]:
                state = {k: t.detach().clone() for k, t in net.state_dict().items()}
                best = (val, epoch, state)
            bar.update(1, f"val {val:.3g}")
            if epoch - best[1] >= cfg.patience:
                break
    finally:
        bar.close()
        torch.set_num_threads(threads)
    if best[2] is None:
        raise ModelError(
            "training diverged (the validation loss is not a number): lower the learning rate"
        )
    log.best_epoch = best[1]
    state = best[2]
    names = [k for k, m in net.named_children() if isinstance(m, torch.nn.Linear)]
    weights = tuple(
        (
            state[f"{name}.weight"].double().numpy().copy(),
            state[f"{name}.bias"].double().numpy().copy(),
        )
        for name in names
    )
    if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b in weights):
        raise ModelError("training diverged (weights not finite): lower the learning rate")
    dyn = MLPDynamics(weights, n_act)
    meta = {
        "task": data.meta["task"],
        "agents": data.meta["agents"],
        "brake": data.meta["brake"],
        "physics": data.meta["physics"],
        "data_sha256": data.sha256(),
        "data_count": len(data),
        "data_seed": data.meta["seed"],
        "resolution": res,
        "min_gap": min_gap,
        "sizes": dict(log.sizes),
    }
    model = WorldModel(enc, dyn, dec, config=cfg, n_actions=n_act, meta=meta)
    scale = (y_tr - model.predict(v_tr, a_tr)).std(axis=0)
    v_val_pred = model.predict(data.v[i_val], data.a[i_val])
    log.validation_rmse = np.sqrt(np.mean(np.square(y_all[i_val] - v_val_pred), axis=0))
    cal_res = y_all[i_cal] - model.predict(data.v[i_cal], data.a[i_cal])
    calibration = calibrate(cal_res, scale, d, min_gap=min_gap, confidence=conf)
    log.seconds = time.perf_counter() - t0
    model.meta["training"] = {
        "epochs": len(log.epochs),
        "best_epoch": log.best_epoch,
        "train_loss": log.train_loss,
        "validation_loss": log.validation_loss,
        "validation_rmse": log.validation_rmse.tolist(),
        "seconds": round(log.seconds, 3),
    }
    return LearnedModel(model, calibration), log
