"""``mbds report DIR``: the tables of an experiment's results folder, computed again.

Reads ``DIR/results.json`` (and ``DIR/episodes.csv`` when it is there), and prints
the summary table (mean ± std per map and method) and every comparison with its
Welch's t-test p-value, as ``mbds experiment`` wrote them. ``--comparisons`` prints
the comparison table alone (what ``docs/results/*/comparisons.md`` hold). The
numbers come from the files only: this is how a reader re-derives a results
document.

An MPE results folder (``mbds experiment mpe``, schema ``mbds-mpe/1``) prints its
table beside the paper's, the claims' verdicts and the shield overhead instead;
``--doc FILE.md`` writes the results document (``docs/results/mpe.md``) from it, and
its learning-curve figures to the folder ``FILE`` without ``.md`` beside it. The
model-based experiment's folder (``mbds experiment mbds``, the same schema, marked in
its ``meta``) prints its safety-rate table and claims; ``--doc`` writes
``docs/results/mbds.md`` and its safety-rate figure.

A folder with run records (``DIR/runs/``, one per finished run: ``mbds experiment``
writes them as the runs finish) is read from those records, so a sweep that was
stopped, or is still running, is reported on the runs it has; stderr says how many
records there are, how many of them failed, and which were unreadable.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from mbds_formal.commands.common import write_output
from mbds_formal.errors import ExperimentError, FormatError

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
    p.add_argument(
        "--doc",
        metavar="FILE",
        help="MPE results: write the results document FILE (and its figures beside it)",
    )
    p.add_argument(
        "--beyond",
        metavar="DIR2",
        help="MPE results with --doc: a second mbds experiment mpe folder (the N = 24 rows), "
        "reported in the document's section beyond the paper",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.marl.executor import records_schema
    from mbds_formal.marl.mpe_experiment import MPE_SCHEMA, is_mpe_results
    from mbds_formal.marl.results import (
        compare,
        comparison_table,
        read_results,
        summarize,
        summary_table,
    )

    folder = Path(args.dir)
    if folder.exists() and not folder.is_dir():
        raise ExperimentError(f"{folder} is not a folder: give the folder mbds experiment wrote")
    from_records = records_schema(folder)
    if from_records == MPE_SCHEMA or (from_records is None and is_mpe_results(folder)):
        return _mpe(args, folder, from_records is not None)
    if args.doc or args.beyond:
        raise ExperimentError(
            f"--doc and --beyond are for MPE results; {folder} holds gridworld results"
        )
    if from_records is not None:
        from mbds_formal.marl.results import record_codec

        results = _from_records(folder, record_codec())
    else:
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


def _from_records(folder: Path, codec: Any) -> list[Any]:
    """The finished runs of ``folder/runs``; a line on stderr with what the records hold."""
    from mbds_formal.marl.executor import load_records

    outcomes, bad = load_records(folder, codec)
    failed = [o for o in outcomes if o.failed]
    print(
        f"mbds report: {len(outcomes) + len(bad)} run records in {folder / 'runs'}:"
        f" {len(outcomes) - len(failed)} finished, {len(failed)} failed, {len(bad)} unreadable"
        + (f" (first: {bad[0]})" if bad else ""),
        file=sys.stderr,
    )
    return [o.result for o in outcomes if o.result is not None]


def _mpe(args: argparse.Namespace, folder: Path, from_records: bool) -> int:
    from mbds_formal.fileio import atomic_write
    from mbds_formal.marl.mpe_experiment import (
        is_mpe_results,
        learning_curves,
        mpe_doc,
        mpe_summary,
        read_mpe_results,
        record_codec,
    )

    if from_records:
        results = _from_records(folder, record_codec())
        try:  # the command line and the machine, where the sweep got to write them
            meta = read_mpe_results(folder)[1]
        except FormatError:
            meta = {}
    else:
        results, meta = read_mpe_results(folder)
    from mbds_formal.marl.mbds_experiment import is_mbds_meta

    if is_mbds_meta(meta):
        return _mbds(args, results, meta)
    beyond = None
    if args.beyond:
        if not args.doc:
            raise ExperimentError("--beyond adds a section to the document: give --doc FILE too")
        other = Path(args.beyond)
        if not other.is_dir() or not is_mpe_results(other):
            raise ExperimentError(
                f"--beyond {other}: not a folder of mbds experiment mpe results (results.json)"
            )
        more, more_meta = read_mpe_results(other)
        beyond = (more, more_meta, str(args.beyond))
    if args.doc:
        doc = Path(args.doc)
        figs = doc.with_suffix("")
        figs.mkdir(parents=True, exist_ok=True)
        drawn = [*results, *(beyond[0] if beyond else [])]
        for task, n in sorted({(r.config.task, r.config.agents) for r in drawn}):
            sel = [r for r in drawn if r.config.task == task and r.config.agents == n]
            atomic_write(learning_curves(sel, task, n), figs / f"{task}-N{n}.png")
        text = mpe_doc(results, meta, source=str(args.dir), figures=figs.name, beyond=beyond)
        atomic_write(text, doc)
    text = mpe_summary(results)
    write_output(text if text.endswith("\n") else text + "\n", args.output)
    return 0


def _mbds(args: argparse.Namespace, results: list, meta: dict) -> int:
    """The model-based experiment's folder (``mbds experiment mbds``): its table and
    claims; ``--doc`` writes ``docs/results/mbds.md`` and its safety-rate figure."""
    from mbds_formal.fileio import atomic_write
    from mbds_formal.marl.mbds_experiment import mbds_doc, mbds_summary, safety_figure

    if args.doc:
        doc = Path(args.doc)
        figs = doc.with_suffix("")
        figs.mkdir(parents=True, exist_ok=True)
        atomic_write(safety_figure(results), figs / "safety.png")
        atomic_write(
            mbds_doc(results, meta, f"{figs.name}/safety.png", str(args.dir), str(doc)), doc
        )
    text = mbds_summary(results)
    write_output(text if text.endswith("\n") else text + "\n", args.output)
    return 0
