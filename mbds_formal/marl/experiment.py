"""The gridworld experiment: CQ-learning alone and with factored, dynamic and centralized shields.

One *run* is one (map, method, seed): a fresh learner, a solo phase in which every
agent learns its way alone (CQ-learning's first phase; no other agent, so no
collision can happen), then ``episodes`` episodes of joint learning in
:mod:`mbds_formal.envs.gridworld_v0`, shielded or not, then one greedy
evaluation episode. Methods are named ``LEARNER[+SCHEME]``:

==========  ==============================================================
``cq``      CQ-learning, unshielded
``cq+fs``   CQ-learning with factored shielding (3x3 regions, at most 2 agents)
``cq+ds``   CQ-learning with dynamic shielding (Algorithm 1)
``cq+cs``   CQ-learning with centralized shielding (one shield for all agents)
``iql``     independent Q-learning, and ``iql+fs`` / ``iql+ds`` / ``iql+cs``
==========  ==============================================================

Per episode of joint learning a run records: the return (the environment's
rewards summed over agents; the shield penalty is *not* included, so that
returns compare across methods), collisions (pairs of agents), steps (the
episode length: the step on which the last agent arrived, or the step limit),
whether all agents arrived, shield interventions (agent actions replaced),
violations (obligations of the map's collision + obstacle spec that the runtime
monitor, :mod:`mbds_formal.marl.monitor`, saw violated; each at most once an
episode) and wall time. The learner's updates do include the penalty: a replaced proposal is
updated with reward ``penalty`` (see :class:`mbds_formal.marl.learners.Learner`).

Targets: ``RunConfig.targets`` is ``fixed`` (the map's published assignment of
targets to agents) or ``random``: the paper's "we randomly assign a unique target
to each agent" (Xiao, Lyu & Dolan, AAMAS 2023, Section 6), read as a random
assignment of the map's published targets (the stars of its figure) to the
agents, one per agent and none on the agent's own start, drawn once per run
from a generator seeded with the run's seed (:func:`assign_targets`); every
episode of the run uses it, and the results record it (``RunResult.goals``).

Runs are independent and seeded (``numpy.random.default_rng(seed)``), so a run's
numbers do not depend on where it runs: :func:`sweep` runs them on an executor of
:mod:`mbds_formal.marl.executor` (this process, local worker processes, or Ray), with
one record per run in the results folder; :func:`run_experiment` is the same in local
worker processes, without records. What a run leaves behind —
:class:`RunResult`, the summaries, the significance tests and the files — is
:mod:`mbds_formal.marl.results`.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from mbds_formal.envs.gridworld_maps import Cell, GridMap, load_map
from mbds_formal.errors import ExperimentError
from mbds_formal.marl.executor import Executor, Outcome, RunBar, SweepReport, run_sweep
from mbds_formal.marl.learners import Transition
from mbds_formal.marl.results import (
    TARGETS,
    EpisodeRecord,
    RunConfig,
    RunResult,
    record_codec,
)
from mbds_formal.shields.interface import supports

__all__ = [
    "LEARNERS",
    "METHODS",
    "SCHEMES",
    "TARGETS",
    "RunConfig",
    "assign_targets",
    "make_learner",
    "make_shielding",
    "parse_methods",
    "run_one",
    "run_experiment",
    "sweep",
]

LEARNERS = ("cq", "iql")
SCHEMES = {"fs": "factored", "ds": "dynamic", "cs": "central"}
METHODS = tuple([*LEARNERS] + [f"{lrn}+{s}" for lrn in LEARNERS for s in ("fs", "ds", "cs")])


def parse_methods(text: str) -> list[str]:
    """``"cq,cq+ds"`` -> ``["cq", "cq+ds"]``.

    Raises:
        ExperimentError: an unknown method name.
    """
    out = [m.strip().lower() for m in text.split(",") if m.strip()]
    if not out:
        raise ExperimentError("no methods given: use e.g. --methods cq,cq+fs,cq+ds,cq+cs")
    for m in out:
        if m not in METHODS:
            raise ExperimentError(f"unknown method {m!r}: choose from {', '.join(METHODS)}")
    return out


# ---------------------------------------------------------------- building blocks
def _grid(name: str) -> GridMap:
    return load_map(name)


def make_shielding(scheme: str, abstraction, k: int):
    """A shielding scheme (``central``, ``factored``, ``dynamic``) for ``abstraction``,
    from the one scheme registry (:func:`mbds_formal.shields.schemes.make`)."""
    from mbds_formal.shields.schemes import make

    return make(scheme, abstraction, k)


@functools.lru_cache(maxsize=8)
def _monitor_spec(map_text: str, agents: int):
    """The map's collision + obstacle spec, compiled for the runtime monitor (once per
    process and map: the obstacle automata take a moment to build)."""
    from mbds_formal.envs.gridworld_abstraction import GridworldAbstraction
    from mbds_formal.envs.gridworld_maps import map_spec_text, parse_map
    from mbds_formal.ltl.spec import parse_spec
    from mbds_formal.shields.obligations import compile_spec

    grid = parse_map(map_text)
    spec = parse_spec(map_spec_text(grid, agents), file=f"<builtin {grid.name}>")
    return compile_spec(spec, GridworldAbstraction(grid, agents), builtin=False)


def make_learner(name: str, n_agents: int, n_cells: int, rng: np.random.Generator):
    """A fresh learner (``cq`` or ``iql``) with its default configuration."""
    if name == "cq":
        from mbds_formal.marl.cq import CQLearner

        return CQLearner(n_agents, n_cells, rng=rng)
    if name == "iql":
        from mbds_formal.marl.learners import IndependentQ

        return IndependentQ(n_agents, n_cells, rng=rng)
    raise ExperimentError(f"unknown learner {name!r}")


def _split(method: str) -> tuple[str, str | None]:
    if method not in METHODS:
        raise ExperimentError(f"unknown method {method!r}: choose from {', '.join(METHODS)}")
    learner, _, scheme = method.partition("+")
    return learner, (SCHEMES[scheme] if scheme else None)


def _episode(env, learner, agents: Sequence[str], *, learn: bool, seed: int | None, penalty: float):
    """Play one episode; returns (return, collisions, steps, arrived, interventions)."""
    obs, infos = env.reset(seed=seed)
    joint = tuple(int(c) for c in obs[agents[0]])
    ret = 0.0
    interventions = 0
    steps = 0
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    while env.agents:
        frozen = base.frozen
        actions = {}
        for i, a in enumerate(agents):
            actions[a] = 0 if frozen[i] else learner.act(i, joint, explore=learn)
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        nxt = tuple(int(c) for c in obs[agents[0]])
        for i, a in enumerate(agents):
            if frozen[i]:
                continue
            info = infos[a]
            sh = info.get("shield")
            replaced = bool(sh and sh["replaced"])
            r = float(rewards[a]) - (penalty if replaced else 0.0)
            ret += r
            interventions += replaced
            if learn:
                executed = int(sh["executed"]) if sh else actions[a]
                learner.observe(
                    i,
                    Transition(
                        joint,
                        executed,
                        r,
                        nxt,
                        bool(info["at_goal"]),
                        proposed=int(sh["proposed"]) if replaced else None,
                        penalty=penalty if replaced else 0.0,
                    ),
                )
        joint = nxt
    if learn:
        learner.end_episode()
    arrived = all(base.frozen)
    return ret, base.episode_collisions, steps, arrived, interventions


_TARGET_STREAM = 0x7A26
"""Second word of the targets' seed, ``(seed, _TARGET_STREAM)``: a stream apart from the
learner's ``default_rng(seed)``, so that fixed-target runs are unchanged by the option."""
_MAX_DRAWS = 1000


def assign_targets(grid: GridMap, agents: int, seed: int) -> tuple[Cell, ...]:
    """The random targets of a run: the map's published targets, a distinct one per agent,
    none on the agent's own published start, drawn with ``default_rng((seed, 0x7A26))``.

    Raises:
        ExperimentError: the map publishes fewer starts or targets than ``agents``, or no
            assignment keeps every agent off its own start.
    """
    starts, goals = grid.starts, grid.goals
    if len(starts) < agents or len(goals) < agents:
        raise ExperimentError(
            f"--targets random assigns the published targets of the map: {grid.name} has "
            f"{len(goals)} targets and {len(starts)} starts for {agents} agents",
            hint="use fewer agents or --targets fixed",
        )
    rng = np.random.default_rng((seed, _TARGET_STREAM))
    for _ in range(_MAX_DRAWS):
        picks = rng.choice(len(goals), size=agents, replace=False)
        out = tuple(goals[int(k)] for k in picks)
        if all(g != s for g, s in zip(out, starts, strict=False)):
            return out
    raise ExperimentError(
        f"no random assignment of {grid.name}'s targets keeps every agent off its start",
        hint="use --targets fixed",
    )


def run_one(cfg: RunConfig) -> RunResult:
    """Run one (map, method, seed): solo phase, joint learning, greedy evaluation.

    Raises:
        ExperimentError: an unknown method or targets mode; MbdsError subclasses for a
            bad map.
    """
    from mbds_formal.envs import gridworld_v0
    from mbds_formal.marl.learners import train_solo
    from mbds_formal.marl.monitor import RuntimeMonitor
    from mbds_formal.marl.wrapper import MonitoredParallelEnv, ShieldedParallelEnv

    learner_name, scheme = _split(cfg.method)
    if cfg.targets not in TARGETS:
        raise ExperimentError(f"unknown targets {cfg.targets!r}: choose from {', '.join(TARGETS)}")
    t0 = time.perf_counter()
    grid = _grid(cfg.map)
    rng = np.random.default_rng(cfg.seed)
    goals = assign_targets(grid, cfg.agents, cfg.seed) if cfg.targets == "random" else None
    base = gridworld_v0.parallel_env(
        map=grid, n_agents=cfg.agents, max_steps=cfg.max_steps, goals=goals
    )
    base.reset(seed=cfg.seed)
    agents = list(base.possible_agents)
    ab = base.abstraction
    learner = make_learner(learner_name, cfg.agents, grid.rows * grid.cols, rng)
    free = [ab.cell_index(c) for c in grid.free_cells]
    for i in range(cfg.agents):
        goal = ab.cell_index(base.goals[i])
        # exploring starts: the agent learns its way to the goal from every free cell, so
        # that a detour (around an agent parked at its goal, or where a shield pushed it)
        # has a value before the joint phase begins
        starts = [c for c in free if c != goal]
        train_solo(learner, i, ab.move, starts, goal, cfg.solo_episodes, cfg.max_steps, rng)
    result = RunResult(config=cfg, goals=tuple(base.goals))
    result.solo_seconds = time.perf_counter() - t0
    monitor = RuntimeMonitor(_monitor_spec(grid.to_text(), cfg.agents), ab)
    env: object = MonitoredParallelEnv(base, monitor)
    shielding = None
    if scheme is not None:
        shielding = make_shielding(scheme, ab, cfg.k)
        env = ShieldedParallelEnv(
            base, shielding, mode="substitute", penalty=cfg.penalty, monitor=monitor
        )
    for ep in range(cfg.episodes):
        t = time.perf_counter()
        ret, col, steps, arrived, inter = _episode(
            env, learner, agents, learn=True, seed=cfg.seed, penalty=cfg.penalty
        )
        seconds = time.perf_counter() - t
        viol = len(monitor.episode_violations)
        result.episodes.append(
            EpisodeRecord(ep, ret, col, steps, arrived, inter, seconds, violations=viol)
        )
    ret, col, steps, arrived, result.eval_interventions = _episode(
        env, learner, agents, learn=False, seed=cfg.seed, penalty=cfg.penalty
    )
    result.eval_return, result.eval_collisions = ret, col
    result.eval_violations = len(monitor.episode_violations)
    result.eval_steps, result.eval_arrived = steps, arrived
    if shielding is not None and supports(shielding, "counters"):
        result.shield_counters = dict(shielding.counters())
    result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------- many runs
class _Progress(RunBar[RunConfig]):
    """The progress bar of a gridworld sweep (:class:`~mbds_formal.marl.executor.RunBar`).

    Runs cost very different times (a centralized shield's run can take a hundred
    times an unshielded one), so the ETA sums, over the runs still to do, the mean
    cost of the finished runs of the same map and method (of the same method on
    another map when that map has none yet), divided by the workers. Until every
    method still to run has finished once, no ETA is shown.
    """

    def __init__(
        self, configs: Sequence[RunConfig], enabled: bool, jobs: int = 1, resumed: int = 0
    ) -> None:
        super().__init__(
            configs,
            enabled,
            jobs,
            groups=lambda c: ((c.map, c.method), c.method),
            label=lambda c: f"{c.map} {c.method} seed {c.seed}",
            resumed=resumed,
        )


def sweep(
    configs: Iterable[RunConfig],
    folder: Path | None,
    *,
    executor: Executor | None = None,
    resume: bool = False,
    progress: bool = True,
) -> SweepReport[RunConfig, RunResult]:
    """Run every configuration on ``executor`` (:func:`mbds_formal.marl.executor.run_sweep`),
    with a record per run in ``folder/runs`` (``resume``: keep the finished ones).

    Raises:
        ExperimentError: see :func:`~mbds_formal.marl.executor.run_sweep`.
    """
    ex = executor or Executor()

    def bar(todo: list[RunConfig], resumed: int) -> _Progress:
        return _Progress(todo, progress, ex.slots(), resumed)

    return run_sweep(
        configs, run_one, record_codec(), folder, executor=ex, resume=resume, progress=bar
    )


def run_experiment(
    configs: Iterable[RunConfig],
    *,
    jobs: int = 1,
    progress: bool = True,
    on_result: Callable[[RunResult], None] | None = None,
) -> list[RunResult]:
    """Run every configuration (in ``jobs`` worker processes); results in input order.

    Raises:
        ExperimentError: a run failed (the message names each failed run and its error).
    """
    ex = Executor(jobs=jobs)

    def bar(todo: list[RunConfig], resumed: int) -> _Progress:
        return _Progress(todo, progress, jobs, resumed)

    def seen(o: Outcome[RunConfig, RunResult]) -> None:
        if on_result and o.result is not None:
            on_result(o.result)

    report = run_sweep(
        configs, run_one, record_codec(), None, executor=ex, progress=bar, on_outcome=seen
    )
    if report.failures:
        raise ExperimentError(
            f"{len(report.failures)} of {len(report.outcomes)} runs failed: "
            + "; ".join(f"{_label(o.config)}: {o.error_type}: {o.error}" for o in report.failures)
        )
    return report.results


def _label(c: RunConfig) -> str:
    return f"{c.map} {c.method} seed {c.seed}"
