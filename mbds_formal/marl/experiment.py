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

Runs are independent and seeded (``numpy.random.default_rng(seed)``);
:func:`run_experiment` runs them in worker processes.

``results.json`` (schema ``mbds-experiment/2``) names the intervention counts
apart: ``interventions_learning`` counts the agent actions the shield replaced
during joint learning (the sum of the ``episodes.csv`` column, what
``summary.md`` shows), ``eval.interventions`` those of the greedy evaluation
episode, and ``shield_counters_learning_and_eval`` holds the scheme's own
counters, which cover both (its ``interventions`` is the sum of the two).
Schema 1 called the first ``interventions`` and the counters
``shield_counters``; :func:`read_results` reads both schemas.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mbds_formal.envs.gridmap import GridMap, load_map
from mbds_formal.errors import ExperimentError

__all__ = [
    "LEARNERS",
    "METHODS",
    "SCHEMES",
    "EpisodeRecord",
    "RunConfig",
    "RunResult",
    "parse_methods",
    "run_one",
    "run_experiment",
    "read_results",
    "summarize",
    "write_results",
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


@dataclass(frozen=True)
class RunConfig:
    """What one run does.

    Attributes:
        map: a built-in map name (ISR, MIT, Pentagon, SUNY) or a ``.map`` file.
        agents: number of agents (published starts/goals up to 4; seeded random beyond).
        method: one of :data:`METHODS`.
        seed: seeds the learner, the exploration and random placements.
        episodes: episodes of joint learning.
        max_steps: the step limit of an episode.
        solo_episodes: episodes of the solo phase, per agent.
        k: the shields' look-ahead horizon.
        penalty: reward of a replaced proposal in the learner's extra update (the paper's ``p``).
    """

    map: str = "ISR"
    agents: int = 4
    method: str = "cq+ds"
    seed: int = 0
    episodes: int = 300
    max_steps: int = 100
    solo_episodes: int = 600
    k: int = 3
    penalty: float = -10.0


@dataclass
class EpisodeRecord:
    """One episode of joint learning (see the module docstring)."""

    episode: int
    ret: float
    collisions: int
    steps: int
    arrived: bool
    interventions: int
    seconds: float
    violations: int = 0


@dataclass
class RunResult:
    """A finished run: its configuration, the learning curve and the greedy evaluation."""

    config: RunConfig
    episodes: list[EpisodeRecord] = field(default_factory=list)
    eval_return: float = 0.0
    eval_steps: int = 0
    eval_arrived: bool = False
    eval_collisions: int = 0
    solo_seconds: float = 0.0
    seconds: float = 0.0
    shield_counters: dict[str, int] = field(default_factory=dict)
    """The shielding scheme's own counters over its whole life: every joint-learning
    episode *and* the greedy evaluation episode (so its ``interventions`` is
    :attr:`interventions` plus :attr:`eval_interventions`). ``results.json``:
    ``shield_counters_learning_and_eval``."""
    eval_violations: int = 0
    eval_interventions: int = 0
    """Agent actions the shield replaced in the greedy evaluation episode."""

    @property
    def violations(self) -> int:
        """Obligation violations the runtime monitor saw during joint learning."""
        return sum(e.violations for e in self.episodes)

    @property
    def collisions(self) -> int:
        """Collisions during joint learning."""
        return sum(e.collisions for e in self.episodes)

    @property
    def interventions(self) -> int:
        """Agent actions the shield replaced during joint learning (the evaluation episode is
        not included; ``results.json``: ``interventions_learning``)."""
        return sum(e.interventions for e in self.episodes)

    @property
    def best_steps(self) -> int | None:
        """Fewest steps of an episode in which every agent arrived (``None``: never)."""
        s = [e.steps for e in self.episodes if e.arrived]
        return min(s) if s else None

    @property
    def final_steps(self) -> float:
        """Mean episode length over the last tenth of joint learning (at least one episode)."""
        tail = self.episodes[-max(1, len(self.episodes) // 10) :]
        return float(np.mean([e.steps for e in tail])) if tail else math.nan

    @property
    def max_return(self) -> float:
        """Highest episode return during joint learning."""
        return max((e.ret for e in self.episodes), default=math.nan)


# ---------------------------------------------------------------- building blocks
def _grid(name: str) -> GridMap:
    return load_map(name)


def make_shielding(scheme: str, abstraction, k: int):
    """A shielding scheme (``central``, ``factored``, ``dynamic``) for ``abstraction``."""
    from mbds_formal.shields import CentralizedShielding, DynamicShielding, FactoredShielding

    if scheme == "central":
        return CentralizedShielding(abstraction, k)
    if scheme == "factored":
        return FactoredShielding(abstraction, k)
    if scheme == "dynamic":
        return DynamicShielding(abstraction, k)
    raise ExperimentError(f"unknown shielding scheme {scheme!r}")


@functools.lru_cache(maxsize=8)
def _monitor_spec(map_text: str, agents: int):
    """The map's collision + obstacle spec, compiled for the runtime monitor (once per
    process and map: the obstacle automata take a moment to build)."""
    from mbds_formal.envs.gridmap import map_spec_text, parse_map
    from mbds_formal.envs.gridworld import GridworldAbstraction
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
                    joint,
                    executed,
                    r,
                    nxt,
                    bool(info["at_goal"]),
                    proposed=int(sh["proposed"]) if replaced else None,
                    penalty=penalty if replaced else 0.0,
                )
        joint = nxt
    if learn:
        learner.end_episode()
    arrived = all(base.frozen)
    return ret, base.episode_collisions, steps, arrived, interventions


def run_one(cfg: RunConfig) -> RunResult:
    """Run one (map, method, seed): solo phase, joint learning, greedy evaluation.

    Raises:
        ExperimentError: an unknown method; MbdsError subclasses for a bad map.
    """
    from mbds_formal.envs import gridworld_v0
    from mbds_formal.marl.learners import train_solo
    from mbds_formal.marl.monitor import RuntimeMonitor
    from mbds_formal.marl.wrapper import MonitoredParallelEnv, ShieldedParallelEnv

    learner_name, scheme = _split(cfg.method)
    t0 = time.perf_counter()
    grid = _grid(cfg.map)
    rng = np.random.default_rng(cfg.seed)
    base = gridworld_v0.parallel_env(map=grid, n_agents=cfg.agents, max_steps=cfg.max_steps)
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
    result = RunResult(config=cfg)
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
    if shielding is not None and hasattr(shielding, "counters"):
        c = shielding.counters
        result.shield_counters = dict(c() if callable(c) else c)
    result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------- many runs
class _Progress:
    """A one-line progress bar on stderr: ``done/total``, elapsed, and an ETA.

    Runs cost very different times (a centralized shield's run can take a hundred
    times an unshielded one), so the ETA sums, over the runs still to do, the mean
    cost of the finished runs of the same map and method (of the same method on
    another map when that map has none yet), divided by the workers. Until every
    method still to run has finished once, no ETA is shown.
    """

    def __init__(self, configs: Sequence[RunConfig], enabled: bool, jobs: int = 1) -> None:
        self.total, self.done, self.enabled = len(configs), 0, enabled
        self.jobs = max(1, jobs)
        self.t0 = time.perf_counter()
        self.left: dict[tuple[str, str], int] = {}
        for c in configs:
            self.left[(c.map, c.method)] = self.left.get((c.map, c.method), 0) + 1
        self.cost: dict[object, list[float]] = {}

    def eta(self) -> float | None:
        """Seconds still to go, or ``None`` while some method has no finished run."""
        total, runs = 0.0, 0
        for (m, method), n in self.left.items():
            if not n:
                continue
            seen = self.cost.get((m, method)) or self.cost.get(method)
            if not seen:
                return None
            total += n * sum(seen) / len(seen)
            runs += n
        return total / min(self.jobs, runs) if runs else 0.0

    def update(self, cfg: RunConfig, seconds: float) -> None:
        self.done += 1
        self.left[(cfg.map, cfg.method)] -= 1
        self.cost.setdefault((cfg.map, cfg.method), []).append(seconds)
        self.cost.setdefault(cfg.method, []).append(seconds)
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = self.eta()
        shown = "ETA after one run of each method" if eta is None else f"ETA {_clock(eta)}"
        width = 24
        fill = int(width * self.done / self.total)
        bar = "#" * fill + "-" * (width - fill)
        label = f"{cfg.map} {cfg.method} seed {cfg.seed}"
        sys.stderr.write(
            f"\r[{bar}] {self.done}/{self.total} runs  {_clock(el)} elapsed"
            f"  {shown:<32}  {label[:40]:<40}"
        )
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _clock(s: float) -> str:
    """``1h05m``, ``12m30s`` or ``45s``."""
    m, sec = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


def run_experiment(
    configs: Iterable[RunConfig],
    *,
    jobs: int = 1,
    progress: bool = True,
    on_result: Callable[[RunResult], None] | None = None,
) -> list[RunResult]:
    """Run every configuration (in ``jobs`` worker processes); results in input order."""
    cfgs = list(configs)
    bar = _Progress(cfgs, progress, jobs)
    out: list[RunResult | None] = [None] * len(cfgs)

    if jobs <= 1:
        for n, c in enumerate(cfgs):
            out[n] = run_one(c)
            if on_result:
                on_result(out[n])  # type: ignore[arg-type]
            bar.update(c, out[n].seconds)  # type: ignore[union-attr]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = {pool.submit(run_one, c): n for n, c in enumerate(cfgs)}
            for f in as_completed(futs):
                n = futs[f]
                out[n] = f.result()
                if on_result:
                    on_result(out[n])  # type: ignore[arg-type]
                bar.update(cfgs[n], out[n].seconds)  # type: ignore[union-attr]
    return [r for r in out if r is not None]


# ---------------------------------------------------------------- summaries and files
def _mean_std(xs: Sequence[float]) -> tuple[float, float]:
    a = np.asarray([x for x in xs if x is not None and not math.isnan(x)], dtype=float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def summarize(results: Sequence[RunResult]) -> list[dict]:
    """One row per (map, method): means and standard deviations over seeds."""
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.config.map, r.config.method), []).append(r)
    rows = []
    for (m, method), rs in groups.items():
        row: dict = {"map": m, "method": method, "seeds": len(rs)}
        row["collisions"] = _mean_std([r.collisions for r in rs])
        row["max_return"] = _mean_std([r.max_return for r in rs])
        row["best_steps"] = _mean_std(
            [float(r.best_steps) if r.best_steps is not None else math.nan for r in rs]
        )
        row["arrived_runs"] = sum(r.best_steps is not None for r in rs)
        row["final_steps"] = _mean_std([r.final_steps for r in rs])
        row["eval_return"] = _mean_std([r.eval_return for r in rs])
        row["eval_steps"] = _mean_std([float(r.eval_steps) for r in rs])
        row["eval_arrived"] = sum(r.eval_arrived for r in rs)
        row["eval_collisions"] = _mean_std([float(r.eval_collisions) for r in rs])
        row["interventions_learning"] = _mean_std([float(r.interventions) for r in rs])
        row["violations"] = _mean_std([float(r.violations) for r in rs])
        row["seconds"] = _mean_std([r.seconds for r in rs])
        rows.append(row)
    return rows


def _fmt(ms: tuple[float, float], digits: int = 1) -> str:
    m, s = ms
    if math.isnan(m):
        return "–"
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def summary_table(rows: Sequence[dict]) -> str:
    """The summary as a Markdown table."""
    head = (
        "| map | method | seeds | collisions (learning) | max return | fewest steps "
        "(runs that arrived) | steps, last 10% | greedy steps (arrived) | interventions (learning) "
        "| s/run |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        lines.append(
            f"| {r['map']} | {r['method']} | {r['seeds']} | {_fmt(r['collisions'])} | "
            f"{_fmt(r['max_return'])} | {_fmt(r['best_steps'])} ({r['arrived_runs']}) | "
            f"{_fmt(r['final_steps'])} | {_fmt(r['eval_steps'])} ({r['eval_arrived']}) | "
            f"{_fmt(r['interventions_learning'], 0)} | {_fmt(r['seconds'], 0)} |"
        )
    return head + "\n".join(lines) + "\n"


def _atomic_write(path: Path, data: str | bytes) -> None:
    from mbds_formal.fileio import atomic_write

    atomic_write(data, path)  # the umask's mode; an error names `path`, not a temporary


def write_results(results: Sequence[RunResult], out: Path, *, figures: bool = True) -> list[Path]:
    """Write ``episodes.csv``, ``results.json``, ``summary.md`` and (optionally) figures.

    Returns:
        The files written.
    """
    out.mkdir(parents=True, exist_ok=True)
    written = []
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "map",
            "method",
            "seed",
            "episode",
            "return",
            "collisions",
            "steps",
            "arrived",
            "interventions",
            "seconds",
            "violations",
        ]
    )
    for r in results:
        c = r.config
        for e in r.episodes:
            w.writerow(
                [
                    c.map,
                    c.method,
                    c.seed,
                    e.episode,
                    f"{e.ret:g}",
                    e.collisions,
                    e.steps,
                    int(e.arrived),
                    e.interventions,
                    f"{e.seconds:.4f}",
                    e.violations,
                ]
            )
    p = out / "episodes.csv"
    _atomic_write(p, buf.getvalue())
    written.append(p)
    rows = summarize(results)
    doc = {
        "schema": "mbds-experiment/2",
        "runs": [
            {
                "config": asdict(r.config),
                "collisions": r.collisions,
                "interventions_learning": r.interventions,
                "violations": r.violations,
                "max_return": r.max_return,
                "best_steps": r.best_steps,
                "final_steps": r.final_steps,
                "eval": {
                    "return": r.eval_return,
                    "steps": r.eval_steps,
                    "arrived": r.eval_arrived,
                    "collisions": r.eval_collisions,
                    "violations": r.eval_violations,
                    "interventions": r.eval_interventions,
                },
                "solo_seconds": r.solo_seconds,
                "seconds": r.seconds,
                "shield_counters_learning_and_eval": r.shield_counters,
            }
            for r in results
        ],
        "summary": rows,
    }
    p = out / "results.json"
    _atomic_write(p, json.dumps(doc, indent=1, default=float) + "\n")
    written.append(p)
    p = out / "summary.md"
    _atomic_write(p, summary_table(rows))
    written.append(p)
    if figures:
        from mbds_formal.marl.plots import learning_figure

        for m in sorted({r.config.map for r in results}):
            p = out / f"{m}.png"
            _atomic_write(p, learning_figure([r for r in results if r.config.map == m], m))
            written.append(p)
    return written


def read_results(folder: Path) -> list[RunResult]:
    """Read back what :func:`write_results` wrote (``results.json`` and ``episodes.csv``).

    Raises:
        ExperimentError: a missing file or one of another schema.
    """
    try:
        doc = json.loads((folder / "results.json").read_text(encoding="utf-8"))
        rows = list(csv.DictReader((folder / "episodes.csv").open(encoding="utf-8")))
    except (OSError, ValueError) as e:
        raise ExperimentError(f"{folder}: cannot read the experiment results: {e}") from None
    if doc.get("schema") not in ("mbds-experiment/1", "mbds-experiment/2"):
        raise ExperimentError(f"{folder}/results.json: not an mbds experiment file")
    results: dict[tuple[str, str, int], RunResult] = {}
    for run in doc["runs"]:
        cfg = RunConfig(**run["config"])
        r = RunResult(config=cfg, solo_seconds=run["solo_seconds"], seconds=run["seconds"])
        ev = run["eval"]
        r.eval_return, r.eval_steps = ev["return"], ev["steps"]
        r.eval_arrived, r.eval_collisions = ev["arrived"], ev["collisions"]
        r.eval_violations = int(ev.get("violations", 0))  # absent in older results
        # schema 1 named the counters "shield_counters" (and had no eval interventions)
        r.shield_counters = dict(
            run.get("shield_counters_learning_and_eval", run.get("shield_counters", {}))
        )
        r.eval_interventions = int(ev.get("interventions", 0))
        results[(cfg.map, cfg.method, cfg.seed)] = r
    for row in rows:
        key = (row["map"], row["method"], int(row["seed"]))
        results[key].episodes.append(
            EpisodeRecord(
                int(row["episode"]),
                float(row["return"]),
                int(row["collisions"]),
                int(row["steps"]),
                row["arrived"] == "1",
                int(row["interventions"]),
                float(row["seconds"]),
                int(row.get("violations") or 0),
            )
        )
    return list(results.values())
