"""Training and testing the deep learners (DDPG, MADDPG) on the particle worlds, with a
dynamic shield, the CBF filter, reward shaping, or nothing in the loop.

Methods (:data:`DEEP_METHODS`, the paper's Table 1 names plus the controls):

- ``maddpg+ds``, ``ddpg+ds``: dynamic shielding
  (:class:`~mbds_formal.shields.dynamic.DynamicShielding` over the env's abstraction,
  look-ahead ``k``, each shield used one step) between the learner and the env; an agent
  whose proposal the shield replaced is penalised by ``penalty`` (the paper's ``p``);
- ``maddpg+mbds``, ``ddpg+mbds``: model-based dynamic shielding, the paper's third
  experiment: the same dynamic shield over a *learned* abstraction
  (:class:`~mbds_formal.models.abstraction.LearnedAbstraction`: a calibrated world model
  in place of the known physics, ``model=``), on mpe2 without the brake, with the
  coasting fallback (:meth:`~mbds_formal.models.abstraction.LearnedCellModel.coast_tail`);
  same penalty;
- ``maddpg+cbf``: the decentralized CBF filter
  (:meth:`~mbds_formal.shields.cbf.CBFFilter.for_env`) in the same place, with the same
  penalty for a replaced proposal (so the two differ only in the safety layer);
- ``maddpg+safe``, ``ddpg+safe``: no shield; ``penalty`` is subtracted from an agent's
  reward for every collision it is in after the step (reward shaping);
- ``maddpg``, ``ddpg``: the controls, nothing added.

What the replay stores: the *proposed* joint action, with the reward minus ``p`` for
every agent whose proposal was replaced. The learner's environment is then the env
with the safety layer inside it: proposing ``a`` in ``s`` leads to ``s'`` (through the
executed action) and earns ``r - p`` — a well-defined transition, the same in training
and in testing (where the shield stays on), and the actors are trained exactly on the
actions they propose (MADDPG's actor gradient is the critic's slope *at the proposal*).
Storing the executed action instead would be a faithful record of the physics, but the
penalty would then be charged to the shield's safe replacement, not to the unsafe
proposal that caused it, and the unsafe proposals would never appear in the replay: the
critic would be queried at them (through the actor's gradient) without ever having
been trained on them, and nothing would teach the actor to stop proposing them. With
the proposal stored, the critic learns that a proposal the shield overrides is worth
``p`` less, which is the paper's incentive to learn a policy that needs the shield
less. (For an agent that was not replaced the two choices coincide.)

Rewards and counts. :class:`EpisodeStats` reports the env's own reward (summed over
agents and steps), without the penalty or shaping (``penalties`` holds what was
subtracted); collisions are pairs of agents nearer than the sum of their radii after
each step, counted by ``env.collisions()`` (the physics, not the shield); interventions
are replaced agent actions. A step in which a group found no safe joint action counts
in ``shield_failures``: the group took the terminal condition's plan (braking, or
coasting without the brake; :mod:`mbds_formal.shields.local`), or, where a shield has no
such plan and raises a :class:`~mbds_formal.errors.ShieldError` (from abstracting the
world or from ``step``), the proposal was executed in that step. Neither ends training.

Determinism. :func:`train` and :func:`evaluate` run with one torch thread and
``torch.use_deterministic_algorithms(True)`` (restored afterwards); the learner is
seeded with ``seed``, episode ``e`` resets the env with a seed derived from
``(seed, e)`` (testing run ``r`` from ``(seed, "test", r)``): the same call gives the
same numbers on the same machine.

Garbage collection. The shields' tables grow into hundreds of thousands of small
long-lived objects, which every full collection of Python's cyclic garbage collector
scans again. Each episode therefore starts with :func:`gc.freeze` (what exists then is
left out of later collections; it is still freed by reference counting), and the loop
ends with :func:`gc.unfreeze`. Measured at N = 12 (30 training episodes of
``maddpg+ds``, two pairs of runs while another job used both cores): about 0.4 ms less
per step in the shield and about 10% less training time. It changes no number.

Start states. With 12 agents, mpe2's spawn square ``[-1, 1]^2`` rarely gives a start
state the abstraction calls safe (every pair apart by the collision distance plus the
clearance); the env redraws, thousands of times at N = 12, so the loop builds envs with
``max_resamples`` :data:`MAX_RESAMPLES`.

Needs ``torch`` (the ``learn`` extra).
"""

from __future__ import annotations

import contextlib
import gc
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbds_formal.envs.abstraction import JointAction
from mbds_formal.envs.particles import BRAKE
from mbds_formal.errors import ExperimentError, ShieldError
from mbds_formal.marl.ddpg import DDPG, DDPGConfig
from mbds_formal.marl.deep import ActorCritic, ActorCriticConfig, DeepLearner, Policy, Spaces
from mbds_formal.marl.maddpg import MADDPG, MADDPGConfig
from mbds_formal.shields.interface import Shielding

__all__ = [
    "DEEP_METHODS",
    "DeepMethod",
    "TASKS",
    "EpisodeStats",
    "make_env",
    "make_learner",
    "make_safety",
    "train",
    "evaluate",
    "MAX_RESAMPLES",
    "DEFAULT_PENALTY",
]

MAX_RESAMPLES = 100_000
"""Start-state redraws the loop's envs allow (module docstring)."""

DEFAULT_PENALTY = 1.0
"""``p``, subtracted from a replaced (or, for ``+safe``, colliding) agent's reward: the
size of mpe2's own collision penalty in simple spread (1 per collision)."""

TASKS = ("spread", "adversary")


@dataclass(frozen=True)
class DeepMethod:
    """A method of :data:`DEEP_METHODS`.

    Attributes:
        name: its name (``maddpg+ds``, ...).
        learner: ``"maddpg"`` or ``"ddpg"``.
        safety: ``"ds"`` (dynamic shield), ``"mbds"`` (dynamic shield over a learned
            abstraction), ``"cbf"`` (the CBF filter), ``"safe"`` (a collision penalty, no
            shield) or ``None``.
    """

    name: str
    learner: str
    safety: str | None

    @property
    def shielded(self) -> bool:
        """A shield or filter sits between the learner and the env."""
        return self.safety in ("ds", "mbds", "cbf")


DEEP_METHODS: dict[str, DeepMethod] = {
    m.name: m
    for m in (
        DeepMethod("maddpg+ds", "maddpg", "ds"),
        DeepMethod("ddpg+ds", "ddpg", "ds"),
        DeepMethod("maddpg+mbds", "maddpg", "mbds"),
        DeepMethod("ddpg+mbds", "ddpg", "mbds"),
        DeepMethod("maddpg+safe", "maddpg", "safe"),
        DeepMethod("ddpg+safe", "ddpg", "safe"),
        DeepMethod("maddpg+cbf", "maddpg", "cbf"),
        DeepMethod("maddpg", "maddpg", None),
        DeepMethod("ddpg", "ddpg", None),
    )
}
"""Method name -> :class:`DeepMethod` (module docstring)."""

_LEARNERS: dict[str, tuple[type[ActorCritic], type[ActorCriticConfig]]] = {
    "maddpg": (MADDPG, MADDPGConfig),
    "ddpg": (DDPG, DDPGConfig),
}


def _method(name: str) -> DeepMethod:
    try:
        return DEEP_METHODS[name]
    except KeyError:
        raise ExperimentError(
            f"unknown deep method {name!r}: expected one of {', '.join(DEEP_METHODS)}"
        ) from None


@dataclass
class EpisodeStats:
    """One episode of :func:`train` or one testing run of :func:`evaluate`.

    Attributes:
        episode: its index (training episode or testing run).
        seed: the env's reset seed.
        reward: the env's rewards summed over agents and steps (no penalty, no shaping).
        reward_per_agent: ``reward`` divided by the number of agents.
        penalties: what the method subtracted from the learner's rewards, summed.
        collisions: pairs nearer than the sum of the radii after a step, summed over
            steps (``env.collisions()``).
        collision_steps: steps after which at least one pair was that near (the
            paper's safety rate is ``1 - collision_steps / steps``).
        interventions: agent actions the shield or filter replaced.
        shield_failures: steps in which the shield had no safe action (the proposal
            was executed).
        shield_seconds: wall time in the shield per episode (abstracting the world and
            ``step``; not ``reset``).
        proposed_idle: agent-steps whose proposal was idle: stay (mpe2's action 0, no
            force) or, with the brake, brake (5). A policy that proposes little else has
            learned to stand still, whatever its reward.
        executed_idle: agent-steps whose executed action was idle (after the shield).
        steps: env steps.
        updates: learner updates in the episode.
        losses: the losses of each update (training only).
        seconds: the episode's wall time.
    """

    episode: int
    seed: int
    reward: float = 0.0
    reward_per_agent: float = 0.0
    penalties: float = 0.0
    collisions: int = 0
    collision_steps: int = 0
    interventions: int = 0
    shield_failures: int = 0
    shield_seconds: float = 0.0
    proposed_idle: int = 0
    executed_idle: int = 0
    steps: int = 0
    updates: int = 0
    losses: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0


_IDLE = frozenset((0, BRAKE))
"""Idle actions (:attr:`EpisodeStats.proposed_idle`): stay, and the brake where there is
one (without the brake, 5 is not an action)."""


def make_env(
    task: str, agents: int, *, max_cycles: int = 25, brake: bool = True, spawn_scale: float = 1.0
) -> Any:
    """The particle env ``task`` (``spread`` or ``adversary``) with ``agents`` agents,
    spawned in mpe2's ``[-1, 1]^2`` scaled by ``spawn_scale`` (the frame's extent then
    grows with it: at least 4 spawn widths, at least mpe2's 8).

    Raises:
        ExperimentError: an unknown task, or a bad ``agents`` / ``max_cycles`` /
            ``spawn_scale``.
    """
    if task == "spread":
        from mbds_formal.envs import spread_v0 as mod
    elif task == "adversary":
        from mbds_formal.envs import adversary_v0 as mod  # type: ignore[no-redef]
    else:
        raise ExperimentError(f"unknown task {task!r}: expected one of {', '.join(TASKS)}")
    return mod.parallel_env(
        N=agents,
        brake=brake,
        max_cycles=max_cycles,
        max_resamples=MAX_RESAMPLES,
        spawn_scale=spawn_scale,
        extent=max(8.0, 4.0 * float(spawn_scale)),
    )


def make_safety(method: str, env: Any, *, k: int = 2, model: Any = None) -> Shielding | None:
    """The shield (``+ds``: dynamic shielding, look-ahead ``k``, duration 1, the brake
    fallback where the env has the brake; ``+mbds``: the same over the learned
    abstraction of ``model``, which then replaces ``env.abstraction``) or filter
    (``+cbf``) of ``method`` on ``env``; ``None`` for the others.

    Raises:
        ExperimentError: ``+mbds`` without a model.
        ModelError: a model trained on another env
            (:func:`~mbds_formal.models.abstraction.attach_model`).
    """
    m = _method(method)
    if m.safety == "mbds":
        if model is None:
            raise ExperimentError(
                f"{method} shields with a learned world model: give one (mbds model train)"
            )
        from mbds_formal.models.abstraction import attach_model
        from mbds_formal.shields.dynamic import DynamicShielding

        attach_model(env, model)
        # the coasting fallback over the model (LearnedCellModel.coast_tail)
        return DynamicShielding(env.abstraction, k, duration=1, terminal=True)
    if m.safety == "ds":
        from mbds_formal.shields.dynamic import DynamicShielding

        # the terminal condition: with the brake, the brake fallback (never a state with no
        # safe action; mbds simulate --env's default); without it, the coasting fallback
        return DynamicShielding(env.abstraction, k, duration=1, terminal=True)
    if m.safety == "cbf":
        from mbds_formal.shields.cbf import CBFFilter

        return CBFFilter.for_env(env)
    return None


def make_learner(
    method: str,
    task: str,
    agents: int,
    seed: int,
    *,
    config: ActorCriticConfig | None = None,
    brake: bool = True,
) -> ActorCritic:
    """The learner ``method`` trains, for ``task`` with ``agents`` agents (its
    :class:`~mbds_formal.marl.deep.Spaces` read off the env), seeded with ``seed``;
    ``config`` defaults to the learner's own (the original MADDPG code's values)."""
    m = _method(method)
    cls, cfg_cls = _LEARNERS[m.learner]
    spaces = Spaces.of(make_env(task, agents, brake=brake))
    return cls(spaces, config if config is not None else cfg_cls(), seed)


@contextlib.contextmanager
def _deterministic_torch() -> Iterator[None]:
    threads = torch.get_num_threads()
    was = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(was)
        torch.set_num_threads(threads)


@contextlib.contextmanager
def _frozen_gc() -> Iterator[Callable[[], None]]:
    """A ``freeze()`` for each episode's start, and the frozen objects unfrozen when the
    loop ends (module docstring). Where the process had frozen objects already (a server
    that freezes before it forks, say), nothing is frozen or unfrozen here."""
    ours = gc.get_freeze_count() == 0
    try:
        yield gc.freeze if ours else (lambda: None)
    finally:
        if ours:
            gc.unfreeze()


def _episode_seed(*key: int) -> int:
    return int(np.random.SeedSequence(list(key)).generate_state(1)[0] >> 1)


_TEST = 1_000_003
"""Key separating the testing runs' seeds from the training episodes'."""


def _run_episode(
    env: Any,
    policy: Policy,
    method: DeepMethod,
    shielding: Shielding | None,
    stats: EpisodeStats,
    *,
    learner: DeepLearner | None,
    penalty: float,
) -> EpisodeStats:
    """One episode; ``learner`` (the policy itself, when training) records and updates."""
    t_start = time.perf_counter()
    names = list(env.possible_agents)
    obs, _ = env.reset(seed=stats.seed)
    concrete_only = bool(getattr(shielding, "concrete_only", False))

    def observed() -> Any:
        return None if concrete_only else env.abstraction.abstract(env.concrete_state())

    if shielding is not None:
        shielding.reset(observed())
    while env.agents:
        proposed = policy.act(obs, explore=learner is not None)
        joint: JointAction = tuple(int(proposed[a]) for a in names)
        executed, replaced = joint, tuple(False for _ in names)
        if shielding is not None:
            t0 = time.perf_counter()
            fell_back = getattr(shielding, "fallbacks", 0)
            try:
                executed, replaced = shielding.step(observed(), joint)
                # a group with no safe joint action took the fallback plan instead
                stats.shield_failures += getattr(shielding, "fallbacks", 0) > fell_back
            except ShieldError:
                executed, replaced = joint, tuple(False for _ in names)
                stats.shield_failures += 1
            stats.shield_seconds += time.perf_counter() - t0
        next_obs, rewards, terms, truncs, infos = env.step(
            {a: int(x) for a, x in zip(names, executed, strict=True)}
        )
        pairs = env.collisions()
        stats.steps += 1
        stats.collisions += len(pairs)
        stats.collision_steps += int(bool(pairs))
        stats.interventions += int(sum(replaced))
        stats.proposed_idle += sum(a in _IDLE for a in joint)
        stats.executed_idle += sum(int(a) in _IDLE for a in executed)
        stats.reward += float(sum(rewards.values()))
        shaped = {}
        for i, a in enumerate(names):
            cut = 0.0
            if method.shielded and replaced[i]:
                cut = penalty
            elif method.safety == "safe":
                cut = penalty * int(infos[a]["collisions"])
            stats.penalties += cut
            shaped[a] = float(rewards[a]) - cut
        if learner is not None:
            # the proposal is stored, with the penalty (module docstring)
            learner.record(obs, proposed, shaped, next_obs, terms)
            losses = learner.update()
            if losses is not None:
                stats.updates += 1
                stats.losses.append(losses)
        obs = next_obs
    stats.reward_per_agent = stats.reward / len(names)
    stats.seconds = time.perf_counter() - t_start
    return stats


def _check_penalty(penalty: float) -> float:
    p = float(penalty)
    if not (p >= 0.0 and np.isfinite(p)):
        raise ExperimentError(f"the penalty p must be a finite number >= 0, not {penalty!r}")
    return p


def train(
    method: str,
    task: str,
    agents: int,
    seed: int,
    episodes: int,
    *,
    max_cycles: int = 25,
    k: int = 2,
    penalty: float = DEFAULT_PENALTY,
    brake: bool = True,
    config: ActorCriticConfig | None = None,
    learner: ActorCritic | None = None,
    checkpoint: str | Path | None = None,
    progress: Callable[[EpisodeStats], None] | None = None,
    model: Any = None,
    spawn_scale: float = 1.0,
) -> list[EpisodeStats]:
    """Train ``method`` on ``task`` with ``agents`` agents for ``episodes`` episodes.

    Args:
        method: a name of :data:`DEEP_METHODS`.
        task: ``spread`` or ``adversary``.
        agents: ``N``.
        seed: seeds the learner and the env's episodes (module docstring).
        episodes: training episodes of ``max_cycles`` steps.
        k: the dynamic shield's look-ahead.
        penalty: ``p`` (>= 0), subtracted per replaced proposal (``+ds``, ``+cbf``) or
            per collision (``+safe``).
        brake: the env's brake action (the paper's setting; ``False``: mpe2's 5 actions).
        config: the learner's hyper-parameters (default: the original code's).
        learner: train this learner (built by :func:`make_learner`; kept by the caller,
            e.g. for :func:`evaluate`) instead of a new one from ``seed`` and ``config``.
        checkpoint: a folder to save the trained learner to.
        progress: called with each episode's stats when it ends.
        model: the learned world model ``+mbds`` shields with
            (:func:`mbds_formal.models.files.load_model`).
        spawn_scale: start states in mpe2's square scaled by this (:func:`make_env`).

    Returns:
        One :class:`EpisodeStats` per episode.

    Raises:
        ExperimentError: an unknown method or task, bad numbers, or a learner for other
            agents or sizes than the env's.
        ShieldError: the shield cannot be built, or has no safe action at an episode's
            start (the env's start states are safe, so this is a bug).
    """
    m = _method(method)
    p = _check_penalty(penalty)
    if int(episodes) < 0:
        raise ExperimentError(f"episodes must be >= 0, not {episodes}")
    env = make_env(task, agents, max_cycles=max_cycles, brake=brake, spawn_scale=spawn_scale)
    with _deterministic_torch():
        if learner is None:
            learner = make_learner(method, task, agents, seed, config=config, brake=brake)
        if learner.spaces != Spaces.of(env):
            raise ExperimentError(
                f"the learner is for {list(learner.spaces.agents)} with sizes "
                f"{list(learner.spaces.obs_sizes)}, the env has {Spaces.of(env)}"
            )
        shielding = make_safety(method, env, k=k, model=model)
        out = []
        with _frozen_gc() as freeze:
            for e in range(int(episodes)):
                stats = EpisodeStats(episode=e, seed=_episode_seed(int(seed), e))
                freeze()
                _run_episode(env, learner, m, shielding, stats, learner=learner, penalty=p)
                out.append(stats)
                if progress is not None:
                    progress(stats)
        if checkpoint is not None:
            learner.save(checkpoint)
    return out


def evaluate(
    learner: Policy,
    method: str,
    task: str,
    agents: int,
    seed: int,
    runs: int = 10,
    *,
    max_cycles: int = 25,
    k: int = 2,
    penalty: float = DEFAULT_PENALTY,
    brake: bool = True,
    progress: Callable[[EpisodeStats], None] | None = None,
    model: Any = None,
    spawn_scale: float = 1.0,
) -> list[EpisodeStats]:
    """The paper's testing phase: ``runs`` episodes of ``learner`` with exploration off
    and no training, the shield or filter still on where ``method`` has one.

    ``penalties`` counts what the method would subtract (nothing is learned from it).

    Raises:
        ExperimentError: an unknown method or task, or a learner for another env.
    """
    m = _method(method)
    p = _check_penalty(penalty)
    env = make_env(task, agents, max_cycles=max_cycles, brake=brake, spawn_scale=spawn_scale)
    if learner.spaces != Spaces.of(env):
        raise ExperimentError(
            f"the learner is for {list(learner.spaces.agents)} with sizes "
            f"{list(learner.spaces.obs_sizes)}, the env has {Spaces.of(env)}"
        )
    with _deterministic_torch():
        shielding = make_safety(method, env, k=k, model=model)
        out = []
        with _frozen_gc() as freeze:
            for r in range(int(runs)):
                stats = EpisodeStats(episode=r, seed=_episode_seed(int(seed), _TEST, r))
                freeze()
                _run_episode(env, learner, m, shielding, stats, learner=None, penalty=p)
                out.append(stats)
                if progress is not None:
                    progress(stats)
    return out
