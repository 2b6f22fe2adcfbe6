"""``mbds report DIR``: the tables of an experiment's results folder, computed again.

Reads ``DIR/results.json`` (and ``DIR/episodes.csv`` when it is there), and prints
the summary table (mean ± std per map and method) and every comparison with its
Welch's t-test p-value, as ``mbds experiment`` wrote them. ``--comparisons`` prints
the comparison table alone (what ``docs/results/*/comparisons.md`` hold). The
numbers come from the files only: this is how a reader re-derives a results
document.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mbds_formal.commands.common import write_output

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "report",
        help="summary and significance tables of an experiment's results folder",
        description=__doc__,
    )
    p.add_argument("dir", metavar="DIR", help="a folder written by mbds experiment")
    p.add_argument("--comparisons", action="store_true", help="print the comparison table only")
    p.add_argument("-o", "--output", metavar="OUT", help="write to OUT instead of stdout")
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.marl.results import (
        compare,
        comparison_table,
        read_results,
        summarize,
        summary_table,
    )

    folder = Path(args.dir)
    # the episodes are optional: the totals in results.json are enough for the tables
    episodes = (folder / "episodes.csv").is_file()
    results = read_results(folder, episodes=episodes)
    comparisons = comparison_table(compare(results))
    if args.comparisons:
        text = comparisons
    else:
        text = f"{summary_table(summarize(results))}\n{comparisons}"
    write_output(text if text.endswith("\n") else text + "\n", args.output)
    return 0
