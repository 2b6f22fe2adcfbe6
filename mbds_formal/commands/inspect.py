"""``mbds inspect shield.json``: states, edges and interventions of a shield file.

``-d/--dot`` writes one machine (``--machine``, default the first) as Graphviz
DOT, as ``mbds compile -d`` does for automata: to ``-o/--output``, or to stdout
instead of the summary. ``--dot OUT`` (the older form) writes it to OUT beside
the summary.

A particle-world shield file (``mbds synth --env``) is summarized the same way: its
setting, then per machine its states, edges and the proposals it replaces; its DOT
nodes are ``t: [x, y, vx, vy] ..`` per agent.
"""

from __future__ import annotations

import argparse

from mbds_formal.commands.common import nonnegative_int, write_output
from mbds_formal.errors import MbdsError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("inspect", help="summarize a shield file", description=__doc__)
    p.add_argument("file", help="shield file (.json or .npz)")
    p.add_argument(
        "-d",
        "--dot",
        nargs="?",
        const="-",
        metavar="OUT",
        help="write a machine as Graphviz DOT (to -o, or stdout instead of the summary)",
    )
    p.add_argument("-o", "--output", metavar="OUT", help="the file --dot writes")
    p.add_argument("--machine", type=nonnegative_int, default=0, help="which machine --dot writes")
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.errors import ShieldError
    from mbds_formal.shields import files, mealy

    if args.output and args.dot is None:
        raise MbdsError(f"-o {args.output}: nothing to write there without -d/--dot")
    if args.output and args.dot not in (None, "-"):
        raise MbdsError(f"--dot {args.dot} and -o {args.output}: give the DOT file once")
    target = args.output or args.dot
    from mbds_formal.commands.check import _is_particle_file

    if _is_particle_file(args.file):
        from mbds_formal.shields import particle_files as pf

        psf = pf.load(args.file)
        if args.dot is not None and not 0 <= args.machine < len(psf.machines):
            raise ShieldError(f"no machine {args.machine}: the file has {len(psf.machines)}")
        if target != "-":
            print(f"{args.file}: " + "\n".join(pf.summary(psf)))
        if args.dot is not None:
            write_output(pf.to_dot(psf, psf.machines[args.machine]), target)
        return 0
    sf = files.load(args.file)
    if args.dot is not None and not 0 <= args.machine < len(sf.machines):
        raise ShieldError(f"no machine {args.machine}: the file has {len(sf.machines)}")
    if target != "-":  # the summary, unless the DOT goes to stdout
        _summary(args.file, sf)
    if args.dot is not None:
        write_output(mealy.to_dot(sf.machines[args.machine], sf.grid.cols), target)
    return 0


def _summary(path: str, sf) -> None:  # noqa: ANN001 - a ShieldFile
    print(
        f"{path}: {sf.scheme} shield, map {sf.grid.name} ({sf.grid.rows}x{sf.grid.cols}), "
        f"{sf.agents} agents, k={sf.k}, terminal={sf.terminal}, spec={sf.spec}"
    )
    if sf.config:
        print("config: " + ", ".join(f"{k}={v}" for k, v in sorted(sf.config.items())))
    for n, mm in enumerate(sf.machines):
        inputs = len(mm.states) * 5 ** len(mm.group)
        changed, per = mm.changed()
        print(
            f"machine {n}: agents {list(mm.group)}, {len(mm.states)} states, "
            f"{len(mm.edges)} edges, {changed} of {inputs} (state, proposal) pairs changed"
        )
        print("  per agent: " + ", ".join(f"{a}: {c}" for a, c in zip(mm.group, per, strict=True)))
