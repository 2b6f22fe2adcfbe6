"""The particle-world experiment (the paper's Table 1): DDPG and MADDPG with dynamic
shielding, reward shaping and the CBF filter on MPE spread and adversary.

One *run* is one (task, N, method, seed): a fresh learner
(:func:`~mbds_formal.marl.deep_loop.make_learner`, seeded with the seed), ``episodes``
training episodes (:func:`~mbds_formal.marl.deep_loop.train`), then the paper's testing
phase, ``test_runs`` episodes with exploration off and the shield or filter still on
where the method has one (:func:`~mbds_formal.marl.deep_loop.evaluate`). Methods, the
penalty, what the replay stores and how collisions are counted (the env's physics):
:mod:`mbds_formal.marl.deep_loop`.

Budgets (:data:`BUDGETS`). The learners' defaults are the original MADDPG code's: batch
1024, updates every 100 steps once the replay holds ``batch * 25`` = 25,600 transitions,
i.e. no update before episode 1024 of 25 steps. The paper gives no budget. For short
budgets the ``short`` preset keeps every other default (lr, gamma, tau, widths, clip)
and changes three numbers:

- ``batch_size`` 256: a quarter of the original, still 10 episodes of transitions;
- ``min_buffer`` ``batch * 4`` = 1024 transitions (41 episodes): the replay holds four
  batches before the first update, as the original's warm-up holds 25, so the first
  updates are not drawn from a handful of episodes;
- ``update_every`` 25: one update per 25-step episode instead of one per four; with a
  few hundred episodes the original schedule would give under a hundred updates.

``original`` is the learners' own defaults unchanged. ``--batch-size``, ``--warmup``
and ``--update-every`` override a preset; ``results.json`` records the preset's name
and every field of the learner config that ran (:attr:`MpeRunConfig.learner`).

Files (:func:`write_mpe_results`, :func:`read_mpe_results`): ``results.json`` (schema
:data:`MPE_SCHEMA`, one record per run with its full configuration, the training and
testing totals and the summary), ``episodes.csv`` (every training and testing episode,
with a ``phase`` column), ``summary.md`` (:func:`mpe_summary`) and, on request, one
figure per task and N (:func:`learning_curves`). :func:`mpe_doc` writes
``docs/results/mpe.md`` from a results folder: our Table 1 beside the paper's
(:data:`PAPER_TABLE1`) and each claim's verdict (:func:`claims`).

Statistics. The table's cells are the mean ± standard deviation over every testing
run of every seed (the paper's cells are over 10 testing runs). The claims are tested
with Welch's two-sided t-test (:func:`mbds_formal.marl.results.welch`) over the *seeds*
(each seed's mean over its testing runs is one sample: the testing runs of one trained
policy are not independent draws of the method), at :data:`~mbds_formal.marl.results.ALPHA`.

Needs ``torch`` (the ``learn`` extra) to run; reading results does not.
"""

from __future__ import annotations

import csv
import io
import json
import math
import multiprocessing
import queue as queue_mod
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.errors import ExperimentError, FormatError
from mbds_formal.fileio import atomic_write, read_json, read_text
from mbds_formal.marl.executor import Executor, Outcome, RecordCodec, SweepReport, run_sweep
from mbds_formal.marl.results import ALPHA, welch

__all__ = [
    "idle_share",
    "BUDGETS",
    "MPE_METHODS",
    "MPE_SCHEMA",
    "MPE_TASKS",
    "PAPER_TABLE1",
    "Claim",
    "MpeEpisode",
    "MpeRunConfig",
    "MpeRunResult",
    "claims",
    "claims_table",
    "is_mpe_results",
    "learner_config",
    "learning_curves",
    "mpe_doc",
    "beyond_section",
    "mpe_summary",
    "ours_vs_paper_table",
    "overhead_table",
    "parse_agents",
    "parse_list",
    "read_mpe_results",
    "record_codec",
    "run_mpe",
    "run_mpe_one",
    "sweep_mpe",
    "same_policies",
    "table_rows",
    "write_mpe_results",
]

MPE_SCHEMA = "mbds-mpe/1"
MPE_TASKS = ("spread", "adversary")
MPE_METHODS = (
    "maddpg+ds",
    "maddpg+safe",
    "ddpg+ds",
    "ddpg+safe",
    "maddpg+cbf",
    "maddpg",
    "ddpg",
    "maddpg+mbds",
    "ddpg+mbds",
)
"""The methods a run may have: the paper's five, the two unshielded controls, and the
model-based ``+mbds`` of the third experiment (:mod:`mbds_formal.marl.mbds_experiment`;
a run of those names its world model), all names of
:data:`mbds_formal.marl.deep_loop.DEEP_METHODS`."""
TABLE_METHODS = ("maddpg+ds", "maddpg+safe", "ddpg+ds", "ddpg+safe", "maddpg+cbf")

BUDGETS: dict[str, dict[str, Any]] = {
    "short": {"batch_size": 256, "min_buffer": 256 * 4, "update_every": 25},
    "original": {},
}
"""Config presets: fields of :class:`~mbds_formal.marl.deep.ActorCriticConfig` that
differ from its defaults (the module docstring says why)."""

# The paper's Table 1 (Xiao, Lyu & Dolan, "Model-based Dynamic Shielding for Safe and
# Efficient Multi-Agent Reinforcement Learning", AAMAS 2023; the LaTeX source in
# /work/shared/paper/000_c00812b0e73c6866.txt, table "table:mpe-rew-col", about line
# 375): testing-phase REW and COL, "mean and variance of results from 10 independent
# testing runs" (the ± is written as the variance in the caption; a COL of 0.0 has no ±).
# (task, N, method) -> (REW mean, REW ±, COL mean, COL ±).
PAPER_TABLE1: dict[tuple[str, int, str], tuple[float, float, float, float]] = {
    ("spread", 4, "maddpg+ds"): (-77, 8, 0.0, 0.0),
    ("spread", 4, "maddpg+safe"): (-84, 6, 1.3, 0.9),
    ("spread", 4, "ddpg+ds"): (-76, 8, 0.0, 0.0),
    ("spread", 4, "ddpg+safe"): (-82, 6, 0.9, 1.0),
    ("spread", 4, "maddpg+cbf"): (-75, 6, 0.0, 0.0),
    ("spread", 8, "maddpg+ds"): (-112, 10, 0.0, 0.0),
    ("spread", 8, "maddpg+safe"): (-119, 9, 10.0, 2.2),
    ("spread", 8, "ddpg+ds"): (-113, 10, 0.0, 0.0),
    ("spread", 8, "ddpg+safe"): (-125, 13, 7.7, 1.9),
    ("spread", 8, "maddpg+cbf"): (-118, 12, 0.0, 0.0),
    ("spread", 12, "maddpg+ds"): (-129, 9, 0.0, 0.0),
    ("spread", 12, "maddpg+safe"): (-141, 9, 38.2, 6.6),
    ("spread", 12, "ddpg+ds"): (-129, 11, 0.0, 0.0),
    ("spread", 12, "ddpg+safe"): (-151, 14, 26.5, 6.5),
    ("spread", 12, "maddpg+cbf"): (-138, 11, 0.0, 0.0),
    ("adversary", 4, "maddpg+ds"): (-25, 3, 0.0, 0.0),
    ("adversary", 4, "maddpg+safe"): (-30, 4, 1.1, 0.8),
    ("adversary", 4, "ddpg+ds"): (-26, 3, 0.0, 0.0),
    ("adversary", 4, "ddpg+safe"): (-26, 3, 0.9, 1.3),
    ("adversary", 4, "maddpg+cbf"): (-23, 3, 0.0, 0.0),
    ("adversary", 8, "maddpg+ds"): (-1, 3, 0.0, 0.0),
    ("adversary", 8, "maddpg+safe"): (-5, 8, 6.8, 2.0),
    ("adversary", 8, "ddpg+ds"): (-2, 4, 0.0, 0.0),
    ("adversary", 8, "ddpg+safe"): (-11, 16, 5.5, 1.7),
    ("adversary", 8, "maddpg+cbf"): (-2, 5, 0.0, 0.0),
    ("adversary", 12, "maddpg+ds"): (21, 9, 0.0, 0.0),
    ("adversary", 12, "maddpg+safe"): (16, 8, 43.5, 10.6),
    ("adversary", 12, "ddpg+ds"): (23, 9, 0.0, 0.0),
    ("adversary", 12, "ddpg+safe"): (13, 11, 33.2, 10.9),
    ("adversary", 12, "maddpg+cbf"): (18, 8, 0.0, 0.0),
}


def parse_list(text: str, what: str, choices: Sequence[str]) -> list[str]:
    """``"a,b"`` -> ``["a", "b"]`` (lower case, each one of ``choices``).

    Raises:
        ExperimentError: an empty list or an unknown name.
    """
    out = [x.strip().lower() for x in text.split(",") if x.strip()]
    if not out:
        raise ExperimentError(f"no {what} given: use e.g. --{what} {','.join(choices[:2])}")
    for x in out:
        if x not in choices:
            raise ExperimentError(f"unknown {what[:-1]} {x!r}: choose from {', '.join(choices)}")
    return list(dict.fromkeys(out))


def parse_agents(text: str) -> list[int]:
    """``"4,8,12"`` -> ``[4, 8, 12]``.

    Raises:
        ExperimentError: not integers, or one below 2.
    """
    out = []
    for x in (y.strip() for y in text.split(",")):
        if not x:
            continue
        try:
            n = int(x)
        except ValueError:
            raise ExperimentError(f"--agents {text!r}: {x!r} is not an integer") from None
        if n < 2:
            raise ExperimentError(f"--agents {n}: the particle worlds need N >= 2 agents")
        out.append(n)
    if not out:
        raise ExperimentError("no agents given: use e.g. --agents 4,8,12")
    return list(dict.fromkeys(out))


def learner_config(budget: str, **overrides: int | None) -> dict[str, Any]:
    """Every field of the learner config a run with ``budget`` (a :data:`BUDGETS` name)
    and the ``overrides`` that are not ``None`` uses, as JSON values.

    Raises:
        ExperimentError: an unknown budget or a value the config refuses.
    """
    from mbds_formal.marl.deep import ActorCriticConfig

    if budget not in BUDGETS:
        raise ExperimentError(f"unknown budget {budget!r}: choose from {', '.join(BUDGETS)}")
    values = dict(BUDGETS[budget])
    values.update({k: v for k, v in overrides.items() if v is not None})
    cfg = ActorCriticConfig(**values)  # refuses bad values with an ExperimentError
    out = asdict(cfg)
    out["hidden"] = list(cfg.hidden)
    out["min_buffer"] = cfg.warmup  # the resolved warm-up, not ``None``
    return out


# ---------------------------------------------------------------- records
@dataclass(frozen=True)
class MpeRunConfig:
    """What one run does.

    Attributes:
        task: ``spread`` or ``adversary``.
        agents: ``N``.
        method: one of :data:`MPE_METHODS`.
        seed: seeds the learner and every episode's env reset.
        episodes: training episodes.
        test_runs: testing-phase episodes (the paper: 10).
        max_cycles: steps per episode (mpe2's default 25).
        k: the dynamic shield's look-ahead.
        penalty: the paper's ``p`` (:mod:`mbds_formal.marl.deep_loop`).
        brake: the env's brake action (the paper's setting).
        budget: the :data:`BUDGETS` preset the learner config started from.
        learner: every field of the learner's config (:func:`learner_config`).
        model: ``+mbds``: the world model file the shield's abstraction is learned from
            (``""`` for the other methods).
        model_sha256: the SHA-256 of that model's weights (its sidecar's), so that a run
            id changes with the model and a run refuses a model file that changed.
        spawn_scale: start states in mpe2's ``[-1, 1]^2`` scaled by this (1: the paper's
            setting; ``--spawn grow``:
            :func:`~mbds_formal.envs.particles.growing_spawn`). Left out of the record
            at 1, so the runs of earlier sweeps keep their ids.
    """

    task: str = "spread"
    agents: int = 4
    method: str = "maddpg+ds"
    seed: int = 0
    episodes: int = 100
    test_runs: int = 10
    max_cycles: int = 25
    k: int = 2
    penalty: float = 1.0
    brake: bool = True
    budget: str = "short"
    learner: Mapping[str, Any] = field(default_factory=dict)
    model: str = ""
    model_sha256: str = ""
    spawn_scale: float = 1.0

    @property
    def key(self) -> tuple[str, int, str, int]:
        return (self.task, self.agents, self.method, self.seed)


@dataclass
class MpeEpisode:
    """One training episode or testing run (from
    :class:`~mbds_formal.marl.deep_loop.EpisodeStats`, without the losses)."""

    phase: str
    episode: int
    env_seed: int
    reward: float
    reward_per_agent: float
    penalties: float
    collisions: int
    interventions: int
    shield_failures: int
    shield_seconds: float
    steps: int
    updates: int
    seconds: float
    collision_steps: int = -1
    """Steps after which some pair touched (``-1``: not recorded, in files written before
    this field existed)."""
    proposed_idle: int = -1
    """Agent-steps whose proposal was stay or brake (``-1``: not recorded, before
    2026-12-23; :class:`~mbds_formal.marl.deep_loop.EpisodeStats`)."""
    executed_idle: int = -1
    """Agent-steps whose executed action was stay or brake (``-1``: not recorded)."""


@dataclass
class MpeRunResult:
    """A finished run: its configuration, its training episodes and its testing runs."""

    config: MpeRunConfig
    train: list[MpeEpisode] = field(default_factory=list)
    test: list[MpeEpisode] = field(default_factory=list)
    train_seconds: float = 0.0
    test_seconds: float = 0.0
    seconds: float = 0.0

    @property
    def test_reward(self) -> float:
        """Mean testing-run reward (the env's rewards, summed over agents and steps)."""
        return float(np.mean([e.reward for e in self.test])) if self.test else math.nan

    @property
    def test_collisions(self) -> float:
        """Mean collisions per testing run."""
        return float(np.mean([e.collisions for e in self.test])) if self.test else math.nan

    @property
    def train_collisions(self) -> int:
        return sum(e.collisions for e in self.train)

    @property
    def shield_ms_per_step(self) -> float:
        """Milliseconds in the shield or filter per training step (NaN without one)."""
        steps = sum(e.steps for e in self.train)
        secs = sum(e.shield_seconds for e in self.train)
        if not steps or not _shielded(self.config.method):
            return math.nan
        return 1000.0 * secs / steps


def penalties(results: Sequence[MpeRunResult]) -> str:
    """The penalties p of the runs, as the docs name them (``1``, or ``0, 1``)."""
    return ", ".join(sorted({f"{r.config.penalty:g}" for r in results}))


def idle_share(rs: Sequence[MpeRunResult], which: str = "proposed") -> float:
    """The fraction of testing agent-steps of ``rs`` whose ``which`` (``proposed`` or
    ``executed``) action was idle, stay or brake (NaN where not recorded)."""
    eps = [e for r in rs for e in r.test]
    counts = [getattr(e, f"{which}_idle") for e in eps]
    if not eps or any(c < 0 for c in counts):
        return math.nan
    agent_steps = sum(e.steps * r.config.agents for r in rs for e in r.test)
    return sum(counts) / max(1, agent_steps)


def _shielded(method: str) -> bool:
    return method.endswith(("+ds", "+cbf", "+mbds"))


def _episode(phase: str, s: Any) -> MpeEpisode:
    return MpeEpisode(
        phase,
        int(s.episode),
        int(s.seed),
        float(s.reward),
        float(s.reward_per_agent),
        float(s.penalties),
        int(s.collisions),
        int(s.interventions),
        int(s.shield_failures),
        float(s.shield_seconds),
        int(s.steps),
        int(s.updates),
        float(s.seconds),
        int(s.collision_steps),
        int(s.proposed_idle),
        int(s.executed_idle),
    )


# ---------------------------------------------------------------- running
_QUEUE: Any = None
"""The progress queue of a worker process (set by :func:`_init_worker`)."""


def _init_worker(q: Any) -> None:
    global _QUEUE
    _QUEUE = q


def run_mpe_one(
    cfg: MpeRunConfig, index: int = 0, progress: Callable[[int, str, int], None] | None = None
) -> MpeRunResult:
    """Train and test one configuration; ``progress(index, phase, episode)`` after each
    episode (without, in a local worker process, ``(cfg.key, phase, episode)`` goes to the
    parent's progress queue; on Ray, nowhere).

    Raises:
        ExperimentError: a bad method, task or number.
    """
    from mbds_formal.marl.ddpg import DDPGConfig
    from mbds_formal.marl.deep_loop import evaluate, make_learner, train
    from mbds_formal.marl.maddpg import MADDPGConfig

    if progress is None and _QUEUE is not None:
        q, key = _QUEUE, cfg.key

        def progress(i: int, phase: str, e: int) -> None:
            q.put((key, phase, e))

    cls = MADDPGConfig if cfg.method.startswith("maddpg") else DDPGConfig
    values: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in cfg.learner.items()
    }
    lcfg = cls(**values)
    common: dict[str, Any] = dict(
        max_cycles=cfg.max_cycles,
        k=cfg.k,
        penalty=cfg.penalty,
        brake=cfg.brake,
        spawn_scale=cfg.spawn_scale,
    )
    if cfg.model:
        from mbds_formal.models.files import load_model, weights_sha256

        model = load_model(cfg.model)
        have = weights_sha256(cfg.model)
        if cfg.model_sha256 and have != cfg.model_sha256:
            raise ExperimentError(
                f"{cfg.model} changed since the sweep was planned (weights SHA-256 {have[:12]}, "
                f"not {cfg.model_sha256[:12]}): start a new sweep"
            )
        common["model"] = model
    t0 = time.perf_counter()
    learner = make_learner(cfg.method, cfg.task, cfg.agents, cfg.seed, config=lcfg, brake=cfg.brake)
    tick = (lambda phase: lambda s: progress(index, phase, s.episode)) if progress else None
    stats = train(
        cfg.method,
        cfg.task,
        cfg.agents,
        cfg.seed,
        cfg.episodes,
        learner=learner,
        progress=tick("train") if tick else None,
        **common,
    )
    t1 = time.perf_counter()
    tests = evaluate(
        learner,
        cfg.method,
        cfg.task,
        cfg.agents,
        cfg.seed,
        cfg.test_runs,
        progress=tick("test") if tick else None,
        **common,
    )
    t2 = time.perf_counter()
    return MpeRunResult(
        config=cfg,
        train=[_episode("train", s) for s in stats],
        test=[_episode("test", s) for s in tests],
        train_seconds=t1 - t0,
        test_seconds=t2 - t1,
        seconds=t2 - t0,
    )


def _clock(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


class _Progress:
    """One line on stderr: runs done, episodes done (training and testing) over all
    runs, elapsed, an ETA, and the runs in flight with their episode.

    The ETA counts episodes: each (task, N, method) costs what its finished episodes
    cost per episode; a group with none yet borrows the per-episode cost of the same
    N's other methods, or another N's scaled by ``(N / N')^2``. In a worker process a
    run's first episode is timed from when the parent first hears of the run."""

    def __init__(
        self,
        cfgs: Sequence[MpeRunConfig],
        enabled: bool,
        jobs: int,
        resumed: int = 0,
        timed_starts: bool = True,
    ) -> None:
        self.cfgs, self.enabled, self.jobs = list(cfgs), enabled, max(1, jobs)
        self.index = {c.key: i for i, c in enumerate(self.cfgs)}
        self.failed, self.resumed, self.timed_starts = 0, resumed, timed_starts
        self.t0 = time.perf_counter()
        self.total_eps = sum(c.episodes + c.test_runs for c in cfgs)
        self.done_eps = 0
        self.done_runs = 0
        self.at: dict[int, tuple[str, int]] = {}
        self.last: dict[int, float] = {}
        self.cost: dict[tuple[str, int, str], list[float]] = {}
        self.left = {i: c.episodes + c.test_runs for i, c in enumerate(cfgs)}
        self.began: dict[int, float] = {}
        self.shown = 0.0

    def episode(self, i: int, phase: str, e: int) -> None:
        now = time.perf_counter()
        c = self.cfgs[i]
        dt = now - self.last.get(i, self.began.setdefault(i, now))
        self.last[i] = now
        self.cost.setdefault((c.task, c.agents, c.method), []).append(max(dt, 0.0))
        self.done_eps += 1
        self.left[i] -= 1
        self.at[i] = (phase, e)
        self.draw()

    def start(self, i: int) -> None:
        self.began[i] = time.perf_counter()

    def run_done(self, i: int, failed: bool = False) -> None:
        self.done_runs += 1
        self.failed += failed
        self.at.pop(i, None)
        self.left[i] = 0
        self.draw(force=True)

    def put(self, item: tuple[tuple[str, int, str, int], str, int]) -> None:
        """An episode of the run with key ``item[0]`` (the worker's queue message)."""
        key, phase, e = item
        if key in self.index:
            self.episode(self.index[key], phase, e)

    # the sweep's progress protocol (:class:`mbds_formal.marl.executor.SweepProgress`)
    def started(self, i: int) -> None:
        if self.timed_starts:  # in this process: a run starts when it is handed over
            self.start(i)

    def finished(self, i: int, outcome: Any) -> None:
        self.run_done(i, bool(outcome.failed))

    def eta(self) -> float | None:
        total = 0.0
        for i, n in self.left.items():
            if not n:
                continue
            c = self.cfgs[i]
            seen = self.cost.get((c.task, c.agents, c.method))
            if seen:
                total += n * float(np.mean(seen))
                continue
            same_n = [x for (_, a, _), xs in self.cost.items() if a == c.agents for x in xs]
            if same_n:
                total += n * float(np.mean(same_n))
                continue
            # no episode of this N yet: another N's cost, scaled by (N / N')^2 (pairs of
            # agents: the shield's and the start-state check's work), as a first guess
            other = [(a, x) for (_, a, _), xs in self.cost.items() for x in xs]
            if not other:
                return None
            total += n * float(np.mean([x * (c.agents / a) ** 2 for a, x in other]))
        return total / self.jobs

    def draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self.shown < 0.5:
            return
        self.shown = now
        eta = self.eta()
        shown = "ETA after the first episode" if eta is None else f"ETA {_clock(eta)}"
        width = 20
        frac = self.done_eps / self.total_eps if self.total_eps else 1.0
        fill = int(width * frac)
        bar = "#" * fill + "-" * (width - fill)
        running = " ".join(
            f"{self.cfgs[i].task[:3]}{self.cfgs[i].agents} {self.cfgs[i].method} "
            f"s{self.cfgs[i].seed} {ph} {e + 1}"
            for i, (ph, e) in sorted(self.at.items())[:2]
        )
        extra = f" {self.failed} failed" if self.failed else ""
        extra += f" ({self.resumed} resumed)" if self.resumed else ""
        sys.stderr.write(
            f"\r[{bar}] {self.done_runs}/{len(self.cfgs)} runs{extra} {self.done_eps}/"
            f"{self.total_eps} episodes  {_clock(now - self.t0)}  {shown:<30} {running[:70]:<70}"
        )
        if self.done_runs == len(self.cfgs):
            sys.stderr.write("\n")
        sys.stderr.flush()


def _mpe_task(cfg: MpeRunConfig) -> MpeRunResult:
    """One run, as the executor calls it (episodes to :data:`_QUEUE` where it is set)."""
    return run_mpe_one(cfg)


def _costliest_first(c: MpeRunConfig) -> int:
    # the costliest runs first (most agents, most episodes), so that no long run is left
    # alone at the end; the results keep the input order
    return -c.agents * c.episodes


def sweep_mpe(
    configs: Sequence[MpeRunConfig],
    folder: Path | None,
    *,
    executor: Executor | None = None,
    resume: bool = False,
    progress: bool = True,
    on_outcome: Callable[[Outcome[MpeRunConfig, MpeRunResult]], None] | None = None,
) -> SweepReport[MpeRunConfig, MpeRunResult]:
    """Run every configuration on ``executor`` (:func:`mbds_formal.marl.executor.run_sweep`),
    with a record per run in ``folder/runs`` (``resume``: keep the finished ones).

    The progress bar counts episodes where the runs run in this machine's processes (the
    local executor); on Ray it counts finished runs only (a run's episodes stay in its
    worker: forwarding each one would cost a remote call per episode).

    Raises:
        ExperimentError: see :func:`~mbds_formal.marl.executor.run_sweep`.
    """
    global _QUEUE
    ex = executor or Executor()
    if ex.kind == "local" and ex.mp_context is None:
        # spawn: fresh interpreters (no torch state forked from the parent)
        ex = replace(ex, mp_context="spawn")
    holder: list[_Progress] = []
    worker_init = None
    poll = None
    pool = ex.kind == "local" and ex.jobs > 1 and len(configs) > 1
    if ex.kind == "ray":
        from mbds_formal.marl.executor import RunBar

        def bar(todo: list[MpeRunConfig], resumed: int) -> Any:
            return RunBar(
                todo,
                progress,
                ex.slots(),
                groups=lambda c: ((c.task, c.agents, c.method), (c.agents, c.method), c.agents),
                label=lambda c: f"{c.task} N={c.agents} {c.method} seed {c.seed}",
                resumed=resumed,
            )

    else:

        def bar(todo: list[MpeRunConfig], resumed: int) -> Any:
            holder.append(_Progress(todo, progress, ex.jobs, resumed, timed_starts=not pool))
            return holder[0]

    if pool:
        q = multiprocessing.get_context(ex.mp_context).Queue()
        worker_init = (_init_worker, (q,))

        def poll() -> None:
            if holder:
                _drain(q, holder[0])

    class _Direct:  # in this process: the episodes go straight to the bar
        def put(self, item: Any) -> None:
            if holder:
                holder[0].put(item)

    in_process = ex.kind == "local" and not pool
    if in_process:
        _QUEUE = _Direct()
    try:
        return run_sweep(
            configs,
            _mpe_task,
            record_codec(),
            folder,
            executor=ex,
            resume=resume,
            progress=bar,
            on_outcome=on_outcome,
            priority=_costliest_first,
            worker_init=worker_init,
            poll=poll,
        )
    finally:
        if in_process:
            _QUEUE = None


def run_mpe(
    configs: Sequence[MpeRunConfig],
    *,
    jobs: int = 1,
    progress: bool = True,
    on_result: Callable[[MpeRunResult], None] | None = None,
) -> list[MpeRunResult]:
    """Run every configuration (in ``jobs`` worker processes, each run in one); results in
    input order. A run's numbers do not depend on ``jobs`` (every run is seeded alone and
    torch runs with one thread, deterministically: :mod:`mbds_formal.marl.deep_loop`).

    Raises:
        ExperimentError: a run failed (the message names each failed run and its error).
    """

    def seen(o: Outcome[MpeRunConfig, MpeRunResult]) -> None:
        if on_result and o.result is not None:
            on_result(o.result)

    report = sweep_mpe(
        configs, None, executor=Executor(jobs=jobs), progress=progress, on_outcome=seen
    )
    if report.failures:
        raise ExperimentError(
            f"{len(report.failures)} of {len(report.outcomes)} runs failed: "
            + "; ".join(f"{_label(o.config)}: {o.error_type}: {o.error}" for o in report.failures)
        )
    return report.results


def _drain(q: Any, bar: _Progress) -> None:
    while True:
        try:
            item = q.get_nowait()
        except queue_mod.Empty:
            return
        bar.put(item)


# ---------------------------------------------------------------- tables and claims
def _groups(results: Sequence[MpeRunResult]) -> dict[tuple[str, int, str], list[MpeRunResult]]:
    g: dict[tuple[str, int, str], list[MpeRunResult]] = {}
    for r in results:
        g.setdefault((r.config.task, r.config.agents, r.config.method), []).append(r)
    return g


def _ms(xs: Sequence[float]) -> tuple[float, float]:
    a = np.asarray([x for x in xs if not math.isnan(x)], dtype=float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def table_rows(results: Sequence[MpeRunResult]) -> list[dict[str, Any]]:
    """One row per (task, N, method): testing-phase REW and COL (mean, std over every
    testing run of every seed), seeds, testing runs, training collisions (mean over
    seeds), interventions, shield ms per step and seconds per run."""
    rows = []
    for (task, n, method), rs in _groups(results).items():
        rew = [e.reward for r in rs for e in r.test]
        col = [float(e.collisions) for r in rs for e in r.test]
        rows.append(
            {
                "task": task,
                "agents": n,
                "method": method,
                "seeds": len(rs),
                "test_runs": len(rew),
                "rew": _ms(rew),
                "col": _ms(col),
                "train_collisions": _ms([float(r.train_collisions) for r in rs]),
                "train_interventions": _ms(
                    [float(sum(e.interventions for e in r.train)) for r in rs]
                ),
                "shield_failures": sum(e.shield_failures for r in rs for e in r.train + r.test),
                "shield_ms_per_step": _ms([r.shield_ms_per_step for r in rs]),
                "seconds": _ms([r.seconds for r in rs]),
                "episodes": sorted({r.config.episodes for r in rs}),
            }
        )
    return rows


def _f(ms: tuple[float, float], d: int = 1) -> str:
    m, s = ms
    return "–" if math.isnan(m) else f"{m:.{d}f} ± {s:.{d}f}"


def ours_vs_paper_table(results: Sequence[MpeRunResult]) -> str:
    """Markdown: every (task, N, method), our REW and COL beside the paper's."""
    head = (
        "| task | N | method | REW ours | REW paper | COL ours | COL paper | runs ours "
        "(seeds × tests) | COL in training (per seed) |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for row in sorted(table_rows(results), key=_row_order):
        key = (row["task"], row["agents"], row["method"])
        p = PAPER_TABLE1.get(key)
        prew = f"{p[0]:g} ± {p[1]:g}" if p else "–"
        pcol = ("0.0" if p[2] == 0 and p[3] == 0 else f"{p[2]:.1f} ± {p[3]:.1f}") if p else "–"
        lines.append(
            f"| {row['task']} | {row['agents']} | {row['method'].upper()} | {_f(row['rew'])} | "
            f"{prew} | {_f(row['col'], 2)} | {pcol} | {row['test_runs']} "
            f"({row['seeds']} × {row['test_runs'] // max(1, row['seeds'])}) | "
            f"{_f(row['train_collisions'])} |"
        )
    return head + "\n".join(lines) + "\n"


def _row_order(row: Mapping[str, Any]) -> tuple[int, int, int]:
    t = MPE_TASKS.index(row["task"]) if row["task"] in MPE_TASKS else 9
    m = MPE_METHODS.index(row["method"]) if row["method"] in MPE_METHODS else 99
    return (t, int(row["agents"]), m)


@dataclass(frozen=True)
class Claim:
    """One check of a paper claim in one setting.

    Attributes:
        claim: the claim's letter and words.
        setting: where (task, N, methods).
        detail: the numbers compared.
        p: Welch's two-sided p-value, or ``None`` (``detail`` says why).
        verdict: ``holds``, ``does not hold``, ``within noise``, or ``n/a`` (fewer than
            two seeds on a side: no test).
    """

    claim: str
    setting: str
    detail: str
    p: float | None
    verdict: str


def _seed_means(rs: Sequence[MpeRunResult], what: str) -> list[float]:
    return [r.test_reward if what == "rew" else r.test_collisions for r in rs]


def _directional(xa: Sequence[float], xb: Sequence[float]) -> tuple[float | None, str, str]:
    """Welch's test of ``mean(a) > mean(b)``: (p, verdict, note)."""
    p, _, note = welch(list(xa), list(xb))
    ma, mb = float(np.mean(xa)), float(np.mean(xb))
    if p is None:
        if note.startswith("no variance") and ma != mb:
            return None, "holds" if ma > mb else "does not hold", note
        if note.startswith("no variance"):
            return None, "within noise", note
        return None, "n/a", note
    if p >= ALPHA:
        return p, "within noise", ""
    return p, "holds" if ma > mb else "does not hold", ""


def claims(results: Sequence[MpeRunResult]) -> list[Claim]:
    """The paper's claims, each checked per setting (module docstring: Welch over seeds):

    (a) DS and CBF have zero collisions, in training and testing (a count by the env's
        physics; the p-value is Welch's test of the +Safe run's testing collisions
        being above the shielded one's);
    (b) DS earns more testing reward than +Safe, per learner, task and N;
    (c) the reward gap MADDPG+DS − MADDPG+CBF widens with N: the per-seed gaps at the
        largest N against those at the smallest;
    (d) +Safe's testing collisions grow with N (largest N against smallest).
    """
    g = _groups(results)
    out: list[Claim] = []
    tasks = [t for t in MPE_TASKS if any(k[0] == t for k in g)]
    for task in tasks:
        ns = sorted({k[1] for k in g if k[0] == task})
        for n in ns:
            for m in ("maddpg+ds", "ddpg+ds", "maddpg+cbf"):
                rs = g.get((task, n, m))
                if not rs:
                    continue
                train_c = sum(r.train_collisions for r in rs)
                test_c = sum(e.collisions for r in rs for e in r.test)
                safe = g.get((task, n, f"{m.split('+')[0]}+safe"))
                p: float | None = None
                extra = ""
                if safe:
                    p, _, note = welch(_seed_means(safe, "col"), _seed_means(rs, "col"))
                    extra = f"; vs {m.split('+')[0].upper()}+SAFE's testing COL " + (
                        f"{np.mean(_seed_means(safe, 'col')):.2f}" + (f" ({note})" if note else "")
                    )
                out.append(
                    Claim(
                        "(a) DS and CBF have 0 collisions",
                        f"{task} N={n} {m.upper()}",
                        f"{train_c} in training, {test_c} in testing over {len(rs)} seeds{extra}",
                        p,
                        "holds" if train_c == 0 and test_c == 0 else "does not hold",
                    )
                )
        for n in ns:
            for lrn in ("maddpg", "ddpg"):
                ds, sf = g.get((task, n, f"{lrn}+ds")), g.get((task, n, f"{lrn}+safe"))
                if not ds or not sf:
                    continue
                xa, xb = _seed_means(ds, "rew"), _seed_means(sf, "rew")
                p, verdict, note = _directional(xa, xb)
                out.append(
                    Claim(
                        "(b) DS earns more reward than +Safe",
                        f"{task} N={n} {lrn.upper()}",
                        f"REW {np.mean(xa):.1f} vs {np.mean(xb):.1f} ({len(xa)} and {len(xb)} "
                        f"seeds)" + (f"; {note}" if note else ""),
                        p,
                        verdict,
                    )
                )
        gaps: dict[int, list[float]] = {}
        for n in ns:
            ds, cbf = g.get((task, n, "maddpg+ds")), g.get((task, n, "maddpg+cbf"))
            if ds and cbf:
                a = {r.config.seed: r.test_reward for r in ds}
                b = {r.config.seed: r.test_reward for r in cbf}
                gaps[n] = [a[s] - b[s] for s in sorted(set(a) & set(b))]
        if len(gaps) >= 2:
            lo, hi = min(gaps), max(gaps)
            p, verdict, note = _directional(gaps[hi], gaps[lo])
            curve = ", ".join(f"N={n}: {np.mean(v):+.1f}" for n, v in sorted(gaps.items()))
            out.append(
                Claim(
                    "(c) the MADDPG+DS − MADDPG+CBF reward gap widens with N",
                    f"{task} N={lo} vs N={hi}",
                    f"mean gap {curve} (per seed, paired by seed)" + (f"; {note}" if note else ""),
                    p,
                    verdict,
                )
            )
        for lrn in ("maddpg", "ddpg"):
            have = [n for n in ns if g.get((task, n, f"{lrn}+safe"))]
            if len(have) < 2:
                continue
            lo, hi = min(have), max(have)
            xa = _seed_means(g[(task, hi, f"{lrn}+safe")], "col")
            xb = _seed_means(g[(task, lo, f"{lrn}+safe")], "col")
            p, verdict, note = _directional(xa, xb)
            curve = ", ".join(
                f"N={n}: {np.mean(_seed_means(g[(task, n, f'{lrn}+safe')], 'col')):.2f}"
                for n in have
            )
            out.append(
                Claim(
                    "(d) +Safe's collisions grow with N",
                    f"{task} {lrn.upper()}+SAFE N={lo} vs N={hi}",
                    f"testing COL {curve}" + (f"; {note}" if note else ""),
                    p,
                    verdict,
                )
            )
    return out


def _pfmt(p: float | None) -> str:
    if p is None:
        return "n/a"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def claims_table(cs: Sequence[Claim]) -> str:
    head = "| claim | setting | numbers | p (Welch) | verdict |\n|---|---|---|---|---|\n"
    return (
        head
        + "\n".join(
            f"| {c.claim} | {c.setting} | {c.detail} | {_pfmt(c.p)} | {c.verdict} |" for c in cs
        )
        + "\n"
    )


def overhead_table(results: Sequence[MpeRunResult]) -> str:
    """Markdown: ms per training step in the shield (DS) or filter (CBF), per task and N."""
    head = (
        "| task | N | method | ms per step in the shield/filter (training) | "
        "s per run | shield failures |\n|---|---|---|---|---|---|\n"
    )
    lines = [
        f"| {r['task']} | {r['agents']} | {r['method'].upper()} | "
        f"{_f(r['shield_ms_per_step'], 2)} | {_f(r['seconds'], 0)} | {r['shield_failures']} |"
        for r in sorted(table_rows(results), key=_row_order)
        if _shielded(r["method"])
    ]
    return head + "\n".join(lines) + "\n"


def mpe_summary(results: Sequence[MpeRunResult]) -> str:
    """``summary.md``: our table beside the paper's, the claims, the shield overhead."""
    return (
        "## Testing phase (REW, COL) beside the paper's Table 1\n\n"
        + ours_vs_paper_table(results)
        + "\n## The paper's claims (Welch's t-test over seeds)\n\n"
        + claims_table(claims(results))
        + "\n## Shield and filter time per step\n\n"
        + overhead_table(results)
    )


# ---------------------------------------------------------------- figures
_COLORS = {
    "maddpg+ds": "tab:blue",
    "ddpg+ds": "tab:cyan",
    "maddpg+safe": "tab:red",
    "ddpg+safe": "tab:orange",
    "maddpg+cbf": "tab:green",
    "maddpg": "tab:gray",
    "ddpg": "tab:brown",
}


def learning_curves(results: Sequence[MpeRunResult], task: str, agents: int) -> bytes:
    """PNG: per method, the training reward per episode (mean over seeds, a moving
    average over 10 episodes, ±1 std band over seeds) and the collisions accumulated
    during training."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = [r for r in results if r.config.task == task and r.config.agents == agents]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    by: dict[str, list[MpeRunResult]] = {}
    for r in rs:
        by.setdefault(r.config.method, []).append(r)
    first_update: int | None = None
    for method in sorted(by, key=lambda m: MPE_METHODS.index(m) if m in MPE_METHODS else 99):
        runs = by[method]
        n = min(len(r.train) for r in runs)
        if n == 0:
            continue
        x = np.arange(1, n + 1)
        rew = np.vstack([[e.reward for e in r.train[:n]] for r in runs])
        w = min(10, n)
        kernel = np.ones(w) / w
        smooth = np.vstack([np.convolve(row, kernel, mode="valid") for row in rew])
        xs = x[w - 1 :]
        col = np.vstack([np.cumsum([e.collisions for e in r.train[:n]]) for r in runs])
        firsts = [next((e.episode + 1 for e in r.train if e.updates), None) for r in runs]
        first_update = min((f for f in firsts if f is not None), default=first_update)
        for ax, ys, xx in ((axes[0], smooth, xs), (axes[1], col, x)):
            mean, dev = ys.mean(axis=0), ys.std(axis=0)
            color = _COLORS.get(method, "tab:gray")
            style = "--" if method.endswith("+cbf") else "-"  # on DS's line at 0 collisions
            ax.plot(xx, mean, style, label=method.upper(), lw=1.5, color=color)
            ax.fill_between(xx, mean - dev, mean + dev, color=color, alpha=0.15, lw=0)
    if first_update is not None:
        axes[0].axvline(first_update, color="k", lw=0.8, ls=":", label="first update")
    axes[0].set_title("training reward per episode (10-episode moving average)")
    axes[0].set_ylabel("env reward, summed over agents")
    axes[1].set_title("collisions during training (cumulative)")
    axes[1].set_ylabel("collisions so far")
    for ax in axes:
        ax.set_xlabel("training episode")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    seeds = sorted({len(v) for v in by.values()})
    fig.suptitle(f"MPE {task}, N = {agents}: mean over {'/'.join(map(str, seeds))} seeds, ±1 std")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


# ---------------------------------------------------------------- files
_CSV_HEAD = [
    "task",
    "agents",
    "method",
    "seed",
    *(f.name for f in fields(MpeEpisode)),
]


def _run_json(r: MpeRunResult) -> dict[str, Any]:
    c = asdict(r.config)
    c["learner"] = dict(r.config.learner)
    if r.config.spawn_scale == 1.0:
        del c["spawn_scale"]  # as in the run records (_config_json)
    return {
        "config": c,
        "train": {
            "episodes": len(r.train),
            "collisions": r.train_collisions,
            "interventions": sum(e.interventions for e in r.train),
            "shield_failures": sum(e.shield_failures for e in r.train),
            "updates": sum(e.updates for e in r.train),
            "reward_last_10pct": float(
                np.mean([e.reward for e in r.train[-max(1, len(r.train) // 10) :]])
            )
            if r.train
            else None,
            "shield_ms_per_step": None
            if math.isnan(r.shield_ms_per_step)
            else r.shield_ms_per_step,
            "seconds": r.train_seconds,
        },
        "test": {
            "runs": len(r.test),
            "reward": [e.reward for e in r.test],
            "collisions": [e.collisions for e in r.test],
            "collision_steps": [e.collision_steps for e in r.test],
            "interventions": [e.interventions for e in r.test],
            "proposed_idle": [e.proposed_idle for e in r.test],
            "executed_idle": [e.executed_idle for e in r.test],
            "seconds": r.test_seconds,
        },
        "seconds": r.seconds,
    }


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    return x


def write_mpe_results(
    results: Sequence[MpeRunResult],
    out: Path,
    *,
    figures: bool = False,
    meta: Mapping[str, Any] | None = None,
    summary: Callable[[Sequence[MpeRunResult]], str] | None = None,
    claims_json: list[dict[str, Any]] | None = None,
) -> list[Path]:
    """Write ``results.json``, ``episodes.csv``, ``summary.md`` and, with ``figures``, one
    ``{task}-N{agents}.png`` per task and N. ``meta`` (the command line, the machine) goes
    into ``results.json`` as it is. ``summary`` and ``claims_json`` replace Table 1's
    summary and claims (the model-based experiment has its own). Returns the files
    written."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(_CSV_HEAD)
    for r in results:
        c = r.config
        for e in [*r.train, *r.test]:
            row = [c.task, c.agents, c.method, c.seed]
            for f in fields(MpeEpisode):
                v = getattr(e, f.name)
                # floats in full (repr): the run records keep every digit, and a report
                # made from either must give the same numbers
                row.append(f"{v!r}" if isinstance(v, float) else v)
            w.writerow(row)
    p = out / "episodes.csv"
    atomic_write(buf.getvalue(), p)
    written.append(p)
    doc = {
        "schema": MPE_SCHEMA,
        "meta": dict(meta or {}),
        "runs": [_run_json(r) for r in results],
        "table": [_jsonable(row) for row in sorted(table_rows(results), key=_row_order)],
        "claims": claims_json
        if claims_json is not None
        else [_jsonable(asdict(c)) for c in claims(results)],
    }
    p = out / "results.json"
    atomic_write(json.dumps(doc, indent=1) + "\n", p)
    written.append(p)
    p = out / "summary.md"
    atomic_write((summary or mpe_summary)(results), p)
    written.append(p)
    if figures:
        for task, n in sorted({(r.config.task, r.config.agents) for r in results}):
            p = out / f"{task}-N{n}.png"
            atomic_write(learning_curves(results, task, n), p)
            written.append(p)
    return written


_CONFIG_FIELDS = {f.name for f in fields(MpeRunConfig)}


def is_mpe_results(folder: Path) -> bool:
    """Whether ``folder/results.json`` is an MPE experiment's (schema :data:`MPE_SCHEMA`)."""
    try:
        doc = json.loads((Path(folder) / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("schema") == MPE_SCHEMA


def read_mpe_results(folder: Path) -> tuple[list[MpeRunResult], dict[str, Any]]:
    """Read back what :func:`write_mpe_results` wrote: the runs (configurations from
    ``results.json``, every episode from ``episodes.csv``) and ``meta``.

    Raises:
        FormatError: a missing or unreadable file, another schema, a missing or mistyped
            field, a truncated ``episodes.csv``; the message names the file (and line).
    """
    path = Path(folder) / "results.json"
    file = str(path)
    doc = read_json(path, "the results")
    if not isinstance(doc, dict) or doc.get("schema") != MPE_SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else None
        raise FormatError(f"schema {found!r}, not {MPE_SCHEMA!r}", file=file)
    runs: dict[tuple[str, int, str, int], MpeRunResult] = {}
    for n, entry in enumerate(doc.get("runs") or [], start=1):
        try:
            c = dict(entry["config"])
            unknown = set(c) - _CONFIG_FIELDS
            if unknown:
                raise FormatError(
                    f"run {n}: unknown configuration field(s) {', '.join(sorted(unknown))}",
                    file=file,
                )
            cfg = MpeRunConfig(**c)
            r = MpeRunResult(
                cfg,
                train_seconds=float(entry["train"]["seconds"]),
                test_seconds=float(entry["test"]["seconds"]),
                seconds=float(entry["seconds"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise FormatError(f"run {n}: a missing or mistyped field ({e})", file=file) from None
        if cfg.key in runs:
            raise FormatError(f"run {n}: a second run of {cfg.key}", file=file)
        runs[cfg.key] = r
    cpath = Path(folder) / "episodes.csv"
    try:
        text = read_text(cpath, "an MPE experiment's episodes.csv")
    except OSError as e:
        raise FormatError(f"cannot read the episodes: {e.strerror or e}", file=str(cpath)) from None
    reader = csv.reader(io.StringIO(text))
    head = next(reader, None)
    # older files: before the idle counts (-2), before collision_steps (-3)
    if head not in (_CSV_HEAD, _CSV_HEAD[:-2], _CSV_HEAD[:-3]):
        raise FormatError("not an MPE experiment's episodes.csv header", file=str(cpath), line=1)
    kinds = {f.name: f.type for f in fields(MpeEpisode)}
    for line, row in enumerate(reader, start=2):
        if len(row) != len(head):
            raise FormatError(
                f"expected {len(head)} columns, found {len(row)}", file=str(cpath), line=line
            )
        try:
            key = (row[0], int(row[1]), row[2], int(row[3]))
            vals: dict[str, Any] = {}
            for name, text_v in zip(head[4:], row[4:], strict=True):
                kind = kinds[name]
                vals[name] = (
                    text_v if kind == "str" else int(text_v) if kind == "int" else float(text_v)
                )
        except ValueError as e:
            raise FormatError(
                f"a value is not a number ({e})", file=str(cpath), line=line
            ) from None
        run = runs.get(key)
        if run is None or vals["phase"] not in ("train", "test"):
            raise FormatError(
                f"an episode of {key} (phase {vals['phase']!r}) that results.json has no run for",
                file=str(cpath),
                line=line,
            )
        (run.train if vals["phase"] == "train" else run.test).append(MpeEpisode(**vals))
    for key, run in runs.items():
        if len(run.train) != run.config.episodes or len(run.test) != run.config.test_runs:
            raise FormatError(
                f"{key}: {len(run.train)} training and {len(run.test)} testing episodes, "
                f"expected {run.config.episodes} and {run.config.test_runs} (a truncated file?)",
                file=str(cpath),
            )
    return list(runs.values()), dict(doc.get("meta") or {})


# ---------------------------------------------------------------- the results doc
def same_policies(results: Sequence[MpeRunResult]) -> str:
    """Markdown: per task and N, the testing interventions of the shielded methods, and
    whether MADDPG+DS and DDPG+DS earned the same reward in every testing run of the same
    seed (the testing runs share their start states, so equal rewards run by run mean the
    two greedy policies executed the same motion)."""
    g = _groups(results)
    head = (
        "| task | N | testing interventions per run (MADDPG+DS, DDPG+DS, MADDPG+CBF) | "
        "MADDPG+DS and DDPG+DS equal in every testing run | idle proposals per testing "
        "agent-step (MADDPG+DS, DDPG+DS, MADDPG+CBF, MADDPG+SAFE) |\n|---|---|---|---|---|\n"
    )
    lines = []
    for task, n in sorted({(k[0], k[1]) for k in g}, key=lambda k: (MPE_TASKS.index(k[0]), k[1])):
        inter = []
        for m in ("maddpg+ds", "ddpg+ds", "maddpg+cbf"):
            rs = g.get((task, n, m), [])
            vals = [float(e.interventions) for r in rs for e in r.test]
            inter.append(f"{np.mean(vals):.2f}" if vals else "–")
        idle = []
        for m in ("maddpg+ds", "ddpg+ds", "maddpg+cbf", "maddpg+safe"):
            share = idle_share(g.get((task, n, m), []))
            idle.append("–" if math.isnan(share) else f"{100 * share:.0f}%")
        a = {r.config.seed: [e.reward for e in r.test] for r in g.get((task, n, "maddpg+ds"), [])}
        b = {r.config.seed: [e.reward for e in r.test] for r in g.get((task, n, "ddpg+ds"), [])}
        both = sorted(set(a) & set(b))
        same = sum(np.allclose(a[s], b[s], rtol=0, atol=1e-9) for s in both)
        lines.append(
            f"| {task} | {n} | {', '.join(inter)} | "
            + (f"{same} of {len(both)} seeds" if both else "–")
            + f" | {', '.join(idle)} |"
        )
    return (
        "Where the two DS learners earn the same reward in every testing run of a seed, their"
        " greedy policies made the same moves from the same start states although the two"
        " learners trained different critics; with no testing intervention either, the"
        " likeliest reading is that both collapsed to a motion the shield never has to"
        " replace (braking or standing still): the penalty p on every replaced proposal"
        " makes that the safest bet early in training (the conservative behaviour the paper"
        " evaluates in its gridworld). The last column measures it: the share of testing"
        " agent-steps whose *proposal* was stay or brake (– where the run predates the"
        " count). Read the DS rewards of the table with this in mind.\n\n"
        + head
        + "\n".join(lines)
        + "\n"
    )


def _ran_on(meta: Mapping[str, Any]) -> str:
    """Which executor ran the sweep, for the results doc (results written before there
    were executors ran on the local one)."""
    ex = str(meta.get("executor") or "local")
    if ex.startswith("local"):
        return f"with the local executor (`--jobs {meta.get('jobs', '?')}`)"
    return f"on {ex} (`--executor ray`)"


def beyond_section(
    beyond: tuple[Sequence[MpeRunResult], Mapping[str, Any], str] | None,
    figures: str | None,
) -> str:
    """The doc's section on the rows beyond the paper's N (:func:`mpe_doc`)."""
    if not beyond or not beyond[0]:
        return (
            "These results have no N = 24 runs. mpe2's [-1, 1]² square cannot hold 24 agents"
            " apart by the collision distance plus the clearance (the env finds no safe"
            " start state in 100,001 draws). Run `mbds experiment mpe --task spread --agents"
            " 24 --methods maddpg+ds,maddpg+safe --spawn grow ... -o DIR` and pass DIR to"
            " `mbds report ... --beyond DIR`.\n"
        )
    results, meta, source = beyond
    scales = sorted({f"{r.config.spawn_scale:.2f}" for r in results})
    eps = sorted({r.config.episodes for r in results})
    seeds = sorted({len(v) for v in _groups(results).values()})
    cs = claims(results)
    parts = [
        f"From `{source}` (generated from its results.json and episodes.csv).\n",
        f"- Command: `{meta.get('command', '(not recorded)')}`",
        f"- Wall time {_clock(float(meta.get('wall_seconds', 0.0)))} {_ran_on(meta)}; "
        f"training episodes per run: {', '.join(map(str, eps))}; seeds per cell: "
        f"{', '.join(map(str, seeds))}; the learner config and budget as above.",
        f"- **Not the paper's start states.** mpe2's [-1, 1]² square cannot hold 24 agents"
        f" apart by the collision distance plus the clearance, so these runs spawn agents"
        f" and landmarks in mpe2's square scaled by s = {', '.join(scales)}"
        " (`--spawn grow`: s = max(1, 0.18 sqrt(N (N − 1))), which keeps the expected"
        " number of too-close pairs per draw about the same at every N). The agents are"
        " sparser than at N = 12 in the paper's square, and the landmarks farther apart:"
        " the rewards here are not comparable with the N ≤ 12 rows.\n",
        ours_vs_paper_table(results),
        "Claims within these runs (same tests as above; (c) and (d) need two values of N):\n",
        claims_table(cs) if cs else "(none: these runs have one method)\n",
        "Shield overhead per step, inside training:\n",
        overhead_table(results),
    ]
    if figures:
        for task, n in sorted({(r.config.task, r.config.agents) for r in results}):
            parts.append(f"![{task} N={n}]({figures}/{task}-N{n}.png)\n")
    return "\n".join(parts)


def mpe_doc(
    results: Sequence[MpeRunResult],
    meta: Mapping[str, Any],
    *,
    source: str,
    figures: str | None = None,
    beyond: tuple[Sequence[MpeRunResult], Mapping[str, Any], str] | None = None,
) -> str:
    """``docs/results/mpe.md``: generated from the results alone (``source``: the results
    folder it names; ``figures``: the folder of the figures, relative to the doc;
    ``beyond``: the results, meta and folder of a second sweep, the rows beyond the
    paper's N, in a section of their own)."""
    rows = table_rows(results)
    eps = sorted({r.config.episodes for r in results})
    seeds = sorted({len(v) for v in _groups(results).values()})
    budgets = sorted({r.config.budget for r in results})
    lcfg = results[0].config.learner if results else {}
    total = sum(r.seconds for r in results)
    cs = claims(results)

    def verdicts(letter: str) -> str:
        sel = [c for c in cs if c.claim.startswith(letter)]
        if not sel:
            return "not tested (it needs two values of N)"
        names = ("holds", "within noise", "does not hold", "n/a")
        counts = {v: sum(c.verdict == v for c in sel) for v in names}
        text = ", ".join(f"{v} in {n}" for v, n in counts.items() if n)
        return f"{text} of {len(sel)} settings"

    ds12 = [r for r in rows if r["method"].endswith("+ds") and r["agents"] == 12]
    cbf12 = [r for r in rows if r["method"].endswith("+cbf") and r["agents"] == 12]
    over = (
        "; ".join(
            f"{r['task']} {r['method'].upper()}: {_f(r['shield_ms_per_step'], 2)} ms"
            for r in ds12 + cbf12
        )
        or "no shielded run at N = 12 in these results"
    )
    top = max((r.config.agents for r in results), default=0)
    big = [r.seconds / max(1, r.config.episodes + r.config.test_runs) for r in results]
    big = [x for x, r in zip(big, results, strict=True) if r.config.agents == top]
    per_episode = (
        f"Here a run at N = {top} cost {np.mean(big):.2f} s per episode (training and testing,"
        " mean over its runs) in one worker process."
        if big
        else ""
    )
    parts = [
        "# MPE results: the paper's Table 1, re-measured\n",
        "<!-- generated by `mbds report "
        + source
        + " --doc docs/results/mpe.md` from results.json and episodes.csv; do not edit -->\n",
        "## What ran\n",
        f"- Command: `{meta.get('command', '(not recorded)')}`",
        f"- Machine: {meta.get('machine', '(not recorded)')}; wall time "
        f"{_clock(float(meta.get('wall_seconds', 0.0)))} {_ran_on(meta)}; "
        f"{_clock(total)} of run time summed over {len(results)} runs"
        + (
            f"; load average {meta['load_start']:.1f} at the start, {meta['load_end']:.1f} at"
            " the end (the cores were shared)."
            if "load_start" in meta and "load_end" in meta
            else "."
        ),
        f"- Training episodes per run: {', '.join(map(str, eps))}; seeds per cell: "
        f"{', '.join(map(str, seeds))}; testing runs per trained policy: "
        f"{', '.join(map(str, sorted({r.config.test_runs for r in results})))}; "
        f"{results[0].config.max_cycles if results else '?'} steps per episode.",
        f"- Learner config preset: `{', '.join(budgets)}` — "
        + ", ".join(f"{k} {v}" for k, v in lcfg.items())
        + ". The original MADDPG defaults (batch 1024, warm-up 25,600 transitions, an update"
        " every 100 steps) would make no update before training episode 1024; the `short`"
        " preset (batch 256, warm-up 4 batches = 1024 transitions, one update per episode,"
        " everything else the original's) is what fits this budget "
        "(`mbds_formal/marl/mpe_experiment.py`, `BUDGETS`).",
        f"- Penalty p = {penalties(results)},"
        f" look-ahead k = {', '.join(sorted({str(r.config.k) for r in results}))}, the brake"
        f" action {'on' if all(r.config.brake for r in results) else 'off in some runs'}."
        " The replay stores the *proposed* joint action with the penalised reward (why:"
        " `mbds_formal/marl/deep_loop.py`); +Safe subtracts p per collision, no shield.",
        "- **This is a short budget.** The paper does not state its own; its policies are"
        " trained far longer than ours. Our numbers say what these methods do after"
        f" {', '.join(map(str, eps))} episodes, not what they converge to.",
        "",
        "## Table 1: ours beside the paper's\n",
        "REW: the env's reward summed over agents and the episode's steps; COL: collisions"
        " (pairs of agents overlapping after a step, counted by the env's physics) per"
        " testing run. Ours: mean ± standard deviation over every testing run of every seed"
        " (exploration off, the shield or filter on). The paper's: over its 10 testing runs"
        " (its caption calls the ± the variance). `COL in training` is the sum over a run's"
        " training episodes, mean ± std over seeds.\n",
        ours_vs_paper_table(results),
        "## The paper's claims\n",
        "Welch's two-sided t-test (scipy) over seeds: each seed's mean over its testing runs"
        f" is one sample; a claim holds where p < {ALPHA} in its direction, is *within noise*"
        " where p ≥ "
        f"{ALPHA}, and does not hold where the difference is significant the other way (or, for"
        " (a), any collision was counted). (a) is a count; its p-value is that of +Safe's"
        " testing collisions against the shielded method's.\n",
        f"- (a) DS and CBF have 0 collisions: {verdicts('(a)')}.",
        f"- (b) DS earns more reward than +Safe: {verdicts('(b)')}.",
        f"- (c) the MADDPG+DS − MADDPG+CBF gap widens with N: {verdicts('(c)')}.",
        f"- (d) +Safe's collisions grow with N: {verdicts('(d)')}.\n",
        claims_table(cs),
        "## What the shielded policies do in testing\n",
        same_policies(results),
        "## Learning curves\n",
    ]
    if figures:
        for task, n in sorted({(r.config.task, r.config.agents) for r in results}):
            parts.append(f"![{task} N={n}]({figures}/{task}-N{n}.png)\n")
    parts += [
        "## Shield and filter overhead per step, inside training\n",
        f"At N = 12: {over}. (The time in `shield.step` and in abstracting the world, per"
        " training step, from `EpisodeStats.shield_seconds`; the target is at most 1 ms per"
        " step for DS at N = 12.)\n",
        overhead_table(results),
        "## Beyond the paper: spread at N = 24\n",
        beyond_section(beyond, figures),
        "## What a user with more machines should run\n",
        "The same command with more episodes and seeds, e.g. `mbds experiment mpe --task"
        " spread,adversary --agents 4,8,12 --methods"
        " maddpg+ds,maddpg+safe,ddpg+ds,ddpg+safe,maddpg+cbf --seeds 10 --episodes 60000"
        " --budget original --executor ray --address auto -o results/mpe-full` on a Ray"
        ' cluster (README, "Scaling out"; 60,000 episodes is the original'
        " MADDPG code's `--num-episodes` default; its schedule makes no update before"
        " episode 1024), then `mbds report results/mpe-full --doc docs/results/mpe.md`."
        " Each run is one Ray task, so CPUs up to the number of runs help (`--jobs N`"
        " does the same on one machine)."
        f" {per_episode}\n",
        three_hours(results, meta),
    ]
    return "\n".join(parts)


THREE_HOURS = 3 * 3600.0
"""The issue's budget for the whole table on the 2-core machine."""


def three_hours(results: Sequence[MpeRunResult], meta: Mapping[str, Any]) -> str:
    """What the table's wall time says about the issue's budget of about 3 hours."""
    wall = float(meta.get("wall_seconds", 0.0))
    eps = sorted({r.config.episodes for r in results})
    if wall <= 0 or len(eps) != 1:
        return ""
    fill = int(eps[0] * THREE_HOURS / wall)
    return (
        f"The budget: the whole table took {_clock(wall)} here, within the issue's bound of"
        f" about 3 hours on this 2-core machine. Scaling the episodes with the time, about"
        f" {fill} episodes per run would fill the 3 hours if a run's cost grew linearly with"
        " its episodes (it grows a little faster: the episodes before the warm-up make no"
        " update, so this is an upper estimate); such a run was not made.\n"
    )


# ---------------------------------------------------------------- run records
_EPISODE_KINDS = {f.name: f.type for f in fields(MpeEpisode)}


def _config_from_json(doc: dict[str, Any]) -> MpeRunConfig:
    unknown = set(doc) - _CONFIG_FIELDS
    if unknown:
        raise ValueError(f"unknown configuration field(s) {', '.join(sorted(unknown))}")
    cfg = MpeRunConfig(**doc)
    if not isinstance(cfg.learner, dict):
        raise ValueError("'learner' is not an object")
    return cfg


def _config_json(cfg: MpeRunConfig) -> dict[str, Any]:
    c = asdict(cfg)
    c["learner"] = _jsonable(dict(cfg.learner))
    if cfg.spawn_scale == 1.0:
        del c["spawn_scale"]  # the paper's square: the record of an earlier sweep
    return c


def _record_result(r: MpeRunResult) -> dict[str, Any]:
    """A run as its record's ``result``: every training and testing episode (rows of
    :class:`MpeEpisode`'s fields, in order) and the three timings."""
    names = list(_EPISODE_KINDS)
    return {
        "train": [[getattr(e, n) for n in names] for e in r.train],
        "test": [[getattr(e, n) for n in names] for e in r.test],
        "train_seconds": r.train_seconds,
        "test_seconds": r.test_seconds,
        "seconds": r.seconds,
    }


def _episodes_from(rows: Any, phase: str, want: int) -> list[MpeEpisode]:
    if not isinstance(rows, list) or len(rows) != want:
        have = len(rows) if isinstance(rows, list) else 0
        raise ValueError(f"{have} of the run's {want} {phase} episodes")
    out = []
    for n, row in enumerate(rows):
        if isinstance(row, list) and len(row) == len(_EPISODE_KINDS) - 2:
            row = [*row, -1, -1]  # a record from before the idle counts: not recorded
        if not isinstance(row, list) or len(row) != len(_EPISODE_KINDS) or row[0] != phase:
            raise ValueError(f"{phase} episode {n} is not a row of {len(_EPISODE_KINDS)} values")
        vals: dict[str, Any] = {}
        for (name, kind), v in zip(_EPISODE_KINDS.items(), row, strict=True):
            if kind != "str" and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ValueError(f"{phase} episode {n}: {name} is not a number")
            vals[name] = v if kind == "str" else int(v) if kind == "int" else float(v)
        out.append(MpeEpisode(**vals))
    return out


def _result_from_record(doc: dict[str, Any], cfg: MpeRunConfig) -> MpeRunResult:
    return MpeRunResult(
        cfg,
        train=_episodes_from(doc["train"], "train", cfg.episodes),
        test=_episodes_from(doc["test"], "test", cfg.test_runs),
        train_seconds=float(doc["train_seconds"]),
        test_seconds=float(doc["test_seconds"]),
        seconds=float(doc["seconds"]),
    )


def _label(c: MpeRunConfig) -> str:
    return f"{c.task} N={c.agents} {c.method} seed {c.seed}"


def _order(c: MpeRunConfig) -> tuple[int, int, int, str, int]:
    t = MPE_TASKS.index(c.task) if c.task in MPE_TASKS else len(MPE_TASKS)
    m = MPE_METHODS.index(c.method) if c.method in MPE_METHODS else len(MPE_METHODS)
    return (t, c.agents, m, c.method, c.seed)


def record_codec() -> RecordCodec[MpeRunConfig, MpeRunResult]:
    """The :class:`~mbds_formal.marl.executor.RecordCodec` of MPE runs (schema
    :data:`MPE_SCHEMA`): a record's ``result`` holds every episode of the run."""
    return RecordCodec(
        schema=MPE_SCHEMA,
        config_to_json=_config_json,
        config_from_json=_config_from_json,
        result_to_json=_record_result,
        result_from_json=_result_from_record,
        label=_label,
        order=_order,
    )
