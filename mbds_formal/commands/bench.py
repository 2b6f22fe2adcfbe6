"""``mbds bench ltl|gr1|shields|mpe|learn|sweep``: benchmarks run side by side with their peers.

``ltl``: our LTL→safety-automaton translation against ltlf2dfa+MONA on the
specs in ``specs/`` and generated families (needs the ``test`` extra and the
``mona`` package). ``gr1``: our GR(1) engine against omega 0.4.0 (the
``bench`` extra; and slugs when a ``slugs`` binary is on PATH) on a folder of
``.slugsin`` instances; over the whole corpus it takes more than 30 minutes, so
try ``--only`` and ``--timeout`` first. ``shields``: query, recompute and
scaling of the three shielding schemes, about 9 minutes. ``mpe``: dynamic
shielding, the CBF filter and no shield on the particle worlds, per N (about 4
minutes with the defaults; ``--figure FILE`` also draws one adversarial rollout).
``learn``: MADDPG on simple spread (N = 3, standard task) against a uniform random
policy, beside PettingZoo's reference curve (needs torch). ``sweep``: one small
gridworld sweep on the local executor and on Ray (the ray extra), alternating. Each prints a
Markdown table, row by row for ``gr1`` and with a progress line on stderr for
``gr1`` and ``shields``; Ctrl-C prints the rows finished so far.
``--write FILE`` also replaces that benchmark's section in FILE (e.g.
``docs/benchmarks.md``) when the run completes.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path
from typing import Any

from mbds_formal.commands.common import (
    nonnegative_int,
    positive_float,
    positive_int,
    write_output,
)
from mbds_formal.errors import MbdsError

CORPUS = Path(__file__).resolve().parents[2] / "solvers" / "corpus"
"""The GR(1) corpus kept in the repository (provenance in its README)."""

__all__ = ["add_parser", "run", "replace_section"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bench",
        help="benchmarks side by side with peer tools (ltl, gr1, shields, mpe, learn)",
        description=__doc__,
    )
    bsub = p.add_subparsers(dest="bench", metavar="WHAT", required=True, parser_class=type(p))
    pl = bsub.add_parser(
        "ltl",
        help="LTL translation vs ltlf2dfa+MONA",
        description="Our LTL to safety-automaton translation against ltlf2dfa+MONA on the "
        "spec files and generated families (ltlf2dfa is in the test extra; MONA is the "
        "Debian package mona).",
    )
    pl.add_argument("--specs", default="specs", help="folder of spec files")
    pl.add_argument("--no-mona", action="store_true", help="skip the ltlf2dfa+MONA column")
    pl.add_argument(
        "--max-n", type=positive_int, default=12, help="largest N of the collision family"
    )
    pl.add_argument(
        "--write", metavar="FILE", help="replace the LTL section of FILE with the table"
    )
    pg = bsub.add_parser(
        "gr1",
        help="GR(1) engine vs omega (and slugs)",
        description="Our GR(1) engine against omega 0.4.0 (pip install -e '.[bench]') and, "
        "when a slugs binary is on PATH, slugs, one subprocess per instance and tool. "
        "Over the whole corpus (solvers/corpus, the default) this takes more than 30 minutes: "
        "start with --only and a smaller --timeout, e.g. --only 'genbuf_[0-9]$' --timeout 30.",
    )
    pg.add_argument(
        "dir",
        nargs="?",
        default=str(CORPUS),
        help="folder of .slugsin instances (default: the repository's solvers/corpus)",
    )
    pg.add_argument("--only", metavar="REGEX", help="only the instances whose names match")
    pg.add_argument(
        "--timeout", type=positive_float, default=120.0, help="seconds per instance and tool"
    )
    pg.add_argument("--no-omega", action="store_true", help="skip the omega column")
    pg.add_argument(
        "--repeat",
        type=positive_int,
        default=1,
        metavar="N",
        help="run ours and omega N times each, alternating; cells are medians with the "
        "range of the winning-set runs in brackets",
    )
    pg.add_argument(
        "--cluster-nodes",
        type=nonnegative_int,
        metavar="N",
        help="our relations' clustering budget in BDD nodes (default 2000; 0 keeps every "
        "transition part apart), to measure its effect",
    )
    pg.add_argument(
        "--reorder-method",
        choices=sorted(_reorder_methods()),
        metavar="NAME",
        help="CUDD's dynamic reordering method for ours (default group-sift, dd.cudd's), to "
        "measure its effect: " + ", ".join(sorted(_reorder_methods())),
    )
    pg.add_argument(
        "--first-reorder",
        type=positive_int,
        metavar="N",
        help="live BDD nodes at which CUDD first reorders for ours once the file is read "
        "(default CUDD's own: 4004, or the one CUDD set after a reordering while "
        "parsing), to measure its effect",
    )
    pg.add_argument(
        "--no-strategy",
        action="store_true",
        help="winning sets only: skip both tools' strategies (much faster where omega's "
        "strategy times out)",
    )
    pg.add_argument(
        "--write", metavar="FILE", help="replace the GR(1) section of FILE with the table"
    )
    ps = bsub.add_parser(
        "shields",
        help="k-step shields: query, recompute, scaling per scheme",
        description="Query time, group shield synthesis and scaling of dynamic, factored and "
        "centralized shielding on a generated map, each run in a child process under "
        "--timeout. About 9 minutes with the defaults.",
    )
    ps.add_argument("--size", type=positive_int, default=30, help="side of the generated map")
    ps.add_argument(
        "--agents",
        default="4,8,16,32,64",
        metavar="N,N,...",
        help="comma-separated agent counts of the scaling run",
    )
    ps.add_argument("--k", type=positive_int, default=3, help="look-ahead of the scaling run")
    ps.add_argument("--steps", type=positive_int, default=20, help="steps per scaling run")
    ps.add_argument("--timeout", type=positive_float, default=60.0, help="seconds per run")
    ps.add_argument("--seed", type=nonnegative_int, default=0, help="seed of map and walks")
    ps.add_argument("--write", metavar="FILE", help="replace the shields section of FILE")
    pm = bsub.add_parser(
        "mpe",
        help="particle worlds: dynamic shielding, CBF filter, none, per N",
        description="Dynamic shielding (k=2, duration 1; with and without the brake "
        "fallback), the CBF filter and no shield on "
        "spread_v0 with the brake, side by side per N: shield ms per env step, agent-steps, "
        "collisions (env physics), no-safe-action and stuck counts. Agents spawn "
        "sparse. About 4 minutes with the defaults; raise --episodes for more agent-steps.",
    )
    pc = bsub.add_parser(
        "coast",
        help="particle worlds without the brake: the coasting fallback, before and after",
        description="Dynamic shielding with the coasting fallback on spread_v0 without the "
        "brake, N = 4, 6, 8: uniform velocity cells and safe starts (before), cells halving "
        "toward rest, and savable starts (the default), and the plain game beside it: "
        "episodes that coasted, collisions (env physics), ms per step. About 3 minutes.",
    )
    pc.add_argument("--agents", default="4,6,8", metavar="N,N,...", help="comma-separated N")
    pc.add_argument("--episodes", type=positive_int, default=10, help="episodes per row")
    pc.add_argument("--seed", type=nonnegative_int, default=0, help="first episode's seed")
    pc.add_argument(
        "--model",
        metavar="FILE",
        help="also shield over this world model's learned abstraction (mbds model train, "
        "spread without the brake)",
    )
    pc.add_argument("--write", metavar="FILE", help="replace the coasting section of FILE")
    pn = bsub.add_parser(
        "learn",
        help="does MADDPG learn? spread N=3 (standard task) against a uniform random policy",
        description="MADDPG (the original code's hyper-parameters) on simple spread, N = 3, "
        "the standard task, then its testing-phase return per agent beside a uniform random "
        "policy's on the same seeds, and PettingZoo's reference (about -16 after 5k "
        "episodes). Needs torch (the learn extra). About 3 minutes at 5000 episodes.",
    )
    pn.add_argument("--episodes", type=positive_int, default=5000, help="training episodes")
    pn.add_argument("--test-runs", type=positive_int, default=100, help="testing episodes")
    pn.add_argument("--seed", type=nonnegative_int, default=0, help="seed")
    pn.add_argument("--write", metavar="FILE", help="replace the learning section of FILE")
    pw = bsub.add_parser(
        "sweep",
        help="experiment sweeps: the local executor vs Ray, side by side",
        description="One small gridworld sweep (ISR, 4 agents, cq/cq+fs/cq+ds, --seeds seeds) "
        "on the local executor (--jobs processes) and on a local Ray with this machine's "
        "cores, alternating --repeats times: wall time, the runs' own time, the overhead, and "
        "whether both give the same results. Needs the ray extra. About 2 minutes.",
    )
    pw.add_argument("--seeds", type=positive_int, default=4, help="seeds per method")
    pw.add_argument("--episodes", type=positive_int, default=100, help="episodes per run")
    pw.add_argument("--jobs", type=positive_int, default=2, help="local: worker processes")
    pw.add_argument("--repeats", type=positive_int, default=2, help="sweeps per executor")
    pw.add_argument("--write", metavar="FILE", help="replace the sweeps section of FILE")
    pm.add_argument("--agents", default="4,8,12,24,48", metavar="N,N,...", help="comma-separated N")
    pm.add_argument(
        "--episodes", type=positive_int, default=40, help="episodes per row, random proposals"
    )
    pm.add_argument(
        "--adversarial-episodes",
        type=nonnegative_int,
        default=8,
        help="episodes per row, adversarial proposals (0: no adversarial rows)",
    )
    pm.add_argument("--steps", type=positive_int, default=25, help="steps per episode")
    pm.add_argument(
        "--agent-steps",
        type=nonnegative_int,
        default=0,
        metavar="A",
        help="random rows: at least A agent-steps each (more episodes at small N)",
    )
    pm.add_argument(
        "--schemes",
        default=",".join(("dynamic", "dynamic-plain", "cbf", "none")),
        metavar="S,S,...",
        help="columns: dynamic (brake fallback), dynamic-plain (no terminal), cbf, none",
    )
    pm.add_argument("--seed", type=nonnegative_int, default=0, help="first episode's seed")
    pm.add_argument("--write", metavar="FILE", help="replace the MPE section of FILE")
    pm.add_argument(
        "--figure",
        metavar="PNG",
        help="also draw one adversarial rollout (N=4) with and without the shield to PNG",
    )
    pm.add_argument(
        "--figure-only", action="store_true", help="only draw the figure (needs --figure)"
    )
    return p


def _ints(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        out = ()
    if not out or min(out) < 1:
        raise MbdsError(f"--agents {text!r}: give comma-separated positive integers, e.g. 4,8,16")
    return out


def replace_section(path: str, title: str, body: str) -> None:
    """Replace (or append) the ``## title`` section of a Markdown file."""
    p = Path(path)
    text = p.read_text(encoding="utf-8") if p.exists() else "# Benchmarks\n"
    section = f"## {title}\n\n{body.rstrip()}\n"
    pattern = re.compile(rf"^## {re.escape(title)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(text):
        text = pattern.sub(lambda _m: section + "\n", text).rstrip() + "\n"
    else:
        text = text.rstrip() + "\n\n" + section
    write_output(text, path)


class _Progress:
    """One progress line on stderr, rewritten in place: rows done, of how many, elapsed."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def show(self, done: int, total: int, label: str) -> None:
        el = time.perf_counter() - self.t0
        text = f"mbds: bench {self.what}: {done}/{total} done, {_clock(el)} elapsed; {label}"
        if self.tty:
            sys.stderr.write("\r\033[K" + text[:160] + ("\n" if done == total else ""))
        else:
            sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def interrupted(self, done: int, total: int | None) -> None:
        of = f" of {total}" if total else ""
        sys.stderr.write(
            ("\n" if self.tty else "")
            + f"mbds: interrupted after {done}{of} rows ({_clock(time.perf_counter() - self.t0)}):"
            " the table above is partial; nothing was written with --write\n"
        )


def _short(v: object) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def _reorder_methods() -> list[str]:
    from mbds_formal.bench.cudd_ctl import METHODS

    return list(METHODS)


def _clock(s: float) -> str:
    m, sec = divmod(int(s), 60)
    return f"{m}m{sec:02d}s" if m else f"{sec}s"


def _gr1(args: argparse.Namespace) -> int:
    from mbds_formal.bench import gr1 as bg

    if not Path(args.dir).is_dir():
        raise MbdsError(f"{args.dir}: not a folder of .slugsin files")
    knobs = {
        "--cluster-nodes": args.cluster_nodes,
        "--reorder-method": args.reorder_method,
        "--first-reorder": args.first_reorder,
    }
    given = [flag for flag, v in knobs.items() if v is not None]
    if args.write and given:
        raise MbdsError(
            f"--write records the solver as it ships: leave out {' and '.join(given)}, or "
            "print the table without --write"
        )
    bar = _Progress("gr1")
    rows: list[dict] = []
    total = [0]
    print(bg.GR1_HEADER, flush=True)

    def on_row(row: dict, done: int, n: int) -> None:
        rows.append(row)
        total[0] = n
        print(bg.format_gr1_row(row), flush=True)
        bar.show(done, n, f"{row['instance']}: ours {row.get('ours_verdict')}")

    try:
        bg.run_gr1_bench(
            args.dir,
            omega=not args.no_omega,
            timeout=args.timeout,
            only=args.only,
            strategy=not args.no_strategy,
            repeat=args.repeat,
            cluster_nodes=args.cluster_nodes,
            reorder_method=args.reorder_method,
            first_reorder=args.first_reorder,
            on_row=on_row,
        )
    except KeyboardInterrupt:
        print("\n" + bg.format_gr1_footer(rows), flush=True)
        bar.interrupted(len(rows), total[0])
        return 130
    print("\n" + bg.format_gr1_footer(rows) + "\n")
    if args.cluster_nodes is not None:
        print(f"(ours with a clustering budget of {args.cluster_nodes} nodes, not the default)\n")
    if args.reorder_method is not None:
        print(f"(ours with CUDD's {args.reorder_method} reordering, not group-sift)\n")
    if args.first_reorder is not None:
        print(
            f"(ours first reordering at {args.first_reorder} live nodes after parsing, "
            "not CUDD's own threshold)\n"
        )
    if args.write:
        replace_section(args.write, "GR(1) games", bg.format_gr1_markdown(rows))
    return 0


def _shields(args: argparse.Namespace) -> int:
    from mbds_formal.bench import shields as bs

    bar = _Progress("shields")
    partial: dict[str, list[dict]] = {}
    total = [0]

    def on_row(table: str, row: dict, n: int) -> None:
        partial.setdefault(table, []).append(row)
        total[0] = n
        done = sum(len(v) for v in partial.values())
        shown = ", ".join(f"{k} {_short(v)}" for k, v in list(row.items())[:4])
        bar.show(done, n, f"{table}: {shown}")

    kw = dict(
        size=args.size,
        agents=_ints(args.agents),
        k=args.k,
        steps=args.steps,
        timeout=args.timeout,
        seed=args.seed,
    )
    try:
        report = bs.main(**kw, on_row=on_row)
    except KeyboardInterrupt:
        for table, rows in partial.items():
            print(f"### {table} (partial)\n\n{bs.format_markdown(rows)}", flush=True)
        bar.interrupted(sum(len(v) for v in partial.values()), total[0])
        return 130
    print(report)
    if args.write:
        replace_section(args.write, "Shields", report)
    return 0


def _schemes(text: str, known: tuple[str, ...]) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in names if s not in known]
    if bad or not names:
        raise MbdsError(
            f"--schemes {text!r}: expected a comma-separated list of {', '.join(known)}"
        )
    return names


def _mpe(args: argparse.Namespace) -> int:
    from mbds_formal.bench import mpe as bm

    if args.figure_only and not args.figure:
        raise MbdsError("--figure-only needs --figure FILE")
    if args.figure:
        drawn = bm.rollout_figure(args.figure)
        print(f"mbds: wrote {args.figure}: {drawn}", file=sys.stderr)
        if args.figure_only:
            return 0
    bar = _Progress("mpe")
    rows: list = []
    proposals = ("random", "adversarial") if args.adversarial_episodes else ("random",)

    def on_row(row: object, done: int, n: int) -> None:
        rows.append(row)
        r: Any = row
        bar.show(done, n, f"{r.proposals} {r.scheme} N={r.n}: {r.collisions} collisions")

    t0 = time.perf_counter()
    try:
        got, notes = bm.run_mpe_bench(
            _ints(args.agents),
            proposals=proposals,
            episodes=args.episodes,
            adversarial_episodes=args.adversarial_episodes,
            steps=args.steps,
            seed=args.seed,
            agent_steps=args.agent_steps,
            schemes=_schemes(args.schemes, bm.MPE_SCHEMES),
            on_row=on_row,
        )
    except KeyboardInterrupt:
        print(bm.format_markdown(rows, [], seconds=time.perf_counter() - t0), flush=True)
        bar.interrupted(len(rows), None)
        return 130
    report = bm.format_markdown(got, notes, seconds=time.perf_counter() - t0)
    print(report)
    if args.write:
        replace_section(args.write, "MPE (particle worlds)", report)
    return 0


def _coast(args: argparse.Namespace) -> int:
    from mbds_formal.bench import coast as bc

    bar = _Progress("coast")

    def on_row(row: object, done: int, n: int) -> None:
        r: Any = row
        bar.show(done, n, f"{r.config} {r.scheme} {r.proposals} N={r.n}")

    lm = None
    if args.model:
        from mbds_formal.models.files import load_model

        lm = load_model(args.model)
    t0 = time.perf_counter()
    rows = bc.run_coast_bench(
        _ints(args.agents),
        episodes=args.episodes,
        seed=args.seed,
        on_row=on_row,
        model=lm,
        model_name=Path(args.model).name if args.model else "model",
    )
    report = bc.format_markdown(
        rows, episodes=args.episodes, seconds=time.perf_counter() - t0, model=args.model or ""
    )
    print(report)
    if args.write:
        replace_section(args.write, "Coasting fallback (particle worlds without the brake)", report)
    return 0


def _learn(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise MbdsError(
            "mbds bench learn needs torch: pip install 'mbds-formal[learn]' (torch==2.13.0)"
        ) from None
    from mbds_formal.bench import learn as bn

    bar = _Progress("learn")
    every = max(1, args.episodes // 100)

    def progress(done: int, total: int) -> None:
        if done % every == 0 or done == total:
            bar.show(done, total, "episodes")

    result = bn.run(args.episodes, seed=args.seed, test_runs=args.test_runs, progress=progress)
    report = "\n".join(result.lines()) + "\n"
    print(report)
    if args.write:
        replace_section(args.write, "Learning (MADDPG)", "```\n" + report + "```\n")
    return 0 if result.passed else 1


def _sweep(args: argparse.Namespace) -> int:
    from mbds_formal.bench import sweep as bs

    rows = bs.bench_sweep(
        seeds=args.seeds, episodes=args.episodes, jobs=args.jobs, repeats=args.repeats
    )
    table = bs.sweep_table(
        rows, seeds=args.seeds, episodes=args.episodes, jobs=args.jobs, repeats=args.repeats
    )
    print(table)
    if args.write:
        replace_section(args.write, "Experiment sweeps: local vs Ray", table)
    return 0 if all(r.same for r in rows) else 1


def run(args: argparse.Namespace) -> int:
    if args.bench == "learn":
        return _learn(args)
    if args.bench == "sweep":
        return _sweep(args)
    if args.bench == "gr1":
        return _gr1(args)
    if args.bench == "mpe":
        return _mpe(args)
    if args.bench == "coast":
        return _coast(args)
    if args.bench == "shields":
        return _shields(args)
    from mbds_formal.bench import ltl as bl

    table = bl.main(specs=args.specs, mona=not args.no_mona, max_n=args.max_n)
    print(table)
    if args.write:
        replace_section(args.write, "LTL to safety automata", table)
    return 0
