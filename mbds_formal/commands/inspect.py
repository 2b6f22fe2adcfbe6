"""``mbds inspect shield.json``: states, edges and interventions of a shield file."""

from __future__ import annotations

import argparse

from mbds_formal.commands.common import write_output

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("inspect", help="summarize a shield file", description=__doc__)
    p.add_argument("file", help="shield file (.json or .npz)")
    p.add_argument("-d", "--dot", metavar="OUT", help="also write the first machine as DOT")
    p.add_argument("--machine", type=int, default=0, help="which machine --dot writes")
    return p


def run(args: argparse.Namespace) -> int:
    from mbds_formal.errors import ShieldError
    from mbds_formal.shields import files

    sf = files.load(args.file)
    print(
        f"{args.file}: {sf.scheme} shield, map {sf.grid.name} ({sf.grid.rows}x{sf.grid.cols}), "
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
    if args.dot:
        if not 0 <= args.machine < len(sf.machines):
            raise ShieldError(f"no machine {args.machine}: the file has {len(sf.machines)}")
        write_output(files.to_dot(sf.machines[args.machine], sf.grid.cols), args.dot)
    return 0
