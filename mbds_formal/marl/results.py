"""The gridworld experiment's records, summaries, significance tests and files.

What a run is and how it is run is :mod:`mbds_formal.marl.experiment`; this module
holds what a run leaves behind and what is computed from it, so that readers of
results (:mod:`mbds_formal.marl.plots`, a script re-summarizing a results folder)
never import the runner.

Files (:func:`write_results`, :func:`read_results`):

- ``episodes.csv``: one row per episode of joint learning;
- ``results.json`` (schema ``mbds-experiment/3``): every run's configuration,
  totals, greedy evaluation, the agents' goal cells, the scheme's counters, the
  summary and the comparisons. ``interventions_learning`` counts the agent
  actions the shield replaced during joint learning (the sum of the
  ``episodes.csv`` column), ``eval.interventions`` those of the greedy evaluation
  episode, and ``shield_counters_learning_and_eval`` holds the scheme's own
  counters, which cover both (its ``interventions`` is the sum of the two).
  Schema 3 added ``config.targets`` (``fixed`` or ``random``) and ``goals``;
  schema 2 had neither (its runs used the published targets); schema 1 also
  called the first count ``interventions`` and the counters ``shield_counters``.
  :func:`read_results` reads all three.
- ``summary.md``: the summary table and the comparison table.

Significance (:func:`compare`): for every comparison the results doc makes —
each shielded method against its unshielded learner, and DS against FS and CS —
and every metric of :data:`METRICS`, Welch's unequal-variance t-test over the
runs (seeds), two-sided, by :func:`scipy.stats.ttest_ind`. A difference holds
where ``p <`` :data:`ALPHA`; otherwise it is "within noise". Fewer than two
runs on a side, or no variance on either side, give no p-value ("n/a" and the
reason), never NaN.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.errors import FormatError
from mbds_formal.fileio import atomic_write, read_json, read_text

__all__ = [
    "ALPHA",
    "METRICS",
    "SCHEMA",
    "TARGETS",
    "Comparison",
    "EpisodeRecord",
    "RunConfig",
    "RunResult",
    "compare",
    "comparison_table",
    "read_results",
    "record_codec",
    "summarize",
    "summary_table",
    "welch",
    "write_results",
]

SCHEMA = "mbds-experiment/3"
_READABLE = ("mbds-experiment/1", "mbds-experiment/2", SCHEMA)
TARGETS = ("fixed", "random")
"""How agents get their targets: ``fixed`` (the map's published assignment) or
``random`` (the published targets, assigned to the agents at random per run)."""
ALPHA = 0.05
"""The level below which a difference counts as significant."""


@dataclass(frozen=True)
class RunConfig:
    """What one run does.

    Attributes:
        map: a built-in map name (ISR, MIT, Pentagon, SUNY) or a ``.map`` file.
        agents: number of agents (published starts/goals up to 4; seeded random beyond).
        method: one of :data:`mbds_formal.marl.experiment.METHODS`.
        seed: seeds the learner, the exploration, random placements and random targets.
        episodes: episodes of joint learning.
        max_steps: the step limit of an episode.
        solo_episodes: episodes of the solo phase, per agent.
        k: the shields' look-ahead horizon.
        penalty: reward of a replaced proposal in the learner's extra update (the paper's ``p``).
        targets: one of :data:`TARGETS`.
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
    targets: str = "fixed"


@dataclass
class EpisodeRecord:
    """One episode of joint learning (see :mod:`mbds_formal.marl.experiment`)."""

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
    """A finished run: its configuration, the learning curve and the greedy evaluation.

    The totals (:attr:`collisions`, :attr:`max_return`, ...) are computed from
    :attr:`episodes`; a run read back without its episodes
    (``read_results(..., episodes=False)``) has none and answers them from
    :attr:`recorded`, the totals ``results.json`` holds.
    """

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
    goals: tuple[tuple[int, int], ...] = ()
    """The agents' goal cells in this run (empty when read from a file before schema 3)."""
    recorded: dict[str, Any] = field(default_factory=dict)
    """The totals of a run read back without its episodes (empty otherwise)."""

    def _total(self, name: str, compute: Callable[[], Any]) -> Any:
        if self.episodes or name not in self.recorded:
            return compute()
        return self.recorded[name]

    @property
    def violations(self) -> int:
        """Obligation violations the runtime monitor saw during joint learning."""
        return int(self._total("violations", lambda: sum(e.violations for e in self.episodes)))

    @property
    def collisions(self) -> int:
        """Collisions during joint learning."""
        return int(self._total("collisions", lambda: sum(e.collisions for e in self.episodes)))

    @property
    def interventions(self) -> int:
        """Agent actions the shield replaced during joint learning (the evaluation episode is
        not included; ``results.json``: ``interventions_learning``)."""
        return int(
            self._total("interventions", lambda: sum(e.interventions for e in self.episodes))
        )

    @property
    def best_steps(self) -> int | None:
        """Fewest steps of an episode in which every agent arrived (``None``: never)."""

        def compute() -> int | None:
            s = [e.steps for e in self.episodes if e.arrived]
            return min(s) if s else None

        value = self._total("best_steps", compute)
        return None if value is None else int(value)

    @property
    def final_steps(self) -> float:
        """Mean episode length over the last tenth of joint learning (at least one episode)."""

        def compute() -> float:
            tail = self.episodes[-max(1, len(self.episodes) // 10) :]
            return float(np.mean([e.steps for e in tail])) if tail else math.nan

        return float(self._total("final_steps", compute))

    @property
    def max_return(self) -> float:
        """Highest episode return during joint learning."""
        return float(
            self._total("max_return", lambda: max((e.ret for e in self.episodes), default=math.nan))
        )


# ---------------------------------------------------------------- summaries
def _values(xs: Sequence[float | None]) -> list[float]:
    return [float(x) for x in xs if x is not None and not math.isnan(float(x))]


def _mean_std(xs: Sequence[float | None]) -> tuple[float, float]:
    a = np.asarray(_values(xs), dtype=float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def _group_key(r: RunResult) -> tuple[str, str]:
    """The map as the tables show it: ``ISR``, or ``ISR (random targets)``."""
    c = r.config
    return (c.map if c.targets == "fixed" else f"{c.map} ({c.targets} targets)", c.method)


def summarize(results: Sequence[RunResult]) -> list[dict]:
    """One row per (map and targets, method): means and standard deviations over seeds."""
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault(_group_key(r), []).append(r)
    rows = []
    for (m, method), rs in groups.items():
        row: dict = {"map": m, "method": method, "seeds": len(rs)}
        row["collisions"] = _mean_std([r.collisions for r in rs])
        row["max_return"] = _mean_std([r.max_return for r in rs])
        row["best_steps"] = _mean_std([r.best_steps for r in rs])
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


# ---------------------------------------------------------------- significance
METRICS: dict[str, tuple[str, Callable[[RunResult], float | None]]] = {
    "collisions": ("collisions (learning)", lambda r: float(r.collisions)),
    "max_return": ("max return", lambda r: r.max_return),
    "best_steps": (
        "fewest steps (runs that arrived)",
        lambda r: None if r.best_steps is None else float(r.best_steps),
    ),
    "final_steps": ("steps, last 10%", lambda r: r.final_steps),
    "eval_steps": ("greedy steps", lambda r: float(r.eval_steps)),
    "interventions_learning": ("interventions (learning)", lambda r: float(r.interventions)),
}
"""The metrics the comparisons test: name -> (label, the run's value; ``None``: no value,
e.g. the fewest steps of a run in which the agents never all arrived)."""


@dataclass(frozen=True)
class Comparison:
    """One Welch test: ``a`` against ``b`` on ``metric``, over the runs of one map.

    Attributes:
        p: the two-sided p-value, or ``None`` where the test does not apply (``note``
            says why).
        verdict: ``"a < b"`` or ``"a > b"`` (with the methods' names) where
            ``p <`` :data:`ALPHA`, ``"within noise"`` where not, ``"n/a"`` without a p.
    """

    map: str
    a: str
    b: str
    metric: str
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    p: float | None
    t: float | None
    note: str
    verdict: str


def _constant(x: np.ndarray) -> bool:
    """No variance but float rounding (``23.4`` against ``23.400000000000002``)."""
    return bool(np.ptp(x) <= 1e-9 * max(1.0, float(np.abs(x).max())))


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float | None, float | None, str]:
    """Welch's two-sided t-test of two samples: ``(p, t, note)``.

    ``p`` and ``t`` are ``None``, and ``note`` says why, where the test does not
    apply: fewer than two values on a side, or no variance on either side (two
    constants: the test has no standard error to divide by). Differences below
    float rounding (relative 1e-9) count as no variance.
    """
    from scipy.stats import ttest_ind

    if len(a) < 2 or len(b) < 2:
        return None, None, f"fewer than 2 runs on a side ({len(a)} and {len(b)})"
    xa, xb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ca, cb = _constant(xa), _constant(xb)
    if ca and cb:
        return None, None, f"no variance on either side ({xa[0]:g} and {xb[0]:g} in every run)"
    if ca:
        xa = np.full(xa.size, xa.mean())
    if cb:
        xb = np.full(xb.size, xb.mean())
    with warnings.catch_warnings():
        # scipy warns of "precision loss" for a constant side, whose variance 0 is exact
        warnings.filterwarnings("ignore", "Precision loss", RuntimeWarning)
        res = ttest_ind(xa, xb, equal_var=False)
    p, t = float(res.pvalue), float(res.statistic)
    if not (math.isfinite(p) and math.isfinite(t)):  # pragma: no cover - guarded above
        return None, None, "the test is undefined for these samples"
    return p, t, ""


def _pairs(methods: Sequence[str]) -> list[tuple[str, str]]:
    """The comparisons the results doc makes, among ``methods``: every ``L+scheme``
    against ``L``, and ``L+ds`` against ``L+fs`` and ``L+cs``."""
    have = set(methods)
    out = []
    for m in methods:
        learner, _, scheme = m.partition("+")
        if scheme and learner in have:
            out.append((m, learner))
    for m in methods:
        learner, _, scheme = m.partition("+")
        if scheme == "ds":
            out += [(m, f"{learner}+{o}") for o in ("fs", "cs") if f"{learner}+{o}" in have]
    return out


def compare(results: Sequence[RunResult]) -> list[Comparison]:
    """Welch's test for every comparison the results doc makes (:func:`_pairs`) on every
    metric of :data:`METRICS`, per map (and targets); see the module docstring."""
    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault(_group_key(r), []).append(r)
    maps = list(dict.fromkeys(m for m, _ in groups))
    out = []
    for m in maps:
        methods = [meth for mm, meth in groups if mm == m]
        for a, b in _pairs(methods):
            for metric, (_, value) in METRICS.items():
                xa = _values([value(r) for r in groups[(m, a)]])
                xb = _values([value(r) for r in groups[(m, b)]])
                p, t, note = welch(xa, xb)
                ma = float(np.mean(xa)) if xa else math.nan
                mb = float(np.mean(xb)) if xb else math.nan
                if p is None:
                    verdict = "n/a"
                elif p < ALPHA:
                    verdict = f"{a} < {b}" if ma < mb else f"{a} > {b}"
                else:
                    verdict = "within noise"
                out.append(
                    Comparison(m, a, b, metric, len(xa), len(xb), ma, mb, p, t, note, verdict)
                )
    return out


def _p(c: Comparison) -> str:
    if c.p is None:
        return f"n/a: {c.note}"
    return "< 0.001" if c.p < 0.001 else f"{c.p:.3f}"


def comparison_table(comps: Sequence[Comparison]) -> str:
    """The comparisons as a Markdown table (the p-value of Welch's t-test per row)."""
    head = (
        f"| map | A vs B | metric | A (runs) | B (runs) | p (Welch) | at p < {ALPHA} |\n"
        "|---|---|---|---|---|---|---|\n"
    )

    def mean(m: float, n: int) -> str:
        return f"– ({n})" if math.isnan(m) else f"{m:.1f} ({n})"

    lines = [
        f"| {c.map} | {c.a} vs {c.b} | {METRICS[c.metric][0]} | {mean(c.mean_a, c.n_a)} | "
        f"{mean(c.mean_b, c.n_b)} | {_p(c)} | {c.verdict} |"
        for c in comps
    ]
    return head + "\n".join(lines) + "\n"


# ---------------------------------------------------------------- files
_CSV_HEAD = [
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
_CSV_OLD = _CSV_HEAD[:-1]  # before violations were recorded


def _run_key(c: RunConfig) -> tuple[str, str, int, str]:
    return (c.map, c.method, c.seed, c.targets)


def _run_json(r: RunResult) -> dict[str, Any]:
    """One entry of ``results.json``'s ``runs``."""
    return {
        "config": asdict(r.config),
        "goals": [list(g) for g in r.goals],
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


def write_results(
    results: Sequence[RunResult],
    out: Path,
    *,
    figures: bool = True,
    executor: str | None = None,
    failed: Sequence[dict[str, Any]] = (),
) -> list[Path]:
    """Write ``episodes.csv``, ``results.json``, ``summary.md`` and (optionally) figures.

    ``executor`` (what ran the sweep, :meth:`mbds_formal.marl.executor.Executor.describe`)
    and ``failed`` (the runs that failed: configuration and error) go into
    ``results.json`` as they are, under those names, where given.

    Returns:
        The files written.
    """
    out.mkdir(parents=True, exist_ok=True)
    written = []
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([*_CSV_HEAD, "targets"])
    for r in results:
        c = r.config
        for e in r.episodes:
            w.writerow(
                [
                    c.map,
                    c.method,
                    c.seed,
                    e.episode,
                    repr(float(e.ret)),  # every digit: as the run records keep it
                    e.collisions,
                    e.steps,
                    int(e.arrived),
                    e.interventions,
                    repr(float(e.seconds)),
                    e.violations,
                    c.targets,
                ]
            )
    p = out / "episodes.csv"
    atomic_write(buf.getvalue(), p)
    written.append(p)
    rows = summarize(results)
    comps = compare(results)
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "runs": [_run_json(r) for r in results],
        "summary": rows,
        "comparisons": [
            {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in asdict(c).items()}
            for c in comps
        ],
    }
    if executor is not None:
        doc["executor"] = executor
    if failed:
        doc["failed"] = list(failed)
    p = out / "results.json"
    atomic_write(json.dumps(doc, indent=1, default=float) + "\n", p)
    written.append(p)
    p = out / "summary.md"
    atomic_write(summary_table(rows) + "\n" + comparison_table(comps), p)
    written.append(p)
    if figures:
        from mbds_formal.marl.plots import learning_figure

        for m in sorted({r.config.map for r in results}):
            p = out / f"{m}.png"
            atomic_write(learning_figure([r for r in results if r.config.map == m], m), p)
            written.append(p)
    return written


_CONFIG_FIELDS = {f.name for f in fields(RunConfig)}


def _run_from_json(run: Any, n: int, file: str) -> RunResult:
    """One entry of ``runs`` (the ``n``-th, 1-based) as a :class:`RunResult` with its totals."""

    def bad(what: str) -> FormatError:
        return FormatError(
            f"run {n}: {what}",
            file=file,
            hint="the file is not one `mbds experiment` wrote: run the experiment again",
        )

    if not isinstance(run, dict):
        raise bad(f"expected an object, found {type(run).__name__}")
    doc: dict[str, Any] = run
    # schema 1 named the counters "shield_counters" and the learning interventions
    # "interventions"
    counters = doc.get("shield_counters_learning_and_eval", doc.get("shield_counters", {}))
    learning = doc.get("interventions_learning", doc.get("interventions", 0))
    try:
        cfg_doc, ev = run["config"], run["eval"]
        if not isinstance(cfg_doc, dict) or not isinstance(ev, dict):
            raise bad("'config' and 'eval' must be objects")
        unknown = set(cfg_doc) - _CONFIG_FIELDS
        if unknown:
            raise bad(f"unknown configuration field(s) {', '.join(sorted(unknown))}")
        cfg = RunConfig(**cfg_doc)
        if cfg.targets not in TARGETS:
            raise bad(f"targets {cfg.targets!r} is not one of {', '.join(TARGETS)}")
        r = RunResult(
            config=cfg,
            solo_seconds=float(run["solo_seconds"]),
            seconds=float(run["seconds"]),
            eval_return=float(ev["return"]),
            eval_steps=int(ev["steps"]),
            eval_arrived=bool(ev["arrived"]),
            eval_collisions=int(ev["collisions"]),
            eval_violations=int(ev.get("violations", 0)),  # absent in older results
            eval_interventions=int(ev.get("interventions", 0)),  # absent in schema 1
            shield_counters={str(k): int(v) for k, v in counters.items()},
            goals=tuple((int(g[0]), int(g[1])) for g in run.get("goals", ())),
        )
        best = run["best_steps"]
        r.recorded = {
            "collisions": int(run["collisions"]),
            "interventions": int(learning),
            "violations": int(run.get("violations", 0)),
            "max_return": float(run["max_return"]),
            "best_steps": None if best is None else int(best),
            "final_steps": float(run["final_steps"]),
        }
    except KeyError as e:
        raise bad(f"missing field {e.args[0]!r}") from None
    except (TypeError, ValueError, IndexError, AttributeError) as e:
        raise bad(f"a field has the wrong type ({e})") from None
    return r


def _read_episodes(path: Path, runs: dict[tuple[str, str, int, str], RunResult]) -> None:
    """Append ``episodes.csv``'s rows to their runs; every run must get all its episodes."""
    file = str(path)
    try:
        text = read_text(path, "an experiment's episodes.csv")
    except FileNotFoundError:
        raise FormatError(
            "no episodes.csv beside results.json",
            file=file,
            hint="read the totals alone with read_results(folder, episodes=False)",
        ) from None
    except OSError as e:
        raise FormatError(f"cannot read the episodes: {e.strerror or e}", file=file) from None
    reader = csv.reader(io.StringIO(text))
    head = next(reader, None)
    if head not in (_CSV_OLD, _CSV_HEAD, [*_CSV_HEAD, "targets"]):
        raise FormatError(
            f"not an experiment's episodes.csv: the header is {head!r}", file=file, line=1
        )
    for line, row in enumerate(reader, start=2):
        if len(row) != len(head):
            raise FormatError(
                f"expected {len(head)} columns, found {len(row)} (a truncated file?)",
                file=file,
                line=line,
            )
        rec = dict(zip(head, row, strict=True))
        try:
            key = (rec["map"], rec["method"], int(rec["seed"]), rec.get("targets", "fixed"))
            ep = EpisodeRecord(
                int(rec["episode"]),
                float(rec["return"]),
                int(rec["collisions"]),
                int(rec["steps"]),
                rec["arrived"] == "1",
                int(rec["interventions"]),
                float(rec["seconds"]),
                int(rec.get("violations") or 0),
            )
        except ValueError as err:
            raise FormatError(f"a value is not a number ({err})", file=file, line=line) from None
        run = runs.get(key)
        if run is None:
            raise FormatError(
                f"an episode of {key[0]} {key[1]} seed {key[2]}, a run results.json does not have",
                file=file,
                line=line,
            )
        if ep.episode != len(run.episodes):
            raise FormatError(
                f"{key[0]} {key[1]} seed {key[2]}: episode {ep.episode} where "
                f"{len(run.episodes)} was due",
                file=file,
                line=line,
            )
        run.episodes.append(ep)
    for (m, method, seed, _), run in runs.items():
        if len(run.episodes) != run.config.episodes:
            raise FormatError(
                f"{m} {method} seed {seed} has {len(run.episodes)} of its "
                f"{run.config.episodes} episodes (a truncated file?)",
                file=file,
            )
        run.recorded = {}


def read_results(folder: Path, *, episodes: bool = True) -> list[RunResult]:
    """Read back what :func:`write_results` wrote: ``results.json`` (schemas 1 to 3) and,
    with ``episodes``, ``episodes.csv``.

    Args:
        folder: the results folder.
        episodes: read every episode from ``episodes.csv`` (which must hold all of
            them); without, the runs carry the totals of ``results.json`` only
            (:attr:`RunResult.recorded`), enough for :func:`summarize` and
            :func:`compare` but not for the figures.

    Raises:
        FormatError: a missing or unreadable file, one of another schema, a truncated
            file, a missing or mistyped field; the message names the file (and the
            line where there is one).
    """
    path = Path(folder) / "results.json"
    file = str(path)
    doc = read_json(path, "the experiment results")
    if not isinstance(doc, dict) or doc.get("schema") not in _READABLE:
        found = doc.get("schema") if isinstance(doc, dict) else None
        raise FormatError(
            f"not an mbds experiment file (schema {found!r}; this version reads "
            f"{', '.join(_READABLE)})",
            file=file,
        )
    if not isinstance(doc.get("runs"), list):
        raise FormatError("'runs' is missing or not a list", file=file)
    runs: dict[tuple[str, str, int, str], RunResult] = {}
    for n, entry in enumerate(doc["runs"], start=1):
        r = _run_from_json(entry, n, file)
        key = _run_key(r.config)
        if key in runs:
            raise FormatError(
                f"run {n}: a second run of {key[0]} {key[1]} seed {key[2]}", file=file
            )
        runs[key] = r
    if episodes:
        _read_episodes(Path(folder) / "episodes.csv", runs)
    return list(runs.values())


# ---------------------------------------------------------------- run records
_EPISODE_FIELDS = [f.name for f in fields(EpisodeRecord)]
_SCHEME_ORDER = ("", "fs", "ds", "cs")


def _config_from_json(doc: dict[str, Any]) -> RunConfig:
    unknown = set(doc) - _CONFIG_FIELDS
    if unknown:
        raise ValueError(f"unknown configuration field(s) {', '.join(sorted(unknown))}")
    cfg = RunConfig(**doc)
    if cfg.targets not in TARGETS:
        raise ValueError(f"targets {cfg.targets!r} is not one of {', '.join(TARGETS)}")
    return cfg


def _record_result(r: RunResult) -> dict[str, Any]:
    """A run as its record's ``result``: ``results.json``'s entry without the configuration
    (the record has it) and with every episode (``episodes``: rows of
    :class:`EpisodeRecord`'s fields, in order)."""
    doc = _run_json(r)
    del doc["config"]
    doc["episodes"] = [[getattr(e, n) for n in _EPISODE_FIELDS] for e in r.episodes]
    return doc


def _result_from_record(doc: dict[str, Any], cfg: RunConfig) -> RunResult:
    r = _run_from_json({**doc, "config": asdict(cfg)}, 1, "<run record>")
    rows = doc["episodes"]
    if not isinstance(rows, list) or len(rows) != cfg.episodes:
        have = len(rows) if isinstance(rows, list) else 0
        raise ValueError(f"{have} of the run's {cfg.episodes} episodes")
    kinds = (int, float, int, int, bool, int, float, int)
    for n, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != len(kinds) or row[0] != n:
            raise ValueError(f"episode {n} is not a row of {len(kinds)} values")
        if any(isinstance(v, bool) != (k is bool) for v, k in zip(row, kinds, strict=True)):
            raise ValueError(f"episode {n} has a value of the wrong type")
        r.episodes.append(EpisodeRecord(*(k(v) for v, k in zip(row, kinds, strict=True))))
    r.recorded = {}
    return r


def _label(c: RunConfig) -> str:
    tail = "" if c.targets == "fixed" else f" ({c.targets} targets)"
    return f"{c.map} {c.method} seed {c.seed}{tail}"


def _order(c: RunConfig) -> tuple[Any, ...]:
    learner, _, scheme = c.method.partition("+")
    rank = _SCHEME_ORDER.index(scheme) if scheme in _SCHEME_ORDER else len(_SCHEME_ORDER)
    return (c.map, c.targets, learner, rank, scheme, c.seed, c.agents)


def record_codec() -> Any:
    """The :class:`~mbds_formal.marl.executor.RecordCodec` of gridworld runs (schema
    :data:`SCHEMA`): a record's ``result`` is the run's ``results.json`` entry and its
    episodes."""
    from mbds_formal.marl.executor import RecordCodec

    return RecordCodec(
        schema=SCHEMA,
        config_to_json=asdict,
        config_from_json=_config_from_json,
        result_to_json=_record_result,
        result_from_json=_result_from_record,
        label=_label,
        order=_order,
    )
