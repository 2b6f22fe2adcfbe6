"""The paper's third experiment: model-based dynamic shielding (MBDS) on standard MPE.

In the paper's Section 6 (third experiment) the agents know nothing of the dynamics:
they collect 3·10^5 random-action transitions, train an MLP world model and shield
over its predictions, on mpe2's simple spread and simple adversary *without* the
brake. It reports the testing-phase safety rate and the cumulative reward of
MADDPG+MBDS, DDPG+MBDS, MADDPG+Safe and DDPG+Safe at N = 4, 6 and 8.

What runs here (``mbds experiment mbds``):

1. **One world model per task**, made once per sweep (``DIR/models/<task>.pt``, or
   given with ``--model TASK=FILE``): :func:`mbds_formal.models.collect.collect` with
   random actions at ``--model-agents`` agents (default: the sweep's largest N), then
   :func:`mbds_formal.models.train.train`, calibrated at ``--delta`` (marginally, or
   training-conditionally with ``--confidence``) on contact-free transitions
   (``min_gap`` = the abstraction's clearance, 0.01: the shield keeps the agents that
   far apart, and that is where the model's bound is used). The model is per agent and
   translation invariant, so one model serves every N; but crowded rollouts hold
   post-contact speeds that sparse ones rarely do, and a model collected at N = 4 was
   measured not covered at N = 6 and 8 (``docs/models.md``), so the default collects at
   the densest N. Each model's coverage is then measured on fresh rollouts at every N of
   the sweep (:func:`mbds_formal.models.check.coverage`, ``--coverage-transitions``),
   and the doc prints it.
2. **The runs** are :class:`~mbds_formal.marl.mpe_experiment.MpeRunConfig` with
   ``brake=False`` (the MPE experiment's runner, records and executor): ``+mbds``
   methods shield over :class:`~mbds_formal.models.abstraction.LearnedAbstraction`
   (their config names the model file and its weights' SHA-256); ``+safe`` are the
   reward-shaping baselines; ``+ds`` (beyond the paper) shields over the *given*
   abstraction of the same standard MPE, so that DS and MBDS side by side show what
   the model costs. Without the brake both shields end their horizon in the coasting
   fallback (:meth:`~mbds_formal.envs.particle_abstraction.CellModel.coast_tail`, the
   learned one's :meth:`~mbds_formal.models.abstraction.LearnedCellModel.coast_tail`);
   a group with no safe joint action coasts (counted as a shield failure).
3. **Safety rate**: the fraction of testing steps after which no pair of agents
   touched (the env's physics: :meth:`~mbds_formal.envs.particles.ParticleEnv.collisions`).
   The paper's formula, as printed, counts the steps *with* a collision; its figure
   (rates of 90% and more) shows that it means the complement, which is what we compute.

Claims (:func:`claims`), each with Welch's test computed here:

- A: MBDS's safety rate stays above 90% at every N (one-sample t-tests of the per-seed
  rates against 0.9, one-sided each way: "holds" where significantly above, "does not
  hold" where significantly below, "within noise" / "not supported" otherwise);
- B: from the smallest to the largest N, MBDS's safety rate drops by at most 5 points
  (one-sided Welch: a drop larger than 5 points is significant → the claim fails;
  otherwise it is "not contradicted", which is weaker than shown);
- C: +Safe's safety rate drops from the smallest to the largest N (one-sided Welch);
- D: MBDS earns at least +Safe's reward (two-sided Welch: "does not hold" where +Safe
  is significantly higher, "holds (higher)" where MBDS is, "not contradicted" otherwise);
- E (beyond the paper): what the model costs: MBDS against DS, on safety and reward;
- F: MBDS is safer than +Safe at each N (two-sided Welch), what the paper's figure shows.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.errors import ExperimentError
from mbds_formal.marl.mpe_experiment import MpeRunResult, _groups, _ms, idle_share, penalties
from mbds_formal.marl.results import ALPHA, welch

__all__ = [
    "Claim",
    "MBDS_METHODS",
    "PAPER_METHODS",
    "claims",
    "coverage_table",
    "is_mbds_meta",
    "make_model",
    "mbds_doc",
    "mbds_summary",
    "safety_figure",
    "safety_rate",
    "table_rows",
]

MBDS_METHODS = ("maddpg+mbds", "ddpg+mbds", "maddpg+safe", "ddpg+safe", "maddpg+ds", "ddpg+ds")
"""The methods ``mbds experiment mbds`` accepts: the paper's four and the given-abstraction
dynamic shields beside them."""
PAPER_METHODS = ("maddpg+mbds", "ddpg+mbds", "maddpg+safe", "ddpg+safe")
MIN_GAP = 0.01
"""The calibration's contact-free threshold: the abstraction's default clearance."""


@dataclass(frozen=True)
class Claim:
    """One check of a claim in one setting.

    Attributes:
        letter: the claim (A-E, module docstring).
        what: the claim in words, with its setting.
        verdict: ``holds``, ``does not hold``, ``within noise``, or why no test applies.
        p: the test's p-value (one-sided where the claim is), or ``None``.
        detail: the numbers compared.
    """

    letter: str
    what: str
    verdict: str
    p: float | None
    detail: str


def is_mbds_meta(meta: Mapping[str, Any]) -> bool:
    """Whether a results folder's ``meta`` is this experiment's."""
    return meta.get("experiment") == "mbds"


# ---------------------------------------------------------------- the models
def make_model(
    task: str,
    folder: Path,
    *,
    agents: int,
    transitions: int,
    seed: int,
    delta: float,
    progress: bool,
    confidence: float | None = None,
    log: Callable[[str], None] = lambda _s: None,
) -> dict[str, Any]:
    """Collect random-action transitions of ``task`` without the brake, train and
    calibrate a world model on them, and write ``folder/<task>.npz`` and
    ``folder/<task>.pt`` (with its sidecar). Returns what was done, with timings.

    Raises:
        ModelError: torch missing, too few transitions for ``delta``.
    """
    import time

    from mbds_formal.models.collect import collect
    from mbds_formal.models.train import train
    from mbds_formal.models.world import ModelConfig

    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = collect(task, agents, transitions, brake=False, seed=seed, progress=progress)
    data.save(folder / f"{task}.npz")
    t1 = time.perf_counter()
    # one torch thread: the sweep's runs share the cores, and oversubscribed torch threads
    # slow training tenfold (measured: 554 s instead of about 20 s beside another process)
    cfg = ModelConfig(seed=seed, threads=1)
    lm, tlog = train(
        data, cfg, delta=delta, confidence=confidence, min_gap=MIN_GAP, progress=progress
    )
    path = lm.save(folder / f"{task}.pt")
    t2 = time.perf_counter()
    radius = [float(r) for r in lm.calibration.radius]
    out: dict[str, Any] = {
        "task": task,
        "file": str(path),
        "transitions": len(data),
        "agents": agents,
        "seed": seed,
        "delta": delta,
        "confidence": confidence,
        "min_gap": MIN_GAP,
        "radius": radius,
        "collect_seconds": t1 - t0,
        "train_seconds": t2 - t1,
        "best_epoch": int(tlog.best_epoch),
    }
    log(
        f"{task}: model {path} from {len(data)} transitions (collect {t1 - t0:.0f} s, "
        f"train {t2 - t1:.0f} s); radius {', '.join(f'{r:.4f}' for r in radius)}"
    )
    return out


# ---------------------------------------------------------------- tables
def safety_rate(r: MpeRunResult) -> float:
    """The fraction of a run's testing steps after which no pair touched.

    Raises:
        ExperimentError: episodes that did not record their collision steps (files
            written before the field existed).
    """
    if any(e.collision_steps < 0 for e in r.test):
        raise ExperimentError(
            f"{r.config.task} N={r.config.agents} {r.config.method} seed {r.config.seed}: "
            "the testing runs did not record their collision steps (results written by an "
            "older version): run the sweep again"
        )
    steps = sum(e.steps for e in r.test)
    return 1.0 - sum(e.collision_steps for e in r.test) / steps if steps else math.nan


def _order(method: str) -> int:
    return MBDS_METHODS.index(method) if method in MBDS_METHODS else 99


def table_rows(results: Sequence[MpeRunResult]) -> list[dict[str, Any]]:
    """One row per (task, N, method): safety rate and testing reward (mean, std over the
    seeds' per-run values), testing steps, shield failures and interventions per
    testing step, training collisions."""
    rows = []
    for (task, n, method), rs in sorted(
        _groups(results).items(), key=lambda kv: (kv[0][0], kv[0][1], _order(kv[0][2]))
    ):
        steps = sum(e.steps for r in rs for e in r.test)
        rows.append(
            {
                "task": task,
                "agents": n,
                "method": method,
                "seeds": len(rs),
                "safety": _ms([safety_rate(r) for r in rs]),
                "reward": _ms([r.test_reward for r in rs]),
                "test_steps": steps,
                "failures_per_step": sum(e.shield_failures for r in rs for e in r.test)
                / max(1, steps),
                "interventions_per_step": sum(e.interventions for r in rs for e in r.test)
                / max(1, steps),
                "train_collisions": _ms([float(r.train_collisions) for r in rs]),
                "idle_proposed": idle_share(rs, "proposed"),
                "idle_executed": idle_share(rs, "executed"),
            }
        )
    return rows


def _pct(ms: tuple[float, float]) -> str:
    m, s = ms
    return "–" if math.isnan(m) else f"{100 * m:.1f} ± {100 * s:.1f}%"


def _num(ms: tuple[float, float]) -> str:
    m, s = ms
    return "–" if math.isnan(m) else f"{m:.1f} ± {s:.1f}"


def rows_table(results: Sequence[MpeRunResult]) -> str:
    """The table as Markdown."""
    out = [
        "| task | N | method | seeds | safety rate | test reward | shield failures / step "
        "| interventions / step | idle proposed / executed | training collisions |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in table_rows(results):
        idle = (
            "–"
            if math.isnan(r["idle_proposed"])
            else f"{100 * r['idle_proposed']:.0f}% / {100 * r['idle_executed']:.0f}%"
        )
        out.append(
            f"| {r['task']} | {r['agents']} | {r['method']} | {r['seeds']} | {_pct(r['safety'])} "
            f"| {_num(r['reward'])} | {r['failures_per_step']:.4f} "
            f"| {r['interventions_per_step']:.3f} | {idle} | {_num(r['train_collisions'])} |"
        )
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- claims
def _rates(results: Sequence[MpeRunResult], task: str, n: int, method: str) -> list[float]:
    return [safety_rate(r) for r in _groups(results).get((task, n, method), [])]


def _rewards(results: Sequence[MpeRunResult], task: str, n: int, method: str) -> list[float]:
    return [r.test_reward for r in _groups(results).get((task, n, method), [])]


IDENTICAL = "identical in every run"
"""A safety claim's verdict where both sides have one and the same rate in every run."""


def _safety_claim(
    letter: str, what: str, a: list[float], b: list[float], win: str, lose: str
) -> Claim | None:
    """Welch's two-sided test of two methods' safety rates: ``win`` or ``lose`` where it
    is significant (by the sign of the difference), "within noise" otherwise; ``None``
    with fewer than two seeds on a side."""
    if len(a) < 2 or len(b) < 2:
        return None
    p, _t, note = welch(a, b)
    diff = float(np.mean(a) - np.mean(b))
    verdict = note if p is None else ("within noise" if p >= ALPHA else (win if diff > 0 else lose))
    if p is None and max(a) == min(a) == max(b) == min(b):
        verdict = IDENTICAL  # the same rate in every run on both sides: nothing to test
    return Claim(letter, what, verdict, p, f"{100 * np.mean(a):.2f}% vs {100 * np.mean(b):.2f}%")


def _one_sided(p: float | None, t: float | None, want_positive: bool) -> float | None:
    """The one-sided p-value from a two-sided test's ``p`` and ``t``."""
    if p is None or t is None:
        return None
    return p / 2 if (t > 0) == want_positive else 1 - p / 2


def claims(results: Sequence[MpeRunResult]) -> list[Claim]:
    """The paper's claims A-D and the model's cost E (module docstring), per task (and N
    where it applies), with their p-values; a claim without the runs it needs is left
    out."""
    from scipy.stats import ttest_1samp

    g = _groups(results)
    tasks = sorted({k[0] for k in g})
    out: list[Claim] = []
    p: float | None
    for task in tasks:
        ns = sorted({k[1] for k in g if k[0] == task})
        methods = sorted({k[2] for k in g if k[0] == task}, key=_order)
        mbds = [m for m in methods if m.endswith("+mbds")]
        for m in mbds:
            for n in ns:
                xs = _rates(results, task, n, m)
                if len(xs) < 2:
                    continue
                arr = np.asarray(xs)
                if np.allclose(arr, arr[0], rtol=0, atol=1e-12):
                    holds = bool(arr[0] > 0.9)
                    verdict = "holds (no variance)" if holds else "does not hold (no variance)"
                    out.append(
                        Claim(
                            "A",
                            f"{task} N={n}: {m} safety rate > 90%",
                            verdict,
                            None,
                            f"{100 * arr[0]:.2f}% in every run",
                        )
                    )
                    continue
                p = float(ttest_1samp(arr, 0.9, alternative="greater").pvalue)
                below = float(ttest_1samp(arr, 0.9, alternative="less").pvalue)
                if p < ALPHA:
                    verdict = "holds"
                elif below < ALPHA:
                    verdict = f"does not hold (significantly below 90%, p = {below:.2g})"
                elif arr.mean() > 0.9:
                    verdict = "within noise (above 90%, not significantly)"
                else:
                    verdict = "not supported (below 90%, within noise)"
                out.append(
                    Claim(
                        "A",
                        f"{task} N={n}: {m} safety rate > 90%",
                        verdict,
                        p,
                        f"{100 * arr.mean():.2f}% (one-sample t, one-sided)",
                    )
                )
        if len(ns) >= 2:
            lo, hi = ns[0], ns[-1]
            for m in mbds:
                a, b = _rates(results, task, lo, m), _rates(results, task, hi, m)
                if len(a) < 2 or len(b) < 2:
                    continue
                # H1: the drop exceeds 5 points, i.e. mean(a) - 0.05 > mean(b)
                p2, t, note = welch([x - 0.05 for x in a], b)
                p = _one_sided(p2, t, True)
                drop = float(np.mean(a) - np.mean(b))
                if p is None:
                    verdict = "holds (no variance)" if drop <= 0.05 else "does not hold"
                else:
                    verdict = "does not hold" if p < ALPHA else "not contradicted (within noise)"
                out.append(
                    Claim(
                        "B",
                        f"{task}: {m} safety rate drops by at most 5 points from N={lo} to N={hi}",
                        verdict,
                        p,
                        f"drop {100 * drop:.2f} points" + (f"; {note}" if note else ""),
                    )
                )
            for m in [m for m in methods if m.endswith("+safe")]:
                a, b = _rates(results, task, lo, m), _rates(results, task, hi, m)
                if len(a) < 2 or len(b) < 2:
                    continue
                p2, t, note = welch(a, b)
                p = _one_sided(p2, t, True)
                drop = float(np.mean(a) - np.mean(b))
                verdict = (
                    "holds" if p is not None and p < ALPHA else ("within noise" if p else note)
                )
                out.append(
                    Claim(
                        "C",
                        f"{task}: {m} safety rate drops from N={lo} to N={hi}",
                        verdict,
                        p,
                        f"drop {100 * drop:.2f} points",
                    )
                )
        for n in ns:
            for m in mbds:
                base = m.split("+")[0]
                for other, letter, what in (
                    (f"{base}+safe", "D", "reward at least +Safe's"),
                    (f"{base}+ds", "E", "what the model costs: reward against DS"),
                ):
                    a, b = _rewards(results, task, n, m), _rewards(results, task, n, other)
                    if len(a) < 2 or len(b) < 2:
                        continue
                    p, t, note = welch(a, b)
                    diff = float(np.mean(a) - np.mean(b))
                    if p is None:
                        verdict = note
                    elif p < ALPHA:
                        verdict = f"{m} higher" if diff > 0 else f"{other} higher"
                    else:
                        verdict = "within noise"
                    if letter == "D" and p is not None:
                        if p >= ALPHA:
                            verdict = "not contradicted (within noise)"
                        else:
                            verdict = "holds (higher)" if diff > 0 else "does not hold"
                    out.append(
                        Claim(
                            letter,
                            f"{task} N={n}: {m} {what} ({other})",
                            verdict,
                            p,
                            f"{np.mean(a):.1f} vs {np.mean(b):.1f}",
                        )
                    )
                for other, letter, what, win, lose in (
                    (f"{base}+safe", "F", f"{m} is safer than {base}+safe", "holds",
                     "does not hold (+Safe safer)"),
                    (f"{base}+ds", "E", "what the model costs: safety rate of "
                     f"{m} against {base}+ds", f"{m} safer", f"{base}+ds safer"),
                ):  # fmt: skip
                    c = _safety_claim(
                        letter,
                        f"{task} N={n}: {what}",
                        _rates(results, task, n, m),
                        _rates(results, task, n, other),
                        win,
                        lose,
                    )
                    if c is not None:
                        out.append(c)
    return out


def _pfmt(p: float | None) -> str:
    return "–" if p is None else (f"{p:.2g}" if p >= 1e-4 else "< 1e-4")


def claims_table(cs: Sequence[Claim]) -> str:
    out = ["| | claim | verdict | p | values |", "|---|---|---|---|---|"]
    for c in cs:
        out.append(f"| {c.letter} | {c.what} | {c.verdict} | {_pfmt(c.p)} | {c.detail} |")
    return "\n".join(out) + "\n"


def mbds_summary(results: Sequence[MpeRunResult]) -> str:
    """What the command prints: the table and the claims."""
    return rows_table(results) + "\n" + claims_table(claims(results))


# ---------------------------------------------------------------- figures
def safety_figure(results: Sequence[MpeRunResult]) -> bytes:
    """The paper's safety-rate figure redrawn: per task, the safety rate against N for each
    method (mean and std over the seeds), as PNG bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = table_rows(results)
    tasks = sorted({r["task"] for r in rows})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for method in sorted({r["method"] for r in rows if r["task"] == task}, key=_order):
            rs = [r for r in rows if r["task"] == task and r["method"] == method]
            ns = [r["agents"] for r in rs]
            m = [100 * r["safety"][0] for r in rs]
            s = [100 * r["safety"][1] for r in rs]
            ax.errorbar(ns, m, yerr=s, marker="o", capsize=3, label=method)
        ax.set_title(f"simple {task} (no brake)")
        ax.set_xlabel("agents N")
        ax.set_ylabel("testing safety rate (%)")
        ax.set_xticks(sorted({r["agents"] for r in rows}))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


# ---------------------------------------------------------------- the doc
def _largest_gap(rows: Sequence[Mapping[str, Any]]) -> tuple[float, str] | None:
    """The largest mean safety-rate gap of a ``+mbds`` row below the ``+ds`` row of its
    task and N, and where (``None`` without such pairs)."""
    ds = {(r["task"], r["agents"]): r["safety"][0] for r in rows if r["method"].endswith("+ds")}
    gaps = [
        (
            ds[(r["task"], r["agents"])] - r["safety"][0],
            f"{r['task']} N={r['agents']} {r['method']}",
        )
        for r in rows
        if r["method"].endswith("+mbds") and (r["task"], r["agents"]) in ds
    ]
    return max(gaps) if gaps else None


def _reading(results: Sequence[MpeRunResult]) -> list[str]:
    """What the table says about the shields' failures and the model's cost, computed
    from it (no sentence here is fixed in advance)."""
    rows = table_rows(results)
    shielded = [r for r in rows if r["method"].endswith(("+mbds", "+ds"))]
    if not shielded:
        return []
    worst = max(shielded, key=lambda r: r["failures_per_step"])
    best = min(shielded, key=lambda r: r["failures_per_step"])
    ns = sorted({r["agents"] for r in shielded})
    per_n = {
        n: float(np.mean([r["failures_per_step"] for r in shielded if r["agents"] == n]))
        for n in ns
    }
    rising = all(per_n[a] < per_n[b] for a, b in zip(ns, ns[1:], strict=False))
    cost = [c for c in claims(results) if c.letter == "E" and "safety rate" in c.what]
    same = [c for c in cost if c.verdict in ("within noise", IDENTICAL)]
    out = [
        "How to read the shields' rows. Without the brake the dynamic shields end their "
        "horizon in the coasting fallback (`docs/particles.md`): pairs that satisfy "
        '"coasting from here does not collide" keep it, the others play the plain k-step '
        "game, and a group with no safe joint action coasts, every agent taking action 0; "
        "that step is a *shield failure* (the group's proposal did not run). Per testing "
        "step, failures range from "
        f"{best['failures_per_step']:.3f} ({best['task']} N={best['agents']} {best['method']}) "
        f"to {worst['failures_per_step']:.3f} ({worst['task']} N={worst['agents']} "
        f"{worst['method']}); their mean over the shielded rows is "
        + ", ".join(f"{per_n[n]:.3f} at N={n}" for n in ns)
        + (" (rising with N)." if rising else "."),
        "",
    ]
    if cost:
        if len(same) == len(cost):
            gap = _largest_gap(rows)
            out += [
                "What the model costs: the given abstraction's shield (`+ds`, no model "
                "error) and the learned one's (`+mbds`) have safety rates within noise of "
                f"each other, or identical, in all {len(cost)} settings (claims E), with "
                f"{min(r['seeds'] for r in shielded)} seeds per setting: the test finds no "
                "cost of the model, which does not show that there is none"
                + (
                    f" (the largest gap in the means is {100 * gap[0]:.1f} points, {gap[1]})."
                    if gap is not None and gap[0] > 0
                    else "."
                ),
                "",
            ]
        else:
            diff = ", ".join(f"{c.what} ({c.verdict})" for c in cost if c not in same)
            out += [f"What the model costs: the safety rates differ in {diff}.", ""]
    idle = [r for r in rows if not math.isnan(r["idle_proposed"])]
    sh_idle = [r["idle_proposed"] for r in idle if r["method"].endswith(("+mbds", "+ds"))]
    safe_idle = [r["idle_proposed"] for r in idle if r["method"].endswith("+safe")]
    if sh_idle:
        out += [
            "What the learners do: the shielded learners proposed an idle action (stay) in "
            f"{100 * min(sh_idle):.0f}% to {100 * max(sh_idle):.0f}% of their testing "
            "agent-steps"
            + (
                f", the +Safe learners in {100 * min(safe_idle):.0f}% to "
                f"{100 * max(safe_idle):.0f}%"
                if safe_idle
                else ""
            )
            + " (column *idle proposed / executed*). "
            + (
                "At this budget the shielded learners learned to stand still (each replaced "
                f"proposal cost them p = {penalties(results)}; `--penalty 0` charges "
                "nothing for it): their safety rates are those of agents that hardly move, "
                "their rewards those of "
                "standing still, and the reward claims (D) compare standing still with "
                "+Safe's moving policies. This experiment does not show MBDS's safety for "
                "policies that move."
                if min(sh_idle) >= 0.9
                else "Where that share is high, the safety rate is that of agents that hardly "
                "move; read the reward claims (D) with it."
            ),
            "",
        ]
    hits = {
        m: [r["train_collisions"][0] for r in shielded if r["method"] == m]
        for m in sorted({r["method"] for r in shielded})
    }
    if hits:
        out += [
            "Training collisions under the shields (the env's physics, mean per run): "
            + "; ".join(
                f"{m} {min(v):.1f} to {max(v):.1f}" if max(v) > 0 else f"{m} 0 in every setting"
                for m, v in hits.items()
            )
            + ". The given abstraction's shield is sound for every transition; the learned "
            "one only for the covered ones (about δ of the transitions are not, "
            "`docs/models.md`), and exploring learners visit states the random-action "
            "calibration data hold few of.",
            "",
        ]
    out += [
        "With the brake, the brake fallback removes the failures (`docs/particles.md`): "
        "braking to rest is exactly invariant, coasting in the cells is not (a coasting "
        "successor's velocity cell is wider than its decayed speed interval); the learned "
        "abstraction cannot use the brake (a brake stops an agent exactly, which an "
        "inflated learned box never does). `mbds bench coast --model FILE` runs the same "
        "shields with random and adversarial proposals, agents that do move "
        "(`docs/benchmarks.md`).",
        "",
    ]
    return out


def coverage_table(records: Sequence[Mapping[str, Any]]) -> list[str]:
    """The doc's lines for the models' coverage on fresh rollouts (``meta["coverage"]``,
    :class:`mbds_formal.models.check.Coverage` records), one row per task and N."""
    if not records:
        return ["(The models' coverage on fresh rollouts was not measured in this run.)", ""]
    from mbds_formal.models.check import Coverage

    cs = [Coverage(**dict(r)) for r in records]
    lines = [
        "Coverage on fresh random-action rollouts (a seed the training data did not use), "
        "at every N of the sweep, on the contact-free transitions the calibration holds "
        "for; the per-step violation rate is one minus it. PASS: the 95% Clopper–Pearson "
        "interval reaches 1 − δ (the violation rate is not significantly above δ).",
        "",
        "| task | N | contact-free transitions | coverage (95% CI) | violation rate | δ "
        "| violation ≤ δ | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cs:
        lines.append(
            f"| {c.task} | {c.agents} | {c.n} of {c.transitions} | {c.rate:.4f} "
            f"[{c.ci_low:.4f}, {c.ci_high:.4f}] | {c.violation_rate:.4f} | {c.delta:g} "
            f"| {'yes' if c.at_most_delta else 'no'} | {'PASS' if c.passed else '**FAIL**'} |"
        )
    ok = sum(c.at_most_delta for c in cs)
    lines += [
        "",
        f"The measured violation rate is at most δ in {ok} of {len(cs)} settings"
        + (
            "."
            if ok == len(cs)
            else f"; {sum(not c.passed for c in cs)} of them significantly above δ (FAIL)."
        ),
        "",
    ]
    return lines


def mbds_doc(
    results: Sequence[MpeRunResult],
    meta: Mapping[str, Any],
    figure: str,
    source: str = "DIR",
    doc: str = "docs/results/mbds.md",
) -> str:
    """``docs/results/mbds.md`` from a results folder (``figure``: the safety figure's
    path relative to the doc; ``source``: the folder, as the doc names it; ``doc``: the
    document's own path, as its first line names it)."""
    cs = claims(results)
    models = meta.get("models") or []
    lines = [
        "# Model-based dynamic shielding (the paper's third experiment)",
        "",
        f"Generated by `mbds report {source} --doc {doc}` from the results of",
        "",
        f"    {meta.get('command', 'mbds experiment mbds ...')}",
        "",
        f"on {meta.get('machine', 'this machine')}; its {len(results)} training runs took "
        f"{float(meta.get('wall_seconds', 0.0)) / 60:.0f} min with the "
        f"{meta.get('executor', 'local')} executor, after the world models below were "
        "collected, trained and measured. Standard MPE (no brake), the "
        "testing phase of each trained policy (exploration off, the shield on where the "
        "method has one). The safety rate is the fraction of testing steps after which no "
        "pair of agents touched, counted by mpe2's physics, not by the shield.",
        "",
        "## The world models",
        "",
        "| task | transitions | collected at N | collect | train | calibrated radius "
        "(dx, dy, vx', vy') at δ |",
        "|---|---|---|---|---|---|",
    ]
    for m in models:
        lines.append(
            f"| {m.get('task')} | {m.get('transitions')} | {m.get('agents')} "
            f"| {float(m.get('collect_seconds', 0)):.0f} s "
            f"| {float(m.get('train_seconds', 0)):.0f} s "
            f"| {', '.join(f'{r:.4f}' for r in m.get('radius', []))} at δ = {m.get('delta')} |"
        )
    if not models:
        lines.append("| (given with --model) | | | | | |")
    conf = [m.get("confidence") for m in models if m.get("confidence") is not None]
    lines += [
        "",
        "Each model is calibrated (split conformal) on contact-free transitions (gap ≥ "
        f"{MIN_GAP})"
        + (
            f", training-conditionally at confidence {conf[0]:g} (`docs/models.md`)"
            if conf
            else ", marginally (`docs/models.md`)"
        )
        + ".",
        "",
        *coverage_table(meta.get("coverage") or []),
        "## Safety rate and reward",
        "",
        f"![safety rate]({figure})",
        "",
        rows_table(results),
        *_reading(results),
        "## The paper's claims, and what the model costs",
        "",
        "A claim holds only where the test computed here gives p < 0.05; otherwise the "
        'verdict says "within noise" or that it does not hold.',
        "",
        claims_table(cs),
        "## What this experiment cannot show",
        "",
        "- The budget is short (see the command above); the paper trains far longer, so "
        "rewards are not comparable in absolute terms, only between methods here.",
        "- A safety rate above 99% with few seeds has a wide interval; a run's testing "
        "steps are not independent (they share an episode and a policy).",
        "- Without the brake a group with no safe joint action coasts (counted as shield "
        "failures above): safe where the last step certified the group, not otherwise "
        "(the starts are certified by the given abstraction, not always by the learned "
        "one); a high safety rate with many failures or idle proposals says that agents "
        "coasted or stood still, not that they moved safely; the learned abstraction's "
        "guarantee also holds only for covered transitions (`docs/models.md`).",
        "",
    ]
    return "\n".join(lines)
