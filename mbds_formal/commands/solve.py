"""``mbds solve FILE``: realizability of a GR(1) game in slugs format, and its strategy.

Prints ``realizable`` or ``unrealizable`` and exits 0 or 1 (2 on bad input).
``--strategy`` writes the strategy (enumerated from the initial states) as JSON
with domain values, Graphviz DOT, or slugs' ``--explicitStrategy --jsonOutput``
schema. ``--counter-strategy`` prints, for an unrealizable game, a short play of
the environment's counter-strategy against the system's first legal moves: it
ends where the system has no legal move, or in a loop that the environment can
repeat forever, on which it meets all its assumptions while a system goal
(named by its index) never holds.
"""

from __future__ import annotations

import argparse
import sys

from mbds_formal.commands.common import positive_int, write_output
from mbds_formal.errors import MbdsError

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:  # noqa: ANN001 - argparse's private type
    p = subparsers.add_parser(
        "solve",
        help="solve a GR(1) game (.slugsin / .structuredslugs)",
        description="Decide realizability of a GR(1) game and optionally write its strategy.",
    )
    p.add_argument("file", metavar="FILE", help="a .slugsin or .structuredslugs file")
    p.add_argument(
        "--strategy",
        choices=("json", "dot", "slugs-json"),
        help="write the explicit strategy in this format (to -o, default stdout)",
    )
    p.add_argument(
        "-o", "--output", metavar="OUT", help="write the --strategy to OUT instead of stdout"
    )
    p.add_argument(
        "--counter-strategy",
        action="store_true",
        help=(
            "if unrealizable, print a play of the environment's counter-strategy: up to a "
            "dead end of the system, or a loop on which a system goal never holds"
        ),
    )
    p.add_argument("--backend", choices=("cudd", "autoref"), default=None, help="BDD backend")
    p.add_argument(
        "--moore", action="store_true", help="Moore semantics (default: Mealy, as slugs)"
    )
    p.add_argument(
        "--max-nodes",
        type=positive_int,
        default=100_000,
        help="refuse to enumerate explicit strategies larger than this",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.games.counter import counter_trace
    from mbds_formal.games.gr1 import solve_gr1
    from mbds_formal.games.slugs import read_slugsin
    from mbds_formal.games.strategy import (
        enumerate_strategy,
        extract_strategy,
        strategy_to_dot,
        strategy_to_json,
        strategy_to_slugs_json,
    )
    from mbds_formal.games.structured import read_structuredslugs

    if args.output and not args.strategy:
        raise MbdsError(
            f"-o {args.output}: nothing to write there without --strategy "
            "(give --strategy json, dot or slugs-json)"
        )
    if str(args.file).endswith(".structuredslugs"):
        game = read_structuredslugs(args.file, args.backend, moore=args.moore)
    else:
        game = read_slugsin(args.file, args.backend, moore=args.moore)
    res = solve_gr1(game)
    print("realizable" if res.realizable else "unrealizable")
    if res.realizable and args.strategy:
        strat = extract_strategy(res)
        graph = enumerate_strategy(strat, max_nodes=args.max_nodes)
        fmt = {
            "json": strategy_to_json,
            "dot": strategy_to_dot,
            "slugs-json": strategy_to_slugs_json,
        }
        write_output(fmt[args.strategy](strat, graph), args.output)
    if not res.realizable and args.counter_strategy:
        sys.stdout.write(counter_trace(res))
    return 0 if res.realizable else 1
