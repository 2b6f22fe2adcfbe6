"""``mbds solve FILE``: realizability of a GR(1) game, and its strategy.

FILE is a spec file of our language (``.ltl``, or any file whose first statement
is ``param``/``input``/``output``/``define``/``assume``/``guarantee``; reduced to a
GR(1) arena with safety monitors by :mod:`mbds_formal.games.from_spec`) or a game in
slugs' formats (``.slugsin``, ``.structuredslugs``).

Prints ``realizable`` or ``unrealizable`` and exits 0 or 1 (2 on bad input).
``--strategy`` writes the strategy (enumerated from the initial states) as JSON
with domain values, Graphviz DOT, or slugs' ``--explicitStrategy --jsonOutput``
schema. ``--counter-strategy`` prints, for an unrealizable game, a short play of
the environment's counter-strategy against the system's first legal moves: it
ends where the system has no legal move, or in a loop that the environment can
repeat forever, on which it meets all its assumptions while a system goal
(named by its index) never holds. ``--emit slugsin`` writes the arena of FILE in
slugs' format instead of solving it; ``--core`` prints, for an unrealizable spec
file, a minimal unrealizable subset of its guarantees (:mod:`mbds_formal.games.core`).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from mbds_formal.commands.common import positive_int, write_output
from mbds_formal.errors import MbdsError

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:  # noqa: ANN001 - argparse's private type
    p = subparsers.add_parser(
        "solve",
        help="solve a GR(1) game (.ltl spec / .slugsin / .structuredslugs)",
        description="Decide realizability of a GR(1) game and optionally write its strategy.",
    )
    p.add_argument(
        "file", metavar="FILE", help="a spec file (.ltl), or a .slugsin or .structuredslugs file"
    )
    p.add_argument(
        "--strategy",
        choices=("json", "dot", "slugs-json"),
        help="write the explicit strategy in this format (to -o, default stdout)",
    )
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT",
        help="write the --strategy (or --emit) to OUT instead of stdout",
    )
    p.add_argument(
        "--emit",
        choices=("slugsin",),
        help="write the game's arena in this format (to -o, default stdout) instead of solving",
    )
    p.add_argument(
        "--core",
        action="store_true",
        help=(
            "if a spec file is unrealizable, print a minimal unrealizable subset of its "
            "guarantees (assumptions kept), each with file:line and text"
        ),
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


_SPEC_START = re.compile(r"(param|input|output|define|assume|guarantee)\b")


def is_spec_file(path: str | Path) -> bool:
    """Whether ``path`` holds a spec of our language: a ``.ltl`` suffix, or (for a file
    that is neither ``.slugsin`` nor ``.structuredslugs``) a first statement that starts
    with one of the spec keywords. Slugs files start with a ``[SECTION]`` header."""
    p = Path(path)
    if p.suffix == ".ltl":
        return True
    if p.suffix in (".slugsin", ".structuredslugs"):
        return False
    try:
        with open(p, "rb") as fh:
            head = fh.read(1 << 16).decode("utf-8", errors="replace")
    except OSError:
        return False  # the slugs reader reports the unreadable file, as it always did
    for line in head.splitlines():
        text = line.strip()
        if text and not text.startswith("#"):
            return bool(_SPEC_START.match(text))
    return False


def run(args: argparse.Namespace) -> int:
    from mbds_formal.games.counter import counter_trace
    from mbds_formal.games.gr1 import solve_gr1
    from mbds_formal.games.slugs import read_slugsin, write_slugsin
    from mbds_formal.games.strategy import (
        enumerate_strategy,
        extract_strategy,
        strategy_to_dot,
        strategy_to_json,
        strategy_to_slugs_json,
    )
    from mbds_formal.games.structured import read_structuredslugs

    if args.output and not (args.strategy or args.emit):
        raise MbdsError(
            f"-o {args.output}: nothing to write there without --strategy or --emit "
            "(give --strategy json, dot or slugs-json, or --emit slugsin)"
        )
    if args.emit and (args.strategy or args.counter_strategy or args.core):
        raise MbdsError(
            "--emit writes the arena without solving it; it does not combine with "
            "--strategy, --counter-strategy or --core"
        )
    spec_file = is_spec_file(args.file)
    if args.core and not spec_file:
        raise MbdsError(
            f"{args.file}: --core needs a spec file (.ltl) whose guarantees it can name; "
            "a slugs game has sections, not guarantees"
        )
    sg = None
    if spec_file:
        from mbds_formal.games.from_spec import load_spec_game

        sg = load_spec_game(args.file, args.backend, moore=args.moore)
        game = sg.game
    elif str(args.file).endswith(".structuredslugs"):
        game = read_structuredslugs(args.file, args.backend, moore=args.moore)
    else:
        game = read_slugsin(args.file, args.backend, moore=args.moore)
    if args.emit:
        write_output(write_slugsin(game), args.output)
        return 0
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
    if not res.realizable and args.core and sg is not None:
        from mbds_formal.games.core import unrealizable_core

        core = unrealizable_core(sg.spec, args.backend, moore=args.moore, lines=sg.lines)
        n = len(sg.spec.guarantees())
        print(
            f"core: {len(core.guarantees)} of {n} guarantees are unrealizable together "
            "(removing any one of them makes the rest realizable)"
        )
        for g in core.guarantees:
            print(f"  {core.game.where(g)}")
        res = core.result
    if not res.realizable and args.counter_strategy:
        sys.stdout.write(counter_trace(res))
    return 0 if res.realizable else 1
