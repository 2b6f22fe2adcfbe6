"""What the deep learners (:mod:`mbds_formal.marl.ddpg`, :mod:`mbds_formal.marl.maddpg`)
share, written once: the learner interface, the replay buffer, the networks, the
straight-through Gumbel-softmax, soft target updates, gradient clipping, and
checkpoints.

This module imports ``torch`` (the ``learn`` extra, ``pip install mbds-formal[learn]``);
nothing outside the deep-learning modules imports it at module level.

The learner interface (:class:`DeepLearner`), called by
:mod:`mbds_formal.marl.deep_loop` once per environment step:

- ``act(obs, explore)``: one discrete action per agent, from its own observation
  (decentralized execution); ``explore=True`` samples the actor's Gumbel-softmax,
  ``explore=False`` takes the arg-max of its logits (the testing phase);
- ``record(obs, actions, rewards, next_obs, dones)``: one transition into the replay;
  ``actions`` is what the replay stores (the loop stores the *proposed* actions: see
  :mod:`mbds_formal.marl.deep_loop`);
- ``update()``: trains on its own schedule (every ``update_every`` recorded steps once the
  replay holds ``min_buffer`` transitions, as the original MADDPG code) and returns the
  losses of the update, or ``None`` when it did not train;
- ``save(path)`` and the class method ``load(path)``: checkpoints (below).

Checkpoints are a folder with two files. ``model.pt`` is ``torch.save`` of plain
``state_dict``\\ s (a dict of tensors per network), read back with
``torch.load(..., weights_only=True)``, which unpickles tensors and containers only.
``config.json`` holds the learner's name, its config dataclass, the agents with their
observation and action sizes, and the SHA-256 of ``model.pt``: :func:`load_checkpoint`
refuses (:class:`~mbds_formal.errors.FormatError`, naming the file) a ``model.pt`` whose
hash differs, a missing or malformed ``config.json``, and a checkpoint for other
observation or action sizes than the caller expects. Nothing else is unpickled.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Protocol, TypeVar

import numpy as np
import torch
from torch import nn

from mbds_formal.errors import ExperimentError, FormatError
from mbds_formal.fileio import atomic_write

__all__ = [
    "DeepLearner",
    "Policy",
    "ActorCriticConfig",
    "ActorCritic",
    "Spaces",
    "ReplayBuffer",
    "mlp",
    "gumbel_softmax",
    "masked_argmax",
    "soft_update",
    "clip_gradients",
    "save_checkpoint",
    "load_checkpoint",
    "Checkpoint",
    "config_from_dict",
    "CHECKPOINT_FORMAT",
]

CHECKPOINT_FORMAT = "mbds-deep-checkpoint"
"""The ``format`` field of every ``config.json`` this module writes (version 1)."""

MODEL_FILE = "model.pt"
CONFIG_FILE = "config.json"


# ---------------------------------------------------------------- the interface


class Policy(Protocol):
    """What testing a policy needs (:func:`mbds_formal.marl.deep_loop.evaluate`)."""

    spaces: Spaces

    def act(self, obs: Mapping[str, np.ndarray], explore: bool) -> dict[str, int]:
        """One action per agent of ``spaces.agents`` from each agent's observation."""
        ...


class DeepLearner(Policy, Protocol):
    """What :mod:`mbds_formal.marl.deep_loop` needs of a deep learner (module docstring)."""

    def record(
        self,
        obs: Mapping[str, np.ndarray],
        actions: Mapping[str, int],
        rewards: Mapping[str, float],
        next_obs: Mapping[str, np.ndarray],
        dones: Mapping[str, bool],
    ) -> None:
        """Store one transition (``actions``: the ones the replay keeps)."""
        ...

    def update(self) -> dict[str, float] | None:
        """Train if the schedule says so; the losses, or ``None``."""
        ...

    def save(self, path: str | Path) -> Path:
        """Write a checkpoint folder (``model.pt`` and ``config.json``)."""
        ...


@dataclass(frozen=True)
class Spaces:
    """The agents a learner controls, with their observation and action sizes.

    Attributes:
        agents: agent names, in the env's ``possible_agents`` order.
        obs_sizes: the length of each agent's observation vector.
        action_sizes: each agent's number of discrete actions.
    """

    agents: tuple[str, ...]
    obs_sizes: tuple[int, ...]
    action_sizes: tuple[int, ...]

    def __post_init__(self) -> None:
        n = len(self.agents)
        if n == 0 or len(self.obs_sizes) != n or len(self.action_sizes) != n:
            raise ExperimentError(
                f"{n} agents with {len(self.obs_sizes)} observation and "
                f"{len(self.action_sizes)} action sizes: give one of each per agent"
            )
        if any(int(s) < 1 for s in (*self.obs_sizes, *self.action_sizes)):
            raise ExperimentError("observation and action sizes must be >= 1")

    @classmethod
    def of(cls, env: Any) -> Spaces:
        """The spaces of a PettingZoo env with ``Box`` observations and ``Discrete`` actions."""
        agents = tuple(env.possible_agents)
        obs = tuple(int(np.prod(env.observation_space(a).shape)) for a in agents)
        act = tuple(int(env.action_space(a).n) for a in agents)
        return cls(agents, obs, act)

    @property
    def max_actions(self) -> int:
        """The actors' output size: the most actions any agent has (the rest are masked)."""
        return max(self.action_sizes)

    def masks(self) -> torch.Tensor:
        """``(N, max_actions)`` booleans: which outputs are actions of each agent."""
        m = torch.zeros((len(self.agents), self.max_actions), dtype=torch.bool)
        for i, a in enumerate(self.action_sizes):
            m[i, :a] = True
        return m

    def to_json(self) -> dict[str, list]:
        return {
            "agents": list(self.agents),
            "obs_sizes": list(self.obs_sizes),
            "action_sizes": list(self.action_sizes),
        }


# ---------------------------------------------------------------- replay


class ReplayBuffer:
    """A fixed-capacity ring of transitions in numpy arrays, sampled uniformly with
    replacement from a seeded generator (as the original MADDPG code samples).

    Args:
        capacity: how many transitions it keeps; the oldest is overwritten first.
        fields: ``name -> (shape of one entry, dtype)``.
        seed: seed of the sampling generator (``numpy.random.default_rng``).

    The arrays are allocated once with ``np.zeros`` (the operating system commits their
    pages only when written, so a large capacity costs what is filled).
    """

    def __init__(
        self,
        capacity: int,
        fields: Mapping[str, tuple[tuple[int, ...], Any]],
        seed: int,
    ) -> None:
        if int(capacity) < 1:
            raise ExperimentError(f"the replay capacity must be >= 1, not {capacity}")
        if not fields:
            raise ExperimentError("a replay buffer needs at least one field")
        self.capacity = int(capacity)
        self.data = {
            name: np.zeros((self.capacity, *shape), dtype=dtype)
            for name, (shape, dtype) in fields.items()
        }
        self.rng = np.random.default_rng(seed)
        self.next = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **entry: Any) -> None:
        """Store one transition (every field, by name) at the ring's next slot."""
        if set(entry) != set(self.data):
            raise ExperimentError(
                f"a transition has fields {sorted(entry)}, the buffer {sorted(self.data)}"
            )
        for name, value in entry.items():
            self.data[name][self.next] = value
        self.next = (self.next + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def indices(self, batch: int) -> np.ndarray:
        """``batch`` indices drawn uniformly with replacement from the stored ones."""
        if self.size == 0:
            raise ExperimentError("cannot sample from an empty replay buffer")
        return self.rng.integers(0, self.size, size=int(batch))

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The stored entries at ``idx``, per field (copies)."""
        return {name: arr[idx] for name, arr in self.data.items()}

    def sample(self, batch: int) -> dict[str, np.ndarray]:
        """:meth:`take` of :meth:`indices`."""
        return self.take(self.indices(batch))


# ---------------------------------------------------------------- networks


def mlp(inputs: int, outputs: int, hidden: Sequence[int] = (64, 64)) -> nn.Sequential:
    """A fully connected net: ``Linear, ReLU`` per hidden size, then a linear output (the
    original MADDPG code's ``mlp_model``: two hidden layers of 64 units by default)."""
    layers: list[nn.Module] = []
    width = int(inputs)
    for h in hidden:
        layers += [nn.Linear(width, int(h)), nn.ReLU()]
        width = int(h)
    layers.append(nn.Linear(width, int(outputs)))
    return nn.Sequential(*layers)


def gumbel_softmax(
    logits: torch.Tensor,
    *,
    mask: torch.Tensor | None = None,
    temperature: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """A straight-through Gumbel-softmax sample: one-hot in the forward pass, the
    gradient of the relaxed sample ``softmax((logits + g) / temperature)`` in the
    backward pass (``g`` standard Gumbel noise from ``generator``).

    Args:
        logits: ``(..., A)``.
        mask: booleans broadcastable to ``logits``; ``False`` marks an action the agent
            does not have: its logit is ``-inf`` before the noise, so it is never picked
            and gets no probability (and no gradient).
        temperature: the relaxation's temperature (> 0).
        generator: the noise's generator (the learner's, for reproducible runs).
    """
    if mask is not None:
        logits = torch.where(mask, logits, torch.tensor(-math.inf, dtype=logits.dtype))
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype)
    tiny = torch.finfo(logits.dtype).tiny
    exponential = -torch.log(u.clamp_min(tiny))  # standard exponential, > 0
    gumbel = -torch.log(exponential.clamp_min(tiny))
    soft = torch.softmax((logits + gumbel) / temperature, dim=-1)
    index = soft.argmax(dim=-1, keepdim=True)
    hard = torch.zeros_like(soft).scatter_(-1, index, 1.0)
    return hard - soft.detach() + soft


def masked_argmax(logits: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The arg-max of ``logits`` over the actions ``mask`` allows (the greedy action)."""
    if mask is not None:
        logits = torch.where(mask, logits, torch.tensor(-math.inf, dtype=logits.dtype))
    return logits.argmax(dim=-1)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: ``target <- (1 - tau) * target + tau * source``, parameter by
    parameter (the original code's ``polyak = 1 - 1e-2``: ``tau = 0.01``)."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.mul_(1.0 - tau).add_(s, alpha=tau)


def clip_gradients(parameters: Iterable[nn.Parameter], max_norm: float | None) -> None:
    """Clip each parameter's gradient to norm ``max_norm``, tensor by tensor (the original
    code's ``minimize_and_clip`` applies ``tf.clip_by_norm`` to every gradient
    separately, not to their joint norm); ``None`` leaves them alone."""
    if max_norm is None:
        return
    for p in parameters:
        if p.grad is not None:
            torch.nn.utils.clip_grad_norm_([p], float(max_norm))


# ---------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint read by :func:`load_checkpoint`.

    Attributes:
        learner: the learner's name (``"maddpg"``, ``"ddpg"``).
        config: its config, as the JSON object written (:func:`config_from_dict`).
        spaces: the agents and sizes it was trained for.
        seed: the learner's seed.
        state_dicts: network name -> ``state_dict``.
    """

    learner: str
    config: dict[str, Any]
    spaces: Spaces
    seed: int
    state_dicts: dict[str, dict[str, torch.Tensor]]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(
    directory: str | Path,
    state_dicts: Mapping[str, Mapping[str, torch.Tensor]],
    config: Any,
    *,
    learner: str,
    spaces: Spaces,
    seed: int,
) -> Path:
    """Write ``directory/model.pt`` (``torch.save`` of the plain ``state_dicts``) and
    ``directory/config.json`` (the learner, its config dataclass, the spaces, the seed
    and the SHA-256 of ``model.pt``); the folder is created. Returns the folder.

    Raises:
        ExperimentError: ``config`` is not a dataclass instance.
        OSError: the folder cannot be written.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise ExperimentError(f"a checkpoint's config must be a dataclass, not {config!r}")
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    plain = {
        name: {k: v.detach().cpu().clone() for k, v in sd.items()}
        for name, sd in state_dicts.items()
    }
    model = folder / MODEL_FILE
    tmp = folder / f".{MODEL_FILE}.tmp"
    torch.save(plain, tmp)
    tmp.replace(model)
    meta = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "learner": learner,
        "config": dataclasses.asdict(config),
        **spaces.to_json(),
        "seed": int(seed),
        "model_sha256": _sha256(model),
    }
    atomic_write(json.dumps(meta, indent=2) + "\n", folder / CONFIG_FILE)
    return folder


def _refuse(file: Path, what: str) -> FormatError:
    return FormatError(what, file=str(file))


def load_checkpoint(
    directory: str | Path,
    *,
    learner: str | None = None,
    spaces: Spaces | None = None,
) -> Checkpoint:
    """Read a checkpoint folder written by :func:`save_checkpoint`.

    Args:
        directory: the folder.
        learner: the learner it must be for (``None``: any).
        spaces: the agents and sizes it must fit (``None``: those it was saved for).

    Raises:
        FormatError: naming the file: a missing or malformed ``config.json``; a
            ``model.pt`` that is missing, whose SHA-256 differs from the one in
            ``config.json`` (changed after it was saved), or that is not a dict of
            tensors; a checkpoint of another learner or for other agents or sizes.
    """
    folder = Path(directory)
    cfg_path, model_path = folder / CONFIG_FILE, folder / MODEL_FILE
    try:
        text = cfg_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise _refuse(
            cfg_path, "no config.json: not a checkpoint folder (give a folder a save wrote)"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise _refuse(cfg_path, f"cannot read the checkpoint's config: {e}") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(
            f"malformed checkpoint config ({e.msg}): save the learner again",
            file=str(cfg_path),
            line=e.lineno,
            column=e.colno,
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise _refuse(cfg_path, f"not a {CHECKPOINT_FORMAT} config (no such 'format' field)")
    if meta.get("version") != 1:
        raise _refuse(cfg_path, f"checkpoint version {meta.get('version')!r}: this code reads 1")
    try:
        saved = Spaces(
            tuple(str(a) for a in meta["agents"]),
            tuple(int(s) for s in meta["obs_sizes"]),
            tuple(int(s) for s in meta["action_sizes"]),
        )
        name, config, seed, digest = (
            str(meta["learner"]),
            meta["config"],
            int(meta["seed"]),
            str(meta["model_sha256"]),
        )
    except (KeyError, TypeError, ValueError, ExperimentError) as e:
        raise _refuse(cfg_path, f"malformed checkpoint config: {e} (save again)") from None
    if not isinstance(config, dict):
        raise _refuse(cfg_path, "malformed checkpoint config: 'config' is not an object")
    if learner is not None and name != learner:
        raise _refuse(cfg_path, f"a {name} checkpoint, not {learner}: load it with {name}")
    if spaces is not None and saved != spaces:
        raise _refuse(
            cfg_path,
            f"checkpoint for agents {list(saved.agents)} with observation sizes "
            f"{list(saved.obs_sizes)} and action sizes {list(saved.action_sizes)}, but the "
            f"environment has {list(spaces.agents)}, {list(spaces.obs_sizes)}, "
            f"{list(spaces.action_sizes)}: use a checkpoint trained on this task and N",
        )
    if not model_path.is_file():
        raise _refuse(model_path, "missing: the checkpoint folder has no model.pt")
    if _sha256(model_path) != digest:
        raise _refuse(
            model_path,
            "SHA-256 differs from the one config.json records: the file was changed or "
            "replaced after it was saved; refusing to load it (save the learner again)",
        )
    try:
        raw = torch.load(model_path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 (torch raises many kinds on a bad file)
        raise _refuse(model_path, f"not a readable weights file: {type(e).__name__}") from None
    if not isinstance(raw, dict) or not all(
        isinstance(sd, dict) and all(isinstance(t, torch.Tensor) for t in sd.values())
        for sd in raw.values()
    ):
        raise _refuse(model_path, "not a dict of state_dicts (network -> tensors)")
    return Checkpoint(name, config, saved, seed, raw)


C = TypeVar("C")


def config_from_dict(cls: type[C], data: Mapping[str, Any], file: str | Path) -> C:
    """The config dataclass ``cls`` from its JSON object (tuples restored from lists).

    Raises:
        FormatError: unknown or missing fields, or values the dataclass refuses.
    """
    if not dataclasses.is_dataclass(cls):
        raise ExperimentError(f"{cls!r} is not a dataclass")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise FormatError(
            f"config fields {unknown} are not fields of {cls.__name__} (another version?)",
            file=str(file),
        )
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError, ExperimentError) as e:
        raise FormatError(f"bad {cls.__name__}: {e}", file=str(file)) from None


# ---------------------------------------------------------------- actor-critic scaffolding


@dataclass(frozen=True)
class ActorCriticConfig:
    """Hyper-parameters of DDPG and MADDPG. Every default is the original MADDPG code's
    (openai/maddpg, ``experiments/train.py`` and ``maddpg/trainer/maddpg.py``).

    Attributes:
        lr: Adam's learning rate, actors and critics (``--lr 1e-2``).
        gamma: discount (``--gamma 0.95``).
        batch_size: transitions per update (``--batch-size 1024``).
        tau: soft target update rate (``polyak = 1.0 - 1e-2`` in ``make_update_exp``).
        hidden: hidden layer widths of every net (``--num-units 64``, two layers in
            ``mlp_model``).
        grad_clip: per-tensor gradient norm clip (``grad_norm_clipping=0.5``).
        update_every: recorded steps between updates (``if not t % 100 == 0: return``).
        min_buffer: transitions the replay must hold before the first update; ``None``:
            ``batch_size * 25`` (``max_replay_buffer_len = batch_size * max_episode_len``,
            with ``--max-episode-len 25``).
        buffer_size: replay capacity (``ReplayBuffer(1e6)``).
        actor_reg: weight of the mean squared logits added to the actor's loss
            (``p_reg * 1e-3``).
        temperature: the Gumbel-softmax temperature (the original samples
            ``softmax(logits - log(-log(u)))``: temperature 1).
    """

    lr: float = 1e-2
    gamma: float = 0.95
    batch_size: int = 1024
    tau: float = 0.01
    hidden: tuple[int, ...] = (64, 64)
    grad_clip: float | None = 0.5
    update_every: int = 100
    min_buffer: int | None = None
    buffer_size: int = 1_000_000
    actor_reg: float = 1e-3
    temperature: float = 1.0

    def __post_init__(self) -> None:
        checks = [
            (self.lr > 0, "lr must be > 0"),
            (0.0 <= self.gamma <= 1.0, "gamma must be in [0, 1]"),
            (int(self.batch_size) >= 1, "batch_size must be >= 1"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (
                len(self.hidden) >= 1 and all(int(h) >= 1 for h in self.hidden),
                "hidden: widths >= 1",
            ),
            (self.grad_clip is None or self.grad_clip > 0, "grad_clip must be > 0 or None"),
            (int(self.update_every) >= 1, "update_every must be >= 1"),
            (self.min_buffer is None or int(self.min_buffer) >= 1, "min_buffer must be >= 1"),
            (int(self.buffer_size) >= 1, "buffer_size must be >= 1"),
            (self.temperature > 0, "temperature must be > 0"),
        ]
        for ok, why in checks:
            if not ok:
                raise ExperimentError(f"{type(self).__name__}: {why}")

    @property
    def warmup(self) -> int:
        """The replay size at which updates start (``min_buffer``, or its default)."""
        return int(self.min_buffer) if self.min_buffer is not None else self.batch_size * 25


A = TypeVar("A", bound="ActorCritic")


class ActorCritic:
    """One actor and one critic per agent, with target copies, Adam, and one joint
    replay: what DDPG and MADDPG have in common. A subclass says what its critics see
    (:meth:`critic_inputs`) and how one agent is trained (:meth:`update_agent`).

    Seeding, in order: ``torch.manual_seed(seed)`` before the networks are built (their
    initial weights), a ``torch.Generator`` seeded with ``seed`` for the Gumbel noise
    (acting and updates), and the replay's ``numpy`` generator seeded with ``seed``.
    """

    name: ClassVar[str] = ""
    config_class: ClassVar[type[ActorCriticConfig]] = ActorCriticConfig

    def __init__(self, spaces: Spaces, config: ActorCriticConfig | None = None, seed: int = 0):
        self.spaces = spaces
        self.config = config if config is not None else self.config_class()
        self.seed = int(seed)
        cfg = self.config
        n, width = len(spaces.agents), spaces.max_actions
        self.masks = spaces.masks()
        torch.manual_seed(self.seed)
        self.generator = torch.Generator().manual_seed(self.seed)
        self.actors = nn.ModuleList(mlp(o, width, cfg.hidden) for o in spaces.obs_sizes)
        self.critics = nn.ModuleList(mlp(self.critic_inputs(i), 1, cfg.hidden) for i in range(n))
        self.target_actors = copy.deepcopy(self.actors)
        self.target_critics = copy.deepcopy(self.critics)
        for p in (*self.target_actors.parameters(), *self.target_critics.parameters()):
            p.requires_grad_(False)
        self.actor_opts = [torch.optim.Adam(a.parameters(), lr=cfg.lr) for a in self.actors]
        self.critic_opts = [torch.optim.Adam(c.parameters(), lr=cfg.lr) for c in self.critics]
        fields: dict[str, tuple[tuple[int, ...], Any]] = {}
        for i, o in enumerate(spaces.obs_sizes):
            fields[f"obs{i}"] = ((o,), np.float32)
            fields[f"act{i}"] = ((), np.int64)
            fields[f"rew{i}"] = ((), np.float32)
            fields[f"next{i}"] = ((o,), np.float32)
            fields[f"done{i}"] = ((), np.float32)
        self.replay = ReplayBuffer(cfg.buffer_size, fields, self.seed)
        self.steps = 0
        self.updates = 0

    # ------------------------------------------------------------ what a subclass says
    def critic_inputs(self, i: int) -> int:
        """The input size of agent ``i``'s critic."""
        raise NotImplementedError

    def update_agent(self, i: int) -> dict[str, float]:
        """One gradient step of agent ``i``'s critic and actor, then its soft updates."""
        raise NotImplementedError

    # ------------------------------------------------------------ shared helpers
    def one_hot(self, actions: torch.Tensor) -> torch.Tensor:
        """``(B,)`` action indices as ``(B, max_actions)`` one-hot rows."""
        return nn.functional.one_hot(actions, self.spaces.max_actions).to(torch.float32)

    def batch(self) -> dict[str, torch.Tensor]:
        """A replay sample of ``batch_size`` transitions, as tensors."""
        return {
            k: torch.from_numpy(v) for k, v in self.replay.sample(self.config.batch_size).items()
        }

    def step_optimizer(self, opt: torch.optim.Optimizer, net: nn.Module, loss: torch.Tensor):
        """Zero the gradients, back-propagate ``loss``, clip, step."""
        opt.zero_grad()
        loss.backward()
        clip_gradients(net.parameters(), self.config.grad_clip)
        opt.step()

    # ------------------------------------------------------------ the interface
    def _check_agents(self, given: Mapping[str, Any], what: str) -> None:
        missing = [a for a in self.spaces.agents if a not in given]
        if missing:
            raise ExperimentError(f"{what} for agents {missing} missing")

    @torch.no_grad()
    def act(self, obs: Mapping[str, np.ndarray], explore: bool) -> dict[str, int]:
        """One action per agent from its own observation: a Gumbel-softmax sample of its
        actor's logits (``explore``) or their arg-max; masked actions never."""
        self._check_agents(obs, "observations")
        out = {}
        for i, a in enumerate(self.spaces.agents):
            x = torch.as_tensor(np.asarray(obs[a], dtype=np.float32)).reshape(1, -1)
            logits = self.actors[i](x)
            mask = self.masks[i]
            if explore:
                y = gumbel_softmax(
                    logits, mask=mask, temperature=self.config.temperature, generator=self.generator
                )
                out[a] = int(y.argmax(dim=-1).item())
            else:
                out[a] = int(masked_argmax(logits, mask).item())
        return out

    def record(
        self,
        obs: Mapping[str, np.ndarray],
        actions: Mapping[str, int],
        rewards: Mapping[str, float],
        next_obs: Mapping[str, np.ndarray],
        dones: Mapping[str, bool],
    ) -> None:
        """Store one joint transition and count the step (the update schedule's clock)."""
        for what, given in (
            ("observations", obs),
            ("actions", actions),
            ("rewards", rewards),
            ("next observations", next_obs),
            ("dones", dones),
        ):
            self._check_agents(given, what)
        entry: dict[str, Any] = {}
        for i, a in enumerate(self.spaces.agents):
            act = int(actions[a])
            if not 0 <= act < self.spaces.action_sizes[i]:
                raise ExperimentError(
                    f"action {act} of {a} outside 0..{self.spaces.action_sizes[i] - 1}"
                )
            entry[f"obs{i}"] = obs[a]
            entry[f"act{i}"] = act
            entry[f"rew{i}"] = float(rewards[a])
            entry[f"next{i}"] = next_obs[a]
            entry[f"done{i}"] = float(bool(dones[a]))
        self.replay.add(**entry)
        self.steps += 1

    def update(self) -> dict[str, float] | None:
        """Every ``update_every`` recorded steps once the replay holds ``warmup``
        transitions: one update of every agent in turn; its losses
        (``"<agent>/critic"``, ``"<agent>/actor"``). Otherwise ``None``."""
        cfg = self.config
        if self.steps == 0 or self.steps % cfg.update_every != 0 or len(self.replay) < cfg.warmup:
            return None
        losses: dict[str, float] = {}
        for i in range(len(self.spaces.agents)):
            losses.update(self.update_agent(i))
        self.updates += 1
        return losses

    # ------------------------------------------------------------ checkpoints
    def state_dicts(self) -> dict[str, dict[str, torch.Tensor]]:
        """Every network's ``state_dict`` by name (``actor0``, ``critic0``,
        ``target_actor0``, ...)."""
        out = {}
        for group in ("actors", "critics", "target_actors", "target_critics"):
            nets: nn.ModuleList = getattr(self, group)
            for i, net in enumerate(nets):
                out[f"{group[:-1]}{i}"] = dict(net.state_dict())
        return out

    def save(self, path: str | Path) -> Path:
        """A checkpoint folder (:func:`save_checkpoint`): the networks (targets included)
        and the config; not the replay or the optimizers' moments (a loaded learner acts
        exactly as the saved one; training it further starts Adam afresh)."""
        return save_checkpoint(
            path,
            self.state_dicts(),
            self.config,
            learner=self.name,
            spaces=self.spaces,
            seed=self.seed,
        )

    @classmethod
    def load(cls: type[A], path: str | Path, spaces: Spaces | None = None) -> A:
        """The learner a checkpoint folder holds (:func:`load_checkpoint`).

        Raises:
            FormatError: see :func:`load_checkpoint`; also weights that do not fit the
                networks the config describes.
        """
        ck = load_checkpoint(path, learner=cls.name, spaces=spaces)
        config = config_from_dict(cls.config_class, ck.config, Path(path) / CONFIG_FILE)
        learner = cls(ck.spaces, config, ck.seed)
        own = learner.state_dicts()
        if set(ck.state_dicts) != set(own):
            raise FormatError(
                f"networks {sorted(ck.state_dicts)}, expected {sorted(own)}",
                file=str(Path(path) / MODEL_FILE),
            )
        for group in ("actors", "critics", "target_actors", "target_critics"):
            nets: nn.ModuleList = getattr(learner, group)
            for i, net in enumerate(nets):
                try:
                    net.load_state_dict(ck.state_dicts[f"{group[:-1]}{i}"])
                except RuntimeError as e:
                    first = str(e).strip().splitlines()[-1].strip()
                    raise FormatError(
                        f"weights of {group[:-1]}{i} do not fit its network: {first}",
                        file=str(Path(path) / MODEL_FILE),
                    ) from None
        return learner
