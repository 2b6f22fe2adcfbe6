"""``mbds experiment gridworld``: CQ-learning with and without shields on the gridworld maps.

Runs every (map, method, seed), prints a progress bar on stderr and the summary
table on stdout, and writes ``episodes.csv``, ``results.json``, ``summary.md``
and one figure per map (the paper's three panels) to ``--out``. See
:mod:`mbds_formal.marl.experiment` for what is measured.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mbds_formal.errors import ExperimentError

__all__ = ["add_parser", "run"]


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "experiment", help="run the shielded-learning experiment", description=__doc__
    )
    p.add_argument("task", choices=("gridworld",), help="the experiment (gridworld)")
    p.add_argument(
        "--map", default="ISR", help="comma-separated maps: ISR,MIT,Pentagon,SUNY or .map files"
    )
    p.add_argument("--agents", type=_positive, default=4, help="number of agents (default 4)")
    p.add_argument(
        "--methods", default="cq,cq+fs,cq+ds,cq+cs", help="comma-separated (default %(default)s)"
    )
    p.add_argument("--seeds", type=_positive, default=5, help="seeds 0..S-1 (default 5)")
    p.add_argument("--episodes", type=_positive, default=300, help="joint-learning episodes")
    p.add_argument("--solo-episodes", type=_positive, default=600, help="solo episodes per agent")
    p.add_argument("--max-steps", type=_positive, default=100, help="step limit per episode")
    p.add_argument("--k", type=_positive, default=3, help="shield look-ahead (default 3)")
    p.add_argument("--penalty", type=float, default=-10.0, help="shield penalty p (default -10)")
    p.add_argument("--jobs", type=_positive, default=1, help="worker processes (default 1)")
    p.add_argument("-o", "--out", default="results/gridworld", help="output folder")
    p.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.envs.gridmap import load_map
    from mbds_formal.marl.experiment import (
        RunConfig,
        parse_methods,
        run_experiment,
        summarize,
        summary_table,
        write_results,
    )

    methods = parse_methods(args.methods)
    maps = [m.strip() for m in args.map.split(",") if m.strip()]
    if not maps:
        raise ExperimentError("no map given: use e.g. --map ISR,MIT,Pentagon,SUNY")
    for m in maps:
        load_map(m)  # a bad map name or file fails now, before any run starts
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"{out} exists and is not a folder: choose another --out")
    configs = [
        RunConfig(
            map=m,
            agents=args.agents,
            method=method,
            seed=seed,
            episodes=args.episodes,
            max_steps=args.max_steps,
            solo_episodes=args.solo_episodes,
            k=args.k,
            penalty=args.penalty,
        )
        for m in maps
        for method in methods
        for seed in range(args.seeds)
    ]
    results = run_experiment(configs, jobs=args.jobs, progress=not args.quiet)
    files = write_results(results, out, figures=not args.no_figures)
    sys.stdout.write(summary_table(summarize(results)))
    print(f"wrote {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0
