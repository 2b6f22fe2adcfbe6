"""``mbds experiment gridworld``: CQ-learning with and without shields on the gridworld maps.

Runs every (map, method, seed), prints a progress bar on stderr and, on stdout,
the summary table and the comparisons (Welch's t-test over the seeds for each
shielded method against its unshielded learner and DS against FS and CS, with
the p-value), and writes ``episodes.csv``, ``results.json``, ``summary.md`` and
one figure per map (the paper's three panels) to ``-o/--output``. See
:mod:`mbds_formal.marl.experiment` for what is measured and
:mod:`mbds_formal.marl.results` for the files and the tests.

``--targets random`` assigns the map's published targets to the agents at random,
once per run, from the run's seed (the paper's random target assignment);
``fixed`` (the default) keeps the published assignment.

The paper's experiment (4 maps, 4 methods, 5 seeds, 300 episodes) takes about 45
minutes with ``--jobs 2``; the centralized shield (``cq+cs``) dominates it. The
ETA appears once each method has finished a run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mbds_formal.commands.common import positive_int
from mbds_formal.errors import ExperimentError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "experiment", help="run the shielded-learning experiment", description=__doc__
    )
    p.add_argument("task", choices=("gridworld",), help="the experiment (gridworld)")
    p.add_argument(
        "--map",
        default="ISR",
        help="comma-separated maps: ISR,MIT,Pentagon,SUNY (any case) or .map files",
    )
    p.add_argument("--agents", type=positive_int, default=4, help="number of agents")
    p.add_argument("--methods", default="cq,cq+fs,cq+ds,cq+cs", help="comma-separated methods")
    p.add_argument("--seeds", type=positive_int, default=5, help="seeds 0..S-1")
    p.add_argument("--episodes", type=positive_int, default=300, help="joint-learning episodes")
    p.add_argument(
        "--solo-episodes", type=positive_int, default=600, help="solo episodes per agent"
    )
    p.add_argument("--max-steps", type=positive_int, default=100, help="step limit per episode")
    p.add_argument("--k", type=positive_int, default=3, help="shield look-ahead")
    p.add_argument("--penalty", type=float, default=-10.0, help="shield penalty p")
    p.add_argument(
        "--targets",
        choices=("fixed", "random"),
        default="fixed",
        help="fixed: the published targets; random: assigned at random per run (seeded)",
    )
    p.add_argument("--jobs", type=positive_int, default=1, help="worker processes")
    p.add_argument("-o", "--output", default="results/gridworld", help="output folder")
    p.add_argument("--out", dest="output", help=argparse.SUPPRESS)  # the old spelling
    p.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.envs.gridworld_maps import BUILTIN_MAPS, load_map
    from mbds_formal.limits import MAX_AGENTS, MAX_K
    from mbds_formal.marl.experiment import RunConfig, assign_targets, parse_methods, run_experiment
    from mbds_formal.marl.results import (
        compare,
        comparison_table,
        summarize,
        summary_table,
        write_results,
    )

    methods = parse_methods(args.methods)
    maps = [m.strip() for m in args.map.split(",") if m.strip()]
    if not maps:
        raise ExperimentError("no map given: use e.g. --map ISR,MIT,Pentagon,SUNY")
    for i, m in enumerate(maps):
        grid = load_map(m)  # a bad map name or file fails now, before any run starts
        if grid.name in BUILTIN_MAPS and m.lower() == grid.name.lower():
            maps[i] = grid.name  # `isr` is ISR in the results
        if args.targets == "random":
            assign_targets(grid, args.agents, 0)  # a map without enough targets fails now
    for flag, value, limit in (("--agents", args.agents, MAX_AGENTS), ("--k", args.k, MAX_K)):
        if limit.exceeded(value):
            raise ExperimentError(limit.message(f"{flag} {value}"), hint=limit.hint)
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ExperimentError(f"{out} exists and is not a folder: choose another -o/--output")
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
            targets=args.targets,
        )
        for m in maps
        for method in methods
        for seed in range(args.seeds)
    ]
    results = run_experiment(configs, jobs=args.jobs, progress=not args.quiet)
    files = write_results(results, out, figures=not args.no_figures)
    sys.stdout.write(summary_table(summarize(results)))
    sys.stdout.write("\n" + comparison_table(compare(results)))
    print(f"wrote {', '.join(str(f) for f in files)}", file=sys.stderr)
    return 0
